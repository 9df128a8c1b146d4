"""Rollouts of a fork path in the yarn scene: where the yarn starts, how it rests, whether it is lifted.

A trial is a string pose (centre x, y in metres from the plate centre, angle theta of its
long axis) plus a seed for the yarn's random resting angles: each joint between capsules
rests at an in-plane angle drawn from N(0, `bend_sd`), which curls and shortens the chain and
makes the trial stochastic (3.7). The chain starts flat on the floor in its resting shape,
its centroid on the pose's centre and its principal axis along theta; the centre must lie
within 5 mm of the flat floor's edge (`PlateGeometry.floor_radius`, where the wall's fillet
starts); a drawn shape that would still reach past the flat floor (into the wall) is moved
towards the plate centre until it fits.

A rollout settles the yarn (`settle` s, fork held at the path's first pose), drives the fork's
mocap target along the path in `duration` seconds (positions linearly, orientations by
normalised linear interpolation between the path's poses, at every physics step), holds the
last pose for `hold` s and reports the yarn's centre of mass height above the floor. Success
(3.7): that height is more than 40 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from demospace.tasks.errors import TaskError, require_module
from demospace.tasks.yarn.scene import SceneSpec, build_model

SUCCESS_HEIGHT = 0.040  # m above the plate floor (3.7)


@dataclass(frozen=True)
class StringPose:
    """Where the yarn lies: centre (m, from the plate centre) and long-axis angle (rad)."""

    dx: float
    dy: float
    theta: float

    def check(self, spec: SceneSpec) -> StringPose:
        """This pose, or a TaskError when the yarn's centre is not on the plate floor."""
        vals = (self.dx, self.dy, self.theta)
        if not all(math.isfinite(v) for v in vals):
            raise TaskError(f"string pose must be three finite numbers DX,DY,THETA; got {vals}.")
        limit = spec.plate.floor_radius - 0.005
        r = math.hypot(self.dx, self.dy)
        if r > limit:
            raise TaskError(f"string pose ({self.dx:.3f}, {self.dy:.3f}) m is {r:.3f} m from the plate centre: off the "
                            f"plate floor (its centre must be within {limit:.3f} m). DX, DY are metres from the plate "
                            "centre, e.g. 0.02,-0.01,0.5.")
        return self


@dataclass(frozen=True)
class RolloutResult:
    """The outcome of one simulated trial."""

    success: bool
    height: float  # yarn centre-of-mass height above the floor at the end (m)
    lowest_capsule: float  # the lowest capsule's height above the floor at the end (m)
    stable: bool  # False if the simulation diverged (NaN, MuJoCo's reset) or the yarn left the scene

    def score(self) -> float:
        """A smooth surrogate to rank trials: success counts 1, else the final height's fraction of 40 mm."""
        if not self.stable:
            return 0.0
        return 1.0 if self.success else float(np.clip(self.height / SUCCESS_HEIGHT, 0.0, 0.99))


def resting_angles(rng: np.random.Generator, joints: int, bend_sd: float) -> np.ndarray:
    """In-plane resting angles of the yarn's joints for one trial."""
    return np.clip(rng.normal(0.0, bend_sd, joints), -1.0, 1.0)


def chain_layout(bends: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Planar capsule centres (n, 2) and headings (n,) of a chain with the given joint bends, in the
    root capsule's frame (root at the origin, heading 0)."""
    heading = np.concatenate([[0.0], np.cumsum(bends)])
    pts = np.zeros((len(heading), 2))
    for i in range(1, len(heading)):
        mid = pts[i - 1] + 0.5 * spacing * np.array([math.cos(heading[i - 1]), math.sin(heading[i - 1])])
        pts[i] = mid + 0.5 * spacing * np.array([math.cos(heading[i]), math.sin(heading[i])])
    return pts, heading


def principal_angle(points: np.ndarray) -> float:
    """The angle of the major axis of a 2-D point cloud (mod pi)."""
    c = points - points.mean(0)
    cov = c.T @ c / max(1, len(c))
    return 0.5 * math.atan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])


class YarnSim:
    """One MuJoCo model + data of the scene, reused across rollouts (not thread-safe)."""

    def __init__(self, spec: SceneSpec | None = None, bend_sd: float = 0.35, settle: float = 0.3,
                 hold: float = 0.5, stop_accel: float = 2.0) -> None:
        self.mujoco = require_module("mujoco")
        self.spec = spec or SceneSpec()
        self.m = build_model(self.spec)
        self.d = self.mujoco.MjData(self.m)
        self.bend_sd, self.settle, self.hold = float(bend_sd), float(settle), float(hold)
        self.stop_accel = float(stop_accel)
        m = self.m
        self.n_caps = self.spec.yarn.capsules
        self.yarn_bodies = np.array([m.body(f"yarn{i}").id for i in range(self.n_caps)])
        self.bend_q = np.array([m.jnt_qposadr[m.joint(f"yarn{i}_bend").id] for i in range(1, self.n_caps)])
        self.lift_q = np.array([m.jnt_qposadr[m.joint(f"yarn{i}_lift").id] for i in range(1, self.n_caps)])
        self.root_q = int(m.jnt_qposadr[m.joint("yarn_root").id])
        self.spring0 = m.qpos_spring.copy()
        self.center = np.array(self.spec.plate.center)
        self.floor_z = self.spec.plate.floor_z

    # --- trial set-up ---------------------------------------------------------------------------
    def place_yarn(self, pose: StringPose, rng: np.random.Generator) -> None:
        """Reset the scene and lay the yarn at `pose` in a freshly drawn resting shape."""
        m, d = self.m, self.d
        self.mujoco.mj_resetData(m, d)
        bends = resting_angles(rng, self.n_caps - 1, self.bend_sd)
        m.qpos_spring[:] = self.spring0
        m.qpos_spring[self.bend_q] = bends
        pts, _ = chain_layout(bends, self.spec.yarn.spacing)
        centroid = pts.mean(0)
        rot = pose.theta - principal_angle(pts)
        c, s = math.cos(rot), math.sin(rot)
        target = self.center + np.array([pose.dx, pose.dy])
        root = target - np.array([c * centroid[0] - s * centroid[1], s * centroid[0] + c * centroid[1]])
        # a chain reaching past the flat floor would start inside the wall: move it in until it fits
        world = root + pts @ np.array([[c, s], [-s, c]])
        reach = np.linalg.norm(world - self.center, axis=1).max() + self.spec.yarn.spacing / 2 + self.spec.yarn.radius
        room = self.spec.plate.floor_radius
        if reach > room:
            away = target - self.center
            norm = float(np.linalg.norm(away))
            if norm > 1e-9:
                root = root - away / norm * min(norm, reach - room)
        d.qpos[self.root_q:self.root_q + 3] = [root[0], root[1], self.floor_z + self.spec.yarn.radius + 2e-4]
        d.qpos[self.root_q + 3:self.root_q + 7] = [math.cos(rot / 2), 0.0, 0.0, math.sin(rot / 2)]
        d.qpos[self.bend_q] = bends
        d.qpos[self.lift_q] = 0.0

    def set_fork(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Put the fork at a pose."""
        self.d.mocap_pos[0], self.d.mocap_quat[0] = pos, quat

    # --- rollout ------------------------------------------------------------------------------
    def rollout(self, path: Any, pose: StringPose, seed: int, duration: float = 4.0,
                frames: Any | None = None) -> RolloutResult:
        """Run one trial of a fork path (T, 7: x, y, z, rw, rx, ry, rz, metres, demonstration
        frame) against the yarn at `pose`, resting angles from `seed`. `frames(sim, t)`, if
        given, is called about 25 times per simulated second (e.g. to render a GIF)."""
        path = check_path(path)
        if not (duration > 0 and math.isfinite(duration)):
            raise TaskError(f"rollout duration must be a positive number of seconds; got {duration}.")
        m, d, mj = self.m, self.d, self.mujoco
        self.place_yarn(pose, np.random.default_rng(seed))
        self.set_fork(path[0, :3], path[0, 3:])
        mj.mj_forward(m, d)
        dt = m.opt.timestep
        n_move = max(2, int(round(duration / dt)))
        s = np.linspace(0.0, 1.0, n_move)
        grid = np.linspace(0.0, 1.0, len(path))
        pos = np.stack([np.interp(s, grid, path[:, k]) for k in range(3)], axis=1)
        quat = np.stack([np.interp(s, grid, path[:, k]) for k in range(3, 7)], axis=1)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        every = max(1, int(round(0.04 / dt)))
        stop = stopping(pos, dt, self.stop_accel)
        n_hold = max(0, int(round(self.hold / dt)) - len(stop))
        steps = [(path[0, :3], path[0, 3:])] * int(round(self.settle / dt)) + list(zip(pos, quat, strict=True)) \
            + [(q, path[-1, 3:]) for q in stop] + [(stop[-1] if len(stop) else path[-1, :3], path[-1, 3:])] * n_hold
        for k, (p, q) in enumerate(steps):
            d.mocap_pos[0], d.mocap_quat[0] = p, q
            mj.mj_step(m, d)
            if frames is not None and k % every == 0:
                frames(self, k * dt)
        return self.outcome()

    def outcome(self) -> RolloutResult:
        """The yarn's state now, judged against the success height."""
        d = self.d
        xpos = d.xpos[self.yarn_bodies]
        # MuJoCo resets the state when it diverges and counts that as a bad-acceleration warning
        diverged = d.warning[self.mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        stable = not diverged and bool(np.all(np.isfinite(d.qpos))) \
            and bool(np.all(np.abs(xpos[:, :2] - self.center) < 0.5))
        if not stable:
            return RolloutResult(False, float("nan"), float("nan"), False)
        mass = self.m.body_mass[self.yarn_bodies]
        com_z = float(mass @ xpos[:, 2] / mass.sum()) - self.floor_z
        low = float(xpos[:, 2].min()) - self.floor_z
        return RolloutResult(com_z > SUCCESS_HEIGHT, com_z, low, True)

    def yarn_points(self) -> np.ndarray:
        """Capsule centres (n, 3) now."""
        return self.d.xpos[self.yarn_bodies].copy()


def stopping(pos: np.ndarray, dt: float, accel: float) -> np.ndarray:
    """Positions (n, 3), one per step, that bring a path ending with a velocity (recordings end
    while the fork still rises) to rest along its last direction at constant deceleration `accel`
    (m/s^2), instead of an instant stop that would fling the yarn off."""
    v = (pos[-1] - pos[-2]) / dt
    speed = float(np.linalg.norm(v))
    if speed < 1e-9 or not accel > 0:
        return np.zeros((0, 3))
    t = np.arange(1, int(math.ceil(speed / accel / dt)) + 1) * dt
    t = np.minimum(t, speed / accel)
    return pos[-1] + v[None, :] * (t - 0.5 * accel / speed * t**2)[:, None]


def check_path(path: Any) -> np.ndarray:
    """A fork path as a finite (T, 7) float array with unit quaternions, or a TaskError."""
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 7 or len(p) < 2:
        raise TaskError(f"a fork path must be (T, 7) poses x, y, z, rw, rx, ry, rz with T >= 2; got shape {p.shape}.")
    if not np.all(np.isfinite(p)):
        raise TaskError("the fork path contains NaN or inf.")
    n = np.linalg.norm(p[:, 3:], axis=1)
    if np.any(n < 1e-6):
        raise TaskError("the fork path has a zero quaternion.")
    out = p.copy()
    out[:, 3:] /= n[:, None]
    # one hemisphere, so that interpolation between neighbours takes the short way round
    flip = np.sign(np.sum(out[1:, 3:] * out[:-1, 3:], axis=1))
    out[1:, 3:] *= np.cumprod(np.where(flip == 0, 1.0, flip))[:, None]
    return out

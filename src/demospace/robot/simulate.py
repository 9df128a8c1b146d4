"""Simulated execution of a plan in MuJoCo with a 500 Hz PID joint controller (A.11.3).

Like the real arm's control loop, the controller samples the joint state every 1/rate
seconds and holds its torque until the next tick (the physics integrates in `substeps`
smaller steps in between). The torque per joint is

    tau = tau_ff + Kp e + Ki int(e) + Kd de/dt,   e = q_planned - q,  clipped to the torque limits

with tau_ff the planned trajectory's inverse dynamics ("inverse_dynamics", default), only
gravity ("gravity") or nothing ("none", pure PID). The gains give a closed-loop natural
frequency w = 2 pi `bandwidth_hz` with damping zeta = 1: gains="inertia" (default) shapes them
with the current mass matrix, Kp = M(q) w^2, Kd = 2 zeta M(q) w, Ki = Kp w / 10, which stays
stable in every configuration; gains="diagonal" uses decoupled per-joint gains from the
diagonal of M at the start. The diagonal version is what a per-joint servo does, but the
sampled loop can go unstable where two joint axes line up (e.g. joints 1 and 3 with joint 2
near 0), because the coupled mode then has a far smaller inertia than either diagonal entry.
The simulated arm starts on the planned state (with boundary="free" that is already moving)
and the tool-tip error is reported against the planned tool path (FK of the planned joints)
and against the target path (the decoded poses).

`simulate` follows the plan's timing itself; `simulate_points` follows what a robot would be
sent, the exported JointTrajectory points (interpolated between points as ROS 2's
joint_trajectory_controller does), after checking them (`check_points`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from demospace.robot.errors import RobotError, require_module
from demospace.robot.interpolation import hermite
from demospace.robot.model import full_mass_matrix

if TYPE_CHECKING:
    from demospace.robot.plan import Plan

Feedforward = Literal["inverse_dynamics", "gravity", "none"]


@dataclass
class SimResult:
    """Logged states at every control tick."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_planned: np.ndarray
    tau: np.ndarray
    ee: np.ndarray  # simulated tool positions (N, 3)
    ee_planned: np.ndarray
    ee_target: np.ndarray
    saturated: float
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def tracking_error_mm(self) -> np.ndarray:
        return 1e3 * np.linalg.norm(self.ee - self.ee_planned, axis=1)

    @property
    def target_error_mm(self) -> np.ndarray:
        return 1e3 * np.linalg.norm(self.ee - self.ee_target, axis=1)

    def summary(self) -> dict[str, Any]:
        te, pe = self.tracking_error_mm, self.target_error_mm
        return {"duration_s": float(self.t[-1]), "ticks": len(self.t),
                "tracking_error_max_mm": float(te.max()), "tracking_error_rms_mm": float(np.sqrt(np.mean(te ** 2))),
                "target_error_max_mm": float(pe.max()), "target_error_rms_mm": float(np.sqrt(np.mean(pe ** 2))),
                "joint_error_max_rad": float(np.abs(self.q - self.q_planned).max()),
                "peak_torque": [float(v) for v in np.abs(self.tau).max(0)],
                "saturated_fraction": self.saturated, **self.settings}


def _check_settings(feedforward: str, gains: str, rate: float, substeps: int, bandwidth_hz: float,
                    settle: float) -> None:
    if feedforward not in ("inverse_dynamics", "gravity", "none"):
        raise RobotError(f"feedforward must be inverse_dynamics, gravity or none; got {feedforward!r}.")
    if gains not in ("inertia", "diagonal"):
        raise RobotError(f"gains must be 'inertia' or 'diagonal'; got {gains!r}.")
    if not (rate > 0 and substeps >= 1 and bandwidth_hz > 0 and settle >= 0):
        raise RobotError("simulate: rate, substeps and bandwidth_hz must be positive and settle >= 0.")


def simulate(plan: Plan, rate: float = 500.0, substeps: int = 4, feedforward: Feedforward = "inverse_dynamics",
             bandwidth_hz: float = 8.0, settle: float = 0.0, gains: str = "inertia") -> SimResult:
    """Run the plan's joint trajectory (its timing, sampled at every control tick) through the
    PID controller in MuJoCo. `simulate_points` runs the exported JointTrajectory points instead."""
    _check_settings(feedforward, gains, rate, substeps, bandwidth_hz, settle)
    dt = 1.0 / rate
    n = int(math.ceil((plan.duration + settle) * rate)) + 1
    times = np.arange(n) * dt
    des = plan.timing.sample(np.minimum(times, plan.duration))
    q_des, qd_des, qdd_des = des["q"], des["qd"], des["qdd"]
    after = times > plan.duration
    qd_des[after] = 0.0
    qdd_des[after] = 0.0
    return _track(plan, times, q_des, qd_des, qdd_des, plan.target_at(des["s"]), rate, substeps, feedforward,
                  bandwidth_hz, gains, {})


def simulate_points(plan: Plan, trajectory: dict[str, Any] | None = None, rate: float = 500.0, substeps: int = 4,
                    feedforward: Feedforward = "inverse_dynamics", bandwidth_hz: float = 8.0, settle: float = 0.0,
                    gains: str = "inertia") -> SimResult:
    """Run the exported JointTrajectory points themselves through the PID controller: the
    trajectory given, else the one stored in the plan file (`Plan.exported`), else the plan's
    export at 100 Hz. The points are vetted first (`check_points`: finite values, strictly
    increasing times, joint ranges, the plan's speed and acceleration limits and no step between
    points larger than they allow; a RobotError otherwise), then interpolated between points as
    a joint_trajectory_controller does (`hermite`) at every control tick."""
    from demospace.robot.export import applied_limits, check_points, joint_trajectory, seconds

    _check_settings(feedforward, gains, rate, substeps, bandwidth_hz, settle)
    traj = trajectory if trajectory is not None else (plan.exported or joint_trajectory(plan))
    vel, acc = applied_limits(plan)
    report = check_points(traj, plan.robot, vel, acc, where="trajectory points")
    pts = traj["points"]
    t_pts = np.asarray([seconds(p["time_from_start"]) for p in pts])
    q = np.asarray([p["positions"] for p in pts], dtype=np.float64)
    qd = np.asarray([p["velocities"] for p in pts], dtype=np.float64) if len(pts[0].get("velocities", [])) else None
    qdd = (np.asarray([p["accelerations"] for p in pts], dtype=np.float64)
           if qd is not None and len(pts[0].get("accelerations", [])) else None)
    duration = float(t_pts[-1])
    n = int(math.ceil((duration + settle) * rate)) + 1
    times = np.arange(n) / rate
    q_des, qd_des, qdd_des = hermite(t_pts, q, qd, qdd, times)
    # the target path at the plan's path position of each tick (the points follow the plan's timing)
    s = plan.timing.sample(np.minimum(times, plan.duration))["s"]
    settings = {"source": "exported points", "points": report["points"],
                "interpolation": "quintic" if qdd is not None else "cubic" if qd is not None else "linear",
                "point_check": report}
    return _track(plan, times, q_des, qd_des, qdd_des, plan.target_at(s), rate, substeps, feedforward,
                  bandwidth_hz, gains, settings)


def _track(plan: Plan, times: np.ndarray, q_des: np.ndarray, qd_des: np.ndarray, qdd_des: np.ndarray,
           ee_target: np.ndarray, rate: float, substeps: int, feedforward: str, bandwidth_hz: float, gains: str,
           extra: dict[str, Any]) -> SimResult:
    """The PID loop (module docstring) along desired states at every control tick."""
    mujoco = require_module("mujoco")
    robot = plan.robot
    n = len(times)
    dt = 1.0 / rate
    for name, arr in (("positions", q_des), ("velocities", qd_des), ("accelerations", qdd_des)):
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"simulate: the desired joint {name} are not finite; nothing is simulated.")
    if feedforward == "inverse_dynamics":
        ff = robot.inverse_dynamics(q_des, qd_des, qdd_des)
    elif feedforward == "gravity":
        ff = robot.inverse_dynamics(q_des, np.zeros_like(q_des), np.zeros_like(q_des))
    else:
        ff = np.zeros_like(q_des)
    w = 2.0 * math.pi * bandwidth_hz
    diag = np.diag(np.diag(robot.mass_matrix(q_des[0])))
    lim = robot.torque_limits

    m = robot.mj
    saved = m.opt.timestep
    m.opt.timestep = dt / substeps
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q_des[0], qd_des[0]
    integral = np.zeros(robot.nq)
    full = np.zeros((robot.nq, robot.nq))
    q_log, qd_log, tau_log = (np.empty((n, robot.nq)) for _ in range(3))
    sat = 0
    try:
        for k in range(n):
            q, qd = d.qpos.copy(), d.qvel.copy()
            e = q_des[k] - q
            integral += e * dt
            if gains == "inertia":
                mujoco.mj_forward(m, d)  # mass matrix at the sampled state (the state is unchanged)
                full_mass_matrix(mujoco, m, d, full)
                gain = full
            else:
                gain = diag
            tau = ff[k] + gain @ (w ** 2 * e + 2.0 * w * (qd_des[k] - qd) + w ** 3 / 10.0 * integral)
            clipped = np.clip(tau, -lim, lim)
            sat += int(np.any(clipped != tau))
            q_log[k], qd_log[k], tau_log[k] = q, qd, clipped
            d.qfrc_applied[:] = clipped
            for _ in range(substeps):
                mujoco.mj_step(m, d)
            if not np.all(np.isfinite(d.qpos)):
                raise RobotError(f"simulation diverged at t = {times[k]:.3f} s; lower bandwidth_hz or raise substeps.")
    finally:
        m.opt.timestep = saved
    ee = np.stack([robot.fk(q)[0] for q in q_log])
    ee_planned = np.stack([robot.fk(q)[0] for q in q_des])
    settings = {"rate_hz": rate, "substeps": substeps, "feedforward": feedforward, "bandwidth_hz": bandwidth_hz,
                "gains": gains, **extra}
    return SimResult(times, q_log, qd_log, q_des, tau_log, ee, ee_planned, ee_target, sat / n, settings)


# --- pictures -------------------------------------------------------------------------------------
def render_frames(plan: Plan, sim: SimResult, fps: float = 25.0, width: int = 480, height: int = 360,
                  backend: str = "auto") -> list[np.ndarray]:
    """RGB frames (H, W, 3) of the simulated run, `fps` per simulated second.

    backend "mujoco" renders offscreen with MuJoCo (needs an OpenGL context: set MUJOCO_GL=egl
    or osmesa before mujoco is imported on a headless machine); "matplotlib" draws a stick
    figure; "auto" tries MuJoCo first.
    """
    idx = np.unique(np.round(np.arange(0.0, sim.t[-1] + 1e-9, 1.0 / fps) / (sim.t[1] - sim.t[0])).astype(int))
    idx = idx[idx < len(sim.t)]
    if backend in ("auto", "mujoco"):
        try:
            return _frames_mujoco(plan, sim, idx, width, height)
        except Exception as exc:  # no GL context on this machine
            if backend == "mujoco":
                raise RobotError(f"MuJoCo offscreen rendering failed ({exc}); set MUJOCO_GL=egl or osmesa, or use "
                                 "backend='matplotlib'.") from None
    return _frames_matplotlib(plan, sim, idx, width, height)


def _frames_mujoco(plan: Plan, sim: SimResult, idx: np.ndarray, width: int, height: int) -> list[np.ndarray]:
    mujoco = require_module("mujoco")
    m = plan.robot.mj
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.45, 0.0, 0.35]
    cam.distance, cam.azimuth, cam.elevation = 1.9, 140.0, -20.0
    frames = []
    with mujoco.Renderer(m, height, width) as renderer:
        for k in idx:
            d.qpos[:] = sim.q[k]
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            scn = renderer.scene
            for p in plan.target[:: max(1, len(plan.target) // 60), :3]:  # the target path as dots
                if scn.ngeom >= scn.maxgeom:
                    break
                mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.006, 0, 0]),
                                    p.astype(np.float64), np.eye(3).ravel(), np.array([0.1, 0.4, 1.0, 1.0], np.float32))
                scn.ngeom += 1
            frames.append(renderer.render().copy())
    return frames


def _frames_matplotlib(plan: Plan, sim: SimResult, idx: np.ndarray, width: int, height: int) -> list[np.ndarray]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_subplot(projection="3d")
    frames = []
    for k in idx:
        ax.cla()
        pts = plan.robot.body_positions(sim.q[k])[1:]
        tip = sim.ee[k]
        chain = np.vstack([pts, tip])
        ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], "o-", color="0.4", lw=3)
        ax.plot(plan.target[:, 0], plan.target[:, 1], plan.target[:, 2], color="tab:blue", lw=1)
        ax.plot(sim.ee[: k + 1, 0], sim.ee[: k + 1, 1], sim.ee[: k + 1, 2], color="tab:red", lw=1)
        ax.set(xlim=(-0.3, 0.9), ylim=(-0.6, 0.6), zlim=(0.0, 1.2), title=f"t = {sim.t[k]:.2f} s")
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())  # type: ignore[attr-defined]
    plt.close(fig)
    return frames


def save_gif(frames: list[np.ndarray], path: str | Path, fps: float = 25.0) -> Path:
    """Write frames as an animated GIF (Pillow)."""
    from PIL import Image

    if not frames:
        raise RobotError("no frames to write.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)), loop=0)
    return path

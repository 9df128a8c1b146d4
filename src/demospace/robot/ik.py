"""Damped-least-squares inverse kinematics for a whole pose trajectory (dissertation 2.5.2, 3.7).

Each waypoint is solved by iterating dq = J^T (J J^T + lambda^2 I)^-1 e from the previous
waypoint's solution, so the joint path is continuous. Start configurations are found by
rejection sampling (3.7): random joint vectors inside the ranges are pulled onto the first
pose, the whole path is tracked, and a start is kept only if every waypoint is reached, all
joints stay inside their ranges (with a margin), the manipulability stays above a floor and
(with `collision`) no waypoint brings the arm closer than `clearance` to itself or the table
(MuJoCo contacts, `demospace.robot.collision`); among the kept ones the one with the largest
minimum manipulability wins. The damping (lambda) is what makes tracking near singularities
inaccurate, hence the floor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from demospace.data.channels import POSE_CHANNELS, quat_to_mat, rotvec_error
from demospace.robot.errors import RobotError
from demospace.robot.model import RobotModel, check_quaternions


@dataclass(frozen=True)
class IKOptions:
    """Tolerances and search settings (SI units; orientation weight in m/rad).

    tol_*: when the iterations at a waypoint stop (tight, so that the joint path is smooth
    enough to differentiate twice for the dynamics); accept_*: the largest error a usable
    path may have. collision: reject paths that collide (self, table); clearance: the
    smallest distance (m) between collision geoms a usable path may have."""

    damping: float = 0.01
    orientation_weight: float = 0.1
    tol_position: float = 1e-8
    tol_orientation: float = 1e-7
    accept_position: float = 1e-4
    accept_orientation: float = 1e-3
    max_iter_first: int = 300
    max_iter_step: int = 30
    max_step: float = 0.25
    joint_margin: float = 0.05
    min_manipulability: float = 0.005
    samples: int = 60
    accept: int = 4
    seed: int = 0
    collision: bool = True
    clearance: float = 0.01


@dataclass
class IKResult:
    """A joint path (T, nq) and how well it reaches the target poses."""

    q: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    manipulability: np.ndarray
    tries: int = 0
    accepted: int = 0
    collision: dict[str, Any] | None = None

    @property
    def max_position_error(self) -> float:
        return float(self.position_error.max())

    @property
    def min_manipulability(self) -> float:
        return float(self.manipulability.min())

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"max_position_error_mm": 1e3 * self.max_position_error,
                               "max_orientation_error_deg": float(np.degrees(self.orientation_error.max())),
                               "min_manipulability": self.min_manipulability, "tries": self.tries,
                               "accepted": self.accepted}
        if self.collision is not None:
            out["waypoint_min_clearance_mm"] = self.collision["min_clearance_mm"]
        return out


def manipulability(jac: np.ndarray) -> float:
    """Yoshikawa's manipulability sqrt(det(J J^T)) of a (6, n) Jacobian (0 at a singularity)."""
    return float(np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))


def _solve_pose(robot: RobotModel, q: np.ndarray, p_t: np.ndarray, r_t: np.ndarray, iters: int,
                opt: IKOptions, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float, float]:
    w = opt.orientation_weight
    lam2 = opt.damping ** 2
    for _ in range(iters):
        p, r, jac = robot.fk_jacobian(q)
        ep, er = p_t - p, rotvec_error(r_t, r)
        if np.linalg.norm(ep) < opt.tol_position and np.linalg.norm(er) < opt.tol_orientation:
            return q, float(np.linalg.norm(ep)), float(np.linalg.norm(er))
        jw = np.vstack([jac[:3], w * jac[3:]])
        e = np.concatenate([ep, w * er])
        dq = jw.T @ np.linalg.solve(jw @ jw.T + lam2 * np.eye(6), e)
        n = np.abs(dq).max()
        if n > 0.5:  # keep far-away starts from overshooting
            dq *= 0.5 / n
        q = np.clip(q + dq, lo, hi)
    p, r = robot.fk(q)
    return q, float(np.linalg.norm(p_t - p)), float(np.linalg.norm(rotvec_error(r_t, r)))


def track(robot: RobotModel, poses: np.ndarray, q0: Any, options: IKOptions | None = None,
          stop_early: bool = False) -> IKResult:
    """Follow the poses (T, 7) from the start configuration q0 (first pose solved from q0).

    stop_early: give up at the first waypoint missed by more than the accept_* errors (the
    rest of the result then repeats that waypoint), to reject a bad start quickly."""
    opt = options or IKOptions()
    poses = np.asarray(poses, dtype=np.float64)
    rots = quat_to_mat(check_quaternions(poses[:, 3:], "target path"))
    lo, hi = robot.lower, robot.upper
    q = np.clip(np.asarray(q0, dtype=np.float64).copy(), lo, hi)
    out = np.empty((len(poses), robot.nq))
    perr, rerr, manip = (np.empty(len(poses)) for _ in range(3))
    for i in range(len(poses)):
        q, perr[i], rerr[i] = _solve_pose(robot, q, poses[i, :3], rots[i],
                                          opt.max_iter_first if i == 0 else opt.max_iter_step, opt, lo, hi)
        out[i] = q
        manip[i] = manipulability(robot.jacobian(q))
        if stop_early and (perr[i] > opt.accept_position or rerr[i] > opt.accept_orientation):
            out[i:], perr[i:], rerr[i:], manip[i:] = q, perr[i], rerr[i], manip[i]
            break
    return IKResult(out, perr, rerr, manip)


def path_problem(robot: RobotModel, res: IKResult, opt: IKOptions) -> str | None:
    """None if the tracked path is usable, else why not: "not finite", "not reached (...)", "leaves
    the joint ranges", "jumps between waypoints", "passes near a singularity (...)", "collides
    (...)"; the words before " (" name the reason. NaN fails every test (written as `not ok`)."""
    if not np.all(np.isfinite(res.q)):
        return "not finite"
    if not (res.position_error.max() <= opt.accept_position and res.orientation_error.max() <= opt.accept_orientation):
        return f"not reached (max error {1e3 * res.position_error.max():.2f} mm, " \
               f"{np.degrees(res.orientation_error.max()):.2f} deg)"
    lo, hi = robot.lower + opt.joint_margin, robot.upper - opt.joint_margin
    if np.any(res.q < lo) or np.any(res.q > hi):
        return "leaves the joint ranges"
    if len(res.q) > 1 and np.abs(np.diff(res.q, axis=0)).max() > opt.max_step:
        return "jumps between waypoints"
    if not (res.manipulability.min() >= opt.min_manipulability):
        return f"passes near a singularity (manipulability {res.manipulability.min():.4f})"
    if opt.collision:
        rep = robot.collisions().check(res.q)
        res.collision = rep.summary()
        if not (rep.distance >= opt.clearance):
            a, b = rep.pair or ("?", "?")
            return f"collides ({a} and {b} at {1e3 * rep.distance:.1f} mm, waypoint {rep.index})"
    return None


def solve_path(robot: RobotModel, poses: Any, q0: Any | None = None,
               options: IKOptions | None = None) -> IKResult:
    """Joint path for a pose trajectory (T, 7) in the base frame (`POSE_CHANNELS`).

    With `q0`, track from it (a RobotError if the result is unusable); without, search start
    configurations by rejection sampling (seeded by `options.seed`).
    """
    opt = options or IKOptions()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7 or len(poses) < 2:
        raise RobotError(f"target path must be (T, 7) with T >= 2 ({', '.join(POSE_CHANNELS)}); got {poses.shape}.")
    if not np.all(np.isfinite(poses)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(poses), axis=1))[0])
        raise RobotError(f"target path: pose {bad} is not finite (NaN or inf); nothing is planned from it.")
    if q0 is not None and not np.all(np.isfinite(np.asarray(q0, dtype=np.float64))):
        raise RobotError("inverse kinematics: the given start configuration is not finite.")
    if q0 is not None:
        res = track(robot, poses, q0, opt)
        why = path_problem(robot, res, opt)
        if why:
            raise RobotError(f"inverse kinematics from the given start configuration: the path {why}. "
                             "Pass another start (or none, to search one), or move the path (placement).")
        res.tries = res.accepted = 1
        return res
    rng = np.random.default_rng(opt.seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower + opt.joint_margin, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper - opt.joint_margin, np.pi)
    best: IKResult | None = None
    reasons: dict[str, int] = {}
    closest = ""
    accepted = tries = 0
    for tries in range(1, opt.samples + 1):  # noqa: B007 (tries is reported)
        res = track(robot, poses, rng.uniform(lo, hi), opt, stop_early=True)
        why = path_problem(robot, res, opt)
        if why:
            key = why.split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
            if key == "collides" and not closest:
                closest = "the first: " + why.split(" (", 1)[1].rstrip(")")
            continue
        accepted += 1
        if best is None or res.min_manipulability > best.min_manipulability:
            best = res
        if accepted >= opt.accept:
            break
    if best is None:
        detail = ", ".join(f"{n}x {k}" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1]))
        if reasons.get("collides"):
            raise RobotError(f"inverse kinematics: no collision-free start configuration: none of {tries} sampled "
                             f"starts gives a usable joint path ({detail}; {closest}). Move the path away from the "
                             f"table and the arm (placement), or lower the required clearance "
                             f"({1e3 * opt.clearance:.0f} mm).")
        raise RobotError(f"inverse kinematics: none of {tries} sampled start configurations gives a usable joint "
                         f"path ({detail}). Move the path closer to the robot (placement), change the tool "
                         "transform, or allow more samples.")
    best.tries, best.accepted = tries, accepted
    return best

"""From a latent (or a recorded pose path) to a timed joint trajectory: the robot pipeline.

    decode z (physical units) -> place in the workspace -> IK -> joint spline -> retime

`plan_from_model` decodes through `TrainedModel` (the one place that applies the model's
inverse normalisation); `plan_path` starts from a pose path (T, 7) in physical units.

What a plan guarantees (each check fails closed: a NaN anywhere is a RobotError):
- it starts and ends at rest (boundary "rest", the default; "free" says in its summary that
  the motion starts / ends moving, with the joint speeds there);
- the joint speed, acceleration and torque limits (`gen3_limits`: the robot's limits, the
  Gen3's ROS 2 driver limits by default, times `speed_scale` / `accel_scale`) hold on the
  fine check grid, with every margin reported (`speed_margin`, `accel_margin`,
  `torque_margin`: 1 - peak / limit), and on the exported points (`check_points`);
- the IK start, every waypoint and the joint spline between them keep `clearance` from the
  arm itself and the table (MuJoCo contacts; `collision` in the summary).

A `Plan` saves to / loads from one JSON file (format "demospace-robot-plan") that holds what
is needed to rebuild the exact timing, the limits it was made under, a ROS 2 JointTrajectory
(exactly the message's fields) and, beside it, the planned end-effector poses.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.data.channels import POSE_CHANNELS
from demospace.robot.errors import RobotError
from demospace.robot.export import applied_limits, check_points, end_effector, joint_trajectory
from demospace.robot.ik import IKOptions, IKResult, solve_path
from demospace.robot.model import RobotModel, wrap_offsets
from demospace.robot.placement import Placement, smooth_poses
from demospace.robot.retime import (
    MAX_CHECK_FACTOR,
    Boundary,
    Constraint,
    JointPath,
    Retimed,
    check_factor_in_range,
    fine_check,
    gen3_limits,
    margins,
    retime,
)

if TYPE_CHECKING:
    from demospace.trained import TrainedModel

PLAN_FORMAT = "demospace-robot-plan"
PLAN_VERSION = 2  # 2: limits, collision, end_effector beside an exact JointTrajectory message


@dataclass
class Plan:
    """A retimed joint trajectory with everything that produced it."""

    robot: RobotModel
    placement: Placement
    target: np.ndarray  # (T, 7) tool poses in the base frame, at path positions s_target
    s_target: np.ndarray
    q_waypoints: np.ndarray  # (T, nq) IK solution at s_target
    path: JointPath
    timing: Retimed
    ik: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)
    #: what it was planned under: speed_scale, accel_scale, safety, c_warp and the applied
    #: velocity_limits, acceleration_limits (None: none), torque_limits
    limits: dict[str, Any] = field(default_factory=dict)
    #: the collision check of the joint path (`Clearance.summary`), {} if not checked
    collision: dict[str, Any] = field(default_factory=dict)
    #: the JointTrajectory read from a plan file (`Plan.load`); None for a fresh plan
    exported: dict[str, Any] | None = None
    #: the joint path `collision` was computed for by this process (a plan file's record is not trusted)
    _checked_path: JointPath | None = field(default=None, repr=False, compare=False)

    @property
    def duration(self) -> float:
        return self.timing.duration

    def constraints(self) -> list[Constraint]:
        """The retiming limits this plan was made under (for re-checking it)."""
        lim = self.limits
        c_warp = lim.get("c_warp", self.timing.c_warp)
        return gen3_limits(self.robot, math.inf if c_warp is None else float(c_warp),
                           float(lim.get("speed_scale", 1.0)), float(lim.get("accel_scale", 1.0)))

    def sample(self, times: Any) -> dict[str, np.ndarray]:
        """t, s, q, qd, qdd at the given times plus the planned tool poses `ee` (N, 7)."""
        out = self.timing.sample(times)
        out["ee"] = self.robot.tool_poses(out["q"])
        return out

    def target_at(self, s: Any) -> np.ndarray:
        """Target tool positions (N, 3) at path positions s (linear between recorded poses)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
        return np.stack([np.interp(s, self.s_target, self.target[:, i]) for i in range(3)], axis=1)

    def path_deviation(self, factor: int = 4) -> dict[str, float]:
        """How far the planned tool path (FK of the joint spline) is from the target poses."""
        s = np.linspace(0.0, 1.0, (len(self.s_target) - 1) * factor + 1)
        q = self.path(s)
        pos = np.stack([self.robot.fk(qi)[0] for qi in q])
        err = np.linalg.norm(pos - self.target_at(s), axis=1)
        return {"max_mm": float(1e3 * err.max()), "rms_mm": float(1e3 * np.sqrt(np.mean(err ** 2)))}

    def summary(self) -> dict[str, Any]:
        return {"duration_s": self.duration, **{k: v for k, v in self.timing.summary().items() if k != "duration_s"},
                "margins": margins(self.timing.check), "limits": self.limits, "collision": self.collision,
                "ik": self.ik, "path_deviation": self.path_deviation(), "source": self.source}

    def verify(self, rate: float = 100.0, joint_prefix: str = "") -> dict[str, Any]:
        """Re-check the plan as it would be exported (RobotError on any failure): the fine-grid
        margins stored with the timing, the same margins computed again from the plan's robot and
        scales (`export.recheck`: speed, acceleration, torque), and the JointTrajectory points at
        `rate` Hz (`check_points`: finite, increasing times, ranges, limits, steps, and the
        controller's interpolation between the points)."""
        from demospace.robot.retime import require_margins

        require_margins(self.timing.check, "plan")
        vel, acc = applied_limits(self)
        return check_points(joint_trajectory(self, rate, joint_prefix), self.robot, vel, acc, where="plan")

    def recheck_collision(self) -> dict[str, Any]:
        """The joint path's collision check (`check_joint_path`) at the clearance the plan records, run
        again unless this process made the plan (or ran the check) on this path; `collision` becomes the
        fresh summary. A plan file that records no check (planned with the check off, an explicit choice
        only its own process keeps) is checked at the default clearance."""
        rec = self.collision
        if self._checked_path is self.path:
            return rec
        if not rec.get("checked"):  # planned without the check, or edited to say so: the default clearance
            rec = {"required_clearance_mm": 1e3 * IKOptions().clearance}
        try:
            clearance = float(rec["required_clearance_mm"]) / 1e3
        except (KeyError, TypeError, ValueError):
            raise RobotError("the plan's collision record has no required_clearance_mm; plan it again.") from None
        if not (math.isfinite(clearance) and clearance >= 0):
            raise RobotError(f"the plan's required clearance is {rec['required_clearance_mm']!r} mm, not a number "
                             ">= 0; plan it again.")
        self.collision = check_joint_path(self.robot, self.path, IKOptions(clearance=clearance), len(self.s_target))
        self._checked_path = self.path
        return self.collision

    def refit(self, rate: float) -> float:
        """Slow this plan (in place) until the controller's interpolation of its points at `rate` Hz keeps
        the limits (`fit_to_controller`), then `verify` it there; for a plan file made for another rate,
        or before exports bounded the interpolation. It only slows the plan down. Returns the slow-down."""
        vel, acc = applied_limits(self)
        try:
            safety, factor = float(self.limits.get("safety", 0.01)), int(self.limits.get("check_factor", 10))
        except (TypeError, ValueError):
            raise RobotError(f"the plan's safety / check_factor are not numbers: {self.limits}.") from None
        slow = fit_to_controller(self.timing, self.constraints(), vel, acc, rate, 1.0 - safety / 2.0, factor,
                                 robot=self.robot)
        self.exported = None  # the points stored in its file are those of the old timing
        self.verify(rate)
        return slow

    # --- files -------------------------------------------------------------------------
    def to_dict(self, rate: float = 100.0, joint_prefix: str = "") -> dict[str, Any]:
        msg = joint_trajectory(self, rate, joint_prefix)  # first: its checks renew `collision`
        return {"format": PLAN_FORMAT, "version": PLAN_VERSION, "source": self.source,
                "robot": self.robot.to_dict(), "placement": self.placement.to_dict(),
                "limits": self.limits, "collision": self.collision,
                "target": {"channels": list(POSE_CHANNELS), "s": self.s_target.tolist(),
                           "poses": self.target.tolist()},
                "joint_path": {"s": self.s_target.tolist(), "q": self.q_waypoints.tolist(),
                               "segments": self.path.segments},
                "timing": {"s": self.timing.s.tolist(), "sd": self.timing.sd.tolist(),
                           "c_warp": _num(self.timing.c_warp),
                           "boundary": self.timing.boundary, "solver": self.timing.solver,
                           "iterations": self.timing.iterations, "solve_seconds": self.timing.solve_seconds,
                           "slowdown": self.timing.slowdown, "check": self.timing.check},
                "ik": self.ik, "summary": _jsonable(self.summary()),
                "joint_trajectory": msg,
                "end_effector": end_effector(self, rate, f"{joint_prefix}base_link")}

    def save(self, path: str | Path, rate: float = 100.0, joint_prefix: str = "") -> Path:
        """Write the plan JSON (with a JointTrajectory sampled at `rate` Hz, joint names with
        `joint_prefix`). Its stored margins must hold, and `to_dict`'s JointTrajectory export re-checks
        the rest (`export.joint_trajectory`: the timing against the robot, the points, the interpolation)
        before anything is written."""
        from demospace.robot.retime import require_margins

        require_margins(self.timing.check, "plan")
        from demospace.io_atomic import atomic_write_bytes

        path = Path(path)
        text = json.dumps(_jsonable(self.to_dict(rate, joint_prefix)), indent=1, allow_nan=False)
        atomic_write_bytes(path, text.encode())
        return path

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise RobotError(f"plan file {path} does not exist; write one with `demospace robot plan`.") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise RobotError(f"{path}: not a readable JSON plan ({exc}).") from None
        if not isinstance(d, dict) or d.get("format") != PLAN_FORMAT:
            raise RobotError(f"{path}: not a demospace robot plan (format marker {PLAN_FORMAT!r} missing).")
        if d.get("version") not in (1, PLAN_VERSION):
            raise RobotError(f"{path}: plan version {d.get('version')} is not supported (expected {PLAN_VERSION}).")
        _check_sections(d, path)
        try:
            robot = RobotModel.from_dict(d["robot"])
            jp = d["joint_path"]
            s_t = np.asarray(jp["s"], dtype=np.float64)
            q_w = np.asarray(jp["q"], dtype=np.float64)
            jpath = JointPath(s_t, q_w, jp.get("segments"))
            tm = d["timing"]
            c_warp = math.inf if tm["c_warp"] is None else float(tm["c_warp"])
            if q_w.ndim != 2 or q_w.shape != (len(s_t), robot.nq):
                raise RobotError(f"{path}: the joint path has waypoints of shape {q_w.shape}; expected one row of "
                                 f"{robot.nq} joint positions for each of its {len(s_t)} path positions.")
            sd = np.asarray(tm["sd"], dtype=np.float64)
            s_tm = np.asarray(tm["s"], dtype=np.float64)
            if not np.all(np.isfinite(sd)) or not np.all(sd >= 0):
                raise RobotError(f"{path}: the timing (ds/dt) has values that are not finite or negative.")
            if (s_tm.ndim != 1 or s_tm.shape != sd.shape or len(s_tm) < 3 or not np.all(np.isfinite(s_tm))
                    or s_tm[0] != 0.0 or s_tm[-1] != 1.0 or not np.all(np.diff(s_tm) > 0)):
                raise RobotError(f"{path}: the timing's path positions s must rise strictly from 0 to 1, with one "
                                 f"ds/dt for each ({s_tm.shape} positions, {sd.shape} values of ds/dt).")
            if tm["boundary"] not in ("free", "rest"):
                raise RobotError(f"{path}: the timing's boundary is {tm['boundary']!r}, not 'free' or 'rest'.")
            if tm["boundary"] == "rest" and not (sd[0] == 0.0 and sd[-1] == 0.0):
                raise RobotError(f"{path}: the timing says it starts and ends at rest, but ds/dt is {sd[0]:g} at the "
                                 f"start and {sd[-1]:g} at the end.")
            check = {k: (math.nan if v is None and k.endswith("_margin") else v)  # a lost margin fails closed
                     for k, v in tm.get("check", {}).items()}
            timing = Retimed(jpath, s_tm, sd,
                             c_warp, tm["boundary"], tm.get("solve_seconds", 0.0), tm.get("solver", ""),
                             tm.get("iterations", 0), tm.get("slowdown", 1.0), check)
            target = np.asarray(d["target"]["poses"], dtype=np.float64)
            exported = d.get("joint_trajectory")
            return cls(robot, Placement.from_dict(d["placement"]), target,
                       np.asarray(d["target"]["s"], dtype=np.float64), q_w, jpath, timing, d.get("ik", {}),
                       d.get("source", {}), d.get("limits", {}), d.get("collision", {}),
                       exported if isinstance(exported, dict) else None)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            if isinstance(exc, RobotError):
                raise
            raise RobotError(f"{path}: malformed plan ({type(exc).__name__}: {exc}).") from None


#: the plan file's sections that are JSON objects, as (parent, key); a missing optional one is {}
_SECTIONS = ((None, "robot"), (None, "joint_path"), (None, "timing"), (None, "target"), (None, "placement"),
             (None, "limits"), (None, "collision"), (None, "ik"), (None, "source"), ("robot", "tool"),
             ("timing", "check"))


def _check_sections(d: dict[str, Any], path: Path) -> None:
    """A RobotError naming the first section of a plan file that is not a JSON object, or a recorded limit
    (`limits`: c_warp, safety, check_factor, speed_scale, accel_scale) that is not a number in its range."""
    for parent, key in _SECTIONS:
        holder = d if parent is None else d.get(parent)
        if isinstance(holder, dict) and key in holder and not isinstance(holder[key], dict):
            name = key if parent is None else f"{parent}.{key}"
            raise RobotError(f"{path}: the plan's {name!r} is {type(holder[key]).__name__}, not a JSON object; "
                             "the file was edited or not written by demospace (plan it again).")
    lim = d.get("limits", {})
    checks = {"c_warp": lambda v: v >= 0, "safety": lambda v: 0 <= v < 0.5,
              "speed_scale": lambda v: 0 < v <= 1, "accel_scale": lambda v: 0 < v <= 1,
              "check_factor": lambda v: float(v).is_integer() and 1 <= v <= MAX_CHECK_FACTOR}
    for key, ok in checks.items():
        if key not in lim:
            continue
        v = lim[key]
        if key == "c_warp" and v is None:  # no warp budget (C_warp = inf)
            continue
        number = isinstance(v, int | float) and not isinstance(v, bool) and not math.isnan(v)
        if not number or not ok(v) or (key != "c_warp" and not math.isfinite(v)):
            raise RobotError(f"{path}: the plan's limits.{key} is {json.dumps(v)}, not a number in its range "
                             f"(c_warp >= 0 or null, 0 <= safety < 0.5, 0 < speed_scale / accel_scale <= 1, "
                             f"check_factor a whole number from 1 to {MAX_CHECK_FACTOR}); plan it again.")


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --- pipeline -----------------------------------------------------------------------------------
def plan_path(poses: Any, robot: RobotModel | None = None, placement: Placement | None = None,
              c_warp: float = 0.05, grid: int = 100, boundary: Boundary = "rest", segments: int | None = None,
              q0: Any | None = None, ik_options: IKOptions | None = None, smooth: int = 0,
              safety: float = 0.01, s: Any | None = None, source: dict[str, Any] | None = None,
              speed_scale: float = 1.0, accel_scale: float = 1.0, check_factor: int = 10,
              rate: float = 100.0) -> Plan:
    """Plan a pose path (T, 7) x, y, z, rw, rx, ry, rz in physical units, demonstration frame.

    placement: demonstration -> base frame (default: `Placement.centered(poses)`);
    boundary: "rest" (default: zero joint speed at both ends) or "free" (the motion may start
    and end moving, A.11); segments: pieces of the joint spline (default (grid - 1) // 3, so
    that spline knots fall on solver grid points and each piece spans 3 grid intervals);
    smooth: a Savitzky-Golay window for raw recordings (0: none); s: path positions of the
    poses (default uniform); speed_scale, accel_scale in (0, 1]: fractions of the robot's
    joint speed and acceleration limits to plan under (below 1 for first trials on hardware);
    safety, check_factor: see `retime`. rate: the export rate (points per second) the plan is made
    for: the timing is slowed uniformly until the trajectory controller's interpolation between
    its points at that rate keeps the limits too (`fit_to_controller`). Collision checks use
    `ik_options` (collision, clearance). Every check fails closed (RobotError).
    """
    robot = robot or RobotModel.gen3()
    ik_options = ik_options or IKOptions()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise RobotError(f"pose path must be (T, 7) with channels {', '.join(POSE_CHANNELS)}; got {poses.shape}.")
    if not np.all(np.isfinite(poses)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(poses), axis=1))[0])
        raise RobotError(f"pose path: pose {bad} is not finite (NaN or inf); nothing is planned from it.")
    constraints = gen3_limits(robot, c_warp, speed_scale, accel_scale)  # checks the scales first
    check_factor_in_range(check_factor)  # and the check factor, before the IK and the retiming
    placement = placement or Placement.centered(poses)
    target = placement.apply(smooth_poses(poses, smooth) if smooth else poses)
    s_t = np.linspace(0.0, 1.0, len(target)) if s is None else np.asarray(s, dtype=np.float64)
    ik: IKResult = solve_path(robot, target, q0, ik_options)
    q = ik.q + wrap_offsets(robot, ik.q[0])[None, :]  # continuous joints start in (-pi, pi]
    if segments is None:
        segments = max(1, min((grid - 1) // 3, len(s_t) - 3))
    jpath = JointPath(s_t, q, segments)
    collision = check_joint_path(robot, jpath, ik_options, len(s_t))
    timing = retime(jpath, constraints, grid=grid, boundary=boundary, safety=safety, check_factor=check_factor)
    vel = robot.velocity_limits * speed_scale
    acc = None if robot.acceleration_limits is None else robot.acceleration_limits * accel_scale
    fit_to_controller(timing, constraints, vel, acc, rate, 1.0 - safety / 2.0, check_factor, robot=robot)
    limits = {"speed_scale": float(speed_scale), "accel_scale": float(accel_scale), "safety": float(safety),
              "c_warp": _num(c_warp), "check_factor": int(check_factor), "velocity_limits": vel.tolist(),
              "acceleration_limits": None if acc is None else acc.tolist(),
              "torque_limits": robot.torque_limits.tolist()}
    plan = Plan(robot, placement, target, s_t, q, jpath, timing, ik.summary(), dict(source or {}), limits, collision,
                _checked_path=jpath)
    plan.verify(rate)
    return plan


def fit_to_controller(timing: Retimed, constraints: list[Constraint], velocity_limits: np.ndarray,
                      acceleration_limits: np.ndarray | None, rate: float, target: float, check_factor: int = 10,
                      rounds: int = 8, robot: RobotModel | None = None) -> float:
    """Slow `timing` down uniformly (in place), by the least factor found (to 1e-4), until the trajectory
    controller's interpolation of its points sampled at `rate` Hz (`demospace.robot.interpolation`) keeps
    every joint's speed and acceleration (and, given the `robot`, torque: `interpolation.torque_peaks`'
    fast estimate; the export checks it exactly) within `target` times its limit, then re-run the fine
    check; return the slow-down.

    The retiming bounds the planned motion, whose joint accelerations jump at its grid points; the
    quintic the controller fits between two points that straddle a jump overshoots (for a switch
    from full acceleration to full braking, up to about 1.7 times the limit)."""
    from demospace.robot.export import _check_samples, check_rate
    from demospace.robot.interpolation import peaks, torque_peaks

    check_rate(rate)
    _check_samples(timing.duration, rate)  # before sampling the points of a mistyped rate
    sd, slowdown = timing.sd.copy(), timing.slowdown

    def need(k: float) -> float:
        """The slow-down still needed after slowing by k (<= 1: the interpolation keeps the limits)."""
        timing.sd = sd / k
        smp = timing.sample_rate(rate)
        pk = peaks(smp["t"], smp["q"], smp["qd"], smp["qdd"])
        out = float(np.max(pk.velocity / velocity_limits)) / target
        if acceleration_limits is not None and pk.acceleration is not None:
            out = max(out, math.sqrt(float(np.max(pk.acceleration / acceleration_limits)) / target))
        if robot is not None:  # the dynamic part of a torque falls as 1 / k^2, gravity's does not: an estimate
            tau = torque_peaks(robot, smp["t"], smp["q"], smp["qd"], smp["qdd"], exact=False)[0]
            out = max(out, math.sqrt(float(np.max(tau / robot.torque_limits)) / target))
        return out

    hi, first = 1.0, need(1.0)
    if first > 1.0 + 1e-12:  # a NaN is left to the checks that follow, which fail closed
        missing = first
        for _ in range(rounds):  # slow down until it holds (the samples' phase moves with the timing)
            hi *= missing * (1.0 + 1e-6)
            missing = need(hi)
            if not missing > 1.0:
                break
        if not missing > 1.0:  # then the least slow-down that holds, to 1e-4 (k may not be monotone: hi holds)
            lo = 1.0
            while hi / lo > 1.0 + 1e-4:
                mid = math.sqrt(lo * hi)
                lo, hi = (lo, mid) if not need(mid) > 1.0 else (mid, hi)
    timing.sd, timing.slowdown = sd / hi, slowdown * hi
    if hi > 1.0:
        check, _ = fine_check(timing, constraints, check_factor, target)
        timing.check = {**check, "controller_slowdown": hi, "controller_rate_hz": float(rate)}
    else:
        timing.check = {**timing.check, "controller_slowdown": 1.0, "controller_rate_hz": float(rate)}
    return hi


#: the most any point of the arm moves between two configurations the collision check visits, as a
#: fraction of the required clearance (two links approaching each other close at most twice that): the
#: path then keeps at least half the clearance between them; never below MIN_CHECK_MOTION (m)
CHECK_MOTION_FRACTION, MIN_CHECK_MOTION = 0.25, 0.0005
#: the finer grid (per waypoint interval) on which the motion between checks is first measured, how many
#: times intervals whose motion is over the step are split, and the most configurations one check visits
MOTION_GRID, MAX_REFINEMENTS, MAX_CHECK_CONFIGURATIONS = 8, 6, 100_000


def _check_grid(path: JointPath, reach: Any, motion_bounds: Any, s: np.ndarray,
                step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path positions s refined until no point of the arm moves more than `step` (m) between two
    neighbours (`CollisionChecker.motion_bounds`' bound, each configuration's reach computed once);
    returns s, q and the motion bounds. A RobotError if that takes more than MAX_CHECK_CONFIGURATIONS."""
    q = path(s)
    r = reach(q)
    for refinement in range(MAX_REFINEMENTS + 1):
        bounds = motion_bounds(q, r)
        if not np.all(np.isfinite(bounds)):  # fails closed
            raise RobotError("joint path: the collision check's motion bound is not finite; nothing is planned.")
        over = np.flatnonzero(bounds > step)
        if len(over) == 0:
            return s, q, bounds
        pieces = np.ceil(bounds[over] / step).astype(int)
        if refinement == MAX_REFINEMENTS or len(s) + int(pieces.sum()) > MAX_CHECK_CONFIGURATIONS:
            break
        new_s = np.concatenate([np.linspace(s[i], s[i + 1], n + 1)[1:-1] for i, n in zip(over, pieces, strict=True)])
        new_q = path(new_s)
        order = np.argsort(np.concatenate([s, new_s]), kind="stable")
        s, q, r = (np.concatenate([a, b])[order] for a, b in ((s, new_s), (q, new_q), (r, reach(new_q))))
    raise RobotError(f"joint path: the collision check cannot visit it densely enough (no point of the arm moving "
                     f"more than {1e3 * step:.2f} mm between checks) within {MAX_CHECK_CONFIGURATIONS:,} "
                     "configurations. Raise the required clearance (--clearance) or plan a shorter path.")


def check_joint_path(robot: RobotModel, path: JointPath, options: IKOptions, waypoints: int,
                     factor: int = 4) -> dict[str, Any]:
    """The joint spline between and at the waypoints: inside the joint ranges and (with options.collision)
    at least options.clearance from the arm itself, the table and the environment; a RobotError otherwise.
    Returns the collision summary. The ranges are checked at `factor` samples per waypoint interval; the
    collisions at configurations so close that no point of the arm moves more than CHECK_MOTION_FRACTION
    of the clearance between two of them (`CollisionChecker.motion_bounds` on chords of a grid MOTION_GRID
    times finer than the waypoints, split until it holds), and at least at those samples."""
    from demospace.robot.collision import require_clearance

    s = np.linspace(0.0, 1.0, factor * (waypoints - 1) + 1)
    q = path(s)
    if not np.all(np.isfinite(q)):
        raise RobotError("joint path: the spline is not finite; nothing is planned from it.")

    def in_range(s: np.ndarray, q: np.ndarray) -> None:
        out = (q < robot.lower[None, :]) | (q > robot.upper[None, :])
        if out.any():
            i, j = np.argwhere(out)[0]
            raise RobotError(f"joint path: the spline puts {robot.joint_names[j]} at {q[i, j]:.4f} rad at "
                             f"s = {s[i]:.3f}, outside its range. Use more spline segments (a finer grid) or move "
                             "the path.")

    in_range(s, q)
    if not options.collision:
        return {"checked": False}
    checker = robot.collisions()
    step = max(CHECK_MOTION_FRACTION * options.clearance, MIN_CHECK_MOTION)
    s, q, bounds = _check_grid(path, checker.reach, checker.motion_bounds, np.union1d(
        s, np.linspace(0.0, 1.0, max(MOTION_GRID, factor) * (waypoints - 1) + 1)), step)
    in_range(s, q)
    rep = checker.check(q)
    require_clearance(rep, options.clearance, "the joint path", f" at s = {s[rep.index]:.3f}")
    return {"checked": True, "required_clearance_mm": 1e3 * options.clearance, **rep.summary(),
            "max_motion_between_checks_mm": 1e3 * float(bounds.max())}


def model_poses(model: TrainedModel | str | Path, z: Any, times: Any | None = None) -> np.ndarray:
    """Decode one latent through a TrainedModel (or its folder) to a pose path (T, 7), physical units."""
    from demospace.trained import TrainedModel, load_model

    tm = model if isinstance(model, TrainedModel) else load_model(model)
    if tuple(tm.channels) != POSE_CHANNELS:
        raise RobotError(f"model {tm.folder} has channels {tm.channels}; the robot pipeline needs poses "
                         f"{list(POSE_CHANNELS)} (e.g. a model trained on the fork data).")
    return tm.decode(np.asarray(z, dtype=np.float32).reshape(1, -1), times)[0].astype(np.float64)


def plan_from_model(model: TrainedModel | str | Path, z: Any, placement: Placement | None = None,
                    library: str | Path | None = None, allow_outside_box: bool = False, **kwargs: Any) -> Plan:
    """Plan the motion a model decodes from latent z: a TrainedModel, a model folder, a library entry's
    folder or an entry name (in `library`).

    As `demospace robot plan` does, a validated entry's box and trajectory limits apply (a model folder
    inside an entry opens as the entry): a latent outside the box is a `SafetyError` unless
    `allow_outside_box`, which the plan's source then records. The default placement centres the path
    of the box's centre (the validated box's, else the training latents' mean), so that every latent is
    placed by the same transform and moving a slider moves the robot's path the same way.
    """
    from demospace.library.source import check_latent, load_source, open_source
    from demospace.trained import TrainedModel

    if isinstance(model, TrainedModel):
        tm, msrc = model, (None if model.folder is None else open_source(model.folder, library))
    else:
        msrc, tm = load_source(model, library)
    if msrc is None:  # a model built in memory: no folder, so no entry and no validated box
        box, outside = tm.default_box()[0], []
        src: dict[str, Any] = {"model": "in memory", "box_validated": False}
    else:
        box = msrc.box
        outside = check_latent(msrc, z, trained=tm, allow_outside_box=allow_outside_box)
        src = {"model": msrc.model_id, "model_folder": str(msrc.model_folder.absolute()),
               "box_validated": msrc.validated}
    poses = model_poses(tm, z)
    if placement is None:
        placement = Placement.centered(model_poses(tm, box.centre))
    src.update(family=tm.family, z=[float(v) for v in np.ravel(z)], box=box.to_dict())
    if allow_outside_box:
        src["outside_box"] = outside
    return plan_path(poses, placement=placement, source=src, **kwargs)

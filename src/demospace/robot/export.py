"""Export a plan for replay on hardware: a ROS 2 `trajectory_msgs/msg/JointTrajectory` as a dict
with exactly the message's fields (header {stamp {sec, nanosec}, frame_id}, joint_names;
points with positions, velocities, accelerations, effort, time_from_start {sec, nanosec}), so
that `rosidl_runtime_py.set_message_fields` (or `ros2 topic pub`) takes it as is; the planned
end-effector (tool) poses separately (`end_effector`, channels `POSE_CHANNELS`, base frame); a
flat CSV of the same samples; and `check_points`, which vets a JointTrajectory's points before
anything runs them. ROS 2 action goals and bags are in `demospace.robot.ros`.

Continuous joints (no range, the Gen3's 1, 3, 5 and 7) are shifted by whole turns so that the
trajectory starts in (-pi, pi] and stays continuous from there (`wrap_offsets`). Every export
fails closed: a value that is not finite, or points that break the plan's limits, are a
RobotError, never a file.

The exporters read only what `Exportable` names (a `Plan` has it), so this module does not
depend on `demospace.robot.plan`.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from demospace.data.channels import POSE_CHANNELS
from demospace.io_atomic import atomic_path, atomic_write_bytes
from demospace.robot.errors import RobotError

if TYPE_CHECKING:
    from demospace.robot.model import RobotModel
    from demospace.robot.retime import Constraint, Retimed

#: relative slack of the point checks (the points are samples of a timing that keeps a margin)
POINT_TOLERANCE = 1e-6


class Exportable(Protocol):
    """What the exporters read of a plan: the robot (joint names, FK, ranges, dynamics), the timing,
    the limits it was planned under (`speed_scale`, `accel_scale`, `check_factor`; the applied
    `velocity_limits`, `acceleration_limits`, rad/s and rad/s^2, which must equal the robot's times
    the scales) and the retiming constraints they make (`constraints()`, re-checked on every export)."""

    @property
    def robot(self) -> RobotModel: ...

    @property
    def timing(self) -> Retimed: ...

    @property
    def limits(self) -> dict[str, Any]: ...

    def constraints(self) -> list[Constraint]: ...


def check_rate(rate: float) -> None:
    """A RobotError unless `rate` (points per second) is a positive finite number."""
    if not isinstance(rate, int | float | np.floating | np.integer) or isinstance(rate, bool):
        raise RobotError(f"export rate must be a number of samples per second; got {rate!r}.")
    if not (rate > 0 and math.isfinite(rate)):
        raise RobotError(f"export rate must be a positive number of samples per second; got {rate}.")


#: the most JointTrajectory points an export samples (a 1 min plan at 1 kHz is 60 001): a bound on
#: the memory and file size of a mistyped --rate
MAX_SAMPLES = 200_000


def _check_samples(duration: float, rate: float) -> None:
    """A RobotError when a plan of `duration` s sampled at `rate` Hz has more than MAX_SAMPLES points."""
    n = max(2, math.ceil(duration * rate) + 1)
    if n > MAX_SAMPLES:
        raise RobotError(f"export: {duration:.3g} s at {rate:.6g} Hz is {n:,} trajectory points, more than the "
                         f"limit of {MAX_SAMPLES:,}; choose a lower --rate "
                         f"(at most {MAX_SAMPLES / duration:,.0f} Hz for this plan).")


def _require_finite(name: str, values: np.ndarray, where: str = "export") -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise RobotError(f"{where}: {name} {tuple(int(i) for i in idx)} is not finite (NaN or inf); nothing is "
                         "written or run (a safety check fails closed).")


def _samples(plan: Exportable, rate: float) -> dict[str, np.ndarray]:
    """The timing sampled every 1/rate s (T included), continuous joints wrapped at the start,
    plus the planned tool poses `ee` (N, 7)."""
    from demospace.robot.model import wrap_offsets

    check_rate(rate)
    duration = plan.timing.duration
    if not (math.isfinite(duration) and duration > 0):
        raise RobotError(f"export: the plan's duration is {duration} s (its timing is not finite); nothing is "
                         "written (a safety check fails closed).")
    _check_samples(duration, rate)
    smp = plan.timing.sample_rate(rate)
    for key in ("t", "q", "qd", "qdd"):
        _require_finite(f"sample {key}", smp[key])
    smp["q"] = smp["q"] + wrap_offsets(plan.robot, smp["q"][0])[None, :]
    smp["ee"] = plan.robot.tool_poses(smp["q"])
    _require_finite("tool pose", smp["ee"])
    return smp


def _stamp(t: float) -> dict[str, int]:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def seconds(stamp: dict[str, Any]) -> float:
    """A builtin_interfaces Time/Duration dict {sec, nanosec} in seconds."""
    return float(stamp["sec"]) + 1e-9 * float(stamp["nanosec"])


def applied_limits(plan: Exportable) -> tuple[np.ndarray, np.ndarray | None]:
    """The joint speed and acceleration limits the plan was made under: the robot's times the plan's
    speed and acceleration scales. Limits recorded in the plan that differ from those are a
    RobotError (a plan file cannot raise its robot's limits)."""
    from demospace.robot.retime import _scale

    lim = getattr(plan, "limits", None) or {}
    robot = plan.robot
    try:
        speed, accel = float(lim.get("speed_scale", 1.0)), float(lim.get("accel_scale", 1.0))
    except (TypeError, ValueError):
        raise RobotError(f"the plan's speed_scale / accel_scale are not numbers: {lim.get('speed_scale')!r}, "
                         f"{lim.get('accel_scale')!r}.") from None
    vel = robot.velocity_limits * _scale("speed_scale", speed)
    acc = None if robot.acceleration_limits is None else robot.acceleration_limits * _scale("accel_scale", accel)
    for key, own in (("velocity_limits", vel), ("acceleration_limits", acc)):
        stored = lim.get(key)
        if stored is None:  # not recorded: the robot's times the scales
            continue
        try:
            same = own is not None and stored is not None and np.allclose(
                np.asarray(stored, dtype=np.float64), own, rtol=1e-9, atol=0.0)
        except (TypeError, ValueError):
            same = False
        if not same:
            want = None if own is None else [round(float(v), 6) for v in own]
            raise RobotError(f"the plan's {key} {stored!r} are not its robot's limits times its scales ({want}); "
                             "the plan is refused (plan it again).")
    return vel, acc


def recheck(plan: Exportable, where: str = "export") -> dict[str, Any]:
    """The plan's timing checked again against the limits its robot and scales give (speed,
    acceleration, torque with the robot's own dynamics and tool, on the fine check grid), whatever the
    plan recorded: a RobotError unless every margin is >= 0; for a `Plan`, its joint path's collision
    check too (`Plan.recheck_collision`). Returns the fresh timing check."""
    from demospace.robot.retime import fine_check, require_margins

    try:
        factor = int(plan.limits.get("check_factor", 10)) if plan.limits else 10
    except (TypeError, ValueError, OverflowError):
        raise RobotError(f"{where}: the plan's check_factor {plan.limits.get('check_factor')!r} is not a "
                         "whole number.") from None
    check, _ = fine_check(plan.timing, plan.constraints(), factor)
    require_margins(check, where)
    collisions = getattr(plan, "recheck_collision", None)  # a Plan: its joint path's collision check, renewed
    if collisions is not None:
        collisions()
    return check


def joint_trajectory(plan: Exportable, rate: float = 100.0, joint_prefix: str = "",
                     frame_id: str = "base_link") -> dict[str, Any]:
    """The plan sampled at `rate` Hz as a trajectory_msgs/msg/JointTrajectory dict (exactly its
    fields). joint_prefix: prepended to every joint name (and the frame), as the kortex
    driver's `prefix` argument does. The timing is re-checked first (`recheck`), and the points
    are vetted by `check_points`."""
    smp = _samples(plan, rate)  # first: it refuses a rate that would make too many points
    vel, acc = applied_limits(plan)
    recheck(plan)
    points = [{"positions": smp["q"][i].tolist(), "velocities": smp["qd"][i].tolist(),
               "accelerations": smp["qdd"][i].tolist(), "effort": [],
               "time_from_start": _stamp(float(smp["t"][i]))} for i in range(len(smp["t"]))]
    msg = {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": f"{joint_prefix}{frame_id}"},
           "joint_names": [f"{joint_prefix}{n}" for n in plan.robot.joint_names], "points": points}
    check_points(msg, plan.robot, vel, acc, where="export", advice=_advice(plan, rate))
    return msg


def end_effector(plan: Exportable, rate: float = 100.0, frame_id: str = "base_link") -> dict[str, Any]:
    """The planned tool poses at the same samples as `joint_trajectory` (outside the message)."""
    smp = _samples(plan, rate)
    return {"frame_id": frame_id, "fields": list(POSE_CHANNELS), "time_s": smp["t"].tolist(),
            "poses": smp["ee"].tolist()}


#: what to do about a limit broken between the points of a trajectory that no plan of ours made
INTERPOLATION_ADVICE = ("Plan the motion for this export rate (`plan_path(..., rate=...)`, `demospace robot plan "
                        "--rate`), which slows it until the interpolation keeps the limits.")


def _advice(plan: Exportable, rate: float) -> str:
    """What to do when `plan`'s points at `rate` Hz break a limit between them, from the rate it was made for."""
    planned = (plan.timing.check or {}).get("controller_rate_hz")
    if planned is None:
        return ("This plan was made before exports bounded the controller's interpolation (it records no "
                "controller_rate_hz): plan it again, or call `Plan.refit(rate)` on it.")
    if abs(float(planned) - rate) > 1e-9 * rate:
        return (f"This plan was made for {float(planned):g} Hz: export it at {float(planned):g} Hz, or make it for "
                f"{rate:g} Hz (`demospace robot plan --rate {rate:g}`, `plan_path(..., rate={rate:g})` or "
                f"`Plan.refit({rate:g})`).")
    return ("The planner's slow-down for this rate did not reach the limits (`fit_to_controller`); plan it with a "
            "lower --accel-scale or --speed-scale.")


def _limit_vector(name: str, values: Any, nq: int, where: str) -> np.ndarray:
    """Per-joint limits as a float array (nq,), each finite and > 0, or a RobotError (a NaN, zero or
    negative limit would make every comparison with it pass)."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise RobotError(f"{where}: the {name} are not numbers: {values!r}.") from None
    if arr.shape != (nq,):
        raise RobotError(f"{where}: {arr.size} {name} for {nq} joints.")
    if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
        raise RobotError(f"{where}: the {name} must be finite and > 0 for every joint; got {arr.tolist()} (a "
                         "safety check fails closed).")
    return arr


def check_points(trajectory: dict[str, Any], robot: RobotModel, velocity_limits: Any | None = None,
                 acceleration_limits: Any | None = None, where: str = "trajectory",
                 torque_limits: Any | None = None, advice: str = INTERPOLATION_ADVICE) -> dict[str, Any]:
    """Vet a JointTrajectory dict before anything runs it (RobotError on the first problem):
    its joints are the robot's (in order, one common prefix allowed), every value is finite,
    time_from_start starts at >= 0 and increases strictly, positions stay in the joint ranges,
    velocities and accelerations within the limits (default: the robot's; each must be finite and
    > 0), and no step between points is larger than the limits allow: |dq| <= v_max dt and, with
    acceleration limits, |d(dq/dt)| <= a_max dt.

    Between the points, the motion the controller interpolates (`demospace.robot.interpolation`:
    quintic through positions, velocities and accelerations, cubic without accelerations) is held
    to the same ranges and limits, and its joint torques (the robot's inverse dynamics, sampled) to
    the torque limits (default: the robot's). Velocities and accelerations are given on every point
    or on none; points without velocities are refused (the controller would join them by straight
    lines, whose acceleration is unbounded at every point). `advice` ends the message of a limit
    broken between the points. Returns what was checked."""
    from demospace.robot.interpolation import peaks, torque_peaks

    nq = robot.nq
    try:
        names = [str(n) for n in trajectory["joint_names"]]
        points = list(trajectory["points"])
    except (KeyError, TypeError):
        raise RobotError(f"{where}: not a JointTrajectory (needs joint_names and points).") from None
    own = robot.joint_names
    prefix = names[0][: len(names[0]) - len(own[0])] if names and names[0].endswith(own[0]) else ""
    if names != [f"{prefix}{n}" for n in own]:
        raise RobotError(f"{where}: joint_names {names} are not the robot's {own} (with one common prefix).")
    if len(points) < 2:
        raise RobotError(f"{where}: a trajectory needs at least 2 points; got {len(points)}.")
    vel = _limit_vector("velocity limits (rad/s)", robot.velocity_limits if velocity_limits is None
                        else velocity_limits, nq, where)
    acc_given = robot.acceleration_limits if acceleration_limits is None else acceleration_limits
    acc = None if acc_given is None else _limit_vector("acceleration limits (rad/s^2)", acc_given, nq, where)
    tau_lim = _limit_vector("torque limits (Nm)", robot.torque_limits if torque_limits is None else torque_limits,
                            nq, where)

    def column(key: str, required: bool) -> np.ndarray | None:
        rows = []
        for i, p in enumerate(points):
            v = p.get(key, []) if isinstance(p, dict) else None
            if v is None:
                raise RobotError(f"{where}: point {i} is not a JointTrajectoryPoint.")
            rows.append(v)
        empty = [i for i, v in enumerate(rows) if len(v) == 0]
        if not required and len(empty) == len(rows):
            return None
        if empty:
            given = next(i for i, v in enumerate(rows) if len(v))
            raise RobotError(f"{where}: point {empty[0]} has no {key} but point {given} has; give {key} on every "
                             "point or on none.")
        for i, v in enumerate(rows):
            if len(v) != nq:
                raise RobotError(f"{where}: point {i} has {len(v)} {key} for {nq} joints.")
        try:
            arr = np.asarray(rows, dtype=np.float64)
        except (TypeError, ValueError):
            raise RobotError(f"{where}: the {key} are not numbers.") from None
        _require_finite(f"{key} of (point, joint)", arr, where)
        return arr

    q = column("positions", True)
    assert q is not None
    qd, qdd = column("velocities", False), column("accelerations", False)
    if qd is None and qdd is not None:
        raise RobotError(f"{where}: the points have accelerations but no velocities.")
    if qd is None:
        raise RobotError(f"{where}: the points have positions only; a trajectory controller joins them by straight "
                         "lines, whose acceleration (and torque) is unbounded at every point. Give velocities and "
                         "accelerations.")
    try:
        t = np.asarray([seconds(p["time_from_start"]) for p in points], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise RobotError(f"{where}: every point needs time_from_start {{sec, nanosec}}.") from None
    _require_finite("time_from_start of point", t, where)
    dt = np.diff(t)
    if not (t[0] >= 0) or not np.all(dt > 0):
        i = 0 if not (t[0] >= 0) else int(np.flatnonzero(~(dt > 0))[0]) + 1
        raise RobotError(f"{where}: time_from_start must start at >= 0 and increase strictly; point {i} is at "
                         f"{t[i]:.9f} s.")
    tol = POINT_TOLERANCE
    lo, hi = robot.lower, robot.upper

    def in_range(values: np.ndarray, what: str) -> None:
        out_of_range = (values < lo - 1e-9) | (values > hi + 1e-9)
        if out_of_range.any():
            i, j = np.argwhere(out_of_range)[0]
            raise RobotError(f"{where}: {what.format(i=i)} puts {own[j]} at {values[i, j]:.4f} rad, outside its range "
                             f"[{lo[j]:.4f}, {hi[j]:.4f}].")

    in_range(q, "point {i}")
    report: dict[str, Any] = {"points": len(points), "duration_s": float(t[-1]), "joint_prefix": prefix}

    def bound(name: str, values: np.ndarray, limit: np.ndarray, unit: str) -> None:
        ratio = np.abs(values) / limit
        report[f"{name}_peak_ratio"] = float(ratio.max())
        if not ratio.max() <= 1.0 + tol:
            i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
            raise RobotError(f"{where}: {name} of {own[j]} at point {i} is {values[i, j]:.6g} {unit}, over its limit "
                             f"{limit[j]:.6g} {unit} by {100 * (ratio[i, j] - 1):.3f} %.")

    def steps(name: str, values: np.ndarray, rate_limit: np.ndarray, unit: str) -> None:
        allowed = rate_limit[None, :] * dt[:, None] * (1.0 + tol) + 1e-9
        jump = np.abs(np.diff(values, axis=0))
        ratio = jump / allowed
        report[f"{name}_step_ratio"] = float(ratio.max())
        if not ratio.max() <= 1.0:
            i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
            raise RobotError(f"{where}: {own[j]} {name} jumps by {jump[i, j]:.6g} {unit} between points {i} and "
                             f"{i + 1} ({dt[i]:.6g} s apart); its limits allow at most {allowed[i, j]:.6g} {unit}.")

    bound("velocity", qd, vel, "rad/s")
    if qdd is not None and acc is not None:
        bound("acceleration", qdd, acc, "rad/s^2")
    steps("position", q, vel, "rad")
    if acc is not None:
        steps("velocity", qd, acc, "rad/s")
    pk = peaks(t, q, qd, qdd)
    report["interpolation"] = pk.kind
    in_range(np.stack([pk.position_min, pk.position_max]), f"the controller's {pk.kind} interpolation")
    between = [("velocity", pk.velocity, vel, pk.velocity_interval, "rad/s")]
    if acc is not None and pk.acceleration is not None and pk.acceleration_interval is not None:
        between.append(("acceleration", pk.acceleration, acc, pk.acceleration_interval, "rad/s^2"))
    tau_peak, tau_interval = torque_peaks(robot, t, q, qd, qdd)
    between.append(("torque", tau_peak, tau_lim, tau_interval, "Nm"))
    for name, peak, limit, interval, unit in between:
        ratio = peak / limit
        report[f"interpolated_{name}_peak_ratio"] = float(ratio.max())
        if not ratio.max() <= 1.0 + tol:
            j = int(np.argmax(ratio))
            i = int(interval[j])
            article = "an" if name[0] == "a" else "a"
            raise RobotError(
                f"{where}: between points {i} and {i + 1}, the controller's {pk.kind} interpolation of these "
                f"points reaches {article} {name} of {peak[j]:.6g} {unit} on {own[j]}, over its limit "
                f"{limit[j]:.6g} {unit} by {100 * (ratio[j] - 1):.3f} %. {advice}")
    return report


def write_json(plan: Exportable, path: str | Path, rate: float = 100.0, joint_prefix: str = "") -> Path:
    """Write only the JointTrajectory message as JSON (the plan file also contains it)."""
    msg = joint_trajectory(plan, rate, joint_prefix)
    path = Path(path)
    atomic_write_bytes(path, json.dumps(msg, indent=1).encode())
    return path


def write_csv(plan: Exportable, path: str | Path, rate: float = 100.0) -> Path:
    """CSV: time_s, <joint>_pos..., <joint>_vel..., <joint>_acc..., ee_x ... ee_rz; one row per sample.

    The timing is re-checked (`recheck`), and the rows are checked as written (times to the nanosecond,
    values to 9 digits) by `check_points` with their accelerations, as `joint_trajectory`'s points are:
    the limits hold for a controller that joins the rows by quintics through positions, velocities and
    accelerations (as ROS 2's joint_trajectory_controller does when given all three). Without the
    acceleration columns a controller joins them by cubics, which can exceed the acceleration and torque
    limits between rows (by about 10-25 % on a plan the limits bind): give it the accelerations."""
    smp = _samples(plan, rate)  # first: it refuses a rate that would make too many points
    vel, acc = applied_limits(plan)
    recheck(plan)
    names = plan.robot.joint_names
    head = ["time_s", *[f"{n}_pos" for n in names], *[f"{n}_vel" for n in names], *[f"{n}_acc" for n in names],
            *[f"ee_{f}" for f in POSE_CHANNELS]]
    rows = [[f"{smp['t'][i]:.9f}", *(f"{v:.9g}" for v in smp["q"][i]), *(f"{v:.9g}" for v in smp["qd"][i]),
             *(f"{v:.9g}" for v in smp["qdd"][i]), *(f"{v:.9g}" for v in smp["ee"][i])]
            for i in range(len(smp["t"]))]
    nq = len(names)
    written = np.asarray(rows, dtype=np.float64)
    as_written = {"joint_names": list(names), "points": [
        {"positions": r[1:1 + nq].tolist(), "velocities": r[1 + nq:1 + 2 * nq].tolist(),
         "accelerations": r[1 + 2 * nq:1 + 3 * nq].tolist(), "time_from_start": _stamp(float(r[0]))}
        for r in written]}
    check_points(as_written, plan.robot, vel, acc, where="CSV export", advice=_advice(plan, rate))
    path = Path(path)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:  # the old file stays until the new is whole
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(rows)
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV written by `write_csv` back into arrays t, q, qd, qdd, ee (qdd is absent from CSVs
    written before the acceleration columns)."""
    with Path(path).open() as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.asarray(rows[1:], dtype=np.float64)
    cols = {suffix: [i for i, h in enumerate(head) if h.endswith(suffix)] for suffix in ("_pos", "_vel", "_acc")}
    ee = [i for i, h in enumerate(head) if h.startswith("ee_")]
    out = {"t": data[:, 0], "q": data[:, cols["_pos"]], "qd": data[:, cols["_vel"]], "ee": data[:, ee]}
    if cols["_acc"]:
        out["qdd"] = data[:, cols["_acc"]]
    return out

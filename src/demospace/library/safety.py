"""Safety limits in physical units and the checks of decoded trajectories (section 5.4).

Limits: a workspace box on the position channels (metres), a maximum speed (m/s) and
acceleration (m/s^2) along the path when the trajectory is played uniformly in time
over ``duration`` seconds, and an optional orientation cone (the tool axis,
rotated by the trajectory's quaternion, must stay within ``cone_angle`` degrees
of ``cone_axis``). Quaternions are normalised before use; their scalar part is
found by name (`demospace.data.channels.quaternion_order`), so wxyz and xyzw layouts both work.

What is validated is the decoded *path* (``TIMING_MODE = "path"``): workspace and
orientation are properties of the path; speed and acceleration are checked at the
nominal uniform timing over ``duration`` only, a property of the path's shape. The
timing a robot executes is the planner's: `demospace robot plan` retimes the path and
enforces the robot's joint speed and acceleration limits itself (validating every
retimed motion would mean an IK solve and a retiming per sample). `SafetyLimits.timing`
says this in every validation report, so the two are never mixed silently.

Checks fail closed: a trajectory holding NaN or inf anywhere fails the ``finite`` check
and every active limit (NaN compares false with every bound, so it would otherwise pass).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demospace.config import read_yaml
from demospace.data.channels import POSITION, QUATERNION, quat_rotate, quaternion_order, role_indices
from demospace.library.errors import LimitsError, SafetyError

#: names of the limits, in report order
LIMITS = ("workspace", "speed", "acceleration", "orientation")
#: the check every trajectory gets, whatever the limits: every value finite
FINITE = "finite"
#: what validation checks: the decoded path (timing belongs to the planner)
TIMING_MODE = "path"
#: physical units of each limit, for what a person reads
UNITS = {"workspace": "m", "speed": "m/s", "acceleration": "m/s^2", "orientation": "deg"}


def _vec3(value: Any, name: str) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise LimitsError(f"{name}: expected three numbers, got {value!r}.") from None
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise LimitsError(f"{name}: expected a non-zero direction of three finite numbers, got {value!r}.")
    v = v / np.linalg.norm(v)
    return (float(v[0]), float(v[1]), float(v[2]))


def _positive(value: Any, name: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LimitsError(f"{name}: expected a number, got {value!r}.") from None
    if not (math.isfinite(v) and v > 0):
        raise LimitsError(f"{name}: must be a positive finite number, got {value!r}.")
    return v


@dataclass
class SafetyLimits:
    """Limits a decoded trajectory must meet (physical units of the data; speeds per second)."""

    #: channel name -> (min, max), for position channels
    workspace: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: maximum speed of the position channels along the path (m/s)
    max_speed: float | None = None
    #: maximum acceleration magnitude (m/s^2)
    max_accel: float | None = None
    #: execution duration (s) used for speed and acceleration; required with them
    duration: float | None = None
    #: orientation cone: world direction and half-angle (degrees)
    cone_axis: tuple[float, float, float] | None = None
    cone_angle: float | None = None
    #: the tool axis, in the tool frame, that must stay in the cone
    tool_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        ws: dict[str, tuple[float, float]] = {}
        if not isinstance(self.workspace, Mapping):
            raise LimitsError("workspace: expected a mapping channel -> [min, max], e.g. {x: [0.2, 0.6]}.")
        for ch, rng in self.workspace.items():
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise LimitsError(f"workspace.{ch}: expected [min, max], got {rng!r}.") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise LimitsError(f"workspace.{ch}: need finite min < max, got [{lo}, {hi}].")
            ws[str(ch)] = (lo, hi)
        self.workspace = ws
        self.max_speed = _positive(self.max_speed, "max_speed")
        self.max_accel = _positive(self.max_accel, "max_accel")
        self.duration = _positive(self.duration, "duration")
        if (self.max_speed or self.max_accel) and self.duration is None:
            raise LimitsError("max_speed / max_accel need duration: the execution time in seconds "
                              "over which the trajectory is played (e.g. duration: 5).")
        if (self.cone_axis is None) != (self.cone_angle is None):
            raise LimitsError("orientation cone: give both cone_axis (e.g. [0, 0, -1]) and cone_angle (degrees).")
        if self.cone_axis is not None:
            self.cone_axis = _vec3(self.cone_axis, "cone_axis")
            angle = _positive(self.cone_angle, "cone_angle")
            if angle is None or angle > 180:
                raise LimitsError(f"cone_angle: must be in (0, 180] degrees, got {self.cone_angle!r}.")
            self.cone_angle = angle
        self.tool_axis = _vec3(self.tool_axis, "tool_axis")

    @property
    def active(self) -> list[str]:
        """Names of the limits that are set."""
        on = {"workspace": bool(self.workspace), "speed": self.max_speed is not None,
              "acceleration": self.max_accel is not None, "orientation": self.cone_axis is not None}
        return [k for k in LIMITS if on[k]]

    def timing(self) -> dict[str, Any]:
        """How these checks relate to execution (the ``timing`` field of a validation report)."""
        return {"mode": TIMING_MODE,
                "path_checks": [FINITE, *(k for k in self.active if k in ("workspace", "orientation"))],
                "nominal_timing_checks": [k for k in self.active if k in ("speed", "acceleration")],
                "nominal_duration_s": self.duration,
                "execution_timing": "not validated here: `demospace robot plan` retimes the path and enforces the "
                                    "robot's joint speed and acceleration limits itself"}

    def check_playback(self, duration: float | None, where: str = "--duration") -> None:
        """Refuse playing a motion faster than its speed / acceleration limits were validated at (a
        `SafetyError`): the nominal checks hold at `self.duration` and at any longer duration only."""
        if duration is None or self.duration is None or (self.max_speed is None and self.max_accel is None):
            return
        if duration < self.duration * (1 - 1e-12):
            checked = " and ".join(k for k in ("speed", "acceleration") if k in self.active)
            raise SafetyError(f"{where} {duration:g} s is shorter than the {self.duration:g} s the {checked} limits "
                              f"were validated at: played faster, the motion can break them. Give {where} >= "
                              f"{self.duration:g} (slower is safe), or validate the entry at the shorter duration.")

    def timing_summary(self) -> str:
        """One line for people: which limits are checked on the path, and who owns timing."""
        t = self.timing()
        nominal = (f"; {' and '.join(t['nominal_timing_checks'])} at a nominal uniform {self.duration:g} s "
                   "over the path" if t["nominal_timing_checks"] else "")
        return (f"checked on the decoded path: {', '.join(t['path_checks'])}{nominal}. The executed timing is "
                "not validated here: `demospace robot plan` retimes the motion and enforces the joint "
                "speed/acceleration limits itself.")

    def describe(self) -> str:
        """The active limits with their units, e.g. ``workspace x [0.2, 0.6] m; max speed 0.5 m/s``."""
        parts = [f"workspace {ch} [{lo:g}, {hi:g}] m" for ch, (lo, hi) in self.workspace.items()]
        if self.max_speed is not None:
            parts.append(f"max speed {self.max_speed:g} m/s")
        if self.max_accel is not None:
            parts.append(f"max acceleration {self.max_accel:g} m/s^2")
        if self.duration is not None and (self.max_speed is not None or self.max_accel is not None):
            parts.append(f"over a nominal {self.duration:g} s")
        if self.cone_axis is not None and self.cone_angle is not None:
            parts.append(f"tool axis {list(self.tool_axis)} within {self.cone_angle:g} deg of {list(self.cone_axis)}")
        return "; ".join(parts) or "none"

    # --- fitting to a model ---------------------------------------------------------
    def check_channels(self, channels: Sequence[str], roles: Sequence[str]) -> None:
        """Refuse limits that name unknown channels or need channels the model lacks."""
        chans = list(channels)
        for ch in self.workspace:
            if ch not in chans:
                raise LimitsError(f"workspace.{ch}: the model has no channel {ch!r}; channels are {chans}.")
        if (self.max_speed or self.max_accel) and POSITION not in roles:
            raise LimitsError(f"max_speed / max_accel need position channels; the model's channels {chans} "
                              f"have roles {list(roles)}.")
        if self.cone_axis is not None and QUATERNION not in roles:
            raise LimitsError(f"orientation cone needs quaternion channels; the model's channels {chans} "
                              "have none.")

    # --- persistence ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"workspace": {k: list(v) for k, v in self.workspace.items()}, "max_speed": self.max_speed,
                "max_accel": self.max_accel, "duration": self.duration,
                "cone_axis": None if self.cone_axis is None else list(self.cone_axis),
                "cone_angle": self.cone_angle, "tool_axis": list(self.tool_axis)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "limits") -> SafetyLimits:
        if not isinstance(d, Mapping):
            raise LimitsError(f"{where}: expected a mapping of limits, got {type(d).__name__}.")
        known = {"workspace", "max_speed", "max_accel", "duration", "cone_axis", "cone_angle", "tool_axis"}
        unknown = set(d) - known
        if unknown:
            raise LimitsError(f"{where}: unknown key(s) {sorted(unknown)}; known keys: {sorted(known)}.")
        kw = dict(d)
        if kw.get("workspace") is None:
            kw.pop("workspace", None)
        if kw.get("tool_axis") is None:
            kw.pop("tool_axis", None)
        try:
            return cls(**kw)
        except LimitsError as exc:
            raise LimitsError(f"{where}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> SafetyLimits:
        """Read limits from a YAML or JSON file."""
        raw = read_yaml(path, "limits file", LimitsError) or {}
        return cls.from_dict(raw, where=str(path))

    def __str__(self) -> str:
        return json.dumps(self.to_dict())


def path_speed(traj: np.ndarray, roles: Sequence[str], duration: float) -> np.ndarray:
    """Speed (N, T-1) of the position channels (m/s) when (N, T, D) is played uniformly over `duration` s."""
    pos = traj[..., role_indices(roles, POSITION)]
    dt = duration / (traj.shape[-2] - 1)
    return np.linalg.norm(np.diff(pos, axis=-2), axis=-1) / dt


def path_accel(traj: np.ndarray, roles: Sequence[str], duration: float) -> np.ndarray:
    """Acceleration magnitude (N, T-2) of the position channels (second differences)."""
    pos = traj[..., role_indices(roles, POSITION)]
    dt = duration / (traj.shape[-2] - 1)
    return np.linalg.norm(np.diff(pos, n=2, axis=-2), axis=-1) / dt ** 2


def evaluate_limits(traj: np.ndarray, channels: Sequence[str], roles: Sequence[str],
                    limits: SafetyLimits) -> dict[str, np.ndarray]:
    """For each active limit, the worst excess ratio (N,) of each trajectory (N, T, D):
    value / limit for speed and acceleration, distance outside the workspace relative
    to its size, angle / cone angle; a trajectory fails a limit where the ratio is > 1.

    Fails closed: ``finite`` (always present, after the limits) is 0 for a trajectory whose
    values are all finite and inf otherwise, and a non-finite trajectory, or a ratio that is
    not a number, gets an infinite ratio for every limit. Limits the channels cannot be held to
    (a speed limit without position channels; `SafetyLimits.check_channels`), trajectories too
    short for a speed (2 timesteps) or an acceleration (3), and a channel count other than the
    channels' are a LimitsError."""
    traj = np.asarray(traj, dtype=float)
    if traj.ndim == 2:
        traj = traj[None]
    chans = list(channels)
    limits.check_channels(chans, roles)
    if traj.ndim != 3 or traj.shape[-1] != len(chans) or len(roles) != len(chans):
        raise LimitsError(f"trajectories of shape {traj.shape} with {len(chans)} channels and {len(roles)} roles: "
                          "expected (N, T, D) or (T, D) with D the number of channels, one role each.")
    timed = limits.duration is not None
    need = 3 if timed and limits.max_accel is not None else 2 if timed and limits.max_speed is not None else 1
    if traj.shape[-2] < need:
        raise LimitsError(f"trajectories of {traj.shape[-2]} timestep(s): a {'acceleration' if need == 3 else 'speed'}"
                          f" limit needs at least {need}.")
    finite = np.isfinite(traj).all(axis=(-2, -1))
    out: dict[str, np.ndarray] = {}
    if limits.workspace:
        worst = np.zeros(traj.shape[0])
        for ch, (lo, hi) in limits.workspace.items():
            v = traj[..., chans.index(ch)]
            excess = np.maximum(lo - v, v - hi).max(axis=-1) / (hi - lo)
            worst = np.maximum(worst, excess)
        out["workspace"] = 1.0 + worst  # > 1 exactly when some point lies outside
    if limits.max_speed is not None and limits.duration is not None:
        out["speed"] = path_speed(traj, roles, limits.duration).max(axis=-1) / limits.max_speed
    if limits.max_accel is not None and limits.duration is not None:
        out["acceleration"] = path_accel(traj, roles, limits.duration).max(axis=-1) / limits.max_accel
    if limits.cone_axis is not None and limits.cone_angle is not None:
        order = quaternion_order(chans, roles)
        assert order is not None  # check_channels guarantees a quaternion group
        axis = quat_rotate(traj[..., order], limits.tool_axis)
        cos = np.clip(axis @ np.asarray(limits.cone_axis), -1.0, 1.0)
        out["orientation"] = np.degrees(np.arccos(cos)).max(axis=-1) / limits.cone_angle
    with np.errstate(invalid="ignore"):
        out = {k: np.where(finite & np.isfinite(v), v, np.inf) for k, v in out.items()}
    out[FINITE] = np.where(finite, 0.0, np.inf)
    return out


def trajectory_failures(traj: np.ndarray, channels: Sequence[str], roles: Sequence[str],
                        limits: SafetyLimits) -> list[str]:
    """Readable reasons one trajectory (T, D) breaks the limits (empty when it meets them)."""
    ratios = evaluate_limits(traj, channels, roles, limits)
    words = {"workspace": "leaves the workspace", "speed": f"exceeds max_speed {limits.max_speed:g} m/s"
             if limits.max_speed else "", "acceleration": f"exceeds max_accel {limits.max_accel:g} m/s^2"
             if limits.max_accel else "", "orientation": f"leaves the {limits.cone_angle:g} deg orientation cone"
             if limits.cone_angle else "", FINITE: "holds NaN or inf values"}
    if ratios[FINITE][0] > 1:  # then every limit fails too; say the cause once
        return [words[FINITE]]
    return [f"{words[k]} ({k} ratio {float(r[0]):.3g} > 1)" for k, r in ratios.items() if r[0] > 1]

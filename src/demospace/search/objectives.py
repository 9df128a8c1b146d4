"""Differentiable objectives of decoded trajectories in physical units, for latent search.

An objective maps trajectories x (B, T, D) (torch, physical units: metres, unit quaternions
rw, rx, ry, rz) to one value per trajectory (B,), lower is better. These builders resolve
channels by name (the roles `Normalizer` infers: x, y, z positions; rw, rx, ry, rz quaternion).

Targets (`start_tilt`, `start_position`, `end_position`) are squared errors. The constraints of
2.5.3 (choose motions that approach the food from about the same cardinal direction, with no
prong tipped lower than another, tilted away from the food) are penalties that are exactly 0
where the constraint holds and grow as the squared violation in degrees outside it:
`approach_heading`, `level_prongs`, `tilt_away`; add them to a target with `combine` and read
what a found trajectory does with `constraint_report`. The "food" is where the fork comes
lowest (the approach point); the approach is the horizontal direction from the start to it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch

from demospace.data.channels import FORK_AXIS, POSITION, infer_roles, quat_rotate_torch, quaternion_order
from demospace.errors import DemospaceError

Objective = Callable[[torch.Tensor], torch.Tensor]

#: the fork frame's body axis across the prongs in the fork_yarn data (body x: perpendicular to
#: both the handle and the face normal), which is horizontal when no prong is lower than another
FORK_ACROSS = (1.0, 0.0, 0.0)
#: the handle's direction (from the prong tips towards the hand): `FORK_AXIS`, the axis whose lean
#: `tilt_away` judges and whose tilt `start_tilt` measures
FORK_HANDLE = FORK_AXIS
#: degrees of slack inside which a constraint counts as met (approach heading; prong roll)
HEADING_TOLERANCE = 15.0
LEVEL_TOLERANCE = 5.0

class ObjectiveError(DemospaceError, ValueError):
    """An objective cannot be built for these channels, or returned something unusable."""


def position_channels(channels: Sequence[str]) -> list[int]:
    """Indices of the three position channels (x, y, z)."""
    pos = [j for j, r in enumerate(infer_roles(channels)) if r == POSITION]
    if len(pos) != 3:
        raise ObjectiveError(f"need 3 position channels (x, y, z); channels {list(channels)} have "
                             f"{len(pos)}.")
    return pos


def quaternion_channels(channels: Sequence[str]) -> list[int]:
    """Indices of the (first) quaternion's channels in (w, x, y, z) order (see
    `demospace.data.channels.quaternion_order`); an ObjectiveError when there is none."""
    order = quaternion_order(channels)
    if order is None:
        raise ObjectiveError(f"need quaternion channels (rw, rx, ry, rz); channels {list(channels)} have none.")
    return order


def tilt_degrees(q: torch.Tensor, axis: Sequence[float] = FORK_AXIS, vertical: Sequence[float] = (0.0, 0.0, 1.0),
                 line: bool = True) -> torch.Tensor:
    """Angle in degrees between the body `axis` rotated by q (..., 4) and `vertical`.

    `line` (default): the angle between the two lines, in [0, 90] ("off vertical", whichever
    way the axis points); else the angle between the vectors, in [0, 180]. Smooth (atan2).
    """
    a = torch.as_tensor(axis, dtype=q.dtype, device=q.device)
    up = torch.as_tensor(vertical, dtype=q.dtype, device=q.device)
    if a.shape != (3,) or up.shape != (3,) or a.norm() == 0 or up.norm() == 0:
        raise ObjectiveError("axis and vertical must be non-zero 3-vectors.")
    w = quat_rotate_torch(q, a / a.norm())
    up = up / up.norm()
    cos = (w * up).sum(-1)
    sin = torch.linalg.cross(w, up.expand_as(w), dim=-1).norm(dim=-1)
    return torch.rad2deg(torch.atan2(sin, cos.abs() if line else cos))


def start_tilt(target_deg: float, channels: Sequence[str], axis: Sequence[float] = FORK_AXIS,
               vertical: Sequence[float] = (0.0, 0.0, 1.0), line: bool = True) -> Objective:
    """(tilt of the start pose - target)^2 in degrees^2 (2.5.3: 30, 45, 60 degrees off vertical)."""
    qi = quaternion_channels(channels)

    def objective(x: torch.Tensor) -> torch.Tensor:
        return (tilt_degrees(x[:, 0, qi], axis, vertical, line) - target_deg).pow(2)

    return objective


def _position_target(target: Sequence[float], channels: Sequence[str], step: int, what: str) -> Objective:
    pi = position_channels(channels)
    goal = torch.as_tensor([float(v) for v in target], dtype=torch.float32)
    if goal.shape != (3,):
        raise ObjectiveError(f"{what}: give 3 coordinates (x, y, z in metres), got {list(target)}.")

    def objective(x: torch.Tensor) -> torch.Tensor:
        return (x[:, step, pi] - goal.to(device=x.device, dtype=x.dtype)).pow(2).sum(-1)

    return objective


def start_position(target: Sequence[float], channels: Sequence[str]) -> Objective:
    """Squared distance (m^2) of the first position to `target` (x, y, z in metres)."""
    return _position_target(target, channels, 0, "start position")


def end_position(target: Sequence[float], channels: Sequence[str]) -> Objective:
    """Squared distance (m^2) of the last position to `target` (x, y, z in metres)."""
    return _position_target(target, channels, -1, "end position")


def combine(*terms: tuple[float, Objective]) -> Objective:
    """Weighted sum of objectives: ``combine((1.0, tilt), (1e4, start))``."""
    if not terms:
        raise ObjectiveError("combine: give at least one (weight, objective) pair.")

    def objective(x: torch.Tensor) -> torch.Tensor:
        total = 0 + terms[0][0] * terms[0][1](x)  # as sum(): 0 + first term + ...
        for w, f in terms[1:]:
            total = total + w * f(x)
        return total

    return objective


def position_channels_present(channels: Sequence[str]) -> bool:
    """Whether `channels` hold exactly three position channels."""
    return sum(r == POSITION for r in infer_roles(channels)) == 3


def quaternion_channels_present(channels: Sequence[str]) -> bool:
    """Whether `channels` hold a quaternion (rw, rx, ry, rz)."""
    return quaternion_order(channels) is not None


# --- 2.5.3 constraints ------------------------------------------------------------------------
def _hinge2(excess: torch.Tensor) -> torch.Tensor:
    return torch.clamp(excess, min=0.0).pow(2)


def _angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Degrees between vectors a, b (..., n) (atan2, with a floor so it stays differentiable at 0)."""
    cos = (a * b).sum(-1)
    if a.shape[-1] == 2:
        sin = (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).abs()
    else:
        sin = torch.linalg.cross(a, b, dim=-1).norm(dim=-1)
    return torch.rad2deg(torch.atan2(torch.sqrt(sin.pow(2) + 1e-12), cos))


def approach_vector(x: torch.Tensor, channels: Sequence[str]) -> torch.Tensor:
    """(B, 2): the horizontal displacement (x, y; m) from the start to the lowest point."""
    pi = position_channels(channels)
    pos = x[..., pi]
    low = pos[..., 2].detach().argmin(-1)
    at = pos[torch.arange(len(pos)), low]
    return at[:, :2] - pos[:, 0, :2]


def approach_heading_degrees(x: torch.Tensor, channels: Sequence[str]) -> torch.Tensor:
    """(B,) the approach's compass heading, degrees anticlockwise from +x, in (-180, 180]."""
    d = approach_vector(x, channels)
    return torch.rad2deg(torch.atan2(d[:, 1], d[:, 0]))


def approach_heading(target_deg: float, channels: Sequence[str], tolerance_deg: float = HEADING_TOLERANCE) -> Objective:
    """0 when the approach heading is within `tolerance_deg` of `target_deg` (degrees from +x, the
    same cardinal direction of 2.5.3), else the squared excess in degrees^2."""
    if not math.isfinite(target_deg) or not (0 <= tolerance_deg < 180):
        raise ObjectiveError(f"approach heading: target must be finite degrees and the tolerance in [0, 180); "
                             f"got {target_deg}, {tolerance_deg}.")
    position_channels(channels)  # refused now, not inside the search

    def objective(x: torch.Tensor) -> torch.Tensor:
        diff = torch.remainder(approach_heading_degrees(x, channels) - target_deg + 180.0, 360.0) - 180.0
        return _hinge2(diff.abs() - tolerance_deg)

    return objective


def prong_roll_degrees(q: torch.Tensor, across: Sequence[float] = FORK_ACROSS,
                       vertical: Sequence[float] = (0.0, 0.0, 1.0)) -> torch.Tensor:
    """Degrees the across-the-prongs axis rotated by q (..., 4) leaves the horizontal plane, in
    [0, 90]: 0 when every prong is at the same height."""
    a = torch.as_tensor(across, dtype=q.dtype, device=q.device)
    up = torch.as_tensor(vertical, dtype=q.dtype, device=q.device)
    if a.shape != (3,) or up.shape != (3,) or a.norm() == 0 or up.norm() == 0:
        raise ObjectiveError("across and vertical must be non-zero 3-vectors.")
    w = quat_rotate_torch(q, a / a.norm())
    return (90.0 - _angle(w, (up / up.norm()).expand_as(w))).abs()


def level_prongs(channels: Sequence[str], tolerance_deg: float = LEVEL_TOLERANCE,
                 across: Sequence[float] = FORK_ACROSS) -> Objective:
    """0 when no prong is tipped lower than another at the start (the across axis within
    `tolerance_deg` of horizontal), else the squared excess in degrees^2."""
    qi = quaternion_channels(channels)
    if not (0 <= tolerance_deg < 90):
        raise ObjectiveError(f"level prongs: the tolerance must be in [0, 90) degrees; got {tolerance_deg}.")

    def objective(x: torch.Tensor) -> torch.Tensor:
        return _hinge2(prong_roll_degrees(x[:, 0, qi], across) - tolerance_deg)

    return objective


def lean_degrees(x: torch.Tensor, channels: Sequence[str], axis: Sequence[float] = FORK_HANDLE) -> torch.Tensor:
    """(B,) degrees between the start pose's fork axis, seen from above, and the approach: above
    90 when the fork leans away from the food it comes down on."""
    qi = quaternion_channels(channels)
    a = torch.as_tensor(axis, dtype=x.dtype, device=x.device)
    if a.shape != (3,) or a.norm() == 0:
        raise ObjectiveError("axis must be a non-zero 3-vector.")
    h = quat_rotate_torch(x[:, 0, qi], a / a.norm())[:, :2]
    return _angle(h, approach_vector(x, channels))


def tilt_away(channels: Sequence[str], axis: Sequence[float] = FORK_HANDLE, margin_deg: float = 0.0) -> Objective:
    """0 when the fork leans away from the food (`lean_degrees` >= 90 + margin_deg), else the
    squared shortfall in degrees^2."""
    if not (0 <= margin_deg < 90):
        raise ObjectiveError(f"tilt away: the margin must be in [0, 90) degrees; got {margin_deg}.")
    quaternion_channels(channels)
    position_channels(channels)
    if len(axis) != 3 or not any(float(v) for v in axis) or not all(math.isfinite(float(v)) for v in axis):
        raise ObjectiveError(f"tilt away: the axis must be a finite non-zero 3-vector; got {list(axis)}.")

    def objective(x: torch.Tensor) -> torch.Tensor:
        return _hinge2(90.0 + margin_deg - lean_degrees(x, channels, axis))

    return objective


def constraint_report(trajectory: Any, channels: Sequence[str], heading: float | None = None,
                      heading_tolerance: float = HEADING_TOLERANCE, level_tolerance: float = LEVEL_TOLERANCE,
                      axis: Sequence[float] = FORK_HANDLE,
                      across: Sequence[float] = FORK_ACROSS) -> dict[str, dict[str, float | bool]]:
    """What one trajectory (T, D) (array or tensor) does against the 2.5.3 constraints, in degrees:
    approach heading (met when `heading` is given and within the tolerance), prong roll, lean of
    `axis` from the approach; only those its channels allow (positions; a quaternion)."""
    x = torch.as_tensor(trajectory, dtype=torch.float64)[None]
    has_pos, has_quat = position_channels_present(channels), quaternion_channels_present(channels)
    out: dict[str, dict[str, float | bool]] = {}
    if has_pos:
        hd = float(approach_heading_degrees(x, channels)[0])
        out["approach_heading_deg"] = {"value": hd}
        if heading is not None:
            off = abs((hd - heading + 180.0) % 360.0 - 180.0)
            out["approach_heading_deg"].update({"target": heading, "tolerance": heading_tolerance,
                                                "met": off <= heading_tolerance + 1e-6})
    if has_quat:
        roll = float(prong_roll_degrees(x[:, 0, quaternion_channels(channels)], across)[0])
        out["prong_roll_deg"] = {"value": roll, "tolerance": level_tolerance, "met": roll <= level_tolerance + 1e-6}
    if has_pos and has_quat:
        lean = float(lean_degrees(x, channels, axis)[0])
        out["lean_from_approach_deg"] = {"value": lean, "minimum": 90.0, "met": lean >= 90.0 - 1e-6}
    return out

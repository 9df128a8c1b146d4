"""Differentiable objectives of decoded trajectories in physical units, for latent search.

An objective maps trajectories x (B, T, D) (torch, physical units: metres, unit quaternions
rw, rx, ry, rz) to one value per trajectory (B,), lower is better. These builders resolve
channels by name (the roles `Normalizer` infers: x, y, z positions; rw, rx, ry, rz quaternion).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from demospace.data.normalizer import POSITION, QUATERNION, infer_roles
from demospace.errors import DemospaceError

Objective = Callable[[torch.Tensor], torch.Tensor]

#: the body axis along the fork in the fork_yarn data: at the start of the 240
#: demonstrations it is 19 ± 8 degrees off vertical (body x: 89 ± 6, body z: 108 ± 8)
FORK_AXIS = (0.0, 1.0, 0.0)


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
    """Indices of the (first) quaternion's channels in (w, x, y, z) order.

    The scalar part is the channel whose name ends in ``w`` (rw, qw, quat_w), so scalar-first
    and scalar-last (ROS / scipy) layouts both work; x, y, z follow their names when they say
    it. Groups that name no ``w`` (``quat[0..3]``) are read scalar-first."""
    quat = [j for j, r in enumerate(infer_roles(channels)) if r == QUATERNION][:4]
    if len(quat) < 4:
        raise ObjectiveError(f"need quaternion channels (rw, rx, ry, rz); channels {list(channels)} have none.")
    names = [str(channels[j]).lower().rstrip("]").split("_")[-1].split(".")[-1].split("[")[-1] for j in quat]
    suffix = [n[-1:] for n in names]
    if "w" not in suffix:
        return quat
    w = quat[suffix.index("w")]
    rest = [j for j, sfx in zip(quat, suffix, strict=True) if sfx != "w"]
    if sorted(sfx for sfx in suffix if sfx != "w") == ["x", "y", "z"]:
        rest = sorted(rest, key=lambda j: suffix[quat.index(j)])
    return [w, *rest]


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (3,) or (..., 3) by quaternions q (..., 4) in (w, x, y, z) order (normalised here)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, u = q[..., :1], q[..., 1:]
    v = v.expand_as(u)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def tilt_degrees(q: torch.Tensor, axis: Sequence[float] = FORK_AXIS, vertical: Sequence[float] = (0.0, 0.0, 1.0),
                 line: bool = True) -> torch.Tensor:
    """Angle in degrees between the body `axis` rotated by q (..., 4) and `vertical`.

    `line` (default): the angle between the two lines, in [0, 90] ("off vertical", whichever
    way the axis points); else the angle between the vectors, in [0, 180]. Smooth (atan2).
    """
    a = torch.as_tensor(axis, dtype=q.dtype)
    up = torch.as_tensor(vertical, dtype=q.dtype)
    if a.shape != (3,) or up.shape != (3,) or a.norm() == 0 or up.norm() == 0:
        raise ObjectiveError("axis and vertical must be non-zero 3-vectors.")
    w = rotate(q, a / a.norm())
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
        return (x[:, step, pi] - goal.to(x.dtype)).pow(2).sum(-1)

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
        return sum(w * f(x) for w, f in terms)

    return objective


def position_channels_present(channels: Sequence[str]) -> bool:
    """Whether `channels` hold exactly three position channels."""
    return sum(r == POSITION for r in infer_roles(channels)) == 3


def quaternion_channels_present(channels: Sequence[str]) -> bool:
    """Whether `channels` hold a quaternion (rw, rx, ry, rz)."""
    return sum(r == QUATERNION for r in infer_roles(channels)) >= 4

"""Differentiable objectives of decoded trajectories in physical units, for latent search.

An objective maps trajectories x (B, T, D) (torch, physical units: metres, unit quaternions
rw, rx, ry, rz) to one value per trajectory (B,), lower is better. These builders resolve
channels by name (the roles `Normalizer` infers: x, y, z positions; rw, rx, ry, rz quaternion).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from demospace.data.channels import FORK_AXIS, POSITION, infer_roles, quat_rotate_torch, quaternion_order
from demospace.errors import DemospaceError

Objective = Callable[[torch.Tensor], torch.Tensor]

#: the body axis along the fork in the fork_yarn data: at the start of the 240
#: demonstrations it is 19 ± 8 degrees off vertical (body x: 89 ± 6, body z: 108 ± 8)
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
    a = torch.as_tensor(axis, dtype=q.dtype)
    up = torch.as_tensor(vertical, dtype=q.dtype)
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

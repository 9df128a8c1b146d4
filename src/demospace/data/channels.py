"""Channel roles, the quaternion order and rotation helpers: the one home of each.

Roles are inferred from channel names (`infer_roles`): positions (x, y, z, eef_pos_x ...),
quaternions (rw, rx, ry, rz / qx .. qw ...) and everything else. Quaternions are
(w, x, y, z) here, scalar first, like the pose channels `POSE_CHANNELS`; `quaternion_order`
finds that order in a dataset's channels whatever their layout. The rotation helpers are
numpy; `quat_rotate_torch` is the differentiable variant for objectives of decoded poses.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

POSITION, QUATERNION, OTHER = "position", "quaternion", "other"
ROLES = (POSITION, QUATERNION, OTHER)
#: a tool pose: position (m) and unit quaternion, scalar first (plans, robot paths, exports)
POSE_CHANNELS = ("x", "y", "z", "rw", "rx", "ry", "rz")
#: the fork's long axis in the fork_yarn tool frame, from the prong tips towards the hand: body -z, as the
#: yarn scene reads the data (`tasks/yarn/scene.py`: +z runs along the prongs to the tip, +y is the face
#: normal; a simulated fork posed this way scoops the yarn). Tilt off vertical, the lean of 2.5.3 and the
#: pose glyphs use it. (Before 2026-12-18 this was body y, which is the face normal in that reading.)
FORK_AXIS = (0.0, 0.0, -1.0)

#: suffixes of four quaternion channels, scalar-first (wxyz) or scalar-last (xyzw, ROS / scipy order)
_QUAT_SETS = [("rw", "rx", "ry", "rz"), ("qw", "qx", "qy", "qz"), ("rx", "ry", "rz", "rw"), ("qx", "qy", "qz", "qw")]
_QUAT_NAMED_SETS = [("w", "x", "y", "z"), ("x", "y", "z", "w")]
#: plain x/y/z, or an end-effector / tip position like eef_pos_x, tip.y, robot0_eef_pos[2]
_POS_RE = re.compile(r"^(p?[xyz])$|(eef|ee|tip|tcp|end_?effector|cartesian|position|pos)[_.\-]?(\[?[012]\]?|[xyz])$",
                     re.IGNORECASE)
_NOT_POS_RE = re.compile(r"(joint|qpos|vel|force|torque|acc|ang)", re.IGNORECASE)
_QUAT_RE = re.compile(r"(quat|orient|rot)", re.IGNORECASE)


# --- roles ---------------------------------------------------------------------------------
def infer_roles(channels: Sequence[str]) -> list[str]:
    """Guess each channel's role from its name.

    Four consecutive channels named like ``rw, rx, ry, rz`` / ``qw .. qz`` (any
    prefix; scalar-first or scalar-last order), or named ``*quat*[0..3]``, form a
    quaternion; ``x``, ``y``, ``z`` and end-effector positions such as
    ``eef_pos_x`` or ``robot0_eef_pos[2]`` are positions; joint angles,
    velocities, forces and anything else are "other". Pass roles explicitly when
    the names do not say it.
    """
    names = [str(c).lower() for c in channels]
    roles = [OTHER] * len(names)
    i = 0
    while i + 4 <= len(names):
        group = names[i:i + 4]
        suffixes = tuple(n.split("_")[-1].split(".")[-1] for n in group)
        quat_named = all(_QUAT_RE.search(n) for n in group) and len(set(group)) == 4
        if suffixes in _QUAT_SETS or (suffixes in _QUAT_NAMED_SETS and quat_named) or (
            quat_named and all(re.search(rf"\[?{k}\]?$", n) for k, n in enumerate(group))
        ):
            roles[i:i + 4] = [QUATERNION] * 4
            i += 4
            continue
        i += 1
    for j, n in enumerate(names):
        if roles[j] == OTHER and not _QUAT_RE.search(n) and not _NOT_POS_RE.search(n) and _POS_RE.search(n):
            roles[j] = POSITION
    return roles


def role_indices(roles: Sequence[str], role: str) -> list[int]:
    """Indices of the channels with `role`, in channel order."""
    return [j for j, r in enumerate(roles) if r == role]


def quaternion_order(channels: Sequence[str], roles: Sequence[str] | None = None) -> list[int] | None:
    """Channel indices (w, x, y, z) of the first quaternion group, or None if there is none.

    roles: one per channel (default: `infer_roles`). The scalar part is the channel whose
    name ends in ``w`` (``rw``, ``qw``, ``quat_w``), so scalar-first and scalar-last (ROS /
    scipy) layouts both work; x, y, z follow their names when they say it, else their order.
    Groups that name no ``w`` (``quat[0..3]``) are read scalar-first."""
    idx = role_indices(infer_roles(channels) if roles is None else roles, QUATERNION)[:4]
    if len(idx) < 4:
        return None
    names = [str(channels[j]).lower().rstrip("]").split("_")[-1].split(".")[-1].split("[")[-1] for j in idx]
    suffix = [n[-1:] for n in names]
    if "w" not in suffix:
        return idx
    w = idx[suffix.index("w")]
    rest = [j for j, sfx in zip(idx, suffix, strict=True) if sfx != "w"]
    if sorted(sfx for sfx in suffix if sfx != "w") == ["x", "y", "z"]:
        rest = sorted(rest, key=lambda j: suffix[idx.index(j)])
    return [w, *rest]


# --- rotations (numpy) ------------------------------------------------------------------------
def quat_normalize(q: Any, eps: float = 0.0) -> np.ndarray:
    """Unit quaternions (..., 4). Norms are floored at `eps`: with the default 0 a zero
    quaternion gives NaN (reject it upstream); with eps > 0 it stays zero."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), eps)


def quat_rotate(q: Any, v: Any) -> np.ndarray:
    """Rotate the vector v (3,) by quaternions q (..., 4) (w, x, y, z), normalised here
    (norms floored at 1e-12, so a zero quaternion leaves v as it is)."""
    q = quat_normalize(q, eps=1e-12)
    w, u = q[..., :1], q[..., 1:]
    vv = np.broadcast_to(np.asarray(v, dtype=np.float64), u.shape)
    t = 2.0 * np.cross(u, vv)
    return vv + w * t + np.cross(u, t)


def quat_to_mat(q: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) in (w, x, y, z) order."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def mat_to_quat(m: Any) -> np.ndarray:
    """Quaternions (..., 4), w >= 0, of rotation matrices (..., 3, 3) (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, r in enumerate(flat):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
        qi = np.asarray(q)
        out[i] = qi if qi[0] >= 0 else -qi
    return out.reshape(m.shape[:-2] + (4,))


def rotvec_error(r_target: np.ndarray, r_current: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of r_target @ r_current.T, in the world frame: the angular
    displacement that takes the current orientation to the target one."""
    r = r_target @ r_current.T
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    angle = np.arccos(cos)
    s = np.sin(angle)
    if s < 1e-6:
        if cos > 0:  # small angle: the skew part is the rotation vector
            return axis / 2.0
        # angle near pi: axis from the symmetric part
        sym = (r + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(sym)))
        v = sym[:, k] / np.sqrt(max(sym[k, k], 1e-12))
        return v * angle
    return axis * (angle / (2.0 * s))


def rot_z(angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) about the z axis by `angle` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --- rotations (torch, differentiable) -----------------------------------------------------------
def quat_rotate_torch(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """`quat_rotate` for torch (differentiable): vectors v (3,) or (..., 3) rotated by
    quaternions q (..., 4), (w, x, y, z), normalised here (norms floored at 1e-12)."""
    import torch

    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, u = q[..., :1], q[..., 1:]
    v = v.expand_as(u)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)

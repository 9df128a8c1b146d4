"""Place a demonstrated pose trajectory in the robot's workspace.

A `Placement` is a rigid transform from the demonstration frame (e.g. the motion-capture
frame of the fork data) to the robot base frame: p_base = R p + t, R_base = R R_demo.
Trajectories must already be in physical units (metres, unit quaternions), e.g. from
`TrainedModel.decode`, which applies the model's inverse normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from demospace.data.channels import POSE_CHANNELS, mat_to_quat, quat_to_mat, rot_z
from demospace.robot.errors import RobotError
from demospace.robot.model import check_quaternions

#: Where `Placement.centered` puts the centre of a path's bounding box: 0.75 m in front of the
#: Gen3 base, 0.2 m above its mounting plane (the fork-in-gripper tool then reaches the fork
#: data with manipulability well above the singular floor).
DEFAULT_CENTER = (0.75, 0.0, 0.2)
#: Default heading: the demonstration frame's +y (the fork data's main direction of travel)
#: becomes the robot's +x (away from the base).
DEFAULT_YAW = -np.pi / 2


def smooth_poses(poses: Any, window: int = 21, order: int = 3) -> np.ndarray:
    """Savitzky-Golay smoothing of a pose path (T, 7) along time (positions and quaternions,
    renormalised), for raw recordings whose sensor noise would otherwise be amplified into
    joint accelerations by IK. Decoded model paths are smooth already. window <= 1: unchanged."""
    poses = np.asarray(poses, dtype=np.float64)
    if window <= 1:
        return poses.copy()
    from scipy.signal import savgol_filter

    window = min(window | 1, len(poses) if len(poses) % 2 else len(poses) - 1)
    if window <= order:
        raise RobotError(f"smoothing window {window} must exceed the polynomial order {order} (path too short?).")
    out = savgol_filter(poses, window, order, axis=0, mode="interp")
    out[:, 3:] = check_quaternions(out[:, 3:], "smoothed path")
    return out


@dataclass(frozen=True)
class Placement:
    """Rotation (quaternion rw, rx, ry, rz) and translation (m) from demonstration to base frame."""

    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_mat(np.asarray(self.quat, dtype=np.float64))

    def apply(self, poses: Any) -> np.ndarray:
        """Poses (T, 7) or (B, T, 7) x, y, z, rw, rx, ry, rz in the demonstration frame -> base frame."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape[-1] != 7 or poses.ndim not in (2, 3):
            raise RobotError(f"poses must be (T, 7) or (B, T, 7) with channels {', '.join(POSE_CHANNELS)}; "
                             f"got shape {poses.shape}.")
        if not np.all(np.isfinite(poses)):
            raise RobotError("poses contain NaN or inf.")
        r = self.rotation
        pos = poses[..., :3] @ r.T + np.asarray(self.translation)
        rot = r @ quat_to_mat(check_quaternions(poses[..., 3:], "target path"))
        return np.concatenate([pos, mat_to_quat(rot)], axis=-1)

    @classmethod
    def centered(cls, poses: Any, center: Any = DEFAULT_CENTER, yaw: float = DEFAULT_YAW) -> Placement:
        """Rotate by `yaw` about the vertical, then move the centre of the positions' bounding
        box to `center` (base frame). `poses`: (T, 7) or (B, T, 7), e.g. a model's mean path."""
        pos = np.asarray(poses, dtype=np.float64)[..., :3].reshape(-1, 3)
        r = rot_z(float(yaw))
        rotated = pos @ r.T
        mid = (rotated.min(0) + rotated.max(0)) / 2.0
        t = np.asarray(center, dtype=np.float64) - mid
        return cls(tuple(mat_to_quat(r).tolist()), tuple(t.tolist()))

    def inverse(self) -> Placement:
        """The transform back from the base frame to the demonstration frame."""
        r = self.rotation.T
        t = -r @ np.asarray(self.translation, dtype=np.float64)
        w, x, y, z = (float(v) for v in check_quaternions(np.asarray(self.quat, dtype=np.float64), "placement"))
        return Placement((w, -x, -y, -z), (float(t[0]), float(t[1]), float(t[2])))

    def to_dict(self) -> dict[str, Any]:
        return {"quat": list(self.quat), "translation": list(self.translation)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Placement:
        try:
            w, x, y, z = (float(v) for v in d["quat"])
            tx, ty, tz = (float(v) for v in d["translation"])
            return cls((w, x, y, z), (tx, ty, tz))
        except (KeyError, TypeError, ValueError) as exc:
            raise RobotError(f"placement must have quat (4 numbers) and translation (3 numbers): {exc}.") from None

"""Export a plan for replay on hardware: JSON in the field layout of a ROS
`trajectory_msgs/JointTrajectory` (joint_names; points with positions, velocities,
accelerations, time_from_start {sec, nanosec}), and a flat CSV of the same samples, both with
the planned end-effector (tool) pose in the base frame (channels `POSE_CHANNELS`).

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
from demospace.robot.errors import RobotError

if TYPE_CHECKING:
    from demospace.robot.model import RobotModel
    from demospace.robot.retime import Retimed


class Exportable(Protocol):
    """What the exporters read of a plan: the robot (joint names, FK) and the timing."""

    @property
    def robot(self) -> RobotModel: ...

    @property
    def timing(self) -> Retimed: ...


def _check_rate(rate: float) -> None:
    if not (rate > 0 and math.isfinite(rate)):
        raise RobotError(f"export rate must be a positive number of samples per second; got {rate}.")


def _samples(plan: Exportable, rate: float) -> dict[str, np.ndarray]:
    """The timing sampled every 1/rate s (T included) plus the planned tool poses `ee` (N, 7)."""
    _check_rate(rate)
    smp = plan.timing.sample_rate(rate)
    smp["ee"] = plan.robot.tool_poses(smp["q"])
    return smp


def _stamp(t: float) -> dict[str, int]:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def joint_trajectory(plan: Exportable, rate: float = 100.0) -> dict[str, Any]:
    """The plan sampled at `rate` Hz as a JointTrajectory-shaped dict (+ `end_effector` poses)."""
    smp = _samples(plan, rate)
    points = [{"positions": smp["q"][i].tolist(), "velocities": smp["qd"][i].tolist(),
               "accelerations": smp["qdd"][i].tolist(), "effort": [],
               "time_from_start": _stamp(float(smp["t"][i]))} for i in range(len(smp["t"]))]
    return {"header": {"frame_id": "base_link", "stamp": {"sec": 0, "nanosec": 0}},
            "joint_names": plan.robot.joint_names, "points": points,
            "end_effector": {"frame_id": "base_link", "fields": list(POSE_CHANNELS), "poses": smp["ee"].tolist()}}


def write_json(plan: Exportable, path: str | Path, rate: float = 100.0) -> Path:
    """Write only the JointTrajectory JSON (the plan file itself also contains it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(joint_trajectory(plan, rate), indent=1))
    return path


def write_csv(plan: Exportable, path: str | Path, rate: float = 100.0) -> Path:
    """CSV: time_s, <joint>_pos..., <joint>_vel..., ee_x ... ee_rz; one row per sample."""
    smp = _samples(plan, rate)
    names = plan.robot.joint_names
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *[f"{n}_pos" for n in names], *[f"{n}_vel" for n in names],
                    *[f"ee_{f}" for f in POSE_CHANNELS]])
        for i in range(len(smp["t"])):
            w.writerow([f"{smp['t'][i]:.6f}", *(f"{v:.9g}" for v in smp["q"][i]), *(f"{v:.9g}" for v in smp["qd"][i]),
                        *(f"{v:.9g}" for v in smp["ee"][i])])
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV written by `write_csv` back into arrays t, q, qd, ee."""
    with Path(path).open() as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.asarray(rows[1:], dtype=np.float64)
    pos = [i for i, h in enumerate(head) if h.endswith("_pos")]
    vel = [i for i, h in enumerate(head) if h.endswith("_vel")]
    ee = [i for i, h in enumerate(head) if h.startswith("ee_")]
    return {"t": data[:, 0], "q": data[:, pos], "qd": data[:, vel], "ee": data[:, ee]}

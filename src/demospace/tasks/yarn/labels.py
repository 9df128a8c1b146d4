"""Each fork demonstration's initial string configuration, for the 1NN baseline (3.7).

The fork recordings do not say where the yarn was. The rule here reads it off the motion:
the fork sweeps the floor towards the wall and pushes the yarn ahead of its face, so the yarn
lay on that sweep, across it. A demonstration's floor sweep is its tip points within
`FLOOR_BAND` of its lowest point; the label's centre is the sweep's midpoint (tip position
halfway through the sweep, in time) and its angle is perpendicular to the sweep's heading
(first to last sweep point). The rule is checked in simulation, not assumed: 1NN with these
labels must beat picking a random demonstration (benchmarks/yarn_task.py, docs/BENCHMARKS.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from demospace.tasks.errors import TaskError
from demospace.tasks.yarn.perception import string_features
from demospace.tasks.yarn.scene import PLATE_CENTER
from demospace.tasks.yarn.sim import StringPose

#: tip points this close to a demonstration's lowest point (m) belong to its floor sweep
FLOOR_BAND = 0.003


def demo_string_pose(path: Any, center: tuple[float, float] = PLATE_CENTER) -> StringPose:
    """The string pose a demonstration (T, >=3 positions in metres) was made for (module docstring)."""
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3 or not np.all(np.isfinite(p[:, :3])):
        raise TaskError(f"a demonstration must be a finite (T, 7) pose path; got shape {p.shape}.")
    z = p[:, 2]
    sweep = np.flatnonzero(z < z.min() + FLOOR_BAND)
    first, last = int(sweep[0]), int(sweep[-1])
    mid = p[(first + last) // 2, :2]
    heading = p[last, :2] - p[first, :2]
    theta = math.atan2(heading[1], heading[0]) + math.pi / 2 if np.linalg.norm(heading) > 1e-6 else 0.0
    theta = (theta + math.pi / 2) % math.pi - math.pi / 2
    return StringPose(float(mid[0] - center[0]), float(mid[1] - center[1]), float(theta))


def demo_labels(demos: Any, center: tuple[float, float] = PLATE_CENTER) -> list[StringPose]:
    """`demo_string_pose` of every demonstration (N, T, 7)."""
    return [demo_string_pose(d, center) for d in np.asarray(demos, dtype=np.float64)]


def label_features(labels: list[StringPose]) -> np.ndarray:
    """(N, 4) nearest-neighbour features of string poses."""
    return np.stack([string_features(s.dx, s.dy, s.theta) for s in labels])

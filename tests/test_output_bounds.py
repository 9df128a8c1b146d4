"""Outputs are bounded: an export whose sample count would exceed the stated limit is refused,
naming the count, before anything is allocated."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from demospace.robot.errors import RobotError
from demospace.robot.export import MAX_SAMPLES, end_effector, joint_trajectory


class _Timing:
    duration = 4.0

    def sample_rate(self, rate: float):  # pragma: no cover - must not be reached
        raise AssertionError("sampled despite the limit")


def test_a_huge_export_rate_is_refused_with_the_size_named() -> None:
    plan = SimpleNamespace(timing=_Timing(), robot=None, limits={})
    with pytest.raises(RobotError, match=r"4,000,000,001 trajectory points.*limit of 200,000.*at most 50,000 Hz"):
        joint_trajectory(plan, rate=1e9)
    with pytest.raises(RobotError, match="trajectory points"):
        end_effector(plan, rate=MAX_SAMPLES)

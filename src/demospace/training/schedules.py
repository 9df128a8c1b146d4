"""Annealing schedules for loss weights."""

from __future__ import annotations

from collections.abc import Mapping


def linear_ramp(step: int, target: float, ramp_steps: int) -> float:
    """0 at step 0, rising linearly to `target` at `ramp_steps`, constant after."""
    if ramp_steps <= 0:
        return target
    return target * min(1.0, step / ramp_steps)


def annealed_weights(step: int, targets: Mapping[str, float], ramps: Mapping[str, int]) -> dict[str, float]:
    """Current value of every annealed weight (only the names in `ramps`)."""
    return {name: linear_ramp(step, targets[name], n) for name, n in ramps.items()}

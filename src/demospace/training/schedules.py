"""Schedules: annealing of loss weights, and the learning rate."""

from __future__ import annotations

import math
from collections.abc import Mapping


def linear_ramp(step: int, target: float, ramp_steps: int) -> float:
    """0 at step 0, rising linearly to `target` at `ramp_steps`, constant after."""
    if ramp_steps <= 0:
        return target
    return target * min(1.0, step / ramp_steps)


def annealed_weights(step: int, targets: Mapping[str, float], ramps: Mapping[str, int]) -> dict[str, float]:
    """Current value of every annealed weight (only the names in `ramps`)."""
    return {name: linear_ramp(step, targets[name], n) for name, n in ramps.items()}


#: learning-rate schedules: "constant" (the dissertation's Adam at train.lr), "onecycle" (linear
#: warm-up to train.lr, then a cosine decay to lr * min_lr_ratio at the last step)
LR_SCHEDULES = ("constant", "onecycle")


def lr_factor(step: int, total: int, schedule: str = "constant", warmup: int = 0, floor: float = 0.0) -> float:
    """The learning rate at `step` (0-based) of `total` as a fraction of the peak `train.lr`."""
    if schedule == "constant":
        return 1.0
    if schedule != "onecycle":
        raise ValueError(f"schedule must be one of {LR_SCHEDULES}, got {schedule!r}")
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup - 1)
    progress = min(1.0, (step - warmup) / span)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

"""An exponential moving average (EMA) of a model's weights (`train.ema_decay`).

The averaged copy is what a run with the option validates, early-stops on and saves: at a high
learning rate the raw weights jump from step to step, their average does not (docs/BENCHMARKS.md,
"Time to accuracy"). The decay warms up as min(decay, (1 + n) / (10 + n)) after n updates, so the
first steps' random weights are forgotten quickly. Floating-point buffers are averaged like the
weights; other buffers (counters) are copied.

Written here rather than with `torch.optim.swa_utils.AveragedModel`, which has no warm-up and,
with buffers, would average integer buffers too.
"""

from __future__ import annotations

import copy

import torch


class WeightAverage:
    """An EMA of `model`'s parameters and buffers, kept in a copy of the module (eval mode)."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0 < decay < 1:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.updates = 0

    def current_decay(self) -> float:
        """The decay the next update uses (warmed up)."""
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average towards `model`'s current weights."""
        weight = 1.0 - self.current_decay()
        for a, b in zip(_tensors(self.module), _tensors(model), strict=True):
            if a.is_floating_point():
                a.lerp_(b, weight)
            else:
                a.copy_(b)
        self.updates += 1

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.module.state_dict()


def _tensors(module: torch.nn.Module) -> list[torch.Tensor]:
    return [*module.parameters(), *module.buffers()]

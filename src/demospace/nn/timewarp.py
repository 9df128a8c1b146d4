"""The piecewise-linear time-warper of TimewarpVAE (eq. 3.4) and its temporal encoder."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from demospace.nn.conv import conv_out_length, conv_stack


def warp(t: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """phi(t) = sum_j Theta_j psi_j(t), psi_j(t) = min(max(t - (j-1)/K, 0), 1/K)  (eq. 3.4).

    theta: (B, K) positive slopes averaging 1; t: (M,) or (B, M) times in [0, 1].
    Returns (B, M). Evaluated in O(M) per row through the cumulative sum of the
    slopes instead of the K basis functions (same values, same gradients).
    """
    b, k = theta.shape
    t = t.to(theta.dtype)
    t = t.expand(b, -1) if t.dim() == 1 else t
    t = t.clamp(0.0, 1.0)
    seg = (t * k).floor().clamp(max=k - 1).long()  # segment index j-1
    knots = torch.cat([theta.new_zeros(b, 1), theta.cumsum(dim=1) / k], dim=1)  # phi at j/K
    return knots.gather(1, seg) + theta.gather(1, seg) * (t - seg.to(t.dtype) / k)


def warp_basis(t: torch.Tensor, k: int) -> torch.Tensor:
    """The basis psi_j(t) of eq. 3.4 as a (M, K) matrix (reference form of `warp`)."""
    j = torch.arange(k, dtype=t.dtype, device=t.device)
    return torch.minimum((t[:, None] - j / k).clamp_min(0.0), t.new_tensor(1.0 / k))


def invert_warp(s: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """phi^-1(s): the times t at which the warp reaches canonical times s, (B, M)."""
    b, k = theta.shape
    s = s.to(theta.dtype)
    s = s.expand(b, -1) if s.dim() == 1 else s
    knots = torch.cat([theta.new_zeros(b, 1), theta.cumsum(dim=1) / k], dim=1)
    seg = (torch.searchsorted(knots.contiguous(), s.clamp(0, 1).contiguous(), right=True) - 1).clamp(0, k - 1)
    return (seg.to(s.dtype) + (s - knots.gather(1, seg)) * k / theta.gather(1, seg)) / k


class TemporalEncoder(nn.Module):
    """Conv1d stack (Table A.1: [16, 32, 32, 64, 64, 64], strides [1, 2, 1, 2, 1, 2];
    200 -> 22 steps), one linear layer to K logits, Theta = K * softmax(logits)."""

    def __init__(self, n_steps: int, n_channels: int, k: int = 50,
                 channels: Sequence[int] = (16, 32, 32, 64, 64, 64),
                 strides: Sequence[int] = (1, 2, 1, 2, 1, 2), kernel: int = 3) -> None:
        super().__init__()
        self.k = k
        self.convs = conv_stack(n_channels, channels, strides, kernel)
        self.out_length = conv_out_length(n_steps, strides, kernel)
        self.logits = nn.Linear(channels[-1] * self.out_length, k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.convs(x)
        return self.k * torch.softmax(self.logits(h), dim=1)

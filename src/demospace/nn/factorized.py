"""The factorised decoder f(s, z) = T(z) g(s) of TimewarpVAE (Fig. 3.7, appendix A.8)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import torch
from torch import nn


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ELU) -> nn.Sequential:
    """Linear layers between consecutive `sizes`, `activation` between them (not after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def init_time_layer(layer: nn.Linear, gain: float = 10.0, margin: float = 0.1,
                    generator: torch.Generator | None = None) -> None:
    """A.8: weights of the first layer of g(s) are +-G with equal probability, and
    each unit's zero crossing s = -b/W is uniform in [-margin, 1 + margin], so the
    units' kinks spread evenly over the canonical-time range [0, 1]."""
    with torch.no_grad():
        sign = torch.randint(0, 2, layer.weight.shape, generator=generator).to(layer.weight.dtype) * 2 - 1
        layer.weight.copy_(sign * gain)
        cross = torch.rand(layer.bias.shape, generator=generator) * (1 + 2 * margin) - margin
        layer.bias.copy_(-layer.weight[:, 0] * cross)


class FactorizedDecoder(nn.Module):
    """f(s, z) = T(z) g(s): g maps a canonical time to m features, T maps a latent
    to an (n x m) matrix. `t_hidden=[]` makes T linear in z (the NoNonlinearity
    ablation).

    `g_grid=N` evaluates the g network only at N equally spaced knots of [0, 1] and
    interpolates linearly between them: g is a function of one scalar shared by the
    whole batch, so this replaces B x T evaluations of the 500 x 500 network by N,
    whatever the batch. Training and decoding then use the same (interpolated) g.
    """

    def __init__(self, latent_dim: int, n_channels: int, m: int = 64,
                 g_hidden: Sequence[int] = (500, 500), t_hidden: Sequence[int] = (200,),
                 init_gain: float = 10.0, init_margin: float = 0.1, g_grid: int | None = None) -> None:
        super().__init__()
        self.n, self.m, self.g_grid = n_channels, m, g_grid
        self._knot_cache: tuple[tuple[int | str, ...], torch.Tensor] | None = None
        self.g = mlp([1, *g_hidden, m])
        self.T = mlp([latent_dim, *t_hidden, n_channels * m])
        init_time_layer(cast(nn.Linear, self.g[0]), init_gain, init_margin)  # mlp's first layer

    def time_features(self, s: torch.Tensor) -> torch.Tensor:
        """g(s), exact: (..., M) canonical times -> (..., M, m)."""
        return self.g(s.unsqueeze(-1))

    def matrix(self, z: torch.Tensor) -> torch.Tensor:
        """T(z): (B, l) -> (B, n, m)."""
        return self.T(z).view(z.shape[0], self.n, self.m)

    def forward(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Poses (B, M, n) at canonical times s ((M,) shared or (B, M) per row)."""
        if self.g_grid is not None:
            return self._forward_gridded(s, z)
        g = self.time_features(s)
        tz = self.matrix(z)
        if g.dim() == 2:
            return torch.einsum("sm,bnm->bsn", g, tz)
        return torch.einsum("bsm,bnm->bsn", g, tz)

    def _forward_gridded(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        # T(z) g is linear in g, so interpolating g between knots equals interpolating
        # the poses T(z) g(knot): project once onto the knots (B, N, n), then gather.
        # Same values as interpolating g, without a (B, M, m) intermediate.
        n_k = self.g_grid
        if n_k is None:
            raise RuntimeError("_forward_gridded needs g_grid (the number of knots); it is None.")
        knots = self._knots(z)
        poses = torch.einsum("bnm,km->bkn", self.matrix(z), knots)
        b = z.shape[0]
        s = s.expand(b, -1) if s.dim() == 1 else s
        pos = s.clamp(0.0, 1.0) * (n_k - 1)
        i0 = pos.detach().floor().clamp(max=n_k - 2).long()
        w = (pos - i0.to(pos.dtype)).unsqueeze(-1)
        idx = i0.unsqueeze(-1).expand(-1, -1, self.n)
        return poses.gather(1, idx) * (1 - w) + poses.gather(1, idx + 1) * w

    def _knots(self, z: torch.Tensor) -> torch.Tensor:
        """g at the knots; cached for inference (no grad, eval mode), keyed on the parameters' versions,
        so that a weight load invalidates it, and dropped whenever the mode or the device changes.

        Not cached in train mode: an optimiser may update the weights in place without bumping
        their versions (torch's fused Adam does not), which once left a training run's in-process
        validation scoring g as it was at its first evaluation."""
        def compute() -> torch.Tensor:
            return self.g(torch.linspace(0.0, 1.0, self.g_grid, dtype=z.dtype, device=z.device).unsqueeze(-1))

        if torch.is_grad_enabled() or self.training:
            return compute()
        key = tuple(p._version for p in self.g.parameters()) + (str(z.dtype), str(z.device))
        if self._knot_cache is None or self._knot_cache[0] != key:
            self._knot_cache = (key, compute())
        return self._knot_cache[1]

    def train(self, mode: bool = True) -> FactorizedDecoder:
        self._knot_cache = None  # the weights may have changed in place since (an optimiser step)
        return super().train(mode)

    def _apply(self, fn: Callable[..., Any], recurse: bool = True) -> FactorizedDecoder:
        self._knot_cache = None  # .to() / .double() replace the parameters' data without new versions
        return super()._apply(fn, recurse)

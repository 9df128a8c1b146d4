"""Timing-noise data augmentation (dissertation appendix A.9).

Each call draws a fresh random monotone warp per trajectory: two knot vectors
(input and output times) each start at 0, add the cumulative sum of nine
squared uniform numbers times ``eta`` to ten linearly spaced knots, and are
renormalised to end at 1 (as in the reference implementation); the warp is the
piecewise-linear map between them. The trajectory is re-sampled, by linear
interpolation, at the warped times of its own grid.
"""

from __future__ import annotations

import torch

from demospace.device import wide_float


def random_knots(batch: int, n_knots: int = 10, eta: float = 0.1,
                 generator: torch.Generator | None = None, device: torch.device | str = "cpu") -> torch.Tensor:
    """(batch, n_knots) increasing knot positions from 0 to 1, on `device` (drawn from its
    generator; `generator`, if given, must live on the same device)."""
    dtype = wide_float(torch.device(device))
    steps = torch.rand(batch, n_knots - 1, generator=generator, dtype=dtype, device=device) ** 2 * eta
    noise = torch.cat([torch.zeros(batch, 1, dtype=dtype, device=device), steps.cumsum(dim=1)], dim=1)
    return (torch.linspace(0, 1, n_knots, dtype=dtype, device=device) + noise) / (1 + noise[:, -1:])


def interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Batched piecewise-linear interpolation: for each row b, values of the
    function through (xp[b], fp[b]) at x[b]. xp rows must be increasing.
    Shapes: x (B, M), xp (B, K), fp (B, K) or (B, K, D)."""
    idx = torch.searchsorted(xp.contiguous(), x.contiguous()).clamp(1, xp.shape[1] - 1)
    x0, x1 = xp.gather(1, idx - 1), xp.gather(1, idx)
    w = ((x - x0) / (x1 - x0).clamp_min(1e-12)).clamp(0, 1)
    if fp.dim() == 2:
        return fp.gather(1, idx - 1) * (1 - w) + fp.gather(1, idx) * w
    d = fp.shape[2]
    g0 = fp.gather(1, (idx - 1).unsqueeze(-1).expand(-1, -1, d))
    g1 = fp.gather(1, idx.unsqueeze(-1).expand(-1, -1, d))
    return g0 * (1 - w).unsqueeze(-1) + g1 * w.unsqueeze(-1)


def random_warp(batch: int, n_steps: int, eta: float = 0.1, n_knots: int = 10,
                generator: torch.Generator | None = None, device: torch.device | str = "cpu") -> torch.Tensor:
    """(batch, n_steps) warped sample times in [0, 1], monotone, 0 -> 0 and 1 -> 1."""
    knots_in = random_knots(batch, n_knots, eta, generator, device)
    knots_out = random_knots(batch, n_knots, eta, generator, device)
    grid = torch.linspace(0, 1, n_steps, dtype=knots_in.dtype, device=device).expand(batch, n_steps)
    return interp(grid, knots_in, knots_out)


def timing_noise(x: torch.Tensor, eta: float = 0.1, n_knots: int = 10,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """Re-time every trajectory of a batch (B, T, D) by its own random warp (A.9).

    With ``eta == 0`` the batch is returned unchanged.
    """
    if eta == 0:
        return x
    b, t, _ = x.shape
    warped = random_warp(b, t, eta, n_knots, generator, x.device)
    grid = torch.linspace(0, 1, t, dtype=warped.dtype, device=x.device).expand(b, t)
    return interp(warped, grid, x.to(warped.dtype)).to(x.dtype)

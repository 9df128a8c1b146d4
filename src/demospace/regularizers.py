"""Penalties shared across models, as functions (not methods) so any model can use them."""

from __future__ import annotations

import torch


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Per-sample KL(N(mu, exp(logvar)) || N(0, I)) in nats (eq. 1.3 without beta), shape (B,)."""
    return 0.5 * torch.sum(mu.pow(2) + logvar.exp() - 1.0 - logvar, dim=1)


def gaussian_reconstruction(x: torch.Tensor, x_hat: torch.Tensor, sigma2: float) -> torch.Tensor:
    """Eq. 1.2: squared error summed over channels, averaged over trajectories and
    timesteps, divided by the reconstruction variance sigma_R^2."""
    return (x - x_hat).pow(2).sum(dim=-1).mean() / sigma2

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


def timewarp_penalty(theta: torch.Tensor) -> torch.Tensor:
    """Eq. 3.5: (1/K) sum_j (Theta_j - 1) log Theta_j per trajectory, shape (B,).

    The integral of (phi' - 1) log phi' for a piecewise-linear warp with slopes
    Theta; zero only for the identity warp, and equal for phi and phi^-1 (A.6).
    """
    return ((theta - 1.0) * torch.log(theta)).mean(dim=1)

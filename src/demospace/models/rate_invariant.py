"""Rate-Invariant VAE: the VAE version of the Rate Invariant autoencoder (A.10.1).

Following the dissertation's baseline: a Tanh conv encoder ([32, 32, 32], strides
1) gives a spatial latent (with noise, so it has a rate) and T - 1 timing latents
(without noise). The decoder (linear 6400 = 32 x 200, then 'same' convs
[32, 32, n], Tanh) generates the canonical trajectory; the warp is applied
*after* generation: the timing latents are squared and normalised into the
increments of a piecewise-linear warp gamma (as in the Rate Invariant AE), and
the reconstruction is the canonical trajectory linearly interpolated at gamma(t).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import nn

from demospace.config import require
from demospace.data.augment import interp
from demospace.models.base import LatentModel, ModelConfig, at_times, grid
from demospace.nn.conv import conv_out_length, conv_stack
from demospace.regularizers import gaussian_reconstruction, kl_divergence


@dataclass
class RateInvariantConfig(ModelConfig):
    """Defaults: Table A.1 (Rate Invariant AE row) and A.10.1."""

    beta: float = 0.01
    sigma2: float = 0.01
    enc_channels: list[int] = field(default_factory=lambda: [32, 32, 32])
    enc_strides: list[int] = field(default_factory=lambda: [1, 1, 1])
    dec_fc: int = 6400
    dec_channels: list[int] = field(default_factory=lambda: [32, 32])
    kernel: int = 3

    def check(self) -> None:
        super().check()
        require(self.beta >= 0, "beta", f"must be >= 0, got {self.beta}.")
        require(self.sigma2 > 0, "sigma2", f"must be > 0, got {self.sigma2}.")


class RateInvariantVAE(LatentModel):
    """Spatial latents + T-1 deterministic timing latents; warp after generation."""

    family = "rate_invariant_vae"
    config_class = RateInvariantConfig
    config: RateInvariantConfig
    annealable = ("beta",)

    def __init__(self, config: RateInvariantConfig) -> None:
        super().__init__(config)
        c = config
        if c.dec_fc % c.n_steps:
            from demospace.errors import ConfigError

            raise ConfigError(f"model.dec_fc={c.dec_fc} must be a multiple of n_steps={c.n_steps} "
                              f"(channels x steps, e.g. {32 * c.n_steps}).")
        self.convs = conv_stack(c.n_channels, c.enc_channels, c.enc_strides, c.kernel, nn.Tanh)
        flat = c.enc_channels[-1] * conv_out_length(c.n_steps, c.enc_strides, c.kernel)
        self.mu = nn.Linear(flat, c.latent_dim)
        self.logvar = nn.Linear(flat, c.latent_dim)
        self.timing_head = nn.Linear(flat, c.n_steps - 1)
        self.fc = nn.Sequential(nn.Linear(c.latent_dim, c.dec_fc), nn.Tanh())
        self.start_channels = c.dec_fc // c.n_steps
        layers: list[nn.Module] = []
        c_in = self.start_channels
        outs = [*c.dec_channels, c.n_channels]
        for i, ch in enumerate(outs):
            layers.append(nn.Conv1d(c_in, ch, c.kernel, padding="same"))
            if i < len(outs) - 1:
                layers.append(nn.Tanh())
            c_in = ch
        self.dec_convs = nn.Sequential(*layers)

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        return self.convs(x)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self._features(x)
        return self.mu(h), self.logvar(h)

    def canonical(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).view(z.shape[0], self.start_channels, self.config.n_steps)
        return self.dec_convs(h).transpose(1, 2)

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """The canonical (unwarped) trajectory."""
        return at_times(self.canonical(z), t)

    def _gamma(self, h: torch.Tensor) -> torch.Tensor:
        tau = self.timing_head(h).pow(2) + 1e-8
        inc = tau / tau.sum(dim=1, keepdim=True)
        return torch.cat([inc.new_zeros(inc.shape[0], 1), inc.cumsum(dim=1)], dim=1).clamp(0, 1)

    def warp_times(self, x: torch.Tensor) -> torch.Tensor:
        """gamma(t_i) at the T grid times: 0, then the cumulative normalised squared timing latents."""
        return self._gamma(self._features(x))

    def apply_warp(self, y: torch.Tensor, gamma: torch.Tensor) -> torch.Tensor:
        """Canonical trajectories y (B, T, D) read at times gamma (B, T) by linear interpolation."""
        b, n, _ = y.shape
        return interp(gamma, grid(n, y).expand(b, n), y)

    @property
    def has_warper(self) -> bool:
        return True

    def reconstruct_warped(self, x: torch.Tensor) -> torch.Tensor:
        return self.apply_warp(self.canonical(self.encode(x)[0]), self.warp_times(x))

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        h = self._features(x)
        mu, logvar = self.mu(h), self.logvar(h)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = gaussian_reconstruction(x, self.apply_warp(self.canonical(z), self._gamma(h)), self.config.sigma2)
        kl = kl_divergence(mu, logvar).mean()
        return {"loss": recon + self.weight("beta", weights) * kl, "recon": recon, "kl": kl}

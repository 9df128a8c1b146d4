"""beta-VAE with the dissertation's conv1d architecture (Table A.1, eqs. 1.2-1.3)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from demospace.config import require
from demospace.models.base import LatentModel, at_times
from demospace.models.jacobian_options import JacobianOptions
from demospace.nn.conv import ConvEncoder, UpsampleConvDecoder
from demospace.regularizers import decode_with_jacobian, gaussian_reconstruction, kl_divergence


@dataclass
class BetaVAEConfig(JacobianOptions):
    """Defaults: Table A.1 and section A.10.1."""

    beta: float = 0.01
    sigma2: float = 0.01
    enc_channels: list[int] = field(default_factory=lambda: [16, 32, 64, 32])
    enc_strides: list[int] = field(default_factory=lambda: [1, 2, 2, 2])
    dec_fc: int = 800
    dec_start_channels: int = 32
    dec_channels: list[int] = field(default_factory=lambda: [20, 20])
    kernel: int = 3

    def check(self) -> None:
        super().check()
        require(self.beta >= 0, "beta", f"must be >= 0, got {self.beta}.")
        require(self.sigma2 > 0, "sigma2", f"must be > 0, got {self.sigma2}.")
        require(self.kernel >= 1 and self.kernel % 2 == 1, "kernel", "must be a positive odd number.")


class BetaVAE(LatentModel):
    """Conv encoder (200 -> 23 steps) and upsampling conv decoder (25 -> 200 steps)."""

    family = "beta_vae"
    config_class = BetaVAEConfig
    config: BetaVAEConfig
    annealable = ("beta", "jacobian_gamma")

    def __init__(self, config: BetaVAEConfig) -> None:
        super().__init__(config)
        c = config
        self.encoder = ConvEncoder(c.n_steps, c.n_channels, c.latent_dim, c.enc_channels,
                                   c.enc_strides, c.kernel)
        self.decoder = UpsampleConvDecoder(c.n_steps, c.n_channels, c.latent_dim, c.dec_fc,
                                           c.dec_start_channels, c.dec_channels, c.kernel)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(x)

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        return at_times(self.decoder(z), t)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        c = self.config
        jac_gamma = self.weight("jacobian_gamma", weights)
        if jac_gamma > 0:
            x_hat, jac = decode_with_jacobian(self.decode, z, method=c.jacobian, norm=c.jacobian_norm,
                                              eps=c.jacobian_eps, columns=c.jacobian_columns,
                                              detach=c.jacobian_detach)
        else:
            x_hat = self.decode(z)
        recon = gaussian_reconstruction(x, x_hat, self.config.sigma2)
        kl = kl_divergence(mu, logvar).mean()
        beta = self.weight("beta", weights)
        if jac_gamma > 0:
            jac_mean = jac.mean()
            return {"loss": recon + beta * kl + jac_gamma * jac_mean, "recon": recon, "kl": kl, "jacobian": jac_mean}
        return {"loss": recon + beta * kl, "recon": recon, "kl": kl}

"""Image VAE (Tables A.2 / A.3) with the JL1-VAE Jacobian penalty (eq. 4.2) and, through
`demospace.models.disentangle`, the disentanglement_lib baseline objectives.

Loss per batch (minimised): Bernoulli reconstruction (binary cross-entropy summed over
pixels, mean over the batch) + beta KL (objective "beta"), or + the objective's own
regulariser (`regularizer_terms(...)["reg"]`), plus jacobian_gamma ||J_g(z)||_1 at the sampled z
when jacobian_gamma > 0 (J_g of the mean image sigmoid(decoder(z)); L2: sum of squares). beta,
jacobian_gamma and capacity can be annealed linearly from 0 by the trainer (`train.anneal`, A.13).
Folders written before the rename (`gamma`, `fd_eps`) still load (`legacy_keys`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from demospace.config import require
from demospace.models.base import LatentModel
from demospace.models.disentangle import check_config
from demospace.models.jacobian_options import JacobianOptions
from demospace.nn.image import LOGVAR_BIAS, ImageDecoder, ImageEncoder
from demospace.regularizers import decode_with_jacobian, kl_divergence


@dataclass
class ImageVAEConfig(JacobianOptions):
    """Defaults: the three-dots experiment (A.13) with the JL1 penalty off (jacobian_gamma = 0;
    0.1 for JL1-VAE on three-dots, A.13). The penalty's options are `JacobianOptions`: "fd" all
    columns by forward differences (A.12, eps 0.001 as the reference), "jvp" by forward-mode AD,
    "sampled" `jacobian_columns` random columns; `jacobian_detach` (default) measures it at
    z.detach() as the reference implementation (it trains the decoder only)."""

    latent_dim: int = 10
    #: 64 -> Table A.2 (three-dots, MPI3D-Multi), 16 -> Table A.3 (natural-image patches)
    image_size: int = 64
    image_channels: int = 1
    beta: float = 4.0
    objective: Literal["beta", "annealed", "factor", "dip_i", "dip_ii", "tcvae"] = "beta"
    #: AnnealedVAE (Burgess et al.): target capacity C (nats) and its weight
    capacity: float = 25.0
    capacity_gamma: float = 1000.0
    #: FactorVAE total-correlation weight
    factor_gamma: float = 30.0
    #: DIP-VAE off-diagonal and diagonal weights; a null diagonal weight is 10 lambda_od for dip_i and
    #: lambda_od for dip_ii (disentanglement_lib's lambda_d_factor; A.13's 50 and 5)
    dip_lambda_od: float = 5.0
    dip_lambda_d: float | None = None
    #: beta-TCVAE total-correlation weight and the dataset size of its minibatch estimator
    tc_beta: float = 4.0
    dataset_size: int = 500_000
    #: Adam learning rate of FactorVAE's discriminator
    discriminator_lr: float = 1e-4
    #: added to the log-variance head's initial bias: -3 as the JL1-VAE reference code (posterior
    #: sigma ~ 0.22 at the start), 0 for PyTorch's default (sigma ~ 1: the decoder starts from noise)
    logvar_bias: float = LOGVAR_BIAS

    def check(self) -> None:
        super().check()
        require(self.image_size in (16, 64), "image_size", f"must be 64 (Table A.2) or 16 (Table A.3), got "
                f"{self.image_size}.")
        require(self.image_channels >= 1, "image_channels", f"must be >= 1, got {self.image_channels}.")
        require(self.beta >= 0, "beta", f"must be >= 0, got {self.beta}.")
        check_config(self)


class ImageVAE(LatentModel):
    """Gaussian encoder and Bernoulli decoder on (B, C, H, W) images in [0, 1]."""

    family = "image_vae"
    config_class = ImageVAEConfig
    config: ImageVAEConfig
    data_kind = "image"
    annealable = ("beta", "jacobian_gamma", "capacity")
    legacy_keys = {"gamma": "jacobian_gamma", "fd_eps": "jacobian_eps"}
    #: folders written before `logvar_bias` existed were initialised with PyTorch's default
    legacy_defaults = {"logvar_bias": 0.0}

    def __init__(self, config: ImageVAEConfig) -> None:
        super().__init__(config)
        c = config
        self.encoder = ImageEncoder(c.image_size, c.image_channels, c.latent_dim, c.logvar_bias)
        self.decoder = ImageDecoder(c.image_size, c.image_channels, c.latent_dim)
        if c.objective == "factor":
            from demospace.models.disentangle import build_discriminator

            self.discriminator: nn.Module | None = build_discriminator(c.latent_dim)
        else:
            self.discriminator = None

    @property
    def image_shape(self) -> tuple[int, int, int]:
        c = self.config
        return (c.image_channels, c.image_size, c.image_size)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(x)

    def decode_logits(self, z: torch.Tensor) -> torch.Tensor:
        """Decoder logits (B, C, H, W); the mean image is their sigmoid."""
        return self.decoder(z)

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Mean images (B, C, H, W) in (0, 1) (`t` is for trajectory models and ignored)."""
        return torch.sigmoid(self.decoder(z))

    def jacobian_penalty(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(decoder logits at z, per-sample ||J_g(z)|| (B,)) with the configured estimator."""
        c = self.config
        return decode_with_jacobian(self.decoder, z, method=c.jacobian, norm=c.jacobian_norm, eps=c.jacobian_eps,
                                    columns=c.jacobian_columns, detach=c.jacobian_detach, mean=torch.sigmoid)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        gamma = self.weight("jacobian_gamma", weights)
        jac = None
        if gamma > 0:
            logits, per_sample = self.jacobian_penalty(z)
            jac = per_sample.mean()
        else:
            logits = self.decoder(z)
        recon = F.binary_cross_entropy_with_logits(logits, x, reduction="sum") / x.shape[0]
        kl = kl_divergence(mu, logvar).mean()
        out: dict[str, torch.Tensor] = {"recon": recon, "kl": kl}
        if self.config.objective == "beta":
            total = recon + self.weight("beta", weights) * kl
        else:
            from demospace.models.disentangle import regularizer_terms

            terms = regularizer_terms(self, mu=mu, logvar=logvar, z=z, weights=weights)
            out.update({k: v for k, v in terms.items() if k != "loss"})
            total = recon + terms["reg"]
        if jac is not None:
            out["jacobian"] = jac
            total = total + gamma * jac
        return {"loss": total, **out}

    # --- FactorVAE's discriminator: a second optimiser in the trainer ------------------------
    def auxiliary_optimizer(self) -> tuple[list[nn.Parameter], dict[str, Any]] | None:
        """(discriminator parameters, Adam kwargs) for objective "factor", else None.
        Adam betas (0.5, 0.9) as in FactorVAE (Kim & Mnih 2018), `disentangle.discriminator_adam_kwargs`."""
        if self.discriminator is None:
            return None
        from demospace.models.disentangle import discriminator_adam_kwargs

        return list(self.discriminator.parameters()), discriminator_adam_kwargs(self.config)

    def auxiliary_loss(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The discriminator's loss on codes of `batch` (encoded without gradient), with "loss"."""
        if self.discriminator is None:
            raise RuntimeError("auxiliary_loss is only defined for objective 'factor'.")
        from demospace.models.disentangle import discriminator_loss

        with torch.no_grad():
            mu, logvar = self.encode(batch["x"])
            z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return discriminator_loss(self.discriminator, z)

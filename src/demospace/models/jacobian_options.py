"""The JL1 penalty's options, shared by the configs of beta-VAE, TimewarpVAE and the image VAE."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from demospace.config import require
from demospace.models.base import ModelConfig
from demospace.regularizers import JACOBIAN_FD_EPS


@dataclass
class JacobianOptions(ModelConfig):
    """JL1 penalty (eq. 4.2; section 5.2 expects it to disentangle temporal regions): weight of
    ||J(z)||_1 of the decoded canonical trajectory at the sampled z (0 = off); estimator, norm
    and detach as the image VAE's (see regularizers.decode_with_jacobian)."""

    jacobian_gamma: float = 0.0
    jacobian: Literal["fd", "jvp", "sampled"] = "fd"
    jacobian_norm: Literal["l1", "l2"] = "l1"
    jacobian_columns: int | None = None
    jacobian_detach: bool = True
    jacobian_eps: float = JACOBIAN_FD_EPS

    def check(self) -> None:
        super().check()
        require(self.jacobian_gamma >= 0, "jacobian_gamma", f"must be >= 0, got {self.jacobian_gamma}.")
        require(self.jacobian_eps > 0, "jacobian_eps", f"must be > 0, got {self.jacobian_eps}.")
        k = self.jacobian_columns
        require(k is None or 1 <= k <= self.latent_dim, "jacobian_columns",
                f"must be in 1..latent_dim ({self.latent_dim}) or null, got {k}.")
        require(k is None or self.jacobian == "sampled", "jacobian_columns",
                "only applies to jacobian: sampled; remove it or set jacobian: sampled.")

"""The `LatentModel` interface every model family implements.

All tensors are in normalised units (see `demospace.data.Normalizer`); a model
never sees physical units. Trajectories are (B, T, D), latents (B, latent_dim),
times are normalised to [0, 1].
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from demospace.config import require
from demospace.data.augment import interp

#: the largest `model.latent_dim` (the methods here want a few latents; a million is a typo)
MAX_LATENT_DIM = 1_000_000


@dataclass
class ModelConfig:
    """Fields every model has; `n_steps` / `n_channels` are filled from the data."""

    latent_dim: int = 3
    n_steps: int = 200
    n_channels: int = 0

    def check(self) -> None:
        require(1 <= self.latent_dim <= MAX_LATENT_DIM, "latent_dim",
                f"must be from 1 to {MAX_LATENT_DIM:,}, got {self.latent_dim}.")
        require(self.n_steps >= 2, "n_steps", f"must be >= 2, got {self.n_steps}.")
        require(self.n_channels >= 0, "n_channels", f"must be >= 0, got {self.n_channels}.")


class LatentModel(nn.Module, ABC):
    """encode(x) -> (mu, logvar); decode(z, t) -> trajectory; loss(batch) -> dict."""

    family: ClassVar[str]
    config_class: ClassVar[type[ModelConfig]]
    #: trained by gradient steps (False: fitted in closed form by `fit`)
    trainable: ClassVar[bool] = True
    #: names of loss weights the trainer may anneal (e.g. "beta")
    annealable: ClassVar[tuple[str, ...]] = ()
    #: config keys renamed since a release: old name -> new name, applied when reading a model folder
    legacy_keys: ClassVar[dict[str, str]] = {}
    #: config keys added since a release -> the value that folders written before them used
    #: (their new default differs), applied when reading a model folder that lacks the key
    legacy_defaults: ClassVar[dict[str, Any]] = {}
    #: what the model encodes and decodes: "trajectory" (B, T, D) or "image" (B, C, H, W)
    data_kind: ClassVar[str] = "trajectory"
    #: `decode(z, t)` evaluates the decoder itself at any normalised time t (False: it decodes
    #: the training grid and interpolates linearly, see `at_times`)
    decodes_any_time: ClassVar[bool] = False
    #: `decode` is a differentiable torch computation (False: e.g. numpy DMP rollouts), so it
    #: can take gradients in z and be exported to ONNX
    torch_decoder: ClassVar[bool] = True
    #: `train.timing_noise` (eta of the A.9 augmentation) when a run config does not set it: the
    #: dissertation's 0.1 for the families it trains with the augmentation, 0 elsewhere
    default_timing_noise: ClassVar[float] = 0.0

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    @abstractmethod
    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Latent mean and log-variance (None for deterministic models) of (B, T, D)."""

    @abstractmethod
    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Trajectories (B, len(t), D) at normalised times t (default: the training grid)."""

    @abstractmethod
    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        """Named scalar loss terms plus "loss", the total to minimise.

        `weights` overrides configured weights (the trainer passes annealed values).
        """

    def fit(self, x: torch.Tensor) -> None:
        """Closed-form fit for non-trainable models."""
        raise NotImplementedError(f"{self.family} is trained by gradient steps, not fit().")

    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Decode the encoder mean (the noiseless reconstruction used for metrics)."""
        return self.decode(self.encode(x)[0])

    def weight(self, name: str, weights: Mapping[str, float] | None) -> float:
        if weights is not None and name in weights:
            return float(weights[name])
        return float(getattr(self.config, name))

    # --- optional capabilities (declared here, overridden by the families that have them) ---
    @property
    def has_warper(self) -> bool:
        """The model predicts each trajectory's own timing, so `reconstruct_warped` exists."""
        return False

    @property
    def has_timing(self) -> bool:
        """`timing(x)` gives warp slopes theta and `decode_warped(z, theta, t)` applies them
        (TimewarpVAE with a learned warper)."""
        return False

    def reconstruct_warped(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction under the trajectory's own predicted timing (models with a warper)."""
        raise NotImplementedError(f"{self.family} has no time warper.")

    def timing(self, x: torch.Tensor) -> torch.Tensor:
        """Warp slopes theta (B, K) of trajectories x (models with `has_timing`)."""
        raise NotImplementedError(f"{self.family} has no warp slopes.")

    def decode_warped(self, z: torch.Tensor, theta: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Trajectories under the warps with slopes theta (models with `has_timing`)."""
        raise NotImplementedError(f"{self.family} has no warp slopes.")

    def auxiliary_optimizer(self) -> tuple[list[nn.Parameter], dict[str, Any]] | None:
        """(params, Adam kwargs) of a second optimiser the trainer steps after the main one
        (FactorVAE's discriminator); None (the default) for one optimiser."""
        return None

    def auxiliary_loss(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The second optimiser's loss terms with "loss" (models with an auxiliary optimiser)."""
        raise NotImplementedError(f"{self.family} has no auxiliary optimiser.")


def grid(n_steps: int, like: torch.Tensor | None = None) -> torch.Tensor:
    """The training grid of `n_steps` equally spaced normalised times (float32 on the CPU, or
    with the dtype and device of `like`)."""
    if like is None:
        return torch.linspace(0.0, 1.0, n_steps)
    return torch.linspace(0.0, 1.0, n_steps, dtype=like.dtype, device=like.device)


def at_times(y: torch.Tensor, t: torch.Tensor | None) -> torch.Tensor:
    """Linearly interpolate grid outputs (B, T, D) to times t (len M, or (B, M)),
    for decoders that produce a fixed grid."""
    if t is None:
        return y
    b, n, _ = y.shape
    t = torch.as_tensor(t, dtype=y.dtype, device=y.device)
    t = t.expand(b, -1) if t.dim() == 1 else t
    src = grid(n, y).expand(b, n)
    return interp(t.clamp(0, 1), src, y)


def grid_at_times(y: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Grid outputs y (B, N, D) (grid linspace(0, 1, N)) at shared times t (M,), linear between
    grid points: `at_times` for one time vector, written with floor / index_select so that it
    also exports to ONNX."""
    n = y.shape[1]
    pos = t.to(y.dtype).clamp(0.0, 1.0) * (n - 1)
    i0 = pos.floor().clamp(0, n - 2).long()
    w = (pos - i0.to(pos.dtype)).reshape(1, -1, 1)
    return y.index_select(1, i0) * (1 - w) + y.index_select(1, i0 + 1) * w

"""PCA baseline on flattened trajectories (scikit-learn), behind `LatentModel`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from sklearn.decomposition import PCA

from demospace.errors import ConfigError
from demospace.models.base import LatentModel, ModelConfig, at_times


@dataclass
class PCAConfig(ModelConfig):
    """Only the number of components (`latent_dim`)."""


class PCAModel(LatentModel):
    """Linear encoder/decoder from scikit-learn's PCA; deterministic (logvar None).

    The components live in torch buffers so the model folder (safetensors) and
    decoding work like every other model's.
    """

    family = "pca"
    config_class = PCAConfig
    config: PCAConfig
    #: buffers (registered in __init__)
    mean: torch.Tensor
    components: torch.Tensor
    trainable = False

    def __init__(self, config: PCAConfig) -> None:
        super().__init__(config)
        flat = config.n_steps * config.n_channels
        self.register_buffer("mean", torch.zeros(flat))
        self.register_buffer("components", torch.zeros(config.latent_dim, flat))

    def fit(self, x: torch.Tensor) -> None:
        flat = x.detach().reshape(x.shape[0], -1).cpu().double().numpy()
        k = self.config.latent_dim
        if k > min(flat.shape):
            raise ConfigError(f"model.latent_dim={k} exceeds what PCA can fit on {flat.shape[0]} "
                              f"trajectories of {flat.shape[1]} values; use at most "
                              f"{min(flat.shape)}.")
        pca = PCA(n_components=k, svd_solver="full").fit(flat)
        self.mean.copy_(torch.from_numpy(pca.mean_.astype(np.float32)))
        self.components.copy_(torch.from_numpy(pca.components_.astype(np.float32)))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        return (x.reshape(x.shape[0], -1) - self.mean) @ self.components.T, None

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        y = (z @ self.components + self.mean).view(z.shape[0], self.config.n_steps, -1)
        return at_times(y, t)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        mse = (x - self.reconstruct(x)).pow(2).sum(-1).mean()
        return {"loss": mse, "mse": mse}

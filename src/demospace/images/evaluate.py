"""Local disentanglement of an image model: encode generated images, score with the metrics."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from demospace.device import module_device
from demospace.errors import DataError
from demospace.metrics.disentanglement import local_metrics
from demospace.models.image_vae import ImageVAE


def representation(model: ImageVAE, generate: Callable[[np.ndarray], np.ndarray],
                   batch: int = 1000) -> Callable[[np.ndarray], np.ndarray]:
    """factors (N, n_factors) -> encoder means (N, latent_dim): generate the images, encode them."""
    def represent(factors: np.ndarray) -> np.ndarray:
        out = []
        model.eval()
        device = module_device(model)
        with torch.no_grad():
            for lo in range(0, len(factors), batch):
                x = torch.from_numpy(generate(factors[lo:lo + batch])).to(device)
                out.append(model.encode(x)[0].cpu().numpy())
        return np.concatenate(out).astype(np.float64)

    return represent


def local_scores(model: ImageVAE, generate: Callable[[np.ndarray], np.ndarray] | None,
                 num_values: Sequence[int] | None, rhos: Sequence[float] = (0.1, 0.2, 0.3, 0.6, 1.0), *,
                 n_points: int = 10_000, n_samples: int = 20, bins: int = 5, seed: int = 0,
                 progress: bool = False) -> list[dict[str, Any]]:
    """`local_metrics` of `model` at every rho (the Fig. 4.5 sweep); one dict per rho."""
    if generate is None or num_values is None:
        raise DataError("local metrics need an image set with ground-truth factors (three_dots or mpi3d).")
    represent = representation(model, generate)
    return [local_metrics(represent, num_values, rho, n_points=n_points, n_samples=n_samples, bins=bins,
                          seed=seed, progress=progress) for rho in rhos]

"""Image data and training for the JL1-VAE experiments (dissertation chapter 4).

`three_dots` (the exact, fast generator), `patches` (natural-image crops), `mpi3d`
(MPI3D-Multi), `sources` (`data.source: images:<name>`), `training` (the model folder
path), `evaluate` (local disentanglement of a model), `commands` (the CLI).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from demospace.models.image_vae import ImageVAE

__all__ = ["load_image_model", "train_image_vae"]


def load_image_model(folder: str | Path) -> ImageVAE:
    """The trained image model of a model folder (see `demospace.images.training.load_image_model`)."""
    from demospace.images.training import load_image_model as load

    return load(folder)


def train_image_vae(model: Mapping[str, Any], train: Mapping[str, Any], data: Mapping[str, Any], out: Path,
                    resume: bool = False) -> Path:
    """See `demospace.images.training.train_image_vae`."""
    from demospace.images.training import train_image_vae as _train

    return _train(model, train, data, out, resume)

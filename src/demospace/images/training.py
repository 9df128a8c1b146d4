"""Training and loading image models from Python (the CLI goes through `demospace train`).

`data.source: images:<name>` runs go through the one training pipeline
(`demospace.training.run.train_run`) with the image adapter (`demospace.images.adapter`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from demospace.device import resolve_device
from demospace.models.image_vae import ImageVAE
from demospace.training.model_folder import read_model
from demospace.training.run import train_run
from demospace.training.run_config import parse_run_config

__all__ = ["load_image_model", "train_image_vae"]


def train_image_vae(model: Mapping[str, Any], train: Mapping[str, Any], data: Mapping[str, Any], out: Path,
                    resume: bool = False) -> Path:
    """Train from the three config sections as mappings, e.g.

        train_image_vae({"family": "image_vae", "jacobian_gamma": 0.1}, {"steps": 1000, "sampling": "independent"},
                        {"source": "images:three_dots", "options": {"n_images": 100000}}, Path("runs/jl1"))

    `model.family` defaults to image_vae; returns the model folder."""
    raw = {"data": dict(data), "model": {"family": "image_vae", **dict(model)}, "train": dict(train),
           "out": str(out)}
    return train_run(parse_run_config(raw, where="train_image_vae"), resume=resume, out=out)


def load_image_model(folder: str | Path, device: str | torch.device = "cpu") -> ImageVAE:
    """The trained image model of a model folder, in eval mode, on `device` (cpu by default;
    auto, cuda, cuda:N, mps: `demospace.device.resolve_device`)."""
    where = resolve_device(device)
    model, _ = read_model(folder, kind="image")
    assert isinstance(model, ImageVAE)
    return model.to(where)

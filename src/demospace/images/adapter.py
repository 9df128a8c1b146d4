"""Image sets in a training run (`data.source: images:<name>`): the image `DataAdapter`.

The folder holds config.json (with "kind": "image"), weights.safetensors, log.jsonl,
checkpoint/ and metrics.json (reconstruction and KL on training / held-out images); no
normaliser, since images are already in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812

from demospace.device import module_device
from demospace.errors import ConfigError
from demospace.images.data import ImageArray
from demospace.images.sources import load_image_set
from demospace.models.base import LatentModel
from demospace.models.image_vae import ImageVAE
from demospace.regularizers import kl_divergence
from demospace.training.adapter import DataAdapter
from demospace.training.run_config import RunConfig

#: images scored per split in metrics.json and per validation callback
N_SCORE = 2048
N_VAL_CALLBACK = 512


@torch.no_grad()
def score_images(model: ImageVAE, images: ImageArray, n: int = N_SCORE, batch: int = 256) -> dict[str, float]:
    """Per-image Bernoulli NLL of the encoder-mean reconstruction, its MSE, and the KL (nats)."""
    model.eval()
    device = module_device(model)
    n = min(n, len(images))
    recon = mse = kl = 0.0
    for lo in range(0, n, batch):
        x = images[torch.arange(lo, min(n, lo + batch))].to(device)
        mu, logvar = model.encode(x)
        logits = model.decode_logits(mu)
        recon += float(F.binary_cross_entropy_with_logits(logits, x, reduction="sum"))
        mse += float((torch.sigmoid(logits) - x).pow(2).sum())
        kl += float(kl_divergence(mu, logvar).sum())
    return {"n": n, "recon": recon / n, "mse_per_pixel": mse / (n * x[0].numel()), "kl_nats": kl / n}


class ImageData(DataAdapter):
    """An image set from `demospace.images.sources`; the last `val_fraction` images are held out."""

    kind = "image"
    what = "image sets"

    def __init__(self, run: RunConfig) -> None:
        super().__init__(run)
        if run.train.timing_noise > 0:
            raise ConfigError("train.timing_noise: the A.9 timing noise is for trajectories; set it to 0 for images.")

    def load(self) -> tuple[ImageArray, ImageArray | None]:
        self.data = load_image_set(self.run.data.source, self.run.data.options)
        self.n_val = round(self.run.data.val_fraction * len(self.data.images))
        self.train, self.val = self.data.images.split(self.n_val)
        return self.train, self.val

    def model_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        out = dict(params)
        data = self.data
        channels, height, width = data.images.shape[1:]
        if height != width:
            raise ConfigError(f"data.source: {data.name} images are {height} x {width}; image models need square "
                              "images.")
        for key, value in (("image_size", height), ("image_channels", channels)):
            if key in out and out[key] != value:
                raise ConfigError(f"model.{key}: {out[key]}, but {data.name} images have {key.split('_')[1]} "
                                  f"{value}; set model.{key}: {value} or remove it.")
            out[key] = value
        return out

    def data_facts(self) -> dict[str, Any]:
        data = self.data
        return {"image_set": data.name, "image_shape": list(data.images.shape[1:]),
                "n_images": len(data.images), "n_train": len(self.train), "n_val": self.n_val,
                "num_values": list(data.num_values) if data.num_values else None,
                "factor_names": list(data.factor_names) if data.factor_names else None}

    def validation(self) -> Callable[[LatentModel], dict[str, float]] | None:
        val = self.val
        if val is None:
            return None

        def evaluate(m: LatentModel) -> dict[str, float]:
            assert isinstance(m, ImageVAE)
            s = score_images(m, val, N_VAL_CALLBACK)
            return {"val_recon": s["recon"], "val_kl_nats": s["kl_nats"]}

        return evaluate

    def metrics(self, folder: Path, model: LatentModel, summary: dict[str, Any]) -> dict[str, Any]:
        assert isinstance(model, ImageVAE)
        splits = {"train": score_images(model, self.train)}
        if self.val is not None:
            splits["val"] = score_images(model, self.val)
        return {"kind": "image", "splits": splits, "training": summary}

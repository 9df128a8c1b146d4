"""What `demospace info` and `demospace sample` do with an image-model folder.

Image models have no normaliser and decode to images, not trajectories, so the trajectory path
(`demospace.trained`) does not apply; these helpers give the same commands an image answer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from demospace.device import module_device
from demospace.errors import DataError
from demospace.training import checkpoint as ckpt


def is_image_folder(folder: str | Path) -> bool:
    """True when `folder`'s config.json names an image-model family (False for trajectory models).

    Raises the usual CheckpointError when the folder or its config.json is missing or unreadable."""
    from demospace.training.model_folder import folder_kind

    return folder_kind(folder) == "image"


def image_info(folder: str | Path) -> dict[str, Any]:
    """Facts of an image-model folder: family, objective, latent size, image shape, data, training, scores."""
    from demospace.images.training import load_image_model

    folder = Path(folder)
    model = load_image_model(folder)
    cfg = ckpt.read_config(folder)
    return {"folder": str(folder), "kind": "image", "family": cfg["family"],
            "objective": getattr(model.config, "objective", None), "latent_dim": model.config.latent_dim,
            "image_shape": list(model.image_shape), "parameters": sum(p.numel() for p in model.parameters()),
            "model": cfg.get("model"), "data": cfg.get("data"), "train": cfg.get("train"),
            "created": cfg.get("created"),
            "metrics": ckpt.read_metrics(folder)}


@torch.no_grad()
def decode_images(folder: str | Path, z: np.ndarray, device: str = "cpu") -> np.ndarray:
    """Mean images (N, C, H, W) in [0, 1] that the model in `folder` decodes (on `device`) from latents
    z (N, latent_dim)."""
    from demospace.images.training import load_image_model

    model = load_image_model(folder, device)
    z = np.asarray(z, dtype=np.float32)
    if z.ndim != 2 or z.shape[1] != model.config.latent_dim:
        raise DataError(f"latents must be (N, {model.config.latent_dim}); got shape {z.shape}.")
    if not np.isfinite(z).all():
        raise DataError("latent contains NaN or inf.")
    return model.decode(torch.from_numpy(z).to(module_device(model))).cpu().numpy()


def image_grid(images: np.ndarray, columns: int = 8, pad: int = 2) -> np.ndarray:
    """Tile images (N, C, H, W) in [0, 1] into one uint8 picture (rows, cols[, 3]) with `pad` white pixels
    between tiles, `columns` per row."""
    n, c, h, w = images.shape
    columns = max(1, min(columns, n))
    rows = -(-n // columns)
    grid = np.ones((c, rows * (h + pad) + pad, columns * (w + pad) + pad), dtype=np.float32)
    for k, img in enumerate(images):
        r, q = divmod(k, columns)
        y, x = pad + r * (h + pad), pad + q * (w + pad)
        grid[:, y:y + h, x:x + w] = img
    out = np.clip(np.round(grid * 255), 0, 255).astype(np.uint8)
    return out[0] if c == 1 else out.transpose(1, 2, 0)


def write_images(images: np.ndarray, z: np.ndarray, out: Path, columns: int = 8) -> Path:
    """Save decoded images as a PNG grid (row-major, in the order of z) or an NPZ of `images` and `z`."""
    suffix = out.suffix.lower()
    if suffix == ".npz":
        np.savez(out, images=images, z=np.asarray(z))
    elif suffix == ".png":
        from PIL import Image

        Image.fromarray(image_grid(images, columns)).save(out)
    else:
        raise DataError(f"--out {out}: an image model writes a .png grid or an .npz of the images.")
    return out

"""Pictures of image models: generator-Jacobian columns (Figs. 4.1, 4.3), latent traversals,
and linear bases of natural patches beside learned Jacobian columns (Fig. 4.1).

Each Jacobian column is how the mean image changes when one latent moves (at an image's
embedding, the encoder mean); drawn on a symmetric grey scale, white = brighter, black =
darker, mid-grey = no change, columns sorted by their L2 norm.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from demospace.models.image_vae import ImageVAE  # noqa: E402
from demospace.regularizers import jacobian_jvp, unit_directions  # noqa: E402
from demospace.viz.figure import save_figure


@torch.no_grad()
def embed(model: ImageVAE, image: np.ndarray) -> np.ndarray:
    """Encoder mean (latent_dim,) of one image (C, H, W)."""
    model.eval()
    return model.encode(torch.as_tensor(image, dtype=torch.float32)[None])[0][0].numpy()


def jacobian_columns(model: ImageVAE, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z (k,), columns (k, C, H, W), L2 norms (k,)): the exact Jacobian (forward-mode AD) of the
    mean image at the embedding z of `image` (C, H, W), one column per latent, in latent order."""
    model.eval()
    z = torch.as_tensor(embed(model, image))[None]
    with torch.no_grad():
        cols = jacobian_jvp(model.decode, z, unit_directions(1, z.shape[1]))[0].numpy()
    norms = np.sqrt((cols.reshape(len(cols), -1) ** 2).sum(axis=1))
    return z[0].numpy(), cols, norms


def _show(ax: plt.Axes, img: np.ndarray, signed: bool = False, scale: float | None = None) -> None:
    img = img.transpose(1, 2, 0) if img.shape[0] == 3 else img[0]
    if signed:
        s = scale or float(np.abs(img).max()) or 1.0
        if img.ndim == 3:  # colour: per-channel change mapped around mid-grey
            ax.imshow(np.clip(0.5 + 0.5 * img / s, 0, 1))
        else:
            ax.imshow(img, cmap="gray", vmin=-s, vmax=s)
    else:
        ax.imshow(np.clip(img, 0, 1), cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=1)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_jacobian_columns(model: ImageVAE, image: np.ndarray, out: str | Path, n_columns: int | None = None,
                          title: str | None = None, shared_scale: bool = True) -> tuple[Path, np.ndarray]:
    """Fig. 4.3: the image, its reconstruction, and the `n_columns` (default all) Jacobian columns
    with the largest L2 norms, largest first. Returns (PNG path, the norms in the order drawn)."""
    z, cols, norms = jacobian_columns(model, image)
    order = np.argsort(-norms)[: n_columns or len(norms)]
    with torch.no_grad():
        recon = model.decode(torch.as_tensor(z)[None])[0].numpy()
    scale = float(np.abs(cols[order]).max()) or 1.0
    n = len(order) + 2
    fig, axes = plt.subplots(1, n, figsize=(1.5 * n, 1.9), squeeze=False)
    _show(axes[0, 0], image)
    axes[0, 0].set_title("image", fontsize=8)
    _show(axes[0, 1], recon)
    axes[0, 1].set_title("decoded", fontsize=8)
    for j, i in enumerate(order):
        _show(axes[0, j + 2], cols[i], signed=True, scale=scale if shared_scale else None)
        axes[0, j + 2].set_title(f"z{i}  |J|={norms[i]:.2g}", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, out, dpi=110), norms[order]


@torch.no_grad()
def plot_traversals(model: ImageVAE, image: np.ndarray, out: str | Path, span: float = 2.0,
                    n_values: int = 7) -> Path:
    """One row per latent: the decoded image as that latent moves over z_i ± span (the others at
    the embedding of `image`)."""
    z = embed(model, image)
    k = len(z)
    fig, axes = plt.subplots(k, n_values, figsize=(1.1 * n_values, 1.1 * k), squeeze=False)
    offsets = np.linspace(-span, span, n_values)
    for i in range(k):
        zz = np.tile(z, (n_values, 1)).astype(np.float32)
        zz[:, i] += offsets
        imgs = model.decode(torch.from_numpy(zz)).numpy()
        for j in range(n_values):
            _show(axes[i, j], imgs[j])
        axes[i, 0].set_ylabel(f"z{i}", fontsize=8)
    for j in range(n_values):
        axes[0, j].set_title(f"{offsets[j]:+.1f}", fontsize=7)
    return save_figure(fig, out, dpi=100)


def linear_bases(patches: np.ndarray, n_pca: int = 20, n_ica: int = 100, n_show: int = 20,
                 seed: int = 0) -> dict[str, np.ndarray]:
    """PCA components (largest variance first) and FastICA mixing columns (an arbitrary `n_show` of
    `n_ica`) of flattened patches (N, 1, h, w), each as (n, 1, h, w): the Fig. 4.1 references."""
    from sklearn.decomposition import PCA, FastICA

    flat = patches.reshape(len(patches), -1).astype(np.float64)
    side = patches.shape[1:]
    pca = PCA(n_components=n_pca, random_state=seed).fit(flat)
    ica = FastICA(n_components=n_ica, random_state=seed, whiten="unit-variance", max_iter=400).fit(flat)
    mixing = ica.mixing_.T[:n_show]
    return {"PCA": pca.components_.reshape(-1, *side), f"ICA ({n_ica})": mixing.reshape(-1, *side)}


def plot_bases(panels: Mapping[str, np.ndarray], out: str | Path, per_row: int = 10) -> Path:
    """Fig. 4.1: one block of images per named basis (n, C, h, w), each image on its own
    symmetric grey scale."""
    rows = sum(int(np.ceil(len(v) / per_row)) for v in panels.values())
    fig, axes = plt.subplots(rows, per_row, figsize=(0.9 * per_row, 1.0 * rows + 0.3), squeeze=False)
    r = 0
    for name, basis in panels.items():
        n_rows = int(np.ceil(len(basis) / per_row))
        for j in range(n_rows * per_row):
            ax = axes[r + j // per_row, j % per_row]
            if j < len(basis):
                _show(ax, basis[j], signed=True)
            else:
                ax.axis("off")
        axes[r, 0].set_ylabel(name, fontsize=8, rotation=0, ha="right", va="center")
        r += n_rows
    return save_figure(fig, out, dpi=100)


def plot_jacobian_rows(models: Mapping[str, ImageVAE], image: np.ndarray, out: str | Path,
                       n_columns: int = 6) -> Path:
    """Fig. 4.3 for several models: one row per model (image, decoded, its `n_columns` Jacobian
    columns of largest L2 norm), each row on its own symmetric grey scale."""
    n = n_columns + 2
    fig, axes = plt.subplots(len(models), n, figsize=(1.4 * n, 1.6 * len(models)), squeeze=False)
    for r, (name, model) in enumerate(models.items()):
        z, cols, norms = jacobian_columns(model, image)
        order = np.argsort(-norms)[:n_columns]
        with torch.no_grad():
            recon = model.decode(torch.as_tensor(z)[None])[0].numpy()
        _show(axes[r, 0], image)
        _show(axes[r, 1], recon)
        scale = float(np.abs(cols[order]).max()) or 1.0
        for j, i in enumerate(order):
            _show(axes[r, j + 2], cols[i], signed=True, scale=scale)
            axes[r, j + 2].set_title(f"z{i} ({norms[i]:.2g})", fontsize=7)
        axes[r, 0].set_ylabel(name, fontsize=8)
    axes[0, 0].set_title("image", fontsize=8)
    axes[0, 1].set_title("decoded", fontsize=8)
    return save_figure(fig, out, dpi=110)

"""Latent sweeps: vary one latent at a time and draw the decoded trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from demospace.data import Trajectories  # noqa: E402
from demospace.trained import TrainedModel  # noqa: E402
from demospace.viz.figure import save_figure


def latent_range(trained: TrainedModel, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-width per latent of the model's default box (`TrainedModel.default_box`):
    the training embeddings' mean and `n_sigma` standard deviations, else 0 and `n_sigma`."""
    box = trained.default_box(n_sigma)[0]
    return box.centre, box.widths / 2


def _xy_channels(channels: list[str]) -> tuple[int, int] | None:
    low = [c.lower() for c in channels]
    if "x" in low and "y" in low:
        return low.index("x"), low.index("y")
    return None


def plot_latent_sweeps(trained: TrainedModel, out: str | Path, n_values: int = 7,
                       n_sigma: float = 2.0, title: str | None = None) -> Path:
    """One row per latent dimension; each row shows the trajectories decoded while
    that latent moves across centre ± n_sigma·std (others at their centre),
    coloured from low (blue) to high (red). 2-D paths when the data has x and y,
    plus every channel against time."""
    centre, half = latent_range(trained, n_sigma)
    channels = trained.channels
    xy = _xy_channels(channels)
    n_cols = len(channels) + (1 if xy else 0)
    fig, axes = plt.subplots(trained.latent_dim, n_cols, squeeze=False,
                             figsize=(2.6 * n_cols, 2.3 * trained.latent_dim))
    times = np.linspace(0, 1, trained.n_steps)
    colours = plt.cm.coolwarm(np.linspace(0, 1, n_values))
    for d in range(trained.latent_dim):
        values = np.linspace(-1, 1, n_values) * half[d] + centre[d]
        z = np.tile(centre, (n_values, 1))
        z[:, d] = values
        paths = trained.decode(z)
        col = 0
        if xy:
            ax = axes[d, 0]
            for k in range(n_values):
                ax.plot(paths[k, :, xy[0]], paths[k, :, xy[1]], color=colours[k], lw=1.4)
                ax.plot(paths[k, 0, xy[0]], paths[k, 0, xy[1]], "o", color=colours[k], ms=3)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(channels[xy[0]])
            ax.set_ylabel(f"z{d + 1}\n{channels[xy[1]]}")
            col = 1
        for c, name in enumerate(channels):
            ax = axes[d, col + c]
            for k in range(n_values):
                ax.plot(times, paths[k, :, c], color=colours[k], lw=1.2)
            if d == 0:
                ax.set_title(name)
            if col + c == 0:
                ax.set_ylabel(f"z{d + 1}")
            if d == trained.latent_dim - 1:
                ax.set_xlabel("normalised time")
    fig.suptitle(title or f"{trained.family}: latent sweeps (±{n_sigma:g}σ of training latents)")
    return save_figure(fig, out, dpi=110)


def plot_reconstructions(trained: TrainedModel, data: Trajectories, out: str | Path, n: int = 6,
                         title: str | None = None) -> Path:
    """Originals (black) against noiseless reconstructions (red) for `n` demonstrations."""
    n = min(n, data.n)
    recon = trained.reconstruct(data.subset(range(n)))
    channels = trained.channels
    xy = _xy_channels(channels)
    fig, axes = plt.subplots(1, n, squeeze=False, figsize=(2.6 * n, 2.6))
    times = np.linspace(0, 1, trained.n_steps)
    for i in range(n):
        ax = axes[0, i]
        orig = data.values[i]
        if xy:
            ax.plot(orig[:, xy[0]], orig[:, xy[1]], "k-", lw=1.5, label="demonstration")
            ax.plot(recon[i, :, xy[0]], recon[i, :, xy[1]], "r--", lw=1.2, label="reconstruction")
            ax.set_aspect("equal", adjustable="datalim")
        else:
            for c in range(len(channels)):
                ax.plot(times, orig[:, c], "k-", lw=1)
                ax.plot(times, recon[i, :, c], "r--", lw=1)
        ax.set_title(data.labels[i] if data.labels else f"#{i}", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title or f"{trained.family}: reconstructions")
    return save_figure(fig, out, dpi=110)

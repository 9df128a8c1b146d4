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

#: the time axis of every trajectory picture (decoders run on t in [0, 1])
TIME_LABEL = "normalised time (0 = start, 1 = end)"


def position_unit(trained: TrainedModel) -> str | None:
    """"m" when the model's positions are known to be metres: physical-unit pose data (positions and
    a quaternion, demospace's pose convention) whose normaliser knows the position scale; else None
    (e.g. LASA's handwriting, whose units are not stated), and no unit is claimed."""
    from demospace.data.channels import quaternion_order
    from demospace.evaluation import mm_per_unit

    data = trained.config.get("data") or {}
    physical = data.get("units", "physical") == "physical"
    pose = quaternion_order(trained.channels) is not None
    return "m" if physical and pose and mm_per_unit(trained.normalizer) is not None else None


def channel_label(trained: TrainedModel, channel: str) -> str:
    """`channel` with its unit where it is known: "x (m)", "rw (unit quaternion)"; bare otherwise."""
    from demospace.data.channels import POSITION, QUATERNION, infer_roles

    role = dict(zip(trained.channels, infer_roles(trained.channels), strict=True)).get(channel)
    unit = position_unit(trained) if role == POSITION else "unit quaternion" if role == QUATERNION else None
    return f"{channel} ({unit})" if unit else channel


def euler_degrees(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in degrees (extrinsic x-y-z, i.e. R = Rz(yaw) Ry(pitch) Rx(roll)) of unit
    quaternions (..., 4) in (w, x, y, z) order, unwrapped along the second-last axis (time)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    angles = np.stack([roll, pitch, yaw], -1)
    return np.degrees(np.unwrap(angles, axis=-2) if angles.ndim >= 2 else angles)


#: the names of the `euler_degrees` panels
EULER_NAMES = ("roll (deg)", "pitch (deg)", "yaw (deg)")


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
    coloured from low (blue) to high (red), with a colour key. 2-D paths when the data has x and y,
    plus every channel against time, and a quaternion also as roll/pitch/yaw angles."""
    from demospace.data.channels import quaternion_order

    centre, half = latent_range(trained, n_sigma)
    channels = trained.channels
    xy = _xy_channels(channels)
    quat = quaternion_order(channels)
    panels = [(name, c) for c, name in enumerate(channels)] + [(name, -1 - k) for k, name in enumerate(
        EULER_NAMES if quat is not None else ())]
    n_cols = len(panels) + (1 if xy else 0)
    fig, axes = plt.subplots(trained.latent_dim, n_cols, squeeze=False,
                             figsize=(2.6 * n_cols, 2.3 * trained.latent_dim))
    times = np.linspace(0, 1, trained.n_steps)
    colours = plt.cm.coolwarm(np.linspace(0, 1, n_values))
    steps = np.linspace(-1, 1, n_values) * n_sigma
    for d in range(trained.latent_dim):
        values = np.linspace(-1, 1, n_values) * half[d] + centre[d]
        z = np.tile(centre, (n_values, 1))
        z[:, d] = values
        paths = trained.decode(z)
        angles = euler_degrees(paths[..., quat]) if quat is not None else None
        col = 0
        if xy:
            ax = axes[d, 0]
            for k in range(n_values):
                ax.plot(paths[k, :, xy[0]], paths[k, :, xy[1]], color=colours[k], lw=1.4)
                ax.plot(paths[k, 0, xy[0]], paths[k, 0, xy[1]], "o", color=colours[k], ms=3)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(channel_label(trained, channels[xy[0]]), fontsize=8)
            ax.set_ylabel(f"z{d + 1}\n{channel_label(trained, channels[xy[1]])}", fontsize=8)
            col = 1
        for c, (name, j) in enumerate(panels):
            ax = axes[d, col + c]
            for k in range(n_values):
                ys = paths[k, :, j] if j >= 0 else angles[k, :, -1 - j]  # type: ignore[index]
                ax.plot(times, ys, color=colours[k], lw=1.2, label=f"{steps[k]:+.2g}σ")
            if d == 0:
                ax.set_title(channel_label(trained, name) if j >= 0 else name, fontsize=9)
            if col + c == 0:
                ax.set_ylabel(f"z{d + 1}")
            if d == trained.latent_dim - 1:
                ax.set_xlabel(TIME_LABEL, fontsize=7)
    axes[0, -1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), title="latent value",
                       title_fontsize=6)
    fig.suptitle(title or f"{trained.family}: latent sweeps (one latent from -{n_sigma:g}σ to +{n_sigma:g}σ of "
                          "the training latents, the others at their centre)")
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
            ax.set_xlabel(channel_label(trained, channels[xy[0]]), fontsize=8)
            ax.set_ylabel(channel_label(trained, channels[xy[1]]), fontsize=8)
        else:
            for c in range(len(channels)):
                ax.plot(times, orig[:, c], "k-", lw=1, label="demonstration" if c == 0 else None)
                ax.plot(times, recon[i, :, c], "r--", lw=1, label="reconstruction" if c == 0 else None)
            ax.set_xlabel(TIME_LABEL, fontsize=7)
        ax.set_title(data.labels[i] if data.labels else f"#{i}", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title or f"{trained.family}: reconstructions")
    return save_figure(fig, out, dpi=110)

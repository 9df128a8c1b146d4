"""Poses per latent direction (the Fig. 2.5 analogue): 3-D plots with orientation glyphs.

For each latent dimension, that latent moves across centre ± n_sigma·std (the others at
their centre) and the decoded pose at the chosen times (default: the start) is drawn as a
point with a glyph: a long stroke along the tool axis (the fork's handle, body -z in the
fork_yarn data, `FORK_AXIS`) and a short tick along a second body axis, so rotations about
the tool axis show.
The decoded paths can be drawn faintly behind. Physical units (metres).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from demospace.data.channels import FORK_AXIS, POSITION, infer_roles, quat_rotate, quaternion_order, role_indices  # noqa: E402
from demospace.errors import DemospaceError  # noqa: E402
from demospace.trained import TrainedModel  # noqa: E402
from demospace.viz.figure import save_figure
from demospace.viz.sweeps import latent_range  # noqa: E402


def _tick_axis(axis: Sequence[float]) -> np.ndarray:
    """A body axis orthogonal to `axis` for the roll tick (the first of x, z, y that is not parallel)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    for cand in ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)):
        c = np.asarray(cand)
        if abs(a @ c) < 0.9:
            return c - (a @ c) * a
    return np.array([1.0, 0.0, 0.0])


def draw_pose(ax: Any, position: np.ndarray, quat: np.ndarray, colour: Any, axis: Sequence[float] = FORK_AXIS,
              length: float = 0.05) -> None:
    """One pose glyph on a 3-D axes: a dot, a stroke of `length` along the tool axis, a tick."""
    p = np.asarray(position, dtype=np.float64)
    a = quat_rotate(quat, np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))
    b = quat_rotate(quat, _tick_axis(axis))
    ax.scatter(*p, color=colour, s=14, depthshade=False)
    ax.plot(*np.stack([p, p + length * a]).T, color=colour, lw=2.2)
    mid = p + 0.6 * length * a
    ax.plot(*np.stack([mid, mid + 0.3 * length * b]).T, color=colour, lw=1.2)


def _equal_aspect(ax: Any, points: np.ndarray) -> None:
    lo, hi = points.min(0), points.max(0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def plot_latent_poses(trained: TrainedModel, out: str | Path, n_values: int = 5, n_sigma: float = 2.0,
                      times: Sequence[float] = (0.0,), axis: Sequence[float] = FORK_AXIS,
                      length: float | None = None, show_paths: bool = True, title: str | None = None) -> Path:
    """One 3-D panel per latent dimension with the poses decoded at normalised `times`
    (default: the start pose, Fig. 2.5) while that latent sweeps centre ± n_sigma·std,
    coloured low (blue) to high (red). `length`: glyph length in metres (default: a fifth of
    the plotted extent)."""
    if n_values < 2 or n_sigma <= 0:
        raise DemospaceError("plot_latent_poses: need n_values >= 2 and n_sigma > 0.")
    channels = trained.channels
    pi, qi = role_indices(infer_roles(channels), POSITION), quaternion_order(channels)
    if len(pi) != 3 or qi is None:
        raise DemospaceError(f"plot_latent_poses: needs x, y, z and a quaternion (rw, rx, ry, rz); the model's "
                             f"channels are {channels}.")
    centre, half = latent_range(trained, n_sigma)
    grid_t = np.linspace(0.0, 1.0, trained.n_steps)
    colours = plt.cm.coolwarm(np.linspace(0, 1, n_values))
    k = trained.latent_dim
    fig = plt.figure(figsize=(4.2 * k, 4.2))
    for d in range(k):
        z = np.tile(centre, (n_values, 1))
        z[:, d] = centre[d] + np.linspace(-1, 1, n_values) * half[d]
        paths = trained.decode(z, grid_t)
        poses = trained.decode(z, np.asarray(times, dtype=np.float64))
        extent = np.concatenate([paths[:, :, pi].reshape(-1, 3), poses[:, :, pi].reshape(-1, 3)])
        glyph = length if length is not None else 0.2 * max(float(np.ptp(extent, axis=0).max()), 1e-3)
        ax = fig.add_subplot(1, k, d + 1, projection="3d")
        for j in range(n_values):
            if show_paths:
                ax.plot(*paths[j][:, pi].T, color=colours[j], lw=0.8, alpha=0.35)
            for s in range(poses.shape[1]):
                draw_pose(ax, poses[j, s, pi], poses[j, s, qi], colours[j], axis, glyph)
        _equal_aspect(ax, np.concatenate([extent - glyph, extent + glyph]))
        ax.set_title(f"z{d + 1}: {z[0, d]:.2f} (blue) to {z[-1, d]:.2f} (red)", fontsize=9)
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.set_zlabel("z (m)", fontsize=8)
        ax.tick_params(labelsize=6)
    what = "start poses" if list(times) == [0.0] else f"poses at t = {', '.join(f'{t:g}' for t in times)}"
    fig.suptitle(title or f"{trained.family}: {what} per latent direction (glyph: tool axis {list(axis)})",
                 fontsize=10)
    return save_figure(fig, out, dpi=110)

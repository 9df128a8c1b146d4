"""Pictures of timing: learned warps and interpolations between two demonstrations (Fig. 3.2)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from demospace.data import Trajectories  # noqa: E402
from demospace.trained import TrainedModel  # noqa: E402
from demospace.viz.figure import save_figure
from demospace.viz.sweeps import TIME_LABEL, _xy_channels, channel_label  # noqa: E402


@torch.no_grad()
def plot_warps(trained: TrainedModel, data: Trajectories, out: str | Path, n: int = 12) -> Path:
    """phi(t) that the temporal encoder assigns to `n` demonstrations (identity = no re-timing)."""
    n = min(n, data.n)
    x = trained.normalize(data.subset(range(n)))
    theta = trained.model.timing(x)
    t = torch.linspace(0, 1, 200)
    from demospace.nn.timewarp import warp

    phi = warp(t, theta).numpy()
    fig, ax = plt.subplots(figsize=(4.2, 4))
    for i in range(n):
        ax.plot(t.numpy(), phi[i], lw=1.2, label=(data.labels[i] if data.labels and i < 6 else None))
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel("time t (normalised, 0 to 1)")
    ax.set_ylabel("canonical time s = φ(t) (normalised)")
    ax.set_title("learned time warps")
    if data.labels:
        ax.legend(fontsize=7)
    return save_figure(fig, out, dpi=110)


@torch.no_grad()
def plot_interpolation(trained: TrainedModel, data: Trajectories, out: str | Path, i: int = 0, j: int = 1) -> Path:
    """Fig. 3.2 analogue: two demonstrations, their plain average (blurred by timing
    differences) and the model's decode of the mean of their spatial latents."""
    a, b = data.values[i], data.values[j]
    mu, _ = trained.encode(data.subset([i, j]))
    mid = trained.decode(mu.mean(axis=0, keepdims=True))[0]
    channels = trained.channels
    xy = _xy_channels(channels)
    fig, ax = plt.subplots(figsize=(4.6, 4))
    if xy:
        for traj, style, label in ((a, "b-", "demonstration A"), (b, "g-", "demonstration B"),
                                   ((a + b) / 2, "k:", "average of A and B"), (mid, "r-", "decode of mean latent")):
            ax.plot(traj[:, xy[0]], traj[:, xy[1]], style, lw=1.5, label=label)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(channel_label(trained, channels[xy[0]]))
        ax.set_ylabel(channel_label(trained, channels[xy[1]]))
    else:
        t = np.linspace(0, 1, a.shape[0])
        ax.plot(t, a[:, 0], "b-", t, b[:, 0], "g-", t, (a[:, 0] + b[:, 0]) / 2, "k:", t, mid[:, 0], "r-")
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel(channel_label(trained, channels[0]))
    ax.legend(fontsize=7)
    ax.set_title("interpolating two demonstrations")
    return save_figure(fig, out, dpi=110)

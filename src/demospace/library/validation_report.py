"""The validation report: JSON, and a PNG of which latent regions fail which limit."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from demospace.io_atomic import atomic_write_json
from demospace.library.validate import ValidationResult

REPORT_JSON, REPORT_PNG = "report.json", "regions.png"
_COLOURS = {"workspace": "#d62728", "speed": "#ff7f0e", "acceleration": "#9467bd", "orientation": "#8c564b",
            "finite": "#000000"}


def _pairs(d: int, most: int = 6) -> list[tuple[int, int]]:
    if d == 1:
        return [(0, 0)]
    pairs = list(itertools.combinations(range(d), 2)) if d <= 4 else [(j, j + 1) for j in range(d - 1)]
    return pairs[:most]


def plot_regions(result: ValidationResult, path: str | Path, title: str = "") -> Path:
    """Which latent regions fail: for each latent pair, the fraction of the round-1 samples
    failing any limit in 2-D bins (other latents marginalised), with the candidate box
    (dashed) and the validated box (green); below, for each latent, the fraction failing
    each limit along that latent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    z, d = result.samples, result.candidate.dim
    fails = {k: v > 1 for k, v in result.ratios.items()}
    any_fail = np.logical_or.reduce(list(fails.values())) if fails else np.zeros(len(z), bool)
    pairs = _pairs(d) if d > 1 else []
    dims = list(range(min(d, 6)))
    cols = max(3, min(6, max(len(pairs), len(dims)))) if d > 1 else 1
    pair_rows = int(np.ceil(len(pairs) / cols)) if pairs else 0
    rows = pair_rows + 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.7 * cols, 3.3 * rows), squeeze=False,
                             gridspec_kw={"wspace": 0.38, "hspace": 0.35})
    for ax in axes.ravel():
        ax.axis("off")
    cand, val = result.candidate, result.validated
    bins = 24
    image = None
    for k, (i, j) in enumerate(pairs):
        ax = axes[k // cols][k % cols]
        ax.axis("on")
        ex = [cand.lower[i], cand.upper[i], cand.lower[j], cand.upper[j]]
        rng_ = [[ex[0], ex[1] + 1e-12], [ex[2], ex[3] + 1e-12]]
        tot, xe, ye = np.histogram2d(z[:, i], z[:, j], bins=bins, range=rng_)
        bad, _, _ = np.histogram2d(z[any_fail, i], z[any_fail, j], bins=[xe, ye])
        frac = np.where(tot > 0, bad / np.maximum(tot, 1), np.nan)
        image = ax.imshow(frac.T, origin="lower", extent=ex, aspect="auto", cmap="Reds", vmin=0, vmax=1)
        for box, ls, ec, lw in ((cand, "--", "k", 1.0), (val, "-", "#2ca02c", 2.2)):
            ax.add_patch(Rectangle((box.lower[i], box.lower[j]), box.upper[i] - box.lower[i],
                                   box.upper[j] - box.lower[j], fill=False, ls=ls, ec=ec, lw=lw))
        ax.set_xlabel(f"z{i + 1}")
        ax.set_ylabel(f"z{j + 1}")
    if image is not None:
        fig.colorbar(image, ax=axes[:pair_rows].ravel().tolist(), shrink=0.8, label="fraction failing (any limit)")
    for k, j in enumerate(dims):
        ax = axes[pair_rows][k]
        ax.axis("on")
        edges = np.linspace(cand.lower[j], cand.upper[j] + 1e-12, 25)
        centres = (edges[1:] + edges[:-1]) / 2
        idx = np.clip(np.digitize(z[:, j], edges) - 1, 0, len(centres) - 1)
        count = np.bincount(idx, minlength=len(centres))
        for name, m in {**fails, "any": any_fail}.items():
            rate = np.bincount(idx, weights=m.astype(float), minlength=len(centres)) / np.maximum(count, 1)
            ax.plot(centres, rate, color=_COLOURS.get(name, "k"), lw=2.0 if name == "any" else 1.3,
                    ls="-" if name != "any" else ":", label=f"{name} ({100 * m.mean():.1f} %)")
        ax.axvspan(val.lower[j], val.upper[j], color="#2ca02c", alpha=0.12)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel(f"z{j + 1}")
        if k == 0:
            ax.set_ylabel("fraction failing")
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(title or (f"latent regions failing the safety limits ({len(z)} samples in the candidate box; "
                           f"validated box keeps {100 * val.volume_fraction(cand):.1f} % of its volume)"), fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=85, bbox_inches="tight")
    plt.close(fig)
    return path


def write_report(result: ValidationResult, folder: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write report.json and regions.png into `folder`; returns the JSON path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plot_regions(result, folder / REPORT_PNG)
    path = folder / REPORT_JSON
    atomic_write_json(path, {**result.to_dict(), **(extra or {}), "picture": REPORT_PNG})
    return path

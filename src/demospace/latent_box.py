"""`LatentBox`: an axis-aligned box of latents, and a model's default box.

One class for every consumer: the library's validated safe region, the latent search's
domain, the explorer's slider ranges and the sweep plots. The default box is mean +- k
standard deviations of the training embeddings (the ``latent`` block of a model folder's
``metrics.json``), else +- k around 0 (the prior).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demospace.errors import DemospaceError

#: the smallest standard deviation a default box uses (a latent the data never moves)
MIN_STD = 1e-6


class LatentBoxError(DemospaceError, ValueError):
    """A latent box is malformed (lengths differ, bounds not finite or crossed)."""


@dataclass(frozen=True)
class LatentBox:
    """Per-dimension bounds ``lower[j] <= z[j] <= upper[j]`` (lower == upper fixes a latent)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float).reshape(-1)
        hi = np.asarray(self.upper, dtype=float).reshape(-1)
        if lo.shape != hi.shape or lo.size == 0:
            raise LatentBoxError(f"latent box: lower and upper need the same positive length; got "
                                 f"{lo.size} and {hi.size}.")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
            raise LatentBoxError(f"latent box: bounds must be finite with lower <= upper; got lower "
                                 f"{lo.tolist()}, upper {hi.tolist()}.")
        object.__setattr__(self, "lower", tuple(float(v) for v in lo))
        object.__setattr__(self, "upper", tuple(float(v) for v in hi))

    @classmethod
    def around(cls, centre: Sequence[float] | np.ndarray, half: Sequence[float] | np.ndarray | float) -> LatentBox:
        """centre +- half (one half-width, or one per dimension)."""
        c = np.asarray(centre, dtype=float)
        h = np.broadcast_to(np.asarray(half, dtype=float), c.shape)
        return cls(tuple(c - h), tuple(c + h))

    @classmethod
    def parse(cls, text: str, dim: int, flag: str = "--box") -> LatentBox:
        """"LO,HI" (every dimension) or 2*dim numbers "lo1,hi1,lo2,hi2,..."."""
        try:
            vals = [float(v) for v in text.replace(" ", "").split(",") if v]
        except ValueError:
            raise LatentBoxError(f"{flag} {text!r}: give LO,HI or {2 * dim} comma-separated numbers.") from None
        if len(vals) == 2:
            return cls((vals[0],) * dim, (vals[1],) * dim)
        if len(vals) == 2 * dim:
            return cls(tuple(vals[0::2]), tuple(vals[1::2]))
        raise LatentBoxError(f"{flag} {text!r}: give LO,HI or {2 * dim} numbers (lo1,hi1,...) for {dim} latents.")

    @property
    def dim(self) -> int:
        return len(self.lower)

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.lower)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.upper)

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def widths(self) -> np.ndarray:
        return self.hi - self.lo

    def volume_fraction(self, other: LatentBox) -> float:
        """Volume of this box relative to `other` (1.0 for the same box)."""
        w = other.widths
        return float(np.prod(np.where(w > 0, self.widths / np.where(w > 0, w, 1), 1.0)))

    def contains(self, z: Any) -> np.ndarray:
        """Boolean (N,) for latents (N, d) (or a bool array of one for (d,)); NaN is outside."""
        arr = np.atleast_2d(np.asarray(z, dtype=float))
        return np.asarray(((arr >= self.lo) & (arr <= self.hi)).all(axis=1))  # (N,): arr is 2-D

    def violations(self, z: Sequence[float] | np.ndarray) -> list[str]:
        """Human-readable reasons why one latent lies outside (empty when inside)."""
        out = []
        for j, v in enumerate(np.asarray(z, dtype=float).reshape(-1)):
            if v < self.lower[j]:
                out.append(f"z{j + 1}={v:.4g} < {self.lower[j]:.4g}")
            elif v > self.upper[j]:
                out.append(f"z{j + 1}={v:.4g} > {self.upper[j]:.4g}")
            elif not np.isfinite(v):
                out.append(f"z{j + 1}={v} is not a number")
        return out

    def describe(self) -> str:
        return ", ".join(f"z{j + 1} in [{a:.4g}, {b:.4g}]" for j, (a, b) in enumerate(
            zip(self.lower, self.upper, strict=True)))

    def to_dict(self) -> dict[str, list[float]]:
        return {"lower": list(self.lower), "upper": list(self.upper)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "latent box") -> LatentBox:
        try:
            return cls(tuple(d["lower"]), tuple(d["upper"]))
        except (KeyError, TypeError) as exc:
            raise LatentBoxError(f"{where}: expected {{lower: [...], upper: [...]}} ({exc}).") from None


def read_latent_stats(folder: str | Path | None) -> dict[str, list[float]] | None:
    """The ``latent`` block (mean, std, min, max) of a model folder's metrics.json, if any
    (read and checked by `demospace.training.checkpoint.read_metrics`)."""
    from demospace.training.checkpoint import read_metrics

    metrics = None if folder is None else read_metrics(Path(folder))
    stats = (metrics or {}).get("latent")
    return stats if isinstance(stats, dict) and "mean" in stats and "std" in stats else None


def default_box(folder: str | Path | None, latent_dim: int, sigma: float = 3.0) -> tuple[LatentBox, str]:
    """Mean +- `sigma` std of the training embeddings (metrics.json of `folder`), else +- sigma
    around 0 (the prior). Standard deviations below `MIN_STD` (or not finite) count as `MIN_STD`.
    Returns the box and a note saying where it came from."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise LatentBoxError(f"sigma={sigma}: must be a positive number of standard deviations.")
    if latent_dim < 1:
        raise LatentBoxError(f"latent_dim={latent_dim}: a latent box needs at least one dimension.")
    stats = read_latent_stats(folder)
    if stats is not None and len(stats["mean"]) == latent_dim:
        mean, std = np.asarray(stats["mean"], float), np.asarray(stats["std"], float)
        std = np.where(np.isfinite(std) & (std > MIN_STD), std, MIN_STD)
        return LatentBox.around(mean, sigma * std), f"mean +- {sigma:g} std of the training embeddings"
    return LatentBox.around(np.zeros(latent_dim), sigma), (
        f"+- {sigma:g} around 0 (the prior; metrics.json has no latent statistics)")

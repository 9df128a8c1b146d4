"""`LatentBox`: an axis-aligned box of latents (the validated safe region of a model).

The default candidate box is mean +- 3 standard deviations of the training
embeddings, read from the model folder's ``metrics.json``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demospace.library.errors import LibraryError, SafetyError


@dataclass(frozen=True)
class LatentBox:
    """Per-dimension bounds ``lower[j] <= z[j] <= upper[j]``."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, dtype=float), np.asarray(self.upper, dtype=float)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
            raise LibraryError(f"latent box: lower and upper need the same positive length; got "
                               f"{lo.shape} and {hi.shape}.")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
            raise LibraryError(f"latent box: bounds must be finite with lower <= upper; got lower "
                               f"{lo.tolist()}, upper {hi.tolist()}.")
        object.__setattr__(self, "lower", tuple(float(v) for v in lo))
        object.__setattr__(self, "upper", tuple(float(v) for v in hi))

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
        """Boolean (N,) for latents (N, d) (or a bool array of one for (d,))."""
        arr = np.atleast_2d(np.asarray(z, dtype=float))
        return ((arr >= self.lo) & (arr <= self.hi)).all(axis=1)

    def violations(self, z: Sequence[float]) -> list[str]:
        """Human-readable reasons why one latent lies outside (empty when inside)."""
        out = []
        for j, v in enumerate(np.asarray(z, dtype=float).reshape(-1)):
            if v < self.lower[j]:
                out.append(f"z{j + 1}={v:.4g} < {self.lower[j]:.4g}")
            elif v > self.upper[j]:
                out.append(f"z{j + 1}={v:.4g} > {self.upper[j]:.4g}")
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
            raise LibraryError(f"{where}: expected {{lower: [...], upper: [...]}} ({exc}).") from None


def check_latent_values(z: Any, dim: int, where: str = "latent") -> np.ndarray:
    """z as a float (N, dim) array; wrong shape or non-finite values are a `SafetyError`."""
    try:
        arr = np.asarray(z, dtype=float)
    except (TypeError, ValueError):
        raise SafetyError(f"{where}: expected {dim} numbers, got {z!r}.") from None
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise SafetyError(f"{where}: this model has {dim} latent dimensions; got shape "
                          f"{tuple(np.shape(z))}.")
    if not np.isfinite(arr).all():
        raise SafetyError(f"{where}: contains NaN or inf.")
    return arr


def latent_stats(folder: str | Path) -> dict[str, list[float]] | None:
    """The ``latent`` block (mean, std, min, max) of a model folder's metrics.json, if any."""
    path = Path(folder) / "metrics.json"
    if not path.exists():
        return None
    try:
        stats = json.loads(path.read_text()).get("latent")
    except (json.JSONDecodeError, AttributeError):
        raise LibraryError(f"{path}: not valid JSON; re-create it with `demospace train`.") from None
    return stats if isinstance(stats, dict) and "mean" in stats and "std" in stats else None


def default_box(folder: str | Path, latent_dim: int, sigma: float = 3.0) -> tuple[LatentBox, str]:
    """Mean +- `sigma` std of the training embeddings (metrics.json), else +- sigma
    around 0 (the prior). Returns the box and a note saying where it came from."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise LibraryError(f"sigma={sigma}: must be a positive number of standard deviations.")
    stats = latent_stats(folder)
    if stats is not None and len(stats["mean"]) == latent_dim:
        mean, std = np.asarray(stats["mean"], float), np.asarray(stats["std"], float)
        std = np.where(np.isfinite(std) & (std > 1e-6), std, 1e-6)
        return LatentBox(tuple(mean - sigma * std), tuple(mean + sigma * std)), (
            f"mean +- {sigma:g} std of the training embeddings")
    return LatentBox((-sigma,) * latent_dim, (sigma,) * latent_dim), (
        f"+- {sigma:g} around 0 (the prior; metrics.json has no latent statistics)")

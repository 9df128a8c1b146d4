"""The library's check of latent values; the box itself is `demospace.latent_box.LatentBox`."""

from __future__ import annotations

from typing import Any

import numpy as np

from demospace.latent_box import LatentBox, default_box, latent_stats
from demospace.library.errors import SafetyError

__all__ = ["LatentBox", "check_latent_values", "default_box", "latent_stats"]  # the box names: interim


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

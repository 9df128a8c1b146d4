"""Aligned root mean squared error (A-RMSE), the distortion measure of the
dissertation (section 3.5.3, and the loss weighting of TimewarpVAE-DTW in A.10).

Why aligned: the models separate timing from spatial variation, so a
reconstruction that follows the right path at a different pace should not be
penalised as if it were spatially wrong. Each reconstruction is first aligned
to its original by DTW (see :mod:`demospace.metrics.dtw`), then

* for every ORIGINAL timestep ``t``, ``e[n, t]`` is the mean, over all
  reconstructed points paired with ``t`` on the DTW path, of the squared
  Euclidean distance (summed over channels) to the original point;
* ``A-RMSE = sqrt( sum_{n, t} e[n, t] / (N * T) )``.

This is the definition measured on the dissertation's reference code. Every
original timestep lies on the path at least once, so ``e`` is well defined;
reconstructed points may pair with several original timesteps, and all of
them are used (none can be "skipped" at no cost, unlike plain DTW distance).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from demospace.metrics.dtw import _aligned_sq_errors, _as_batch_pair, _is_symmetric2, parallel_kernel

__all__ = ["aligned_rmse", "aligned_sq_errors"]


def aligned_sq_errors(
    original: Any, reconstruction: Any, step_pattern: str = "symmetric1"
) -> np.ndarray:
    """Per-original-timestep aligned squared errors ``e`` of shape (N, T).

    ``original`` is (N, T, D), ``reconstruction`` is (N, T', D) (T' may differ
    from T); numpy arrays or torch tensors (detached, copied to float64).
    ``e[n, t]`` is the mean squared Euclidean distance from ``original[n, t]``
    to the reconstructed points DTW pairs with it. Computed in parallel over
    trajectories. Reused by DTW-based losses, hence exposed.
    """
    where = "aligned_sq_errors"
    sym2 = _is_symmetric2(step_pattern, where)
    x, y = _as_batch_pair(original, reconstruction, where, ("original", "reconstruction"))
    with parallel_kernel():
        return _aligned_sq_errors(x, y, sym2)


def aligned_rmse(original: Any, reconstruction: Any, step_pattern: str = "symmetric1") -> float:
    """A-RMSE of reconstructions (N, T', D) against their originals (N, T, D):
    ``sqrt(mean over trajectories and original timesteps of aligned_sq_errors)``.

    The dissertation's distortion measure (section 3.5.3), in the units of the
    data it is given (normalised units if given normalised trajectories).
    """
    where = "aligned_rmse"
    sym2 = _is_symmetric2(step_pattern, where)
    x, y = _as_batch_pair(original, reconstruction, where, ("original", "reconstruction"))
    with parallel_kernel():
        return float(np.sqrt(np.mean(_aligned_sq_errors(x, y, sym2))))

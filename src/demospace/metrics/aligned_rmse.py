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
from numba import njit, prange

from demospace.metrics.dtw import _DIAG, _LEFT, _as_batch_pair, _forward, _is_symmetric2, _prepare

__all__ = ["aligned_rmse", "aligned_sq_errors"]


@njit(cache=True, nogil=True)
def _path_mean_sq(a: np.ndarray, b: np.ndarray, steps: np.ndarray, out: np.ndarray) -> None:
    """Walk the DTW path back from (n-1, m-1) and write, for each original
    timestep i, the mean squared distance to its paired points into out[i]."""
    n = a.shape[0]
    dim = a.shape[1]
    sums = np.zeros(n)
    counts = np.zeros(n)
    i = n - 1
    j = b.shape[0] - 1
    while True:
        c = 0.0
        for d in range(dim):
            diff = a[i, d] - b[j, d]
            c += diff * diff
        sums[i] += c
        counts[i] += 1.0
        if i == 0 and j == 0:
            break
        s = steps[i + j, i]
        if s == _DIAG:
            i -= 1
            j -= 1
        elif s == _LEFT:
            j -= 1
        else:
            i -= 1
    for t in range(n):
        out[t] = sums[t] / counts[t]


@njit(cache=True, parallel=True)
def _aligned_sq_errors(x: np.ndarray, y: np.ndarray, sym2: bool) -> np.ndarray:
    N, n, _ = x.shape
    out = np.empty((N, n))
    for k in prange(N):
        aT, brT, steps = _prepare(x[k], y[k])
        _forward(aT, brT, sym2, steps)
        _path_mean_sq(x[k], y[k], steps, out[k])
    return out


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
    return float(np.sqrt(np.mean(_aligned_sq_errors(x, y, sym2))))

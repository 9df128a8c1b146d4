"""Dynamic time warping (DTW), compiled with numba.

Why our own: the aligned RMSE of the dissertation (section 3.5.3) runs DTW once
per trajectory, for every evaluation and in the TimewarpVAE-DTW training loss (A.10);
a Python loop over a general DTW package is too slow for that, and the
reference package (dtw-python) is GPL. This module depends on numpy and numba
only.

Definitions (``a`` has ``n`` points, ``b`` has ``m`` points, both ``(., D)``):

* local cost ``c[i, j] = ||a[i] - b[j]||^2`` (squared Euclidean distance);
* ``"symmetric1"`` (default): ``D[i, j] = c[i, j] + min(D[i-1, j-1], D[i, j-1], D[i-1, j])``;
* ``"symmetric2"``: ``D[i, j] = min(D[i-1, j-1] + 2 c, D[i, j-1] + c, D[i-1, j] + c)``;
* both start from ``D[0, 0] = c[0, 0]`` (weight 1, as in dtw-python) and the
  DTW cost is ``D[n-1, m-1]`` (not normalised).

Tie-breaking (fixed, and the same as dtw-python's): among equal candidates the
diagonal step ``(i-1, j-1)`` wins, then the step in ``b`` only ``(i, j-1)``,
then the step in ``a`` only ``(i-1, j)``. The path is backtracked from
``(n-1, m-1)`` to ``(0, 0)`` following the step chosen at each cell. Because
the order is the same as dtw-python's, the paths agree with it even on ties as
long as both compute the same local costs to the last bit.

All numba kernels of :mod:`demospace.metrics` live in this one file on
purpose: numba's on-disk cache (``cache=True``) is invalidated by the source
file of the cached function only, so a kernel in another file that calls
these would keep running a stale copy of them after an edit.

Threading: numba's default OpenMP layer shares the OpenMP runtime with torch.
After one parallel DTW call in a training process (validation every N steps),
its spinning worker threads made each later torch step 10-30x slower whenever
another process shared the cores (measured: 22 ms -> 650 ms per beta-VAE step
with two runs on two cores). The ``workqueue`` layer has no such interaction,
so it is chosen here unless ``NUMBA_THREADING_LAYER`` says otherwise (a process-wide
setting: numba code of the user's own runs on it too). The workqueue layer aborts the
process when two threads enter a parallel kernel at once, so every parallel kernel here
runs under one lock (`parallel_kernel`): threads calling DTW take turns.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit, prange, uint64

from demospace.errors import ConfigError, DataError

if not os.environ.get("NUMBA_THREADING_LAYER"):
    numba.config.THREADING_LAYER = "workqueue"  # type: ignore[attr-defined]  # numba sets config names at run time

_parallel_lock = threading.Lock()


@contextmanager
def parallel_kernel() -> Iterator[None]:
    """Hold while calling a ``parallel=True`` kernel: one thread of the process at a time (the module's
    docstring says why)."""
    with _parallel_lock:
        yield

__all__ = [
    "STEP_PATTERNS",
    "DTWBatch",
    "dtw_batch",
    "dtw_cost_matrix",
    "dtw_path",
]

STEP_PATTERNS: tuple[str, ...] = ("symmetric1", "symmetric2")

# Step codes stored per cell during the forward pass.
_DIAG = 0  # came from (i-1, j-1)
_LEFT = 1  # came from (i, j-1): b advances, a stays
_UP = 2  # came from (i-1, j): a advances, b stays


# ----------------------------------------------------------------------------
# input handling (shared with aligned_rmse)
# ----------------------------------------------------------------------------


def _fail(where: str, problem: str, fix: str) -> DataError:
    return DataError(f"{where}: {problem}. {fix}")


def _is_symmetric2(step_pattern: str, where: str) -> bool:
    """Validate ``step_pattern`` and say whether it is symmetric2."""
    if step_pattern not in STEP_PATTERNS:
        raise ConfigError(
            f"{where}: unknown step_pattern {step_pattern!r}. "
            f"Use one of {', '.join(repr(s) for s in STEP_PATTERNS)}."
        )
    return step_pattern == "symmetric2"


def _to_float64(x: Any, name: str, where: str) -> np.ndarray:
    """Return ``x`` (numpy array, torch tensor, nested list, or an object with a
    ``.values`` array such as ``Trajectories``) as a C-contiguous float64 array."""
    torch = sys.modules.get("torch")  # a tensor can only exist if torch is imported
    if torch is not None and isinstance(x, torch.Tensor):
        x = x.detach().to(device="cpu", dtype=torch.float64).numpy()
    elif not isinstance(x, np.ndarray) and isinstance(getattr(x, "values", None), np.ndarray):
        x = x.values
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise _fail(
            where,
            f"`{name}` must hold real numbers, got dtype {arr.dtype}",
            "Pass a float array or tensor.",
        )
    return np.ascontiguousarray(arr, dtype=np.float64)


def _check_finite(arr: np.ndarray, name: str, where: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(k) for k in np.argwhere(bad)[0])
        raise _fail(
            where,
            f"`{name}` contains NaN or inf (first at index {list(idx)}: {arr[idx]})",
            "Remove or interpolate the non-finite values first.",
        )


def _as_sequence(x: Any, name: str, where: str) -> np.ndarray:
    """One trajectory as (T, D) float64; a 1-D input is one channel."""
    arr = _to_float64(x, name, where)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise _fail(
            where,
            f"`{name}` must be a (T, D) trajectory, got shape {arr.shape}",
            "Pass one trajectory; use dtw_batch for (N, T, D) arrays.",
        )
    if arr.shape[0] == 0:
        raise _fail(where, f"`{name}` has no timesteps", "Pass at least one timestep.")
    _check_finite(arr, name, where)
    return arr


def _as_batch_pair(
    a: Any, b: Any, where: str, names: tuple[str, str]
) -> tuple[np.ndarray, np.ndarray]:
    """Two (N, T, D) / (N, T', D) float64 batches with matching N and D."""
    na, nb = names
    x = _to_float64(a, na, where)
    y = _to_float64(b, nb, where)
    for arr, name in ((x, na), (y, nb)):
        if arr.ndim != 3:
            hint = f" (for one trajectory pass `{name}[None]`)" if arr.ndim == 2 else ""
            raise _fail(
                where,
                f"`{name}` must be (N, T, D), got shape {arr.shape}",
                f"Pass a batch of trajectories{hint}.",
            )
        if arr.shape[1] == 0 or arr.shape[2] == 0:
            raise _fail(
                where,
                f"`{name}` has shape {arr.shape}, with no timesteps or no channels",
                "Pass trajectories with at least one timestep and one channel.",
            )
    if x.shape[0] == 0:
        raise _fail(where, f"`{na}` holds no trajectories", "Pass at least one trajectory.")
    if x.shape[0] != y.shape[0]:
        raise _fail(
            where,
            f"`{na}` has {x.shape[0]} trajectories but `{nb}` has {y.shape[0]}",
            "Pair every trajectory with exactly one other (same N).",
        )
    if x.shape[2] != y.shape[2]:
        raise _fail(
            where,
            f"`{na}` has {x.shape[2]} channels but `{nb}` has {y.shape[2]}",
            "Both must record the same channels in the same order (same D).",
        )
    _check_finite(x, na, where)
    _check_finite(y, nb, where)
    return x, y


# ----------------------------------------------------------------------------
# compiled kernels
# ----------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _forward(aT: np.ndarray, brT: np.ndarray, sym2: bool, steps: np.ndarray) -> float:
    """Fill the step codes and return the DTW cost D[n-1, m-1].

    ``aT`` is ``a`` transposed (D, n); ``brT`` is ``b`` reversed in time and
    transposed (D, m), so that along an anti-diagonal ``i + j = d`` both are
    read contiguously. The cells of one anti-diagonal do not depend on each
    other, so the inner loops have no loop-carried dependency and vectorise,
    unlike the row-by-row recursion. ``steps`` is (n + m - 1, n) int8 and
    receives the step code of cell (i, j) at ``steps[i + j, i]``.

    Indices are unsigned so that numba emits no negative-index wraparound
    checks, which would stop LLVM from vectorising the loops.
    """
    dim, n = aT.shape
    m = brT.shape[1]
    w = 2.0 if sym2 else 1.0
    one = uint64(1)
    # D on the anti-diagonals d (row d % 3), d-1 and d-2, indexed by i + 1.
    # Slot 0 stays +inf (the cell above row 0) and slot hi + 2 is reset to +inf
    # after each diagonal (the cell left of column 0), so out-of-grid
    # neighbours never win.
    buf = np.full((3, n + 2), np.inf)
    c = np.empty(n)
    for d in range(n + m - 1):
        lo = uint64(max(0, d - m + 1))
        count = uint64(min(n - 1, d) + 1) - lo  # cells i = lo .. lo + count - 1
        boff = uint64(m - 1 - d) + lo  # b[d - i] == brT[:, boff + (i - lo)]
        r0 = uint64(d % 3)
        r1 = uint64((d + 2) % 3)
        r2 = uint64((d + 1) % 3)
        # local costs, channel by channel (the same summation order as a plain loop)
        for t in range(count):
            c[t] = 0.0
        for k in range(uint64(dim)):  # type: ignore[call-overload]  # jitted: uint64(x) is an int, not a Signature
            for t in range(count):
                diff = aT[k, lo + t] - brT[k, boff + t]
                c[t] += diff * diff
        if d == 0:
            buf[r0, one] = c[0]
            steps[0, 0] = _DIAG
        else:
            du = uint64(d)
            for t in range(count):
                ct = c[t]
                i = lo + t
                best = buf[r2, i] + w * ct  # from (i-1, j-1)
                s = _DIAG
                left = buf[r1, i + one] + ct  # from (i, j-1)
                if left < best:
                    best = left
                    s = _LEFT
                up = buf[r1, i] + ct  # from (i-1, j)
                if up < best:
                    best = up
                    s = _UP
                buf[r0, i + one] = best
                steps[du, i] = s
        buf[r0, lo + count + one] = np.inf
    return buf[(n + m - 2) % 3, n]


@njit(cache=True, nogil=True, inline="always")
def _step_back(step: int, i: int, j: int) -> tuple[int, int]:
    """The cell before (i, j) on the optimal path, given the step that reached (i, j)."""
    if step == _DIAG:
        return i - 1, j - 1
    if step == _LEFT:
        return i, j - 1
    return i - 1, j


@njit(cache=True, nogil=True)
def _backtrack(steps: np.ndarray, n: int, m: int, ia: np.ndarray, ib: np.ndarray) -> int:
    """Write the path, from (0, 0) to (n-1, m-1), into ia/ib; return its length."""
    i = n - 1
    j = m - 1
    k = 0
    ia[k] = i
    ib[k] = j
    while i > 0 or j > 0:
        i, j = _step_back(steps[i + j, i], i, j)
        k += 1
        ia[k] = i
        ib[k] = j
    length = k + 1
    for p in range(length // 2):  # reverse in place
        q = length - 1 - p
        ia[p], ia[q] = ia[q], ia[p]
        ib[p], ib[q] = ib[q], ib[p]
    return length


@njit(cache=True, nogil=True)
def _prepare(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Transposed ``a``, reversed-transposed ``b`` and an empty step matrix."""
    n = a.shape[0]
    m = b.shape[0]
    aT = np.ascontiguousarray(a.T)
    brT = np.ascontiguousarray(b[::-1].T)
    steps = np.empty((n + m - 1, n), dtype=np.int8)
    return aT, brT, steps


@njit(cache=True, nogil=True)
def _dtw_one(a: np.ndarray, b: np.ndarray, sym2: bool) -> tuple[np.ndarray, np.ndarray, float]:
    n = a.shape[0]
    m = b.shape[0]
    aT, brT, steps = _prepare(a, b)
    cost = _forward(aT, brT, sym2, steps)
    ia = np.empty(n + m - 1, dtype=np.int64)
    ib = np.empty(n + m - 1, dtype=np.int64)
    length = _backtrack(steps, n, m, ia, ib)
    return ia[:length].copy(), ib[:length].copy(), cost


@njit(cache=True, nogil=True)
def _dtw_matrix(a: np.ndarray, b: np.ndarray, sym2: bool) -> np.ndarray:
    """Plain row-by-row recursion keeping all of D (same arithmetic as _forward)."""
    n = a.shape[0]
    m = b.shape[0]
    dim = a.shape[1]
    w = 2.0 if sym2 else 1.0
    full = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            c = 0.0
            for k in range(dim):
                diff = a[i, k] - b[j, k]
                c += diff * diff
            if i == 0 and j == 0:
                full[i, j] = c
                continue
            best = np.inf
            if i > 0 and j > 0:
                best = full[i - 1, j - 1] + w * c
            if j > 0 and full[i, j - 1] + c < best:
                best = full[i, j - 1] + c
            if i > 0 and full[i - 1, j] + c < best:
                best = full[i - 1, j] + c
            full[i, j] = best
    return full


@njit(cache=True, parallel=True)
def _dtw_many(
    a: np.ndarray, b: np.ndarray, sym2: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    N, n, _ = a.shape
    m = b.shape[1]
    ia = np.full((N, n + m - 1), -1, dtype=np.int64)
    ib = np.full((N, n + m - 1), -1, dtype=np.int64)
    lengths = np.empty(N, dtype=np.int64)
    costs = np.empty(N)
    for k in prange(N):
        aT, brT, steps = _prepare(a[k], b[k])
        costs[k] = _forward(aT, brT, sym2, steps)
        lengths[k] = _backtrack(steps, n, m, ia[k], ib[k])
    return ia, ib, lengths, costs


@njit(cache=True, nogil=True)
def _path_mean_sq(a: np.ndarray, b: np.ndarray, steps: np.ndarray, out: np.ndarray) -> None:
    """Walk the DTW path back from (n-1, m-1) and write, for each original
    timestep i, the mean squared distance to its paired points into out[i]
    (the per-timestep term of the aligned RMSE, see aligned_rmse.py)."""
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
        i, j = _step_back(steps[i + j, i], i, j)
    for t in range(n):
        out[t] = sums[t] / counts[t]


@njit(cache=True, parallel=True)
def _aligned_sq_errors(x: np.ndarray, y: np.ndarray, sym2: bool) -> np.ndarray:
    N, n, _ = x.shape
    out = np.empty((N, n))
    for k in prange(N):  # one trajectory per iteration
        aT, brT, steps = _prepare(x[k], y[k])
        _forward(aT, brT, sym2, steps)
        _path_mean_sq(x[k], y[k], steps, out[k])
    return out


# ----------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------


class DTWBatch(NamedTuple):
    """Paths of a batch of DTW alignments, padded to the longest possible path.

    ``path_a[k, :lengths[k]]`` and ``path_b[k, :lengths[k]]`` are the paired
    indices of pair ``k``; entries past ``lengths[k]`` are ``-1``.
    """

    path_a: np.ndarray  # (N, T + T' - 1) int64
    path_b: np.ndarray  # (N, T + T' - 1) int64
    lengths: np.ndarray  # (N,) int64
    costs: np.ndarray  # (N,) float64, unnormalised DTW cost D[T-1, T'-1]

    def path(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The unpadded path ``(path_a, path_b)`` of pair ``k``."""
        n = int(self.lengths[k])
        return self.path_a[k, :n], self.path_b[k, :n]


def dtw_path(
    a: Any, b: Any, step_pattern: str = "symmetric1"
) -> tuple[np.ndarray, np.ndarray, float]:
    """Align two trajectories ``a`` (T, D) and ``b`` (T', D) by DTW.

    Returns ``(path_a_idx, path_b_idx, cost)``: two int64 arrays of equal length
    listing the paired timesteps from ``(0, 0)`` to ``(T-1, T'-1)``, and the
    unnormalised DTW cost with squared-Euclidean local cost. 1-D inputs are
    one channel. Numpy arrays or torch tensors.
    """
    x, y, sym2 = _pair(a, b, step_pattern, "dtw_path")
    ia, ib, cost = _dtw_one(x, y, sym2)
    return ia, ib, float(cost)


def _pair(a: Any, b: Any, step_pattern: str, where: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """Two checked (T, D) sequences with the same channels, and whether the pattern is symmetric2."""
    sym2 = _is_symmetric2(step_pattern, where)
    x = _as_sequence(a, "a", where)
    y = _as_sequence(b, "b", where)
    if x.shape[1] != y.shape[1]:
        raise _fail(
            where,
            f"`a` has {x.shape[1]} channels but `b` has {y.shape[1]}",
            "Both must record the same channels (same D).",
        )
    return x, y, sym2


def dtw_cost_matrix(a: Any, b: Any, step_pattern: str = "symmetric1") -> np.ndarray:
    """The accumulated DTW cost matrix ``D`` (T, T') of ``a`` (T, D) and ``b``
    (T', D); ``D[-1, -1]`` is the DTW cost. Mainly for inspection and plots."""
    x, y, sym2 = _pair(a, b, step_pattern, "dtw_cost_matrix")
    return _dtw_matrix(x, y, sym2)


def dtw_batch(a: Any, b: Any, step_pattern: str = "symmetric1") -> DTWBatch:
    """Align ``a[k]`` (T, D) with ``b[k]`` (T', D) for every k, in parallel
    over k (numba threads). Returns padded paths, lengths and costs."""
    where = "dtw_batch"
    sym2 = _is_symmetric2(step_pattern, where)
    x, y = _as_batch_pair(a, b, where, ("a", "b"))
    with parallel_kernel():
        return DTWBatch(*_dtw_many(x, y, sym2))

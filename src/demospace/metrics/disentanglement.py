"""Disentanglement metrics: MIG, modularity, and their local versions (dissertation 4.5.3).

Pure functions of codes (N, n_codes) and integer factors (N, n_factors), one row a point.
MIG and modularity follow disentanglement_lib's definitions:

- codes are discretised per dimension into `bins` equal-width histogram bins between
  their min and max (`np.histogram` edges, `np.digitize`);
- the mutual information matrix MI[code, factor] (nats) is computed from the joint counts;
- MIG (Chen et al. 2018) = mean over factors of (largest - second largest MI of that
  factor with any code) / H(factor);
- modularity (Ridgeway & Zemel 2018) = mean over codes of 1 - delta, delta = (sum_f MI^2 -
  max_f MI^2) / (max_f MI^2 (n_factors - 1)); a code with no information scores 0.

A factor that does not vary in a sample (entropy 0: always so for "discrete" factors in a
local sample, and possible for a small radius) carries no information and its MIG would be
0 / 0; both metrics leave such factors out (`varying_factors`). If no factor varies, the
metric is NaN. Local MIG / modularity pick a random centroid among the factor values,
sample N points uniformly within L-infinity radius rho of it (radius floor(rho x number of
values) per factor, clipped to the valid range, as in the reference implementation),
encode them and average the metric over `n_samples` such local samples; the dissertation
uses N = 10,000, 20 samples and 5 bins.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from demospace.errors import DataError
from demospace.progress import progress_bar


def _check(codes: np.ndarray, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, f = np.asarray(codes, dtype=np.float64), np.asarray(factors)
    if c.ndim != 2 or f.ndim != 2 or c.shape[0] != f.shape[0]:
        raise DataError(f"codes must be (N, n_codes) and factors (N, n_factors) with the same N; got "
                        f"{c.shape} and {f.shape}.")
    if c.shape[0] < 2:
        raise DataError("disentanglement metrics need at least 2 points.")
    if not np.isfinite(c).all():
        raise DataError("codes contain NaN or inf.")
    return c, f


def histogram_discretize(codes: np.ndarray, bins: int = 20) -> np.ndarray:
    """Bin index 0..bins-1 of every code value, per code dimension (equal-width bins), (N, n_codes)."""
    c = np.asarray(codes, dtype=np.float64)
    out = np.empty(c.shape, dtype=np.int64)
    for j in range(c.shape[1]):
        edges = np.histogram_bin_edges(c[:, j], bins)
        out[:, j] = np.digitize(c[:, j], edges[:-1]) - 1
    return out


def _labels(values: np.ndarray) -> tuple[np.ndarray, int]:
    uniq, inv = np.unique(values, return_inverse=True)
    return inv.reshape(-1), len(uniq)


def discrete_entropy(factors: np.ndarray) -> np.ndarray:
    """Entropy (nats) of each discrete factor column, (n_factors,)."""
    f = np.asarray(factors)
    out = np.empty(f.shape[1])
    for j in range(f.shape[1]):
        lab, _ = _labels(f[:, j])
        p = np.bincount(lab) / len(lab)
        out[j] = -np.sum(p * np.log(p))
    return out


def mutual_information_matrix(discrete_codes: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """MI (nats) between every discretised code and every discrete factor, (n_codes, n_factors)."""
    dc, f = np.asarray(discrete_codes), np.asarray(factors)
    n = dc.shape[0]
    out = np.zeros((dc.shape[1], f.shape[1]))
    code_labels = [_labels(dc[:, i]) for i in range(dc.shape[1])]
    for j in range(f.shape[1]):
        fl, nf = _labels(f[:, j])
        pf = np.bincount(fl, minlength=nf) / n
        for i, (cl, nc) in enumerate(code_labels):
            joint = np.bincount(cl * nf + fl, minlength=nc * nf).reshape(nc, nf) / n
            pc = joint.sum(axis=1)
            nz = joint > 0
            out[i, j] = np.sum(joint[nz] * np.log(joint[nz] / np.outer(pc, pf)[nz]))
    return np.maximum(out, 0.0)  # rounding can give -1e-17


def varying_factors(factors: np.ndarray) -> np.ndarray:
    """Indices of the factor columns that take more than one value in this sample."""
    f = np.asarray(factors)
    return np.flatnonzero([len(np.unique(f[:, j])) > 1 for j in range(f.shape[1])])


def mig_from_mi(mi: np.ndarray, entropy: np.ndarray) -> float:
    """MIG from an MI matrix (n_codes, n_factors) and factor entropies (factors with H > 0 only)."""
    if mi.shape[1] == 0:
        return float("nan")
    if mi.shape[0] < 2:
        return float(np.mean(mi[0] / entropy))
    top = -np.sort(-mi, axis=0)
    return float(np.mean((top[0] - top[1]) / entropy))


def modularity_from_mi(mi: np.ndarray) -> float:
    """Modularity from an MI matrix (n_codes, n_factors), averaged over codes."""
    if mi.shape[1] == 0:
        return float("nan")
    sq = mi ** 2
    best = sq.max(axis=1)
    if mi.shape[1] == 1:  # one factor: every informative code is perfectly modular
        return float(np.mean(best > 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = (sq.sum(axis=1) - best) / (best * (mi.shape[1] - 1))
    score = np.where(best > 0, 1.0 - delta, 0.0)
    return float(np.mean(score))


def mig(codes: np.ndarray, factors: np.ndarray, bins: int = 20) -> float:
    """Mutual information gap of codes (N, n_codes) about integer factors (N, n_factors), in [0, 1]."""
    c, f = _check(codes, factors)
    keep = varying_factors(f)
    f = f[:, keep]
    mi = mutual_information_matrix(histogram_discretize(c, bins), f)
    return mig_from_mi(mi, discrete_entropy(f))


def modularity(codes: np.ndarray, factors: np.ndarray, bins: int = 20) -> float:
    """Modularity of codes (N, n_codes) with respect to integer factors (N, n_factors), in [0, 1]."""
    c, f = _check(codes, factors)
    f = f[:, varying_factors(f)]
    return modularity_from_mi(mutual_information_matrix(histogram_discretize(c, bins), f))


def local_radius(num_values: Sequence[int] | np.ndarray, rho: float, fixed: Sequence[int] = ()) -> np.ndarray:
    """Per-factor L-infinity radius in factor steps: floor(rho x number of values), 0 for `fixed`."""
    if rho < 0:
        raise DataError(f"rho must be >= 0, got {rho}.")
    r = np.floor(np.asarray(num_values, dtype=np.float64) * rho).astype(np.int64)
    r[list(fixed)] = 0
    return r


def sample_local_factors(rng: np.random.Generator, n: int, num_values: Sequence[int], rho: float,
                         fixed: Sequence[int] = ()) -> tuple[np.ndarray, np.ndarray]:
    """(centroid (n_factors,), factors (n, n_factors)): a uniform random centroid among the factor
    values and n points uniform on the integers within its L-infinity ball of radius `local_radius`,
    clipped to 0..num_values-1 (factors in `fixed` stay at the centroid)."""
    nv = np.asarray(num_values, dtype=np.int64)
    centre = rng.integers(0, nv)
    r = local_radius(nv, rho, fixed)
    lo, hi = np.maximum(centre - r, 0), np.minimum(centre + r, nv - 1)
    return centre, rng.integers(lo, hi + 1, size=(n, len(nv)))


def local_metrics(represent: Callable[[np.ndarray], np.ndarray], num_values: Sequence[int], rho: float, *,
                  n_points: int = 10_000, n_samples: int = 20, bins: int = 5, seed: int = 0,
                  fixed: Sequence[int] = (), progress: bool = False) -> dict[str, Any]:
    """Local MIG and local modularity (4.5.3) of a representation at locality `rho`.

    `represent(factors (n, n_factors) int) -> codes (n, n_codes)`: generate the images of the
    factors and encode them (encoder means), e.g. `demospace.images.representation(model)`.
    Both metrics are computed on the same `n_samples` local samples of `n_points` each.
    Returns {"local_mig", "local_modularity" (means over the samples, NaN samples ignored),
    "mig_samples", "modularity_samples", "rho", "n_points", "n_samples", "bins"}.
    """
    if n_points < 2 or n_samples < 1:
        raise DataError("local metrics need n_points >= 2 and n_samples >= 1.")
    rng = np.random.default_rng(seed)
    migs, mods = [], []
    bar = progress_bar(n_samples, desc=f"local metrics rho={rho}", unit="sample", enabled=progress, leave=False)
    for _ in range(n_samples):
        bar.update(1)
        _, factors = sample_local_factors(rng, n_points, num_values, rho, fixed)
        codes, f = _check(represent(factors), factors)
        f = f[:, varying_factors(f)]
        mi = mutual_information_matrix(histogram_discretize(codes, bins), f)
        migs.append(mig_from_mi(mi, discrete_entropy(f)))
        mods.append(modularity_from_mi(mi))
    bar.close()
    with np.errstate(all="ignore"):
        return {"local_mig": float(np.nanmean(migs)) if not np.all(np.isnan(migs)) else float("nan"),
                "local_modularity": float(np.nanmean(mods)) if not np.all(np.isnan(mods)) else float("nan"),
                "mig_samples": migs, "modularity_samples": mods, "rho": rho, "n_points": n_points,
                "n_samples": n_samples, "bins": bins}

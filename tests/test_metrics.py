"""Tests of demospace.metrics: DTW paths against dtw-python, aligned RMSE against
an independent NumPy implementation, properties, rate, and error messages.

dtw-python is GPL: it is imported here (test-only), never by the library.
"""

from __future__ import annotations

import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from demospace.errors import ConfigError, DataError
from demospace.metrics import (
    STEP_PATTERNS,
    aligned_rmse,
    aligned_sq_errors,
    dtw_batch,
    dtw_cost_matrix,
    dtw_path,
    kl_nats,
    rate,
)

dtw_python = pytest.importorskip("dtw")

SETTINGS = settings(deadline=None, max_examples=25)


def reference_dtw(a: np.ndarray, b: np.ndarray, step_pattern: str):
    return dtw_python.dtw(a, b, dist_method="sqeuclidean", step_pattern=step_pattern)


def reference_aligned_sq_errors(x: np.ndarray, y: np.ndarray, step_pattern: str) -> np.ndarray:
    """Independent, plain-Python A-RMSE terms from dtw-python's path: for every
    original timestep, the mean squared distance to the points paired with it."""
    out = np.empty(x.shape[:2])
    for k in range(x.shape[0]):
        al = reference_dtw(x[k], y[k], step_pattern)
        pairs: dict[int, list[float]] = {}
        for i, j in zip(al.index1.tolist(), al.index2.tolist(), strict=True):
            pairs.setdefault(i, []).append(float(np.sum((x[k, i] - y[k, j]) ** 2)))
        assert sorted(pairs) == list(range(x.shape[1]))  # every original step is paired
        for i, errs in pairs.items():
            out[k, i] = sum(errs) / len(errs)
    return out


def plain_rmse(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((x - y) ** 2, axis=-1))))


def random_walks(rng: np.random.Generator, n: int, t: int, d: int) -> np.ndarray:
    return np.cumsum(rng.normal(size=(n, t, d)), axis=1)


# ----------------------------------------------------------------------------
# DTW against dtw-python
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("step_pattern", STEP_PATTERNS)
def test_paths_equal_dtw_python_on_random_cases(step_pattern: str) -> None:
    rng = np.random.default_rng(20240501)
    for case in range(30):
        n, m = (int(v) for v in rng.integers(1, 40, size=2))
        if case == 0:
            n, m = 1, 17  # one-point sequences: a single row / column
        elif case == 1:
            n, m = 23, 1
        d = int(rng.integers(1, 6))
        a = rng.normal(size=(n, d))
        b = rng.normal(size=(m, d)) * rng.uniform(0.5, 2.0)
        ia, ib, cost = dtw_path(a, b, step_pattern)
        ref = reference_dtw(a, b, step_pattern)
        np.testing.assert_array_equal(ia, ref.index1, err_msg=f"case {case} ({n}x{m}x{d})")
        np.testing.assert_array_equal(ib, ref.index2, err_msg=f"case {case} ({n}x{m}x{d})")
        assert cost == pytest.approx(ref.distance, rel=1e-12)


@pytest.mark.parametrize("step_pattern", STEP_PATTERNS)
def test_paths_equal_dtw_python_with_ties(step_pattern: str) -> None:
    """Small integers make many exact ties; the tie-breaking order matches too."""
    rng = np.random.default_rng(7)
    for case in range(30):
        n, m = (int(v) for v in rng.integers(1, 15, size=2))
        a = rng.integers(0, 3, size=(n, 2)).astype(float)
        b = rng.integers(0, 3, size=(m, 2)).astype(float)
        if case == 0:
            a[:] = 0.0
            b[:] = 0.0
        ia, ib, _ = dtw_path(a, b, step_pattern)
        ref = reference_dtw(a, b, step_pattern)
        np.testing.assert_array_equal(ia, ref.index1, err_msg=f"case {case}")
        np.testing.assert_array_equal(ib, ref.index2, err_msg=f"case {case}")


def test_tie_breaking_order_is_diagonal_then_b_then_a() -> None:
    # all costs zero: every path is optimal; from (2, 4) diagonal steps first,
    # then steps in b only once row 0 is reached
    ia, ib, cost = dtw_path(np.zeros(3), np.zeros(5))
    assert ia.tolist() == [0, 0, 0, 1, 2]
    assert ib.tolist() == [0, 1, 2, 3, 4]
    assert cost == 0.0


@pytest.mark.parametrize("step_pattern", STEP_PATTERNS)
def test_cost_matrix_equals_dtw_python(step_pattern: str) -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(12, 3)), rng.normal(size=(9, 3))
    ref = dtw_python.dtw(
        a, b, dist_method="sqeuclidean", step_pattern=step_pattern, keep_internals=True
    )
    D = dtw_cost_matrix(a, b, step_pattern)
    np.testing.assert_allclose(D, ref.costMatrix, rtol=1e-12)
    assert D[-1, -1] == pytest.approx(dtw_path(a, b, step_pattern)[2], rel=1e-15)


@pytest.mark.parametrize("step_pattern", STEP_PATTERNS)
def test_batch_equals_single_pairs(step_pattern: str) -> None:
    rng = np.random.default_rng(11)
    x, y = random_walks(rng, 6, 20, 3), random_walks(rng, 6, 13, 3)
    res = dtw_batch(x, y, step_pattern)
    assert res.path_a.shape == (6, 20 + 13 - 1)
    for k in range(6):
        ia, ib, cost = dtw_path(x[k], y[k], step_pattern)
        pa, pb = res.path(k)
        np.testing.assert_array_equal(pa, ia)
        np.testing.assert_array_equal(pb, ib)
        assert res.costs[k] == cost
        assert (res.path_a[k, res.lengths[k]:] == -1).all()


def test_library_does_not_import_dtw_python() -> None:
    src = pathlib.Path(__file__).resolve().parents[1] / "src" / "demospace"
    for path in src.rglob("*.py"):
        text = path.read_text()
        assert "import dtw\n" not in text and "from dtw " not in text, path


# ----------------------------------------------------------------------------
# aligned RMSE
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("step_pattern", STEP_PATTERNS)
@pytest.mark.parametrize("t_rec", [30, 21, 44])
def test_aligned_rmse_equals_independent_implementation(step_pattern: str, t_rec: int) -> None:
    rng = np.random.default_rng(t_rec)
    x, y = random_walks(rng, 5, 30, 4), random_walks(rng, 5, t_rec, 4)
    ref = reference_aligned_sq_errors(x, y, step_pattern)
    got = aligned_sq_errors(x, y, step_pattern)
    assert got.shape == (5, 30)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-12)
    expected = math.sqrt(ref.sum() / (5 * 30))
    assert aligned_rmse(x, y, step_pattern) == pytest.approx(expected, rel=1e-6)


def test_aligned_rmse_of_identical_trajectories_is_zero() -> None:
    x = random_walks(np.random.default_rng(0), 4, 50, 7)
    assert aligned_rmse(x, x.copy()) == 0.0
    assert aligned_rmse(x, x.copy(), "symmetric2") == 0.0


def test_retimed_copy_has_small_aligned_rmse() -> None:
    t = np.linspace(0.0, 1.0, 200)
    s = t**1.6  # a re-timing: same path, different pace
    x = np.stack([np.sin(2 * np.pi * t), np.cos(3 * np.pi * t), t], axis=-1)[None]
    y = np.stack([np.sin(2 * np.pi * s), np.cos(3 * np.pi * s), s], axis=-1)[None]
    plain = plain_rmse(x, y)
    assert plain > 0.2
    assert aligned_rmse(x, y) < 0.05 * plain
    # a pure time shift of a bump, also with a different number of reconstructed steps
    def bump(time: np.ndarray) -> np.ndarray:
        return np.exp(-(((time - 0.45) / 0.1) ** 2))[None, :, None]

    shifted = bump(t - 0.1)
    assert plain_rmse(bump(t), shifted) > 0.3
    assert aligned_rmse(bump(t), shifted) < 0.05 * plain_rmse(bump(t), shifted)
    t150 = np.linspace(0.0, 1.0, 150)
    assert aligned_rmse(bump(t), bump(t150 - 0.1)) < 0.05 * plain_rmse(bump(t), shifted)


def test_torch_tensors_are_accepted() -> None:
    x = random_walks(np.random.default_rng(5), 3, 25, 2)
    y = random_walks(np.random.default_rng(6), 3, 19, 2)
    expected = aligned_rmse(x, y)
    xt = torch.tensor(x, requires_grad=True)
    assert aligned_rmse(xt, torch.tensor(y)) == pytest.approx(expected, rel=1e-15)
    got32 = aligned_rmse(xt.float(), torch.tensor(y, dtype=torch.float32))
    assert got32 == pytest.approx(expected, rel=1e-5)


def test_symmetric1_bound_and_symmetric2_counterexample() -> None:
    # symmetric2 can exceed the plain RMSE: a = [0, 3], b = [0, 1]; its optimal
    # path (0,0) (0,1) (1,1) costs 0 + 1 + 4 = 5 < 8 for the diagonal (weight 2),
    # and gives A-MSE = ((0 + 1) / 2 + 4) / 2 = 2.25 > plain MSE = 2.
    a = np.array([0.0, 3.0])[None, :, None]
    b = np.array([0.0, 1.0])[None, :, None]
    assert aligned_rmse(a, b, "symmetric2") == pytest.approx(1.5)
    assert aligned_rmse(a, b, "symmetric1") <= plain_rmse(a, b) == pytest.approx(math.sqrt(2))


# ----------------------------------------------------------------------------
# properties (hypothesis)
# ----------------------------------------------------------------------------

shapes = st.tuples(st.integers(1, 3), st.integers(1, 12), st.integers(1, 12), st.integers(1, 4))


@st.composite
def integer_pair(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """Integer-valued data: all arithmetic is exact, ties included."""
    n, t, t2, d = draw(shapes)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    return (rng.integers(-4, 5, size=(n, t, d)).astype(float),
            rng.integers(-4, 5, size=(n, t2, d)).astype(float))


@st.composite
def continuous_pair(draw: st.DrawFn, equal_length: bool = False) -> tuple[np.ndarray, np.ndarray]:
    n, t, t2, d = draw(shapes)
    if equal_length:
        t2 = t
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return rng.normal(size=(n, t, d)), rng.normal(size=(n, t2, d))


@SETTINGS
@given(pair=st.one_of(integer_pair(), continuous_pair()), step=st.sampled_from(STEP_PATTERNS))
def test_aligned_rmse_is_non_negative_and_finite(pair, step) -> None:
    v = aligned_rmse(*pair, step)
    assert v >= 0.0 and math.isfinite(v)


@SETTINGS
@given(pair=continuous_pair(equal_length=True))
def test_symmetric1_aligned_rmse_at_most_plain_rmse(pair) -> None:
    """True for symmetric1 with T' == T: with costs c >= 0, the A-RMSE numerator
    sum_i mean_{j on row i} c[i, j] <= sum of c over the path = DTW cost, and the
    DTW cost <= the cost of the diagonal path = T * plain MSE. (Not true for
    symmetric2, see the counterexample test.)"""
    x, y = pair
    assert aligned_rmse(x, y) <= plain_rmse(x, y) * (1 + 1e-12) + 1e-300


@SETTINGS
@given(pair=integer_pair(), step=st.sampled_from(STEP_PATTERNS), data=st.data())
def test_invariant_to_channel_permutation(pair, step, data) -> None:
    x, y = pair
    perm = data.draw(st.permutations(range(x.shape[2])))
    # integer data: sums are exact in any order, so even ties resolve identically
    assert aligned_rmse(x[..., perm], y[..., perm], step) == aligned_rmse(x, y, step)


@SETTINGS
@given(pair=integer_pair(), step=st.sampled_from(STEP_PATTERNS),
       k=st.integers(-6, 6), sign=st.sampled_from([1.0, -1.0]))
def test_scales_with_data_exactly(pair, step, k, sign) -> None:
    x, y = pair
    c = sign * 2.0**k  # a power of two scales every cost exactly
    assert aligned_rmse(c * x, c * y, step) == abs(c) * aligned_rmse(x, y, step)


@SETTINGS
@given(pair=continuous_pair(), step=st.sampled_from(STEP_PATTERNS),
       c=st.floats(-100.0, 100.0).filter(lambda v: abs(v) > 1e-3))
def test_scales_with_data(pair, step, c) -> None:
    x, y = pair
    assert aligned_rmse(c * x, c * y, step) == pytest.approx(abs(c) * aligned_rmse(x, y, step),
                                                             rel=1e-9)


# ----------------------------------------------------------------------------
# rate
# ----------------------------------------------------------------------------


def test_kl_is_zero_for_the_prior() -> None:
    assert kl_nats(np.zeros((4, 3)), np.zeros((4, 3))).tolist() == [0.0] * 4
    r = rate(np.zeros((2, 3)), np.zeros((2, 3)))
    assert r["rate_bits"] == 0.0 and r["kl_nats"] == 0.0 and r["log2_kl_nats"] == -math.inf


def test_kl_hand_computed_value() -> None:
    # sample 0: mu = (1, 2), logvar = (0, ln 2): 0.5 * [(1 + 1 - 1 - 0) + (4 + 2 - 1 - ln 2)]
    mu = np.array([[1.0, 2.0], [0.0, 0.0]])
    logvar = np.array([[0.0, math.log(2.0)], [0.0, 0.0]])
    kl0 = 0.5 * (1.0 + 5.0 - math.log(2.0))
    np.testing.assert_allclose(kl_nats(mu, logvar), [kl0, 0.0], rtol=1e-15)
    r = rate(torch.tensor(mu), torch.tensor(logvar))
    assert r["kl_nats"] == pytest.approx(kl0 / 2)
    assert r["rate_bits"] == pytest.approx(kl0 / 2 / math.log(2.0))
    assert r["log2_kl_nats"] == pytest.approx(math.log2(kl0 / 2))


def test_rate_bits_is_kl_over_ln2_and_table_convention() -> None:
    rng = np.random.default_rng(0)
    mu, logvar = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)) * 0.3 - 1.0
    r = rate(mu, logvar)
    assert r["rate_bits"] == pytest.approx(np.mean(kl_nats(mu, logvar)) / math.log(2.0))
    # the dissertation's Table 3.1 "Rate" = log2(KL in nats): 15.5 nats -> 3.95
    one = rate(np.array([[math.sqrt(31.0)]]), np.array([[0.0]]))  # KL = 0.5 * 31
    assert one["kl_nats"] == pytest.approx(15.5)
    assert one["log2_kl_nats"] == pytest.approx(3.954, abs=1e-3)
    assert one["rate_bits"] == pytest.approx(22.36, abs=1e-2)


# ----------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------

GOOD = np.zeros((2, 5, 3))


@pytest.mark.parametrize(
    ("original", "reconstruction", "match"),
    [
        (np.zeros((5, 3)), GOOD, r"`original` must be \(N, T, D\).*original\[None\]"),
        (GOOD, np.zeros((2, 5, 3, 1)), r"`reconstruction` must be \(N, T, D\)"),
        (GOOD, np.zeros((3, 5, 3)), "2 trajectories but `reconstruction` has 3"),
        (GOOD, np.zeros((2, 5, 4)), "3 channels but `reconstruction` has 4"),
        (np.zeros((0, 5, 3)), np.zeros((0, 5, 3)), "no trajectories"),
        (np.zeros((2, 0, 3)), GOOD, "no timesteps"),
        (np.array([["a"]]), GOOD, "real numbers"),
    ],
)
def test_bad_shapes_raise_data_error(original, reconstruction, match) -> None:
    with pytest.raises(DataError, match=match):
        aligned_rmse(original, reconstruction)
    with pytest.raises(DataError, match=match):
        aligned_sq_errors(original, reconstruction)


def test_non_finite_values_raise_data_error_with_location() -> None:
    bad = GOOD.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(DataError, match=r"aligned_rmse: `original` contains NaN.*\[1, 3, 2\]"):
        aligned_rmse(bad, GOOD)
    bad[1, 3, 2] = np.inf
    with pytest.raises(DataError, match=r"`reconstruction` contains NaN or inf"):
        aligned_rmse(GOOD, bad)
    with pytest.raises(DataError, match="contains NaN"):
        dtw_path(np.array([0.0, np.nan]), np.zeros(3))
    with pytest.raises(DataError, match="NaN"):
        dtw_batch(bad, GOOD)


def test_other_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="unknown step_pattern 'symmetric3'"):
        aligned_rmse(GOOD, GOOD, step_pattern="symmetric3")
    with pytest.raises(DataError, match="`a` has 3 channels but `b` has 2"):
        dtw_path(np.zeros((4, 3)), np.zeros((4, 2)))
    with pytest.raises(DataError, match=r"must be a \(T, D\) trajectory"):
        dtw_path(GOOD, GOOD)
    with pytest.raises(DataError, match="same shape"):
        kl_nats(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(DataError, match="`logvar` contains NaN"):
        rate(np.zeros((2, 3)), np.full((2, 3), np.nan))


def test_dtw_uses_the_workqueue_threading_layer():
    """numba's OpenMP layer made later torch steps 10-30x slower when two processes
    shared the cores (docs/ARCHITECTURE.md); the DTW module selects workqueue."""
    import os

    import numba

    from demospace.metrics.aligned_rmse import aligned_rmse

    a = np.random.default_rng(0).random((3, 20, 2))
    aligned_rmse(a, a + 0.1)
    expected = os.environ.get("NUMBA_THREADING_LAYER") or "workqueue"
    assert numba.threading_layer() == expected


THREADS = """
import threading
import numpy as np
from demospace.metrics import aligned_rmse
from demospace.metrics.dtw import dtw_batch

rng = np.random.default_rng(0)
x, y = rng.normal(size=(8, 120, 3)), rng.normal(size=(8, 100, 3))
ref, ref_cost = aligned_rmse(x, y), dtw_batch(x, y).costs
same = []

def work():
    for _ in range(100):
        same.append(aligned_rmse(x, y) == ref and np.array_equal(dtw_batch(x, y).costs, ref_cost))

threads = [threading.Thread(target=work) for _ in range(3)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print(len(same), all(same))
"""


def test_threads_calling_the_parallel_dtw_at_once_take_turns() -> None:
    """numba's workqueue layer aborts the process (SIGABRT) when two threads enter a parallel kernel."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "2"}
    done = subprocess.run([sys.executable, "-c", THREADS], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["300", "True"]

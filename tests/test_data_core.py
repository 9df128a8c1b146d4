"""Trajectories, resampling, splitting, Normalizer and timing-noise augmentation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from demospace.data import (
    Normalizer,
    Trajectories,
    infer_roles,
    random_warp,
    resample,
    timing_noise,
)
from demospace.data.augment import random_knots
from demospace.errors import DataError

FIN = st.floats(-100, 100, allow_nan=False, width=64)


# --- resampling ---------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.integers(2, 60), st.integers(2, 50), st.integers(1, 4), st.integers(0, 10**6))
def test_resample_matches_independent_interp(n_in: int, n_out: int, d: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 1.0, n_in)) + rng.normal()
    v = rng.normal(size=(n_in, d))
    out = resample(v, t, n_out)
    grid = t[0] + (t[-1] - t[0]) * np.arange(n_out) / (n_out - 1)
    for c in range(d):
        assert np.allclose(out[:, c], np.interp(grid, t, v[:, c]))
    assert np.allclose(out[0], v[0]) and np.allclose(out[-1], v[-1])


def test_resample_identity_on_uniform_grid() -> None:
    v = np.random.default_rng(0).normal(size=(200, 3))
    assert np.allclose(resample(v, np.linspace(3, 5, 200), 200), v)


def test_from_recordings_ragged() -> None:
    recs = [np.random.default_rng(n).random((n, 2)) for n in (10, 57, 300)]
    traj = Trajectories.from_recordings(recs, ["x", "y"], timestamps=[np.arange(len(r)) * 0.1 for r in recs])
    assert traj.values.shape == (3, 200, 2) and traj.values.dtype == np.float32
    assert traj.timestamps is not None and len(traj.timestamps[1]) == 57


@pytest.mark.parametrize(
    ("recs", "times", "fragment"),
    [
        ([], None, "empty"),
        ([np.zeros((1, 2))], None, "at least 2"),
        ([np.array([[0.0, 1.0], [np.nan, 1.0]])], None, "NaN"),
        ([np.zeros((3, 2)), np.zeros((3, 3))], None, "channels"),
        ([np.zeros((3, 2))], [np.array([0.0, 1.0, 1.0])], "strictly increasing"),
        ([np.zeros((3, 2))], [np.array([0.0, 1.0])], "timestamps for 3 samples"),
    ],
)
def test_from_recordings_errors(recs, times, fragment) -> None:
    with pytest.raises(DataError, match=fragment) as info:
        Trajectories.from_recordings(recs, timestamps=times, source="demo.npz")
    assert "demo.npz" in str(info.value)


def test_split_is_seeded_and_disjoint() -> None:
    traj = Trajectories(np.random.default_rng(0).random((240, 5, 1)), ("c",), labels=[str(i) for i in range(240)])
    a_tr, a_va = traj.split(0.25, seed=0)
    b_tr, b_va = traj.split(0.25, seed=0)
    c_tr, _ = traj.split(0.25, seed=1)
    assert (a_tr.n, a_va.n) == (180, 60)
    assert a_tr.labels == b_tr.labels and a_va.labels == b_va.labels
    assert set(a_tr.labels).isdisjoint(a_va.labels)
    assert a_tr.labels != c_tr.labels
    with pytest.raises(DataError):
        traj.split(1.5)


# --- normaliser -------------------------------------------------------------------------------
def test_infer_roles() -> None:
    assert infer_roles(["x", "y", "z", "rw", "rx", "ry", "rz"]) == ["position"] * 3 + ["quaternion"] * 4
    assert infer_roles(["x", "y"]) == ["position", "position"]
    assert infer_roles(["gripper", "eef_pos_x", "tip.y"]) == ["other", "position", "position"]
    assert infer_roles(["qw", "qx", "qy", "qz"]) == ["quaternion"] * 4
    assert infer_roles(["qx", "qy", "qz", "qw"]) == ["quaternion"] * 4  # scalar-last (ROS) order
    eef = [f"robot0_eef_pos[{i}]" for i in range(3)] + [f"robot0_eef_quat[{i}]" for i in range(4)]
    assert infer_roles(eef) == ["position"] * 3 + ["quaternion"] * 4
    # velocities, forces and joint angles are not positions
    assert infer_roles(["vel_x", "force_z", "qpos_0", "robot0_joint_pos[0]"]) == ["other"] * 4


def _random_poses(rng: np.random.Generator, n: int, t: int) -> np.ndarray:
    pos = rng.normal(size=(n, t, 3)) * 0.1 + [0.4, 0.7, 0.03]
    q = rng.normal(size=(n, t, 4)) * 0.1 + [0.0, 0.0, 0.7, 0.7]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.concatenate([pos, q], axis=-1)


def test_fork_normaliser_reproduces_dataset_scaling(fork_path) -> None:
    """Fitting our Normalizer on the 240 physical demonstrations gives the file's own
    normalisation (28.81 for positions, 0.08 m x 28.81 for quaternions)."""
    d = np.load(fork_path)
    physical = d["train"] / d["pose_scaling"] + d["pose_mean"]
    norm = Normalizer().fit(physical, ["x", "y", "z", "rw", "rx", "ry", "rz"])
    assert np.allclose(norm.scale_, d["pose_scaling"][0], rtol=1e-9)
    assert np.allclose(norm.mean_, d["pose_mean"][0], atol=1e-9)
    assert np.abs(norm.transform(physical) - d["train"]).max() < 1e-5
    x = norm.transform(physical)
    assert np.isclose(np.mean(np.sum(x[..., :3].astype(np.float64) ** 2, -1)), 3.0, rtol=1e-5)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 6), st.integers(2, 12), st.integers(0, 10**6), st.floats(0.01, 1.0))
def test_normaliser_round_trip(n: int, t: int, seed: int, length_scale: float) -> None:
    rng = np.random.default_rng(seed)
    x = _random_poses(rng, n, t)
    norm = Normalizer(length_scale=length_scale).fit(x, ["x", "y", "z", "rw", "rx", "ry", "rz"])
    y = norm.transform(x)
    assert np.isclose(np.mean(np.sum(y[..., :3].astype(np.float64) ** 2, -1)), 3.0, rtol=1e-4)
    back = norm.inverse_transform(y)
    assert np.abs(back - norm.sign_consistent(x)).max() < 1e-6
    # data already in the reference hemisphere comes back exactly
    assert np.abs(norm.inverse_transform(norm.transform(back)) - back).max() < 1e-6


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, (3, 5, 2), elements=FIN), arrays(np.float64, (2, 5, 2), elements=FIN))
def test_normaliser_round_trip_positions(train: np.ndarray, other: np.ndarray) -> None:
    norm = Normalizer().fit(train, ["x", "y"])
    scale = max(1.0, float(np.abs(other).max()))
    assert np.abs(norm.inverse_transform(norm.transform(other)) - other).max() <= 1e-6 * scale * 10


def test_quaternion_sign_flips_into_reference_hemisphere() -> None:
    rng = np.random.default_rng(3)
    x = _random_poses(rng, 4, 20)
    flipped = x.copy()
    flipped[1, ::3, 3:] *= -1  # same rotations, other sign
    norm = Normalizer().fit(x, ["x", "y", "z", "rw", "rx", "ry", "rz"])
    assert np.allclose(norm.transform(flipped), norm.transform(x), atol=1e-6)
    refit = Normalizer().fit(flipped, ["x", "y", "z", "rw", "rx", "ry", "rz"])
    assert np.allclose(refit.mean_, norm.mean_)


def test_normaliser_json_round_trip(tmp_path) -> None:
    x = _random_poses(np.random.default_rng(0), 3, 10)
    norm = Normalizer().fit(x, ["x", "y", "z", "rw", "rx", "ry", "rz"])
    norm.save(tmp_path / "n.json")
    again = Normalizer.load(tmp_path / "n.json")
    assert np.array_equal(again.transform(x), norm.transform(x))
    assert json.loads((tmp_path / "n.json").read_text())["kind"] == "demospace-normalizer"


def test_normaliser_errors(tmp_path) -> None:
    with pytest.raises(DataError, match="not fitted"):
        Normalizer().transform(np.zeros((1, 2, 2)))
    with pytest.raises(DataError, match="one role per channel"):
        Normalizer(roles=["position"]).fit(np.zeros((1, 2, 2)), ["a", "b"])
    norm = Normalizer().fit(np.random.default_rng(0).random((2, 3, 2)), ["x", "y"])
    with pytest.raises(DataError, match="channels"):
        norm.transform(np.zeros((1, 3, 3)))
    (tmp_path / "bad.json").write_text("{trunc")
    from demospace.errors import CheckpointError

    with pytest.raises(CheckpointError, match="truncated"):
        Normalizer.load(tmp_path / "bad.json")


# --- timing noise (A.9) -------------------------------------------------------------------------
def test_knots_follow_a9() -> None:
    g = torch.Generator().manual_seed(0)
    k = random_knots(1000, 10, 0.1, g)
    assert torch.all(k[:, 0] == 0) and torch.allclose(k[:, -1], torch.ones(1000, dtype=k.dtype))
    assert torch.all(k.diff(dim=1) > 0)
    # expected first increment: (1/9 + 0.1 * E[u^2]) / (1 + 0.1 * 9 * E[u^2]) with E[u^2] = 1/3
    expected = (1 / 9 + 0.1 / 3) / (1 + 0.3)
    assert abs(float(k[:, 1].mean()) - expected) < 0.005


def test_warp_is_monotone_and_fixes_endpoints() -> None:
    w = random_warp(64, 200, eta=0.1)
    assert torch.all(w[:, 0] == 0) and torch.allclose(w[:, -1], torch.ones(64, dtype=w.dtype))
    assert torch.all(w.diff(dim=1) >= 0)
    assert float((w - torch.linspace(0, 1, 200, dtype=w.dtype)).abs().max()) > 0.005


def test_timing_noise_retimes_but_keeps_the_path() -> None:
    t = torch.linspace(0, 1, 200)
    x = torch.stack([t, t**2], dim=-1).expand(8, 200, 2).contiguous()
    y = timing_noise(x, 0.1)
    assert not torch.allclose(x, y)
    # the re-timed path still lies on the curve y = x^2 and starts/ends in place
    assert torch.allclose(y[..., 1], y[..., 0] ** 2, atol=1e-4)
    assert torch.allclose(y[:, 0], x[:, 0]) and torch.allclose(y[:, -1], x[:, -1], atol=1e-6)
    assert not torch.allclose(timing_noise(x, 0.1), timing_noise(x, 0.1))  # fresh every call
    assert timing_noise(x, 0.0) is x


def test_near_constant_training_data_gives_a_finite_normaliser() -> None:
    """Found by hypothesis: a spread of 1e-38 once gave an infinite scale factor."""
    train = np.zeros((3, 5, 2))
    train[0, 0, 0] = 1.17549435e-38
    norm = Normalizer().fit(train, ["x", "y"])
    assert np.isfinite(norm.scale_).all()
    other = np.ones((2, 5, 2))
    assert np.allclose(norm.inverse_transform(norm.transform(other)), other)

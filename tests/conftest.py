"""Shared fixtures: real data paths and a small synthetic dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from demospace.data import Trajectories

# one intra-op thread per test process: robust when other work shares the cores (docs/ARCHITECTURE.md)
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
FORK = REPO.parent / "shared" / "data" / "fork_yarn" / "train.npz"


@pytest.fixture
def fork_path() -> Path:
    if not FORK.exists():
        pytest.skip("fork_yarn data not available (../shared/data/fork_yarn/train.npz)")
    return FORK


def wavy(n: int = 24, steps: int = 200, seed: int = 0) -> Trajectories:
    """2-D paths with two latent factors (amplitude, phase) and random timing."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, steps)
    out = []
    for _ in range(n):
        a, p = rng.uniform(0.5, 1.5), rng.uniform(0, 1)
        s = t ** rng.uniform(0.7, 1.4)
        out.append(np.stack([s, a * np.sin(2 * np.pi * (s + p))], axis=1))
    return Trajectories(np.asarray(out), ("x", "y"), labels=tuple(f"w{i}" for i in range(n)))


@pytest.fixture
def wavy_npz(tmp_path: Path) -> Path:
    traj = wavy()
    path = tmp_path / "wavy.npz"
    np.savez(path, train=traj.values, test=wavy(8, seed=1).values)
    return path

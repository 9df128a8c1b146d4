"""Shared fixtures: real data paths and a small synthetic dataset."""

from __future__ import annotations

import os
from pathlib import Path

# MuJoCo picks its OpenGL backend when first imported: offscreen EGL (no display here)
os.environ.setdefault("MUJOCO_GL", "egl")
# caches (e.g. the yarn task's simulated labels) go to a throw-away folder, never the user's home
os.environ["DEMOSPACE_CACHE"] = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"demospace-test-cache-{os.getpid()}")

import numpy as np
import pytest
import torch

from demospace.data import Trajectories

# one intra-op thread per test process: robust when other work shares the cores (docs/ARCHITECTURE.md)
torch.set_num_threads(1)



def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked `gpu` need CUDA: without it they are skipped (and reported as skipped)."""
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU (torch.cuda.is_available() is False)")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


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


@pytest.fixture(scope="session")
def fork() -> np.ndarray:
    """The fork demonstrations (240, 200, 7), physical units, float64."""
    if not FORK.exists():
        pytest.skip("fork_yarn data not available")
    from demospace.data import load

    return load(str(FORK)).values.astype(np.float64)


@pytest.fixture(scope="session")
def fork_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A beta-VAE trained 40 steps on the fork data: a real pose model for the robot tests."""
    if not FORK.exists():
        pytest.skip("fork_yarn data not available")
    from demospace.api import train

    return train({"data": {"source": str(FORK), "val_fraction": 0.25},
                  "model": {"family": "beta_vae", "latent_dim": 3, "beta": 0.01},
                  "train": {"steps": 40, "batch_size": 32, "lr": 1e-3, "checkpoint_every": 40,
                            "progress": False, "tensorboard": False},
                  "out": str(tmp_path_factory.mktemp("fork_model") / "fork_model")})


@pytest.fixture(scope="session")
def pca_wavy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A PCA model (2 latents) of 2-D wavy paths with 50 steps: a fast model folder."""
    from demospace.api import train

    root = tmp_path_factory.mktemp("pca_wavy")
    np.savez(root / "wavy.npz", train=wavy(steps=50).values)
    return train({"data": {"source": str(root / "wavy.npz"), "n_steps": 50, "val_fraction": 0.25},
                  "model": {"family": "pca", "latent_dim": 2}, "train": {"progress": False},
                  "out": str(root / "pca")})


@pytest.fixture
def wavy_npz(tmp_path: Path) -> Path:
    traj = wavy()
    path = tmp_path / "wavy.npz"
    np.savez(path, train=traj.values, test=wavy(8, seed=1).values)
    return path

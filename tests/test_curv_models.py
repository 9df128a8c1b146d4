"""Pose VAE (2.3.2) and pose-time CurvVAE for trajectories (2.4.2): shapes, pairs, training, folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import demospace.models as models
from demospace.api import train as api_train
from demospace.config import from_mapping
from demospace.errors import ConfigError
from demospace.models.curv_trajectory import CurvTrajectoryVAE, CurvTrajectoryVAEConfig
from demospace.models.pose_vae import PoseVAE, PoseVAEConfig, pose_trajectories
from demospace.trained import load_model
from demospace.training import checkpoint as ckpt
from demospace.training.trainer import TrainConfig, Trainer


def test_both_families_are_registered() -> None:
    assert models.model_class("pose_vae") is PoseVAE and models.model_class("curv_vae") is CurvTrajectoryVAE


def small(cls: type, **kw: object) -> PoseVAE | CurvTrajectoryVAE:
    base = {"n_channels": 3, "latent_dim": 2, "n_steps": 20, "enc_hidden": [32], "dec_hidden": [32]}
    return cls(cls.config_class(**{**base, **kw}))


def test_architecture_follows_section_2_4_2() -> None:
    m = CurvTrajectoryVAE(CurvTrajectoryVAEConfig(n_channels=7, latent_dim=3))
    assert m.encoder.body[0][0].in_features == 8 and m.encoder.body[0][0].out_features == 1000
    assert m.encoder.mu.in_features == m.encoder.logvar.in_features == 1000
    assert [layer.out_features for layer in m.generator if isinstance(layer, torch.nn.Linear)] == [1000, 7]
    assert m.generator[0].in_features == 4
    c = m.config
    assert (c.beta, c.gamma, c.pairs_per_step, c.sigma2) == (0.001, 0.001, 256, 1.0)
    p = PoseVAE(PoseVAEConfig(n_channels=7, latent_dim=3))
    assert p.encoder.body[0][0].in_features == 7 and p.generator[0].in_features == 3
    assert (p.config.beta, p.config.gamma) == (1e-5, 0.0)


def test_pairs_come_from_one_trajectory() -> None:
    b, n_t = 6, 11
    x = torch.zeros(b, n_t, 3)
    x[:, :, 0] = torch.arange(b).float()[:, None]            # channel 0: trajectory id
    x[:, :, 1] = torch.linspace(0, 1, n_t)[None, :]           # channel 1: its time
    x[:, :, 2] = torch.randn(b, n_t)
    m = small(CurvTrajectoryVAE, n_steps=n_t)
    p = m.sample_pairs(x, 500, torch.Generator().manual_seed(0))
    assert torch.equal(p["x_a"][:, 0], p["traj"].float()) and torch.equal(p["x_b"][:, 0], p["traj"].float())
    assert torch.allclose(p["x_a"][:, 1], p["t_a"]) and torch.allclose(p["x_b"][:, 1], p["t_b"])
    assert (p["t_a"] != p["t_b"]).float().mean() > 0.8       # predictive: independent times
    assert set(p["traj"].tolist()) == set(range(b))
    same = small(CurvTrajectoryVAE, n_steps=n_t, predictive=False).sample_pairs(x, 50)
    assert torch.equal(same["t_a"], same["t_b"])


def test_trajectory_model_interface() -> None:
    torch.manual_seed(0)
    m = small(CurvTrajectoryVAE)
    x = torch.randn(4, 20, 3)
    mu, logvar = m.encode(x)
    assert mu.shape == logvar.shape == (4, 2)
    assert m.decode(mu).shape == (4, 20, 3)
    assert m.decode(mu, torch.linspace(0, 1, 7)).shape == (4, 7, 3)
    per_row = torch.rand(4, 5)
    y = m.decode(mu, per_row)
    assert torch.allclose(y[2], m.decode_poses(mu[2:3].expand(5, -1), per_row[2]), atol=1e-6)
    terms = m.loss({"x": x})
    assert set(terms) == {"loss", "recon", "kl", "curv"}
    assert torch.allclose(terms["loss"], terms["recon"] + 1e-3 * terms["kl"] + 1e-3 * terms["curv"])
    assert "curv" not in small(CurvTrajectoryVAE, gamma=0.0).loss({"x": x})
    with pytest.raises(ConfigError, match="model.pairs_per_step"):
        from_mapping(CurvTrajectoryVAEConfig, {"pairs_per_step": 0}, "model")
    with pytest.raises(ConfigError, match="model.curv_radius"):
        from_mapping(PoseVAEConfig, {"curv_radius": 0}, "model")
    with pytest.raises(ConfigError, match="Did you mean 'gamma'"):
        from_mapping(PoseVAEConfig, {"gama": 1.0}, "model")


def test_pose_model_interface() -> None:
    torch.manual_seed(0)
    m = small(PoseVAE, n_steps=2, gamma=1e-3)
    poses = torch.randn(10, 3)
    x = pose_trajectories(poses.numpy()).values
    assert x.shape == (10, 2, 3)
    xt = torch.from_numpy(x)
    mu, _ = m.encode(xt)
    assert torch.allclose(mu, m.encode_poses(poses)[0], atol=1e-6)
    assert torch.allclose(m.decode(mu)[:, 1], m.decode_poses(mu))
    assert m.decode(mu, torch.linspace(0, 1, 5)).shape == (10, 5, 3)
    terms = m.loss({"x": xt})
    assert set(terms) == {"loss", "recon", "kl", "curv"}
    assert set(small(PoseVAE, n_steps=2).loss({"x": xt})) == {"loss", "recon", "kl"}
    t = pose_trajectories(np.zeros((3, 4, 3)))
    assert t.n == 12 and t.labels[5] == "1@1"


@pytest.mark.parametrize("cls", [PoseVAE, CurvTrajectoryVAE])
def test_short_training_lowers_the_loss_and_weights_round_trip(cls: type, tmp_path: Path) -> None:
    torch.manual_seed(0)
    t = torch.linspace(0, 1, 20)
    a = torch.rand(16, 1, 1)
    x = torch.stack([torch.sin(3 * t) * 0 + 1, torch.cos(2 * t), t], -1)[None] * a  # (16, 20, 3), one factor
    if cls is PoseVAE:
        x = torch.from_numpy(pose_trajectories(x.numpy().reshape(-1, 3)[::7]).values)
    m = small(cls, n_steps=x.shape[1], gamma=1e-3)
    before = float(m.loss({"x": x})["recon"].detach())
    cfg = TrainConfig(steps=150, batch_size=256, lr=3e-3, progress=False, tensorboard=False,
                      checkpoint_every=1000)
    Trainer(m, x, cfg, tmp_path).fit()
    torch.manual_seed(1)
    after = float(m.loss({"x": x})["recon"].detach())
    assert after < 0.3 * before
    fresh = small(cls, n_steps=x.shape[1], gamma=1e-3)
    ckpt.load_weights(fresh, tmp_path / ckpt.WEIGHTS)
    z = torch.randn(5, 2)
    with torch.no_grad():
        assert torch.equal(fresh.decode(z), m.decode(z))
        assert torch.equal(fresh.encode(x)[0], m.encode(x)[0])


def test_curv_vae_trains_from_a_run_config_and_reloads(tmp_path: Path, wavy_npz: Path) -> None:
    folder = api_train({"data": {"source": str(wavy_npz), "n_steps": 50, "val_fraction": 0.25},
                        "model": {"family": "curv_vae", "latent_dim": 2, "enc_hidden": [64], "dec_hidden": [64]},
                        "train": {"steps": 20, "batch_size": 256, "lr": 1e-3, "progress": False,
                                  "tensorboard": False, "anneal": {"gamma": 10}},
                        "out": str(tmp_path / "cv")})
    a, b = load_model(folder), load_model(folder)
    assert a.family == "curv_vae" and a.model.config.gamma == 0.001 and a.n_steps == 50
    z = np.random.default_rng(0).normal(size=(3, 2))
    assert np.array_equal(a.decode(z), b.decode(z))
    assert a.decode(z, np.linspace(0, 1, 9)).shape == (3, 9, 2)
    log = [line for line in (folder / ckpt.LOG).read_text().splitlines() if line]
    assert '"curv"' in log[-1] and '"w_gamma"' in log[-1]
    metrics = ckpt.read_json(folder / ckpt.METRICS, "metrics")
    assert {"train", "val"} <= set(metrics["splits"]) and len(metrics["latent"]["mean"]) == 2


def test_pose_vae_trains_on_pose_trajectories_and_scores_per_pose(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(120, 3))
    np.savez(tmp_path / "poses.npz", train=pose_trajectories(poses).values)
    folder = api_train({"data": {"source": str(tmp_path / "poses.npz"), "n_steps": 2, "val_fraction": 0.5},
                        "model": {"family": "pose_vae", "latent_dim": 2, "gamma": 1e-3, "enc_hidden": [32],
                                  "dec_hidden": [32]},
                        "train": {"steps": 10, "batch_size": 64, "lr": 1e-3, "progress": False,
                                  "tensorboard": False},
                        "out": str(tmp_path / "pv")})
    trained = load_model(folder)
    metrics = ckpt.read_json(folder / ckpt.METRICS, "metrics")
    x = trained.normalize(pose_trajectories(poses).values)
    with torch.no_grad():
        mu, _ = trained.model.encode_poses(x[:, 0])
        err = (trained.model.decode_poses(mu) - x[:, 0]).pow(2).sum(-1)
    n_tr = metrics["splits"]["train"]["n"]
    assert n_tr == 60
    whole = float(err.mean().sqrt())
    parts = [metrics["splits"][s]["rmse"] for s in ("train", "val")]
    assert min(parts) - 1e-6 <= whole <= max(parts) + 1e-6  # folder RMSE is the per-pose RMSE

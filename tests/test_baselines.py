"""Baselines on the common interface: Parametric DMP, Rate-Invariant VAE."""

from __future__ import annotations

import numpy as np
import torch

from demospace.metrics import aligned_rmse
from demospace.models import build_model


def _curves(n: int = 12) -> torch.Tensor:
    t = torch.linspace(0, 1, 200, dtype=torch.float64)
    rows = [torch.stack([torch.sin(a * t), torch.cos(b * t) * a], dim=-1)
            for a, b in zip(np.linspace(1, 3, n), np.linspace(2, 1, n), strict=True)]
    return torch.stack(rows).float()


def test_parametric_dmp_full_rank_reproduces_its_own_dmp_rollouts() -> None:
    x = _curves()
    m = build_model("parametric_dmp", {"n_channels": 2, "latent_dim": 12, "n_weights": 10})
    m.fit(x)
    direct = m.rollout(m.dmp_parameters(x))  # DMP imitation without the PCA bottleneck
    assert np.allclose(m.reconstruct(x).numpy(), direct, atol=1e-4)
    assert aligned_rmse(x.numpy(), direct) < 0.1  # the DMPs imitate the curves
    low = build_model("parametric_dmp", {"n_channels": 2, "latent_dim": 1, "n_weights": 10})
    low.fit(x)
    z, logvar = low.encode(x)
    assert z.shape == (12, 1) and logvar is None
    assert aligned_rmse(x.numpy(), low.reconstruct(x).numpy()) > aligned_rmse(x.numpy(), direct)


def test_rate_invariant_warp_is_monotone_and_warped_reconstruction_applies_it() -> None:
    torch.manual_seed(0)
    m = build_model("rate_invariant_vae", {"n_channels": 2, "latent_dim": 2})
    x = _curves(4)
    gamma = m.warp_times(x)
    assert gamma.shape == (4, 200) and torch.all(gamma.diff(dim=1) >= 0)
    assert torch.allclose(gamma[:, 0], torch.zeros(4)) and torch.allclose(gamma[:, -1], torch.ones(4))
    canon = m.decode(m.encode(x)[0])
    assert torch.allclose(m.apply_warp(canon, torch.linspace(0, 1, 200).expand(4, 200)), canon, atol=1e-5)
    out = m.loss({"x": x})
    assert set(out) == {"loss", "recon", "kl"} and torch.isfinite(out["loss"])

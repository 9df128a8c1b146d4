"""Model architectures (Table A.1), loss terms, PCA against scikit-learn."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from sklearn.decomposition import PCA

from demospace.errors import ConfigError
from demospace.models import build_model
from demospace.regularizers import gaussian_reconstruction, kl_divergence


def test_beta_vae_shapes_follow_table_a1() -> None:
    m = build_model("beta_vae", {"n_channels": 7, "latent_dim": 3})
    convs = [c for c in m.encoder.convs if isinstance(c, torch.nn.Conv1d)]
    assert [c.out_channels for c in convs] == [16, 32, 64, 32]
    assert [c.stride[0] for c in convs] == [1, 2, 2, 2]
    assert all(c.kernel_size == (3,) and c.padding == (0,) for c in convs)
    assert m.encoder.out_length == 23
    assert m.encoder.mu.in_features == 32 * 23
    assert m.decoder.fc[0].out_features == 800 and m.decoder.start_length == 25
    dec_convs = [c for c in m.decoder.convs if isinstance(c, torch.nn.Conv1d)]
    assert [c.out_channels for c in dec_convs] == [20, 20, 7]
    x = torch.randn(5, 200, 7)
    mu, logvar = m.encode(x)
    assert mu.shape == logvar.shape == (5, 3)
    assert m.decode(mu).shape == (5, 200, 7)
    assert m.decode(mu, torch.linspace(0, 1, 37)).shape == (5, 37, 7)


def test_decode_at_grid_times_equals_grid_output() -> None:
    m = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    z = torch.randn(3, 2)
    assert torch.allclose(m.decode(z, torch.linspace(0, 1, 200)), m.decode(z), atol=1e-6)


def test_kl_and_reconstruction_by_hand() -> None:
    mu = torch.tensor([[1.0, -2.0]])
    logvar = torch.tensor([[0.0, math.log(4.0)]])
    # 0.5 * [(1 + 1 - 1 - 0) + (4 + 4 - 1 - ln 4)]
    assert torch.allclose(kl_divergence(mu, logvar), torch.tensor([0.5 * (1 + 7 - math.log(4))]))
    assert float(kl_divergence(torch.zeros(2, 3), torch.zeros(2, 3)).abs().max()) == 0
    x, y = torch.zeros(2, 4, 3), torch.ones(2, 4, 3)
    assert float(gaussian_reconstruction(x, y, 0.01)) == pytest.approx(300.0)


def test_beta_vae_loss_terms_and_beta_override() -> None:
    torch.manual_seed(0)
    m = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2, "beta": 0.5})
    x = torch.randn(4, 200, 2)
    torch.manual_seed(1)
    a = m.loss({"x": x})
    torch.manual_seed(1)
    b = m.loss({"x": x}, {"beta": 0.0})
    assert set(a) == {"loss", "recon", "kl"}
    assert torch.allclose(a["loss"], a["recon"] + 0.5 * a["kl"])
    assert torch.allclose(b["loss"], b["recon"])


def test_bad_architecture_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="n_steps"):
        build_model("beta_vae", {"n_channels": 2, "n_steps": 100})
    with pytest.raises(ConfigError, match="model.beta"):
        build_model("beta_vae", {"n_channels": 2, "beta": -1})
    with pytest.raises(ConfigError, match="unknown model family"):
        build_model("nope", {})


def test_pca_matches_sklearn() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 200, 2)).astype(np.float32)
    m = build_model("pca", {"n_channels": 2, "latent_dim": 4})
    m.fit(torch.from_numpy(x))
    ref = PCA(4).fit(x.reshape(30, -1))
    z, logvar = m.encode(torch.from_numpy(x))
    assert logvar is None
    expected = ref.inverse_transform(ref.transform(x.reshape(30, -1))).reshape(x.shape)
    assert np.allclose(m.decode(z).numpy(), expected, atol=1e-4)
    with pytest.raises(ConfigError, match="latent_dim"):
        build_model("pca", {"n_channels": 2, "latent_dim": 40}).fit(torch.from_numpy(x))

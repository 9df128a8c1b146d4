"""TimewarpVAE: the warper (eq. 3.4), its regulariser (eq. 3.5, A.6), A.8 init, ablations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from demospace.models import build_model
from demospace.nn.factorized import FactorizedDecoder
from demospace.nn.timewarp import invert_warp, warp, warp_basis
from demospace.regularizers import timewarp_penalty


def random_theta(seed: int, b: int = 4, k: int = 50, spread: float = 2.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(b, k, generator=g, dtype=torch.float64) * spread
    return k * torch.softmax(logits, dim=1)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 60), st.floats(0.1, 3.0))
def test_warp_is_monotone_bijective_and_matches_basis_form(seed: int, k: int, spread: float) -> None:
    theta = random_theta(seed, 3, k, spread)
    t = torch.linspace(0, 1, 1001, dtype=torch.float64)
    phi = warp(t, theta)
    assert torch.allclose(phi[:, 0], torch.zeros(3, dtype=phi.dtype))
    assert torch.allclose(phi[:, -1], torch.ones(3, dtype=phi.dtype))
    assert torch.all(phi.diff(dim=1) > 0)
    assert torch.allclose(phi, (warp_basis(t, k) @ theta.T).T)
    back = invert_warp(phi, theta)
    assert torch.allclose(back, t.expand(3, -1), atol=1e-9)


def test_penalty_is_zero_only_for_identity_and_symmetric_under_inversion() -> None:
    assert float(timewarp_penalty(torch.ones(2, 50)).abs().max()) == 0.0
    theta = random_theta(7, 3, 50)
    penalty = timewarp_penalty(theta)
    assert torch.all(penalty > 0)
    # A.6: the same integral of (psi' - 1) log psi' for psi = phi^-1, computed numerically
    # (exact for the piecewise-linear inverse when evaluated at its breakpoints phi(j/K))
    knots_t = torch.linspace(0, 1, 51, dtype=torch.float64)
    knots_s = warp(knots_t, theta)
    inv = invert_warp(knots_s, theta)
    ds, dt = knots_s.diff(dim=1), inv.diff(dim=1)
    exact = (ds * (dt / ds - 1) * torch.log(dt / ds)).sum(dim=1)
    assert torch.allclose(exact, penalty, rtol=1e-9)
    s = torch.linspace(0, 1, 200_001, dtype=torch.float64)
    slope = invert_warp(s, theta).diff(dim=1) / s.diff()
    assert torch.allclose(((slope - 1) * torch.log(slope)).mean(dim=1), penalty, rtol=1e-2)
    # and the forward integral directly
    t = torch.linspace(0, 1, 200_001, dtype=torch.float64)
    fwd = warp(t, theta).diff(dim=1) / t.diff()
    assert torch.allclose(((fwd - 1) * torch.log(fwd)).mean(dim=1), penalty, rtol=1e-3)


def test_a8_initialisation_spreads_crossings_over_the_range() -> None:
    torch.manual_seed(0)
    dec = FactorizedDecoder(3, 7)
    w, b = dec.g[0].weight[:, 0].detach(), dec.g[0].bias.detach()
    assert set(w.abs().unique().tolist()) == {10.0}
    assert 0.3 < float((w > 0).float().mean()) < 0.7
    cross = (-b / w).numpy()
    assert cross.min() >= -0.1 - 1e-6 and cross.max() <= 1.1 + 1e-6
    assert stats.kstest(cross, stats.uniform(loc=-0.1, scale=1.2).cdf).pvalue > 0.01


def test_g_grid_matches_exact_g() -> None:
    torch.manual_seed(0)
    exact = FactorizedDecoder(3, 7)
    gridded = FactorizedDecoder(3, 7, g_grid=512)
    gridded.load_state_dict(exact.state_dict())
    s, z = torch.rand(500), torch.randn(4, 3)
    with torch.no_grad():
        assert float((exact(s, z) - gridded(s, z)).abs().max()) < 1e-3 * float(exact(s, z).abs().mean())


def _params(model: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def test_ablation_switches_change_exactly_their_part() -> None:
    base = _params(build_model("timewarp_vae", {"n_channels": 7}))
    notw = _params(build_model("timewarp_vae", {"n_channels": 7, "warper": "identity"}))
    nonl = _params(build_model("timewarp_vae", {"n_channels": 7, "t_hidden": []}))
    assert {k for k in base if k not in notw} == {k for k in base if k.startswith("temporal.")}
    assert all(notw[k] == base[k] for k in notw)
    changed = {k for k in base if nonl.get(k) != base[k]} | {k for k in nonl if k not in base}
    assert changed and all(k.startswith("decoder.T.") for k in changed)
    assert nonl["decoder.T.0.weight"] == (7 * 64, 3)
    m = build_model("timewarp_vae", {"n_channels": 7, "warper": "identity"})
    x = torch.randn(2, 200, 7)
    assert torch.equal(m.timing(x), torch.ones(2, 50))
    assert "warp" not in m.loss({"x": x})


def test_architecture_shapes_follow_table_a1() -> None:
    m = build_model("timewarp_vae", {"n_channels": 7, "latent_dim": 3})
    assert m.encoder.out_length == 23 and m.temporal.out_length == 22
    assert m.temporal.logits.in_features == 64 * 22 and m.temporal.logits.out_features == 50
    assert [lin.out_features for lin in m.decoder.g if isinstance(lin, torch.nn.Linear)] == [500, 500, 64]
    assert [lin.out_features for lin in m.decoder.T if isinstance(lin, torch.nn.Linear)] == [200, 7 * 64]
    assert isinstance(m.decoder.g[1], torch.nn.ELU)
    x = torch.randn(5, 200, 7)
    theta = m.timing(x)
    assert torch.allclose(theta.mean(dim=1), torch.ones(5)) and torch.all(theta > 0)
    assert m.decode(m.encode(x)[0]).shape == (5, 200, 7)
    assert m.reconstruct_warped(x).shape == (5, 200, 7)
    assert m.interpolate(x[0], x[1], torch.tensor([0.0, 0.5, 1.0])).shape == (3, 200, 7)


def test_identity_warp_decodes_the_canonical_trajectory() -> None:
    m = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2})
    z = torch.randn(3, 2)
    assert torch.allclose(m.decode_warped(z, torch.ones(3, 50)), m.decode(z), atol=1e-5)


def test_loss_terms_and_subsampled_reconstruction_is_unbiased() -> None:
    torch.manual_seed(0)
    m = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "beta": 0.1, "g_grid": 256})
    x = torch.randn(8, 200, 2)
    out = m.loss({"x": x})
    assert set(out) == {"loss", "recon", "kl", "warp"}
    assert torch.allclose(out["loss"], out["recon"] + 0.1 * out["kl"] + 0.05 * out["warp"])
    m.eval()
    with torch.no_grad():  # fix the latent noise: logvar -> -inf
        m.encoder.logvar.bias.fill_(-60.0)
        m.encoder.logvar.weight.zero_()
        full = float(m.loss({"x": x})["recon"])
        m.config.recon_timesteps = 20
        sub = np.mean([float(m.loss({"x": x})["recon"]) for _ in range(200)])
    assert sub == pytest.approx(full, rel=0.03)


def test_short_training_lowers_the_loss() -> None:
    torch.manual_seed(0)
    t = torch.linspace(0, 1, 200)
    x = torch.stack([torch.sin(2 * torch.pi * t ** p) for p in np.linspace(0.7, 1.4, 16)])[..., None]
    x = torch.cat([x, x ** 2], dim=-1)
    m = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "g_grid": 128})
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(60):
        out = m.loss({"x": x})
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(float(out["recon"].detach()))
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_dtw_variant_loss_equals_squared_aligned_rmse() -> None:
    """TimewarpVAE-DTW's reconstruction term is the squared A-RMSE of the noisy
    canonical decode, times 1/sigma^2 (the same weighting as the metric)."""
    from demospace.metrics import aligned_rmse
    from demospace.models.timewarp_vae import dtw_reconstruction

    torch.manual_seed(0)
    x, y = torch.randn(5, 60, 3, dtype=torch.float64), torch.randn(5, 60, 3, dtype=torch.float64)
    y.requires_grad_(True)
    loss = dtw_reconstruction(x, y, 0.01)
    assert float(loss.detach()) == pytest.approx(aligned_rmse(x.numpy(), y.detach().numpy()) ** 2 / 0.01, rel=1e-9)
    loss.backward()
    assert y.grad is not None and torch.isfinite(y.grad).all()
    m = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "warper": "dtw"})
    assert m.temporal is None and set(m.loss({"x": torch.randn(3, 200, 2)})) == {"loss", "recon", "kl"}


@pytest.mark.slow
def test_trained_timewarp_model_round_trips_through_its_folder(tmp_path, wavy_npz) -> None:
    """`demospace train` with a TimewarpVAE config, then the folder reloads to identical outputs."""
    import subprocess
    import sys

    from demospace.trained import load_model

    cfg = tmp_path / "tw.yaml"
    cfg.write_text(f"""
data: {{source: {wavy_npz}, val_fraction: 0.25}}
model: {{family: timewarp_vae, latent_dim: 2, g_grid: 64}}
train: {{steps: 6, batch_size: 8, lr: 1.0e-3, timing_noise: 0.1, progress: false, tensorboard: false}}
out: {tmp_path / 'tw'}
""")
    proc = subprocess.run([sys.executable, "-m", "demospace", "train", str(cfg)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "A-RMSE warped" in proc.stdout
    a, b = load_model(tmp_path / "tw"), load_model(tmp_path / "tw")
    z = np.random.default_rng(0).normal(size=(3, 2))
    assert np.array_equal(a.decode(z), b.decode(z))
    x = a.normalize(np.load(wavy_npz)["test"])
    with torch.no_grad():
        assert torch.equal(a.model.reconstruct_warped(x), b.model.reconstruct_warped(x))
        assert torch.equal(a.model.timing(x), b.model.timing(x))


def test_saved_weights_reproduce_the_in_memory_model(tmp_path) -> None:
    """The folder written by the trainer decodes exactly like the model it trained."""
    from demospace.data import Normalizer
    from demospace.trained import TrainedModel
    from demospace.training import checkpoint as ckpt
    from demospace.training.trainer import TrainConfig, Trainer

    torch.manual_seed(0)
    model = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "g_grid": 64})
    x = torch.randn(8, 200, 2)
    Trainer(model, x, TrainConfig(steps=4, batch_size=4, progress=False, tensorboard=False), tmp_path).fit()
    fresh = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "g_grid": 64})
    ckpt.load_weights(fresh, tmp_path / "weights.safetensors")
    model.eval()
    fresh.eval()
    with torch.no_grad():
        z = torch.randn(3, 2)
        assert torch.equal(model.decode(z), fresh.decode(z))
        assert torch.equal(model.reconstruct_warped(x), fresh.reconstruct_warped(x))
    norm = Normalizer().fit(np.random.default_rng(0).normal(size=(4, 200, 2)), ["x", "y"])
    trained = TrainedModel(fresh, norm, {"family": "timewarp_vae"})
    assert np.allclose(trained.decode(z.numpy()), norm.inverse_transform(model.decode(z).detach().numpy()))


def test_knot_cache_follows_weight_updates() -> None:
    torch.manual_seed(0)
    dec = FactorizedDecoder(2, 2, g_grid=32).eval()
    s, z = torch.rand(10), torch.randn(3, 2)
    with torch.no_grad():
        before = dec(s, z)
        assert dec._knot_cache is not None and torch.equal(dec(s, z), before)  # cached in eval mode
        dec.g[0].bias.add_(0.5)  # an in-place update with a new version, like a weight load
        after = dec(s, z)
    assert not torch.allclose(after, before)
    assert torch.allclose(after, dec(s, z).detach())  # grad-enabled path agrees with the cache


def test_knot_cache_is_fresh_after_a_fused_adam_step() -> None:
    """torch's fused Adam updates the weights without bumping their versions: a score taken between
    steps (the trainer's validation: eval(), score, train()) must see the new g, not a cached one."""
    torch.manual_seed(0)
    dec = FactorizedDecoder(2, 2, g_grid=32)
    s, z = torch.rand(10), torch.randn(3, 2)
    opt = torch.optim.Adam(dec.parameters(), lr=0.1, fused=True)  # torch's own: no version bump
    dec.eval()
    with torch.no_grad():
        first = dec(s, z)
    dec.train()
    (dec(s, z) ** 2).sum().backward()
    versions = [p._version for p in dec.parameters()]
    opt.step()
    assert [p._version for p in dec.parameters()] == versions  # what made the cache stale
    dec.eval()
    with torch.no_grad():
        after = dec(s, z)
    assert not torch.allclose(after, first)
    torch.testing.assert_close(after, dec(s, z).detach())  # the uncached, grad-enabled path
    dec = dec.double()  # a dtype change: the knots are computed again in float64
    with torch.no_grad():
        in_double = dec(s.double(), z.double())
    assert in_double.dtype == torch.float64
    torch.testing.assert_close(in_double, dec(s.double(), z.double()).detach())

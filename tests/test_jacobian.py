"""Generator-Jacobian estimators (eq. 4.2, A.12), their cost-saving variants, and the pictures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from demospace.regularizers import (
    decode_with_jacobian,
    jacobian_fd,
    jacobian_jvp,
    sampled_directions,
    unit_directions,
)


def small_decoder(k: int = 4, out: int = 12) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(k, 16), nn.Tanh(), nn.Linear(16, out)).double()


def autograd_jacobian(f, z: torch.Tensor) -> torch.Tensor:
    """(B, k, out) by reverse-mode autograd, the oracle."""
    return torch.stack([torch.autograd.functional.jacobian(f, zi[None])[0, :, 0].T for zi in z])


def test_fd_and_jvp_match_autograd() -> None:
    dec = small_decoder()
    g = lambda zz: torch.sigmoid(dec(zz))  # noqa: E731
    z = torch.randn(5, 4, dtype=torch.float64)
    exact = autograd_jacobian(g, z)
    dirs = unit_directions(5, 4, torch.float64)
    assert torch.allclose(jacobian_fd(g, z, dirs, eps=1e-6), exact, atol=1e-6)
    assert torch.allclose(jacobian_fd(g, z, dirs, eps=1e-3), exact, atol=1e-3)  # the A.12 epsilon
    assert torch.allclose(jacobian_jvp(g, z, dirs), exact, atol=1e-12)


def test_fd_jacobian_of_image_decoder_matches_autograd() -> None:
    from demospace.nn.image import ImageDecoder

    torch.manual_seed(1)
    dec = ImageDecoder(16, 1, 3).double()
    g = lambda zz: torch.sigmoid(dec(zz)).reshape(len(zz), -1)  # noqa: E731
    z = torch.randn(2, 3, dtype=torch.float64)
    exact = autograd_jacobian(g, z)
    assert torch.allclose(jacobian_fd(g, z, unit_directions(2, 3, torch.float64), eps=1e-7), exact, atol=1e-6)


@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_estimators_agree(norm: str) -> None:
    dec = small_decoder()
    z = torch.randn(6, 4, dtype=torch.float64)
    exact = autograd_jacobian(lambda zz: torch.sigmoid(dec(zz)), z)
    want = exact.abs().sum((1, 2)) if norm == "l1" else exact.pow(2).sum((1, 2))
    kw = {"norm": norm, "mean": torch.sigmoid, "eps": 1e-7}
    for detach in (True, False):
        for method in ("fd", "jvp"):
            out, pen = decode_with_jacobian(dec, z, method=method, detach=detach, **kw)
            assert torch.allclose(pen, want, rtol=1e-5), (method, detach)
            assert torch.allclose(out, dec(z))
    # sampled: unbiased; the mean over many draws approaches the full value
    torch.manual_seed(0)
    draws = torch.stack([decode_with_jacobian(dec, z, method="sampled", columns=1, **kw)[1] for _ in range(3000)])
    assert torch.allclose(draws.mean(0), want, rtol=0.05)
    draws2 = torch.stack([decode_with_jacobian(dec, z, method="sampled", columns=2, **kw)[1] for _ in range(1500)])
    assert torch.allclose(draws2.mean(0), want, rtol=0.05)
    assert draws2.var(0).sum() < draws.var(0).sum()  # more columns, less variance
    assert torch.allclose(decode_with_jacobian(dec, z, method="sampled", columns=4, **kw)[1], want, rtol=1e-5)


def test_sampled_directions_are_distinct_unit_vectors() -> None:
    d = sampled_directions(50, 6, 3, torch.Generator().manual_seed(0))
    assert d.shape == (50, 3, 6) and (d.sum(-1) == 1).all() and (d.sum(1) <= 1).all()
    with pytest.raises(ValueError, match="k must be"):
        sampled_directions(2, 3, 4)


def test_detach_decides_whether_the_penalty_reaches_the_encoder() -> None:
    dec = small_decoder()
    for method in ("fd", "jvp", "sampled"):
        grads = {}
        for detach in (True, False):
            z = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
            out, pen = decode_with_jacobian(dec, z, method=method, detach=detach, mean=torch.sigmoid)
            dec.zero_grad()
            pen.sum().backward()
            grads[detach] = z.grad
            assert dec[0].weight.grad.abs().sum() > 0  # always trains the decoder
        assert grads[True] is None and grads[False].abs().sum() > 0, method


def test_penalty_trains_a_trajectory_style_decoder() -> None:
    dec = nn.Sequential(nn.Linear(2, 32), nn.Tanh(), nn.Linear(32, 20 * 3))
    opt = torch.optim.Adam(dec.parameters(), lr=1e-2)
    z = torch.randn(16, 2)
    first = None
    for _ in range(60):
        _, pen = decode_with_jacobian(lambda zz: dec(zz).reshape(-1, 20, 3), z, method="sampled")
        loss = pen.mean()
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_jacobian_picture_and_cli(tmp_path) -> None:
    from demospace.cli import app
    from demospace.images.training import train_image_vae
    from demospace.viz.jacobian import jacobian_columns, plot_jacobian_columns

    pytest.importorskip("skimage")
    folder = train_image_vae({"latent_dim": 3}, {"steps": 2, "batch_size": 4, "progress": False, "tensorboard": False},
                             {"source": "images:patches", "options": {"n_patches": 8, "images": ["camera"]},
                              "val_fraction": 0}, tmp_path / "m")
    # a 16x16 model cannot take 64x64 three-dots images: the CLI says so in one line
    runner = CliRunner()
    res = runner.invoke(app, ["jacobian", str(folder), "three_dots:1,2,3,4,5,6", "--out", str(tmp_path / "j.png")])
    assert res.exit_code == 2 and "this model takes (1, 16, 16)" in res.output and "Traceback" not in res.output
    img = np.random.default_rng(0).random((16, 16)).astype(np.float32)
    np.save(tmp_path / "img.npy", img)
    res = runner.invoke(app, ["jacobian", str(folder), str(tmp_path / "img.npy"), "--out", str(tmp_path / "j.png"),
                              "--traversals", str(tmp_path / "t.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "j.png").stat().st_size > 0 and (tmp_path / "t.png").stat().st_size > 0
    res = runner.invoke(app, ["jacobian", str(tmp_path / "nope"), "x.png"])
    assert res.exit_code == 2 and "no such model folder" in res.output
    from demospace.images.training import load_image_model

    m = load_image_model(folder)
    z, cols, norms = jacobian_columns(m, img[None])
    assert cols.shape == (3, 1, 16, 16) and np.allclose(norms, np.sqrt((cols ** 2).sum((1, 2, 3))))
    _, drawn = plot_jacobian_columns(m, img[None], tmp_path / "k.png", n_columns=2)
    assert len(drawn) == 2 and drawn[0] >= drawn[1] == pytest.approx(np.sort(norms)[-2])


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")  # FastICA on a few hundred patches
def test_image_bases_command(tmp_path) -> None:
    pytest.importorskip("skimage")
    from demospace.cli import app
    from demospace.viz.jacobian import linear_bases

    patches = np.random.default_rng(0).random((500, 1, 16, 16))
    bases = linear_bases(patches, n_pca=5, n_ica=8, n_show=4)
    assert bases["PCA"].shape == (5, 1, 16, 16) and bases["ICA (8)"].shape == (4, 1, 16, 16)
    res = CliRunner().invoke(app, ["image-bases", "--n-patches", "1000", "--n-ica", "8", "--out",
                                   str(tmp_path / "b.png"), "--model", "no-equals-sign"])
    assert res.exit_code == 2 and "NAME=FOLDER" in res.output
    res = CliRunner().invoke(app, ["image-bases", "--n-patches", "300", "--n-ica", "4", "--out",
                                   str(tmp_path / "b.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b.png").stat().st_size > 0


@pytest.mark.parametrize("family, extra", [("beta_vae", {}), ("timewarp_vae", {"g_grid": 64})])
def test_jacobian_option_trains_trajectory_models(tmp_path, family: str, extra: dict) -> None:
    """The generic penalty on beta-VAE and TimewarpVAE (section 5.2): it trains, and it lowers
    ||J(z)||_1 of the decoded trajectories against the same run without it."""
    from conftest import wavy

    from demospace.models import build_model
    from demospace.training.trainer import TrainConfig, Trainer

    x = torch.from_numpy(wavy(16, steps=200).values).float()
    norms = {}
    for gamma in (0.0, 1.0):
        torch.manual_seed(0)
        model = build_model(family, {"latent_dim": 2, "n_steps": 200, "n_channels": 2, "jacobian_gamma": gamma,
                                     "jacobian": "fd", **extra})
        cfg = TrainConfig(steps=40, batch_size=8, lr=1e-3, anneal={"jacobian_gamma": 10} if gamma else {},
                          progress=False, tensorboard=False)
        (tmp_path / f"{family}{gamma}").mkdir()
        Trainer(model, x, cfg, tmp_path / f"{family}{gamma}").fit()
        log = (tmp_path / f"{family}{gamma}" / "log.jsonl").read_text().splitlines()
        last = json.loads(log[-1])
        assert np.isfinite(last["loss"]) and (("jacobian" in last) == bool(gamma))
        with torch.no_grad():
            z = model.encode(x)[0]
        _, pen = decode_with_jacobian(model.decode, z, method="fd")
        norms[gamma] = float(pen.mean().detach())
    assert norms[1.0] < 0.5 * norms[0.0]


def separate_calls_loss(dec, encoder, x: torch.Tensor, directions: torch.Tensor, eps: float,
                        scale: float) -> torch.Tensor:
    """The reference's detached JL1 loss written out with three decoder calls: g(z) for the
    reconstruction, g(z.detach()) and g(z.detach() + eps v) for the penalty (the oracle)."""
    z = encoder(x)
    recon = (dec(z) - x.sum(1, keepdim=True)).pow(2).sum()
    at = z.detach()
    cols = (torch.sigmoid(dec(at.unsqueeze(1) + eps * directions)) - torch.sigmoid(dec(at)).unsqueeze(1)) / eps
    return recon + 0.3 * scale * cols.abs().sum((1, 2)).sum()


@pytest.mark.parametrize("method, columns", [("fd", None), ("sampled", 1), ("sampled", 3)])
def test_the_detached_penalty_sharing_the_base_call_gives_the_separate_calls_gradients(method: str, columns) -> None:
    """decode_with_jacobian(detach=True) runs the decoder once for g(z) and the penalty's base point;
    every gradient (decoder weights and, through z, the encoder's) equals the three-call oracle's."""
    torch.manual_seed(3)
    dec = small_decoder()
    encoder = nn.Linear(5, 4).double()
    x = torch.randn(7, 5, dtype=torch.float64)
    grads = []
    for shared in (True, False):
        dec.zero_grad(), encoder.zero_grad()
        gen = torch.Generator().manual_seed(0)
        if shared:
            z = encoder(x)
            out, pen = decode_with_jacobian(dec, z, method=method, columns=columns, mean=torch.sigmoid,
                                            generator=gen)
            loss = (out - x.sum(1, keepdim=True)).pow(2).sum() + 0.3 * pen.sum()
        else:
            dirs = (sampled_directions(7, 4, columns, gen, torch.float64) if method == "sampled"
                    else unit_directions(7, 4, torch.float64))
            loss = separate_calls_loss(dec, encoder, x, dirs, 1e-3, 4 / columns if columns else 1.0)
        loss.backward()
        grads.append([p.grad.clone() for p in [*dec.parameters(), *encoder.parameters()]])
    for got, want in zip(*grads, strict=True):
        assert torch.allclose(got, want, rtol=1e-10, atol=1e-12)


def test_the_shared_base_call_of_an_image_vae_matches_separate_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same for the Table A.2 image VAE (channels-last, ReLUs in place), in float64: in float32 the
    two differ by up to 1e-3 relative, since the kernels round differently at another batch size and
    the finite difference divides that by eps = 1e-3."""
    import demospace.regularizers as regularizers
    from demospace.models import build_model

    x = (torch.rand(6, 1, 64, 64, generator=torch.Generator().manual_seed(0)) > 0.9).double()
    grads = []
    for share in (True, False):
        monkeypatch.setattr(regularizers, "SHARE_BASE_CALL", share)
        torch.manual_seed(0)
        model = build_model("image_vae", {"latent_dim": 4, "jacobian_gamma": 0.1, "jacobian": "fd"}).double()
        model.loss({"x": x})["loss"].backward()
        grads.append([p.grad for p in model.parameters()])
    for got, want in zip(*grads, strict=True):
        assert torch.allclose(got, want, rtol=1e-10, atol=1e-12 * float(want.abs().max()))


def test_the_shared_base_call_without_gradients_gives_the_same_values() -> None:
    dec = small_decoder()
    z = torch.randn(5, 4, dtype=torch.float64)
    with_grad = decode_with_jacobian(dec, z.requires_grad_(), method="fd", mean=torch.sigmoid)
    with torch.no_grad():
        without = decode_with_jacobian(dec, z, method="fd", mean=torch.sigmoid)
    for a, b in zip(with_grad, without, strict=True):
        assert torch.equal(a.detach(), b)


def _encoder_decoder_loss(share: bool, monkeypatch: pytest.MonkeyPatch):
    import demospace.regularizers as regularizers

    monkeypatch.setattr(regularizers, "SHARE_BASE_CALL", share)
    torch.manual_seed(0)
    dec, encoder = small_decoder(), nn.Linear(5, 4).double()
    x = torch.randn(6, 5, dtype=torch.float64)

    def loss(weight: torch.Tensor) -> torch.Tensor:
        z = torch.nn.functional.linear(x, weight, encoder.bias)
        out, pen = decode_with_jacobian(dec, z, method="fd", mean=torch.sigmoid)
        return (out - 1).pow(2).sum() + 0.3 * pen.sum()

    return loss, encoder.weight.detach().clone()


def test_the_shared_base_call_under_torch_func_matches_separate_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """torch.func.grad and forward-mode jvp of a loss that uses the detached penalty: the shared call
    steps aside (a wrapped or dual z), so both agree with the three-call version."""
    from torch.func import grad, jvp

    results = []
    for share in (True, False):
        loss, w = _encoder_decoder_loss(share, monkeypatch)
        results.append((grad(loss)(w), jvp(loss, (w,), (torch.ones_like(w),))[1]))
    for a, b in zip(*results, strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_the_shared_base_call_refuses_a_second_derivative(monkeypatch: pytest.MonkeyPatch) -> None:
    loss, w = _encoder_decoder_loss(True, monkeypatch)
    w.requires_grad_()
    with pytest.raises(RuntimeError, match="SHARE_BASE_CALL = False"):
        torch.autograd.grad(loss(w), w, create_graph=True)
    loss, w = _encoder_decoder_loss(False, monkeypatch)
    w.requires_grad_()
    (g,) = torch.autograd.grad(loss(w), w, create_graph=True)
    assert g.pow(2).sum().requires_grad  # the separate calls differentiate twice

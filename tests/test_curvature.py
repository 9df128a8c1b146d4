"""The CurvVAE curvature penalty (dissertation 2.3.1, eq. 2.1) and its TimewarpVAE option."""

from __future__ import annotations

import pytest
import torch

from demospace.errors import ConfigError
from demospace.models import build_model
from demospace.regularizers import (
    curvature_loss,
    curvature_penalty,
    gaussian_latent_points,
    latent_spread,
    shell_directions,
)


def circle(radius: float):
    """A decoder mapping the line z (N, 1) onto the circle of `radius` (arc length R per unit z)."""
    return lambda z: torch.cat([radius * torch.cos(z), radius * torch.sin(z)], dim=1)


def test_shell_directions_have_the_radius() -> None:
    h = shell_directions(1000, 3, 0.25, torch.Generator().manual_seed(0))
    assert torch.allclose(h.norm(dim=1), torch.full((1000,), 0.25), atol=1e-6)
    assert h.mean(0).abs().max() < 0.03  # no preferred direction


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_affine_decoder_has_zero_curvature(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(1)
    w = torch.randn(3, 7, generator=g, dtype=dtype)
    z = torch.randn(400, 3, generator=g, dtype=dtype)
    curv = curvature_penalty(lambda zz: zz @ w + 2.0, z, 0.01, generator=g)
    assert curv.shape == (400,)
    assert float(curv.max()) < (1e-3 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("radius", [0.3, 1.0, 2.5, 10.0])
@pytest.mark.parametrize("average", [False, True])
def test_line_onto_circle_gives_one_over_r_squared(radius: float, average: bool) -> None:
    z = torch.linspace(-3, 3, 200, dtype=torch.float64).reshape(-1, 1)
    curv = curvature_penalty(circle(radius), z, 0.01, average_denominator=average,
                             generator=torch.Generator().manual_seed(0))
    assert torch.allclose(curv, torch.full_like(curv, 1 / radius**2), rtol=1e-4)
    # float32, the models' precision, at the default radius: within 1 %
    curv32 = curvature_penalty(circle(radius), z.float(), 0.01, generator=torch.Generator().manual_seed(0))
    assert float(curv32.mean()) == pytest.approx(1 / radius**2, rel=0.01)


def test_curvature_is_invariant_to_latent_scaling() -> None:
    """Extrinsic curvature, not a Hessian: stretching the latent axis changes nothing."""
    z = torch.linspace(-1, 1, 50, dtype=torch.float64).reshape(-1, 1)
    g = torch.Generator().manual_seed(0)
    a = curvature_penalty(circle(2.0), z, 0.01, generator=g)
    b = curvature_penalty(lambda zz: circle(2.0)(zz / 10.0), z * 10.0, 0.1, generator=g)
    assert torch.allclose(a, b, rtol=1e-6)


def test_gradient_flows_to_decoder_parameters_not_to_z() -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 32), torch.nn.Tanh(), torch.nn.Linear(32, 7))
    z = torch.randn(64, 3, requires_grad=True)
    curvature_penalty(net, z * 1.0).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())
    assert z.grad is None  # detach_z: only the decoder is regularised (as the reference code)
    z.grad = None
    curvature_penalty(net, z * 1.0, detach_z=False).mean().backward()
    assert z.grad is not None and z.grad.abs().sum() > 0


def test_detaching_lengths_keeps_the_value() -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))
    z = torch.randn(20, 2)
    a = curvature_penalty(net, z, generator=torch.Generator().manual_seed(3))
    b = curvature_penalty(net, z, detach_lengths=False, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_time_input_is_held_fixed_and_not_penalised() -> None:
    calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def g(zz: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
        calls.append((zz.clone(), tt.clone()))
        # straight in z, strongly curved in t: the penalty must not see the time curvature
        return torch.stack([zz[:, 0] + zz[:, 1], 5 * torch.sin(10 * tt), zz[:, 1] * tt], dim=1)

    z = torch.randn(30, 2)
    t = torch.rand(30)
    val = curvature_loss(g, z, t, radius=0.05)
    assert len(calls) == 3
    for _, tt in calls:
        assert torch.equal(tt, t)
    (zm, _), (z0, _), (zp, _) = calls
    assert torch.equal(z0, z)
    assert torch.allclose(zp - z0, z0 - zm, atol=1e-6)
    assert torch.allclose((zp - z0).norm(dim=1), torch.full((30,), 0.05), atol=1e-5)
    assert float(val) < 1e-3


def test_gaussian_points_and_relative_radius() -> None:
    g = torch.Generator().manual_seed(0)
    z = torch.randn(2000, 3, generator=g) * torch.tensor([1.0, 2.0, 3.0]) + 5
    pts = gaussian_latent_points(z, 4000, g)
    assert pts.shape == (4000, 3)
    assert torch.allclose(pts.mean(0), z.mean(0), atol=0.15)
    assert torch.allclose(pts.std(0), z.std(0), rtol=0.05)
    assert float(latent_spread(z)) == pytest.approx(14 ** 0.5, rel=0.05)
    seen: list[int] = []

    def g_rec(zz: torch.Tensor, tt: torch.Tensor | None) -> torch.Tensor:
        seen.append(zz.shape[0])
        assert tt is not None and tt.shape == (64,) and float(tt.min()) >= 0 and float(tt.max()) <= 1
        return zz * 2

    curvature_loss(g_rec, z[:10], torch.zeros(10), points="gaussian", n_points=64, relative=True)
    assert seen == [64, 64, 64]
    with pytest.raises(ValueError, match="points"):
        curvature_loss(g_rec, z[:10], points="grid")


@pytest.mark.slow
def test_timewarp_curvature_option() -> None:
    x = torch.randn(4, 200, 2)
    base = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "g_grid": 64})
    assert set(base.loss({"x": x})) == {"loss", "recon", "kl", "warp"}
    assert "gamma" in base.annealable
    torch.manual_seed(0)
    m = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "g_grid": 64, "gamma": 1e-3})
    terms = m.loss({"x": x})
    assert set(terms) == {"loss", "recon", "kl", "warp", "curv"}
    assert float(terms["curv"].detach()) >= 0
    expected = terms["recon"] + 0.01 * terms["kl"] + 0.05 * terms["warp"] + 1e-3 * terms["curv"]
    assert torch.allclose(terms["loss"], expected)
    terms["loss"].backward()
    assert m.decoder.T[0].weight.grad is not None
    off = m.loss({"x": x}, {"gamma": 0.0})  # annealed to 0: logged, not added
    assert torch.allclose(off["loss"], off["recon"] + 0.01 * off["kl"] + 0.05 * off["warp"])
    dtw = build_model("timewarp_vae", {"n_channels": 2, "latent_dim": 2, "warper": "dtw", "gamma": 1e-3})
    assert "curv" in dtw.loss({"x": torch.randn(2, 200, 2)})
    with pytest.raises(ConfigError, match="model.gamma"):
        build_model("timewarp_vae", {"n_channels": 2, "gamma": -1.0})
    with pytest.raises(ConfigError, match="model.curv_points"):
        build_model("timewarp_vae", {"n_channels": 2, "curv_points": "grid"})

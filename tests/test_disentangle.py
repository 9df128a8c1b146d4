"""The disentanglement baselines' loss terms (issue 9) against values computed by hand.

Reference values are computed independently of the module: explicit Python loops over a
tiny batch (3-4 points, 2-3 latent dimensions) with `math`, or numpy / scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm
from torch import nn

from demospace.config import from_mapping
from demospace.errors import ConfigError
from demospace.models import disentangle as dis
from demospace.training.schedules import annealed_weights

torch.set_num_threads(1)


@dataclass
class Cfg:
    """The image-VAE config fields the regularisers read (defaults: the contract's)."""

    latent_dim: int = 3
    beta: float = 4.0
    objective: str = "beta"
    capacity: float = 25.0
    capacity_gamma: float = 1000.0
    factor_gamma: float = 30.0
    dip_lambda_od: float = 5.0
    dip_lambda_d: float = 50.0
    tc_beta: float = 4.0
    dataset_size: int = 500_000
    discriminator_lr: float = 1e-4

    def check(self) -> None:
        dis.check_config(self)


class StandIn:
    """What `regularizer_terms` needs of the image VAE: config, weight(), discriminator."""

    def __init__(self, discriminator: nn.Module | None = None, **kw: object) -> None:
        self.config = Cfg(**kw)
        self.discriminator = discriminator

    def weight(self, name: str, weights: dict[str, float] | None) -> float:
        if weights is not None and name in weights:
            return float(weights[name])
        return float(getattr(self.config, name))


# a tiny batch: 4 points, 3 latent dimensions
MU = [[0.5, -1.0, 0.2], [1.5, 0.3, -0.7], [-0.4, 0.8, 1.1], [0.0, -0.2, 0.4]]
LOGVAR = [[-1.0, 0.2, -0.5], [0.3, -0.8, 0.0], [-0.2, -1.5, 0.6], [0.1, 0.4, -0.3]]
Z = [[0.7, -0.6, 0.1], [1.1, 0.2, -1.2], [-0.9, 0.5, 1.8], [0.3, 0.1, 0.0]]


def tensors() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return (torch.tensor(MU, dtype=torch.float64), torch.tensor(LOGVAR, dtype=torch.float64),
            torch.tensor(Z, dtype=torch.float64))


def hand_kl(mu: list[list[float]], logvar: list[list[float]]) -> list[float]:
    return [0.5 * sum(m * m + math.exp(lv) - 1.0 - lv for m, lv in zip(mr, lr, strict=True))
            for mr, lr in zip(mu, logvar, strict=True)]


def hand_log_normal(x: float, m: float, lv: float) -> float:
    return -0.5 * (math.log(2 * math.pi) + lv + (x - m) ** 2 / math.exp(lv))


def terms(objective: str, weights: dict[str, float] | None = None, discriminator: nn.Module | None = None,
          **kw: object) -> dict[str, torch.Tensor]:
    mu, logvar, z = tensors()
    model = StandIn(discriminator, objective=objective, **kw)
    return dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z, weights=weights)


# --- beta-VAE and AnnealedVAE ------------------------------------------------------------

def test_beta_term_is_beta_times_mean_kl() -> None:
    kl = sum(hand_kl(MU, LOGVAR)) / 4
    out = terms("beta")
    assert out["kl"].item() == pytest.approx(kl, rel=1e-12)
    assert out["reg"].item() == pytest.approx(4.0 * kl, rel=1e-12)
    assert terms("beta", {"beta": 0.5})["reg"].item() == pytest.approx(0.5 * kl, rel=1e-12)


@pytest.mark.parametrize("capacity", [0.0, 1.0, 2.5, 25.0])
def test_annealed_term_is_gamma_abs_kl_minus_capacity(capacity: float) -> None:
    kls = hand_kl(MU, LOGVAR)
    mean_kl = sum(kls) / 4
    out = terms("annealed", {"capacity": capacity})
    assert out["reg"].item() == pytest.approx(1000.0 * abs(mean_kl - capacity), rel=1e-12)
    assert out["capacity"].item() == capacity
    # eq. 8 read per data point: differs when the batch's KLs straddle C
    per = dis.annealed_capacity_term(torch.tensor(kls), capacity, 1000.0, per_sample=True)
    assert per.item() == pytest.approx(1000.0 * sum(abs(k - capacity) for k in kls) / 4, rel=1e-6)


def test_annealed_uses_config_capacity_without_schedule() -> None:
    mean_kl = sum(hand_kl(MU, LOGVAR)) / 4
    assert terms("annealed")["reg"].item() == pytest.approx(1000.0 * abs(mean_kl - 25.0), rel=1e-12)


def test_capacity_schedule_matches_disentanglement_lib_anneal() -> None:
    """train.anneal.capacity = 100000: C = min(c_max, c_max * step / threshold)."""
    mean_kl = sum(hand_kl(MU, LOGVAR)) / 4
    for step in (0, 1, 4_000, 50_000, 100_000, 300_000):
        w = annealed_weights(step, {"capacity": 25.0}, {"capacity": dis.CAPACITY_ITERATION_THRESHOLD})
        c = min(25.0, 25.0 * step / 100_000)
        assert w["capacity"] == pytest.approx(c)
        assert terms("annealed", w)["reg"].item() == pytest.approx(1000.0 * abs(mean_kl - c), rel=1e-12)


# --- DIP-VAE -----------------------------------------------------------------------------

def hand_cov(mu: list[list[float]], var: list[list[float]] | None = None) -> list[list[float]]:
    b, d = len(mu), len(mu[0])
    mean = [sum(mu[n][i] for n in range(b)) / b for i in range(d)]
    cov = [[sum((mu[n][i] - mean[i]) * (mu[n][j] - mean[j]) for n in range(b)) / b for j in range(d)]
           for i in range(d)]
    if var is not None:
        for i in range(d):
            cov[i][i] += sum(var[n][i] for n in range(b)) / b
    return cov


def hand_dip(cov: list[list[float]], lod: float, ld: float) -> tuple[float, float, float]:
    d = len(cov)
    off = sum(cov[i][j] ** 2 for i in range(d) for j in range(d) if i != j)
    diag = sum((cov[i][i] - 1.0) ** 2 for i in range(d))
    return lod * off + ld * diag, off, diag


def test_dip_i_penalises_covariance_of_means() -> None:
    cov = hand_cov(MU)
    np.testing.assert_allclose(cov, np.cov(np.array(MU).T, bias=True), rtol=1e-12)
    pen, off, diag = hand_dip(cov, 5.0, 50.0)
    out = terms("dip_i")
    np.testing.assert_allclose(dis.dip_covariance(tensors()[0]).numpy(), cov, rtol=1e-12)
    assert out["dip_offdiag"].item() == pytest.approx(off, rel=1e-12)
    assert out["dip_diag"].item() == pytest.approx(diag, rel=1e-12)
    assert out["reg"].item() == pytest.approx(sum(hand_kl(MU, LOGVAR)) / 4 + pen, rel=1e-12)


def test_dip_ii_penalises_covariance_of_encoder_distribution() -> None:
    var = [[math.exp(v) for v in row] for row in LOGVAR]
    cov = hand_cov(MU, var)
    pen, off, diag = hand_dip(cov, 5.0, 5.0)
    out = terms("dip_ii", dip_lambda_d=5.0)
    mu, logvar, _ = tensors()
    np.testing.assert_allclose(dis.dip_covariance(mu, logvar).numpy(), cov, rtol=1e-12)
    assert out["dip_offdiag"].item() == pytest.approx(off, rel=1e-12)  # off-diagonal: Cov[mu] only
    assert out["dip_diag"].item() == pytest.approx(diag, rel=1e-12)
    assert out["reg"].item() == pytest.approx(sum(hand_kl(MU, LOGVAR)) / 4 + pen, rel=1e-12)


def test_dip_identity_covariance_costs_nothing() -> None:
    assert dis.dip_penalty(torch.eye(3), 5.0, 50.0)["dip"].item() == 0.0


# --- beta-TCVAE --------------------------------------------------------------------------

def hand_mws(mu: list[list[float]], logvar: list[list[float]], z: list[list[float]], n_data: int) -> dict:
    """The MWS estimator by explicit double loops over the batch (samples i, encoders j)."""
    m, d = len(z), len(z[0])
    log_nm = math.log(n_data * m)
    out = {"log_qz_x": [], "log_qz": [], "log_qz_prod": [], "log_pz": []}
    for i in range(m):
        out["log_qz_x"].append(sum(hand_log_normal(z[i][k], mu[i][k], logvar[i][k]) for k in range(d)))
        joint = sum(math.exp(sum(hand_log_normal(z[i][k], mu[j][k], logvar[j][k]) for k in range(d)))
                    for j in range(m))
        out["log_qz"].append(math.log(joint) - log_nm)
        out["log_qz_prod"].append(sum(
            math.log(sum(math.exp(hand_log_normal(z[i][k], mu[j][k], logvar[j][k])) for j in range(m))) - log_nm
            for k in range(d)))
        out["log_pz"].append(sum(hand_log_normal(z[i][k], 0.0, 0.0) for k in range(d)))
    return out


@pytest.mark.parametrize("n_data", [4, 10, 500_000])
def test_mws_log_densities_match_double_loop(n_data: int) -> None:
    mu, logvar, z = tensors()
    got = dis.mws_log_densities(z, mu, logvar, n_data)
    want = hand_mws(MU, LOGVAR, Z, n_data)
    for key, values in want.items():
        np.testing.assert_allclose(got[key].numpy(), values, rtol=1e-12, err_msg=key)


def test_tcvae_term_is_kl_plus_beta_minus_one_tc() -> None:
    h = hand_mws(MU, LOGVAR, Z, 500_000)
    tc = sum(a - b for a, b in zip(h["log_qz"], h["log_qz_prod"], strict=True)) / 4
    mi = sum(a - b for a, b in zip(h["log_qz_x"], h["log_qz"], strict=True)) / 4
    dwkl = sum(a - b for a, b in zip(h["log_qz_prod"], h["log_pz"], strict=True)) / 4
    kl = sum(hand_kl(MU, LOGVAR)) / 4
    out = terms("tcvae")
    assert out["tc"].item() == pytest.approx(tc, rel=1e-12)
    assert out["mi"].item() == pytest.approx(mi, rel=1e-12)
    assert out["dwkl"].item() == pytest.approx(dwkl, rel=1e-12)
    assert out["reg"].item() == pytest.approx(kl + 3.0 * tc, rel=1e-12)
    assert terms("tcvae", {"tc_beta": 1.0})["reg"].item() == pytest.approx(kl, rel=1e-12)  # beta = 1: the VAE


def test_mws_with_whole_dataset_in_batch_is_the_mixture_density_minus_log_n() -> None:
    """N = M: MWS weights every batch member 1/(NM), so its log q(z) is the exact log density of
    the mixture (1/N) sum_n q(z|x_n) (scipy) minus log N, and likewise for each marginal."""
    mu, logvar, z = tensors()
    got = dis.mws_log_densities(z, mu, logvar, dataset_size=4)
    sd = np.exp(0.5 * np.array(LOGVAR))
    for i, zi in enumerate(Z):
        mix = np.mean([np.prod(norm.pdf(zi, MU[j], sd[j])) for j in range(4)])
        marg = [np.mean([norm.pdf(zi[k], MU[j][k], sd[j][k]) for j in range(4)]) for k in range(3)]
        assert got["log_qz"][i].item() == pytest.approx(math.log(mix) - math.log(4), rel=1e-10)
        assert got["log_qz_prod"][i].item() == pytest.approx(sum(math.log(m) - math.log(4) for m in marg), rel=1e-10)


def test_decomposition_for_one_point_and_for_identical_encodings() -> None:
    """One data point: q(z) = q(z|x), so MI = TC = 0 and the dimension-wise KL is the whole
    Monte-Carlo KL. Every point encoded alike (N = M = 4): the MWS offsets alone remain,
    MI = log N and TC = (d - 1) log N."""
    mu, logvar, z = tensors()
    one = dis.tc_decomposition(z[:1], mu[:1], logvar[:1], dataset_size=1)
    assert abs(one["mi"].item()) < 1e-12 and abs(one["tc"].item()) < 1e-12
    kl_mc = sum(hand_log_normal(Z[0][k], MU[0][k], LOGVAR[0][k]) - hand_log_normal(Z[0][k], 0, 0) for k in range(3))
    assert one["dwkl"].item() == pytest.approx(kl_mc, rel=1e-12)
    same = dis.tc_decomposition(z, mu[:1].expand(4, 3), logvar[:1].expand(4, 3), dataset_size=4)
    assert same["mi"].item() == pytest.approx(math.log(4), rel=1e-12)
    assert same["tc"].item() == pytest.approx(2 * math.log(4), rel=1e-12)


def test_decomposition_adds_up_to_the_kl_in_expectation() -> None:
    """Eq. 2: the MWS pieces sum to the Monte-Carlo KL on every batch, whose mean over draws
    z ~ q(z|x) is the analytic KL. With N = M, TC - (d - 1) log N and MI - log N are the exact
    mixture's terms (unbiased), so their means lie in [0, inf) and [0, log N]."""
    mu, logvar, _ = tensors()
    g = torch.Generator().manual_seed(0)
    sums, tcs, mis = [], [], []
    for _ in range(4000):
        z = mu + torch.randn(mu.shape, generator=g, dtype=mu.dtype) * (0.5 * logvar).exp()
        parts = dis.tc_decomposition(z, mu, logvar, dataset_size=4)
        ld = dis.mws_log_densities(z, mu, logvar, dataset_size=4)
        total = parts["mi"] + parts["tc"] + parts["dwkl"]
        assert total.item() == pytest.approx((ld["log_qz_x"] - ld["log_pz"]).mean().item(), abs=1e-10)
        sums.append(total.item())
        tcs.append(parts["tc"].item() - 2 * math.log(4))
        mis.append(parts["mi"].item() - math.log(4))

    def se(v: list[float]) -> float:
        return 4 * float(np.std(v)) / math.sqrt(len(v))

    assert np.mean(sums) == pytest.approx(sum(hand_kl(MU, LOGVAR)) / 4, abs=se(sums))
    assert np.mean(tcs) > -se(tcs)
    assert -se(mis) < np.mean(mis) < math.log(4) + se(mis)


@settings(max_examples=40, deadline=None)
@given(b=st.integers(1, 6), d=st.integers(1, 4), n_extra=st.integers(0, 10_000), seed=st.integers(0, 2**31 - 1),
       spread=st.floats(0.0, 30.0), log_scale=st.floats(-6.0, 3.0))
def test_mws_estimate_is_finite_and_adds_up(b: int, d: int, n_extra: int, seed: int, spread: float,
                                            log_scale: float) -> None:
    g = torch.Generator().manual_seed(seed)
    mu = spread * torch.randn(b, d, generator=g, dtype=torch.float64)
    logvar = log_scale + torch.randn(b, d, generator=g, dtype=torch.float64)
    z = mu + torch.randn(b, d, generator=g, dtype=torch.float64) * (0.5 * logvar).exp()
    parts = dis.tc_decomposition(z, mu, logvar, dataset_size=b + n_extra)
    assert all(torch.isfinite(v) for v in parts.values())
    ld = dis.mws_log_densities(z, mu, logvar, dataset_size=b + n_extra)
    kl_mc = (ld["log_qz_x"] - ld["log_pz"]).mean()
    assert (parts["mi"] + parts["tc"] + parts["dwkl"]).item() == pytest.approx(kl_mc.item(), rel=1e-9, abs=1e-9)


# --- FactorVAE ---------------------------------------------------------------------------

W = [[0.4, -1.2, 0.7], [-0.3, 0.5, 0.9]]
BIAS = [0.1, -0.2]


def linear_discriminator() -> nn.Linear:
    lin = nn.Linear(3, 2).double()
    with torch.no_grad():
        lin.weight.copy_(torch.tensor(W, dtype=torch.float64))
        lin.bias.copy_(torch.tensor(BIAS, dtype=torch.float64))
    return lin


def hand_logits(z: list[list[float]]) -> list[list[float]]:
    return [[sum(W[c][k] * row[k] for k in range(3)) + BIAS[c] for c in range(2)] for row in z]


def test_factor_tc_is_mean_logit_difference() -> None:
    logits = hand_logits(Z)
    tc = sum(l0 - l1 for l0, l1 in logits) / 4
    out = terms("factor", discriminator=linear_discriminator())
    assert out["tc"].item() == pytest.approx(tc, rel=1e-12)
    assert out["reg"].item() == pytest.approx(sum(hand_kl(MU, LOGVAR)) / 4 + 30.0 * tc, rel=1e-12)


def test_discriminator_loss_is_cross_entropy_against_hand_built_labels() -> None:
    z = torch.tensor(Z, dtype=torch.float64)
    z_perm = torch.tensor([[0.3, 0.5, -1.2], [0.7, 0.1, 1.8], [1.1, -0.6, 0.0], [-0.9, 0.2, 0.1]],
                          dtype=torch.float64)
    out = dis.discriminator_loss(linear_discriminator(), z, z_perm)
    logits = np.array(hand_logits(Z) + hand_logits(z_perm.tolist()))
    labels = [0] * 4 + [1] * 4  # codes from q(z) are class 0, permuted codes class 1
    log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    ce = -np.mean([log_p[n, labels[n]] for n in range(8)])
    acc = np.mean([int(np.argmax(logits[n]) == labels[n]) for n in range(8)])
    assert out["loss"].item() == pytest.approx(ce, rel=1e-12)
    assert out["accuracy"].item() == pytest.approx(acc)
    assert out["tc"].item() == pytest.approx(np.mean(logits[:4, 0] - logits[:4, 1]), rel=1e-12)


def test_discriminator_loss_permutes_the_same_batch_by_default() -> None:
    """With one latent dimension the permutation only reorders rows, which the mean ignores."""
    lin = nn.Linear(1, 2).double()
    z = torch.tensor([[0.3], [-1.0], [2.0], [0.5]], dtype=torch.float64)
    out = dis.discriminator_loss(lin, z, generator=torch.Generator().manual_seed(3))
    assert out["loss"].item() == pytest.approx(dis.discriminator_loss(lin, z, z)["loss"].item(), rel=1e-12)


def test_permute_dims_keeps_each_column_and_mixes_rows() -> None:
    b, d = 400, 4
    z = torch.arange(b, dtype=torch.float64).unsqueeze(1).repeat(1, d)  # row n = (n, n, n, n)
    p = dis.permute_dims(z, torch.Generator().manual_seed(0))
    for k in range(d):
        assert torch.equal(p[:, k].sort().values, z[:, k])  # each column's multiset kept
    rows_kept = (p == p[:, :1]).all(dim=1).float().mean().item()
    assert rows_kept < 0.02  # rows are broken up ...
    for k in range(1, d):
        assert not torch.equal(p[:, k], p[:, 0])  # ... by a different permutation per dimension
    assert torch.equal(p, dis.permute_dims(z, torch.Generator().manual_seed(0)))
    assert torch.equal(dis.permute_dims(z[:1]), z[:1])


def test_discriminator_architecture() -> None:
    net = dis.build_discriminator(10)
    linears = [m for m in net if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(10, 1000)] + [(1000, 1000)] * 5 + [(1000, 2)]
    acts = [m for m in net if isinstance(m, nn.LeakyReLU)]
    assert len(acts) == 6 and all(a.negative_slope == 0.2 for a in acts)
    assert all(torch.count_nonzero(m.bias) == 0 for m in linears)
    assert net(torch.zeros(5, 10)).shape == (5, 2)


def test_discriminator_adam_settings() -> None:
    kw = dis.discriminator_adam_kwargs(Cfg(discriminator_lr=3e-4))
    assert kw == {"lr": 3e-4, "betas": (0.5, 0.9), "eps": 1e-8}
    torch.optim.Adam(nn.Linear(2, 2).parameters(), **kw)


def _factor_setup() -> tuple[nn.Linear, nn.Module, StandIn, torch.Tensor]:
    torch.manual_seed(0)
    encoder = nn.Linear(5, 6)  # mu and logvar of a 3-d latent
    disc = dis.build_discriminator(3, hidden=16, layers=2)
    return encoder, disc, StandIn(disc, objective="factor"), torch.randn(8, 5)


def _encode(encoder: nn.Linear, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    mu, logvar = encoder(x).chunk(2, dim=1)
    return mu, logvar, mu + torch.randn_like(mu) * (0.5 * logvar).exp()


def test_factor_gradients_reach_only_their_own_parameters() -> None:
    encoder, disc, model, x = _factor_setup()
    mu, logvar, z = _encode(encoder, x)
    dis.discriminator_loss(disc, z)["loss"].backward()  # z detached inside
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in disc.parameters())
    assert all(p.grad is None for p in encoder.parameters())
    disc.zero_grad(set_to_none=True)
    mu, logvar, z = _encode(encoder, x)
    dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z, weights=None)["reg"].backward()
    assert all(p.grad is None for p in disc.parameters())  # the VAE term never trains the discriminator
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


def test_factor_vae_and_discriminator_steps_update_only_their_own_parameters() -> None:
    encoder, disc, model, x = _factor_setup()
    vae_opt = torch.optim.Adam(encoder.parameters(), lr=1e-2)
    disc_opt = torch.optim.Adam(disc.parameters(), **dis.discriminator_adam_kwargs(model.config))

    def snapshot(m: nn.Module) -> list[torch.Tensor]:
        return [p.detach().clone() for p in m.parameters()]

    def changed(before: list[torch.Tensor], m: nn.Module) -> bool:
        return any(not torch.equal(a, b) for a, b in zip(before, m.parameters(), strict=True))

    enc0, disc0 = snapshot(encoder), snapshot(disc)
    mu, logvar, z = _encode(encoder, x)
    vae_opt.zero_grad()
    dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z)["reg"].backward()
    vae_opt.step()
    assert changed(enc0, encoder) and not changed(disc0, disc)
    enc1 = snapshot(encoder)
    with torch.no_grad():
        mu, logvar, z = _encode(encoder, x)
    disc_opt.zero_grad()
    dis.discriminator_loss(disc, z)["loss"].backward()
    disc_opt.step()
    assert changed(disc0, disc) and not changed(enc1, encoder)


# --- every objective; configuration errors -----------------------------------------------

@pytest.mark.parametrize("objective", dis.OBJECTIVES)
def test_every_objective_is_finite_and_differentiable(objective: str) -> None:
    torch.manual_seed(1)
    mu = torch.randn(16, 3, requires_grad=True)
    logvar = (0.3 * torch.randn(16, 3)).requires_grad_()
    z = mu + torch.randn(16, 3) * (0.5 * logvar).exp()
    disc = dis.build_discriminator(3, hidden=8, layers=2) if objective == "factor" else None
    model = StandIn(disc, objective=objective, **dis.PAPER_SETTINGS[objective])
    out = dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z, weights={"capacity": 2.0})
    assert "reg" in out and "kl" in out and all(v.dim() == 0 and torch.isfinite(v) for v in out.values())
    out["reg"].backward()
    assert torch.isfinite(mu.grad).all() and torch.isfinite(logvar.grad).all()


def test_unknown_objective_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"model\.objective.*'nope'.*annealed"):
        terms("nope")
    with pytest.raises(ConfigError, match=r"model\.objective.*'nope'"):
        from_mapping(Cfg, {"objective": "nope"}, "model")


@pytest.mark.parametrize(("key", "value"), [("factor_gamma", -1.0), ("capacity", float("nan")),
                                            ("dip_lambda_d", -5.0), ("tc_beta", float("inf")),
                                            ("dataset_size", 0), ("discriminator_lr", 0.0)])
def test_bad_hyperparameter_names_the_key(key: str, value: float) -> None:
    from demospace.models.image_vae import ImageVAEConfig

    with pytest.raises(ConfigError, match=rf"model\.{key}"):
        from_mapping(ImageVAEConfig, {key: value}, "model")


def test_factor_without_discriminator_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="discriminator"):
        terms("factor")


def test_paper_settings_cover_every_objective() -> None:
    assert set(dis.PAPER_SETTINGS) == set(dis.OBJECTIVES)
    for objective, values in dis.PAPER_SETTINGS.items():
        for key in values:
            assert hasattr(Cfg(), key), (objective, key)
    # A.13; disentanglement_lib: lambda_d = 10 lambda_od (DIP-VAE-I), = lambda_od (DIP-VAE-II)
    assert dis.PAPER_SETTINGS["dip_i"] == {"dip_lambda_od": 5.0, "dip_lambda_d": 50.0}
    assert dis.PAPER_SETTINGS["dip_ii"] == {"dip_lambda_od": 5.0, "dip_lambda_d": 5.0}
    assert dis.PAPER_SETTINGS["annealed"] == {"capacity": 25.0, "capacity_gamma": 1000.0}
    assert dis.PAPER_SETTINGS["factor"] == {"factor_gamma": 30.0} and dis.PAPER_SETTINGS["tcvae"] == {"tc_beta": 4.0}


@pytest.mark.parametrize("objective", dis.OBJECTIVES)
def test_every_objective_trains_a_few_steps_without_nan(objective: str) -> None:
    """A tiny Bernoulli VAE on random 6 x 6 binary images, recon + reg, as the image VAE combines them."""
    torch.manual_seed(2)
    x = (torch.rand(32, 36) < 0.3).float()
    encoder, decoder = nn.Linear(36, 6), nn.Linear(3, 36)
    disc = dis.build_discriminator(3, hidden=16, layers=2) if objective == "factor" else None
    model = StandIn(disc, objective=objective, dataset_size=32, **dis.PAPER_SETTINGS[objective])
    opt = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=1e-2)
    disc_opt = torch.optim.Adam(disc.parameters(), **dis.discriminator_adam_kwargs(model.config)) if disc else None
    for step in range(20):
        mu, logvar = encoder(x).chunk(2, dim=1)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = F.binary_cross_entropy_with_logits(decoder(z), x, reduction="none").sum(dim=1).mean()
        out = dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z, weights={"capacity": 25.0 * step / 20})
        loss = recon + out["reg"]
        assert torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if disc_opt is not None:
            with torch.no_grad():
                mu, logvar = encoder(x).chunk(2, dim=1)
                z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
            disc_opt.zero_grad()
            d = dis.discriminator_loss(disc, z)
            assert torch.isfinite(d["loss"]) and 0 <= d["accuracy"].item() <= 1
            d["loss"].backward()
            disc_opt.step()


@pytest.mark.parametrize(("objective", "lambda_d"), [("dip_i", 50.0), ("dip_ii", 5.0)])
def test_dip_diagonal_weight_defaults_per_objective(objective: str, lambda_d: float) -> None:
    """A config that leaves dip_lambda_d out gets disentanglement_lib's lambda_d_factor * lambda_od
    (A.13's 50 / 5), not one number for both DIP-VAEs; an explicit value still wins."""
    from demospace.models.image_vae import ImageVAEConfig

    mu, logvar, z = tensors()
    cov = dis.dip_covariance(mu, logvar if objective == "dip_ii" else None).tolist()
    kl = sum(hand_kl(MU, LOGVAR)) / 4
    for kw, lam in (({}, lambda_d), ({"dip_lambda_d": 7.0}, 7.0)):
        cfg = from_mapping(ImageVAEConfig, {"objective": objective, "latent_dim": 3, **kw}, "model")
        model = StandIn(None, **{k: getattr(cfg, k) for k in ("objective", "dip_lambda_od", "dip_lambda_d")})
        out = dis.regularizer_terms(model, mu=mu, logvar=logvar, z=z, weights=None)
        assert out["reg"].item() == pytest.approx(kl + hand_dip(cov, 5.0, lam)[0], rel=1e-9)

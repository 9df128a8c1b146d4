"""Regularisers of the disentanglement baselines (issue 9), selected by the image VAE's `objective`.

The dissertation (4.6.2, A.13) compares JL1-VAE with five methods as disentanglement_lib
implements them, at the settings in `PAPER_SETTINGS`. Each objective's "reg" replaces
beta * KL in the loss (loss = recon + reg); KL is the analytic KL(q(z|x) || N(0, I)) averaged
over the batch. Equation numbers are those disentanglement_lib's docstrings cite:

- "beta":     beta KL (Higgins et al. 2017, eq. 4).
- "annealed": gamma |KL - C|, C rising linearly from 0 to c_max (Burgess et al. 2018, eq. 8).
- "factor":   KL + gamma TC(z) (Kim & Mnih 2018, eq. 2), TC by the discriminator's density
              ratio (their sec. 3), the discriminator trained by its own Adam (Algorithm 1).
- "dip_i":    KL + lambda_od sum_{i!=j} C_ij^2 + lambda_d sum_i (C_ii - 1)^2 with
              C = Cov_p(x)[mu(x)] (Kumar et al. 2018, eq. 6).
- "dip_ii":   the same with C = Cov_q(z)[z] = E_p(x)[diag sigma^2(x)] + Cov_p(x)[mu(x)] (eq. 7).
- "tcvae":    KL + (beta - 1) TC, the beta-TCVAE objective with alpha = gamma = 1 (Chen et al.
              2018, sec. 4; "Eq. 5" of arXiv:1802.04942 in disentanglement_lib), TC by
              minibatch-weighted sampling (their sec. 3.1), the KL split of their eq. 2.

Everything is a pure function of (mu, logvar, z) or of a discriminator, so tests can call it
on hand-made batches; `regularizer_terms` reads only `model.config`, `model.weight(name,
weights)` (so the trainer may anneal any weight) and, for "factor", `model.discriminator`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import torch
import torch.nn.functional as F
from torch import nn

from demospace.config import require
from demospace.errors import ConfigError
from demospace.regularizers import kl_divergence

#: the image VAE's objectives
OBJECTIVES = ("beta", "annealed", "factor", "dip_i", "dip_ii", "tcvae")

#: A.13's hyperparameters per objective (the middle of disentanglement_lib's ranges), as
#: image-VAE config values. DIP-VAE-II needs its own lambda_d (disentanglement_lib: lambda_d =
#: lambda_d_factor * lambda_od with factor 10 for DIP-VAE-I and 1 for DIP-VAE-II).
#: lambda_d = factor * lambda_od when `dip_lambda_d` is null (disentanglement_lib's lambda_d_factor:
#: 10 for DIP-VAE-I, 1 for DIP-VAE-II, which gives A.13's 50 and 5 at lambda_od = 5)
DIP_LAMBDA_D_FACTOR: dict[str, float] = {"dip_i": 10.0, "dip_ii": 1.0}

PAPER_SETTINGS: dict[str, dict[str, float]] = {
    "beta": {"beta": 4.0},
    "annealed": {"capacity": 25.0, "capacity_gamma": 1000.0},
    "factor": {"factor_gamma": 30.0},
    "dip_i": {"dip_lambda_od": 5.0, "dip_lambda_d": 50.0},
    "dip_ii": {"dip_lambda_od": 5.0, "dip_lambda_d": 5.0},
    "tcvae": {"tc_beta": 4.0},
}
#: AnnealedVAE: steps over which C rises linearly from 0 to c_max (train.anneal.capacity)
CAPACITY_ITERATION_THRESHOLD = 100_000

#: FactorVAE discriminator (Kim & Mnih 2018, appendix; disentanglement_lib fc_discriminator)
DISCRIMINATOR_LAYERS = 6
DISCRIMINATOR_HIDDEN = 1000
DISCRIMINATOR_SLOPE = 0.2
#: its Adam (disentanglement_lib shared.gin `discriminator/AdamOptimizer`; the paper's appendix)
DISCRIMINATOR_BETAS = (0.5, 0.9)
DISCRIMINATOR_EPS = 1e-8

_LOG_2PI = math.log(2.0 * math.pi)


class _Model(Protocol):
    config: Any

    def weight(self, name: str, weights: Mapping[str, float] | None) -> float: ...


# --- configuration ---------------------------------------------------------------------

def check_config(config: Any, prefix: str = "") -> None:
    """Validate the objective and its hyperparameters on an image-VAE config.

    Meant for the config's `check()` (where `from_mapping` adds the "model." prefix itself);
    pass ``prefix="model."`` elsewhere. Fields the config lacks are skipped."""
    objective = getattr(config, "objective", "beta")
    require(objective in OBJECTIVES, f"{prefix}objective",
            f"unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}.")
    for name in ("capacity", "capacity_gamma", "factor_gamma", "dip_lambda_od", "dip_lambda_d", "tc_beta"):
        if getattr(config, name, None) is not None:  # dip_lambda_d may be null: the objective's default
            value = getattr(config, name)
            require(math.isfinite(value) and value >= 0, f"{prefix}{name}",
                    f"must be a finite number >= 0, got {value}.")
    if hasattr(config, "dataset_size"):
        n = config.dataset_size
        require(n >= 1, f"{prefix}dataset_size", f"must be >= 1 (the number of training images), got {n}.")
    if hasattr(config, "discriminator_lr"):
        lr = config.discriminator_lr
        require(math.isfinite(lr) and lr > 0, f"{prefix}discriminator_lr", f"must be > 0, got {lr}.")


# --- AnnealedVAE -------------------------------------------------------------------------

def annealed_capacity_term(kl: torch.Tensor, capacity: float | torch.Tensor, gamma: float, *,
                           per_sample: bool = False) -> torch.Tensor:
    """gamma |KL - C| (Burgess et al. 2018, eq. 8) from per-sample KLs (B,).

    Default (as disentanglement_lib, which the dissertation ran): the absolute value of the
    *batch-mean* KL minus C. ``per_sample=True``: the mean of |KL(x) - C| over the batch (eq. 8
    read per data point); the two differ only when the batch's KLs straddle C."""
    if per_sample:
        return gamma * (kl - capacity).abs().mean()
    return gamma * (kl.mean() - capacity).abs()


# --- DIP-VAE -----------------------------------------------------------------------------

def dip_covariance(mu: torch.Tensor, logvar: torch.Tensor | None = None) -> torch.Tensor:
    """Covariance (d, d) that DIP-VAE pushes towards the identity (Kumar et al. 2018).

    Without `logvar`: Cov_p(x)[mu(x)], eq. 6 (DIP-VAE-I). With it: the covariance of the
    encoder distribution q(z) = E_p(x)[q(z|x)], Cov[mu] + E[diag exp(logvar)], eq. 7 (DIP-VAE-II).
    Expectations are over the batch (divide by B, as disentanglement_lib)."""
    centred = mu - mu.mean(dim=0, keepdim=True)
    cov = centred.T @ centred / mu.shape[0]
    if logvar is not None:
        cov = cov + torch.diag(logvar.exp().mean(dim=0))
    return cov


def dip_penalty(cov: torch.Tensor, lambda_od: float, lambda_d: float) -> dict[str, torch.Tensor]:
    """lambda_od sum_{i!=j} C_ij^2 + lambda_d sum_i (C_ii - 1)^2 (Kumar et al. 2018, eqs. 6-7):
    "dip" (the weighted sum), "dip_offdiag" and "dip_diag" (the two unweighted sums)."""
    diag = torch.diagonal(cov)
    offdiag = (cov - torch.diag(diag)).pow(2).sum()
    ondiag = (diag - 1.0).pow(2).sum()
    return {"dip": lambda_od * offdiag + lambda_d * ondiag, "dip_offdiag": offdiag, "dip_diag": ondiag}


# --- beta-TCVAE --------------------------------------------------------------------------

def gaussian_log_density(z: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Elementwise log N(z; mu, exp(logvar)) (broadcasting)."""
    return -0.5 * (_LOG_2PI + logvar + (z - mu).pow(2) * torch.exp(-logvar))


def mws_log_densities(z: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor,
                      dataset_size: int) -> dict[str, torch.Tensor]:
    """Per-sample (B,) log densities of the beta-TCVAE decomposition, with q(z) and its
    marginals by minibatch-weighted sampling (MWS; Chen et al. 2018, sec. 3.1):

        log q(z_i)         ~ log sum_j q(z_i | x_j)      - log(N M)
        sum_k log q(z_ik)  ~ sum_k [log sum_j q(z_ik | x_j) - log(N M)]

    for the batch's M samples z_i ~ q(z|x_i) and N = `dataset_size`. Every batch member gets
    weight 1/(NM), so each log density is the minibatch mixture's minus log N: right for a
    sample whose own posterior dominates (log q(z_i) ~ log q(z_i|x_i) - log N, with N >> M),
    not for N = M (their stratified MSS reweights the own term). Returns "log_qz_x"
    (log q(z_i|x_i)), "log_qz", "log_qz_prod" and "log_pz" (the N(0, I) prior)."""
    m = z.shape[0]
    pair = gaussian_log_density(z.unsqueeze(1), mu.unsqueeze(0), logvar.unsqueeze(0))  # [i, j, k]
    log_nm = math.log(dataset_size * m)
    return {
        "log_qz_x": torch.diagonal(pair, dim1=0, dim2=1).sum(dim=0),
        "log_qz": torch.logsumexp(pair.sum(dim=2), dim=1) - log_nm,
        "log_qz_prod": (torch.logsumexp(pair, dim=1) - log_nm).sum(dim=1),
        "log_pz": gaussian_log_density(z, torch.zeros_like(z), torch.zeros_like(z)).sum(dim=1),
    }


def tc_decomposition(z: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor,
                     dataset_size: int) -> dict[str, torch.Tensor]:
    """Batch estimates of the three terms of E_p(x)[KL(q(z|x) || p(z))] (Chen et al. 2018, eq. 2):
    "mi" (index-code mutual information), "tc" (total correlation) and "dwkl" (dimension-wise
    KL), from `mws_log_densities`. The three add up exactly to the Monte-Carlo KL estimate
    mean(log q(z|x) - log p(z)) on the same samples (the MWS constants cancel).

    "tc" keeps the MWS constant (d - 1) log(N M), which disentanglement_lib's
    `total_correlation` drops (it changes the value, not the gradient): a code whose
    posteriors are all alike reads MI = log N and TC = (d - 1) log N, not 0."""
    ld = mws_log_densities(z, mu, logvar, dataset_size)
    return {"mi": (ld["log_qz_x"] - ld["log_qz"]).mean(),
            "tc": (ld["log_qz"] - ld["log_qz_prod"]).mean(),
            "dwkl": (ld["log_qz_prod"] - ld["log_pz"]).mean()}


# --- FactorVAE ---------------------------------------------------------------------------

def permute_dims(z: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Each latent dimension independently permuted across the batch (Kim & Mnih 2018,
    Algorithm 2): samples of prod_j q(z_j) from samples of q(z)."""
    b, d = z.shape
    order = torch.rand(b, d, generator=generator, device=z.device).argsort(dim=0)
    return torch.gather(z, 0, order)


def build_discriminator(latent_dim: int, hidden: int = DISCRIMINATOR_HIDDEN, layers: int = DISCRIMINATOR_LAYERS,
                        negative_slope: float = DISCRIMINATOR_SLOPE) -> nn.Sequential:
    """FactorVAE's MLP discriminator: `layers` linear layers of `hidden` units with
    LeakyReLU(0.2), then 2 logits (class 0: z ~ q(z), class 1: z ~ prod_j q(z_j)).

    Weights are Glorot-uniform with zero biases, TensorFlow's dense-layer defaults that
    disentanglement_lib ran with."""
    if latent_dim < 1 or hidden < 1 or layers < 1:
        raise ConfigError(f"discriminator: latent_dim, hidden and layers must be >= 1, got "
                          f"{latent_dim}, {hidden}, {layers}.")
    blocks: list[nn.Module] = []
    width = latent_dim
    for _ in range(layers):
        blocks += [nn.Linear(width, hidden), nn.LeakyReLU(negative_slope)]
        width = hidden
    blocks.append(nn.Linear(width, 2))
    net = nn.Sequential(*blocks)
    for module in net:
        if isinstance(module, nn.Linear):
            nn.init.xavier_uniform_(module.weight)
            nn.init.zeros_(module.bias)
    return net


def discriminator_tc(discriminator: nn.Module, z: torch.Tensor) -> torch.Tensor:
    """FactorVAE's TC estimate E_q(z)[log D(z) / (1 - D(z))] = mean(logit_0 - logit_1)
    (the density-ratio trick of Kim & Mnih 2018, sec. 3; the form disentanglement_lib uses,
    class 0 = "from q(z)").

    The discriminator runs with detached copies of its parameters: gradients reach z (and
    the encoder) but never the discriminator, whatever the optimiser's parameter list."""
    params = {name: p.detach() for name, p in discriminator.named_parameters()}
    buffers = dict(discriminator.named_buffers())
    logits = torch.func.functional_call(discriminator, {**params, **buffers}, (z,))
    return (logits[:, 0] - logits[:, 1]).mean()


def discriminator_loss(discriminator: nn.Module, z: torch.Tensor, z_permuted: torch.Tensor | None = None,
                       generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The discriminator's objective (Kim & Mnih 2018, Algorithm 1), to minimise:

        loss = -0.5 mean log D(z) - 0.5 mean log(1 - D(z_perm))

    the cross-entropy of labelling codes z ~ q(z) class 0 and permuted codes class 1
    (disentanglement_lib's `discr_loss`, negated). `z` is detached: only the discriminator
    learns from it. `z_permuted` defaults to `permute_dims(z)` (disentanglement_lib: the same
    batch); pass codes already permuted, e.g. `permute_dims` of a second batch, for the
    paper's Algorithm 1. Also returns "accuracy" (both classes) and "tc" (on z)."""
    z = z.detach()
    z_perm = permute_dims(z, generator) if z_permuted is None else z_permuted.detach()
    logits = discriminator(torch.cat([z, z_perm]))  # one pass over both sets
    real, fake = logits[: z.shape[0]], logits[z.shape[0]:]
    zeros = torch.zeros(real.shape[0], dtype=torch.long, device=real.device)
    ones = torch.ones(fake.shape[0], dtype=torch.long, device=fake.device)
    loss = 0.5 * F.cross_entropy(real, zeros) + 0.5 * F.cross_entropy(fake, ones)
    correct = torch.cat([real.argmax(dim=1) == 0, fake.argmax(dim=1) == 1])
    return {"loss": loss, "accuracy": correct.to(real.dtype).mean(),
            "tc": (real[:, 0] - real[:, 1]).mean().detach()}


def discriminator_adam_kwargs(config: Any) -> dict[str, Any]:
    """Keyword arguments of the discriminator's own Adam: lr = `config.discriminator_lr`,
    betas (0.5, 0.9), eps 1e-8 (disentanglement_lib; FactorVAE paper, appendix)."""
    return {"lr": float(config.discriminator_lr), "betas": DISCRIMINATOR_BETAS, "eps": DISCRIMINATOR_EPS}


# --- the one entry point the image VAE calls ----------------------------------------------

def regularizer_terms(model: _Model, *, mu: torch.Tensor, logvar: torch.Tensor, z: torch.Tensor,
                      weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
    """Named scalar terms for `model.config.objective`; "reg" replaces beta * KL in the loss.

    `mu`, `logvar`: the encoder's (B, d); `z`: the reparameterised sample (B, d), with its
    graph. Weights are read through `model.weight(name, weights)`, so annealed values apply."""
    objective = getattr(model.config, "objective", "beta")
    kl_each = kl_divergence(mu, logvar)
    kl = kl_each.mean()
    if objective == "beta":
        return {"reg": model.weight("beta", weights) * kl, "kl": kl}
    if objective == "annealed":
        c = model.weight("capacity", weights)
        reg = annealed_capacity_term(kl_each, c, model.weight("capacity_gamma", weights))
        return {"reg": reg, "kl": kl, "capacity": kl.new_tensor(c)}
    if objective == "factor":
        discriminator = getattr(model, "discriminator", None)
        if discriminator is None:
            raise ConfigError("model.objective: 'factor' needs the model's discriminator "
                              "(model.discriminator = build_discriminator(latent_dim)).")
        tc = discriminator_tc(discriminator, z)
        return {"reg": kl + model.weight("factor_gamma", weights) * tc, "kl": kl, "tc": tc}
    if objective in ("dip_i", "dip_ii"):
        cov = dip_covariance(mu, logvar if objective == "dip_ii" else None)
        lam_od = model.weight("dip_lambda_od", weights)
        if getattr(model.config, "dip_lambda_d", None) is None:  # disentanglement_lib: lambda_d_factor * lambda_od
            lam_d = DIP_LAMBDA_D_FACTOR[objective] * lam_od
        else:
            lam_d = model.weight("dip_lambda_d", weights)
        terms = dip_penalty(cov, lam_od, lam_d)
        return {"reg": kl + terms["dip"], "kl": kl, **terms}
    if objective == "tcvae":
        parts = tc_decomposition(z, mu, logvar, int(model.config.dataset_size))
        reg = kl + (model.weight("tc_beta", weights) - 1.0) * parts["tc"]
        return {"reg": reg, "kl": kl, **parts}
    raise ConfigError(f"model.objective: unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}.")

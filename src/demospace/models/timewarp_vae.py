"""TimewarpVAE (dissertation chapter 3): spatial latents plus a learned time-warper.

The spatial encoder gives z; the temporal encoder gives slopes Theta of a
piecewise-linear warp phi (eq. 3.4); the decoder f(s, z) = T(z) g(s) produces the
pose at canonical time s = phi(t). Loss (eqs. 3.1-3.3, 3.5):

    L = (1/sigma_R^2) E ||x(t) - f(phi(t), z + eps)||^2 + beta KL + lambda L_phi

Ablations and variants are switches of this one class: `warper: identity`
(NoTimewarp), `warper: dtw` (TimewarpVAE-DTW, A.10: the canonical trajectory is
aligned to the data by DTW inside the loss, with the A-RMSE weighting),
`t_hidden: []` (NoNonlinearity: T linear in z), and `train.timing_noise: 0`
(NoAugment; a run config that leaves `train.timing_noise` out gets A.9's eta = 0.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import torch

from demospace.config import require
from demospace.models.base import LatentModel, grid
from demospace.models.curvature_options import CurvatureOptions, curvature_term
from demospace.models.jacobian_options import JacobianOptions
from demospace.nn.conv import ConvEncoder
from demospace.nn.factorized import FactorizedDecoder
from demospace.nn.timewarp import TemporalEncoder, warp
from demospace.regularizers import (
    gaussian_reconstruction,
    jacobian_penalty,
    kl_divergence,
    timewarp_penalty,
)


@dataclass
class TimewarpVAEConfig(JacobianOptions, CurvatureOptions):
    """Defaults: Table A.1, section 3.4 and A.10.1. The optional curvature penalty (`gamma`,
    `curv_*`, off by default) is on f(s, z) as a function of z at fixed canonical times s
    (sections 2.4.2 and 3.7)."""

    beta: float = 0.01
    sigma2: float = 0.01
    #: lambda, weight of the time-warp regulariser L_phi (eq. 3.5)
    lambda_warp: float = 0.05
    #: "learned" (TimewarpVAE), "identity" (NoTimewarp ablation), "dtw" (TimewarpVAE-DTW, A.10)
    warper: Literal["learned", "identity", "dtw"] = "learned"
    #: number of warp segments K
    k: int = 50
    enc_channels: list[int] = field(default_factory=lambda: [16, 32, 64, 32])
    enc_strides: list[int] = field(default_factory=lambda: [1, 2, 2, 2])
    temporal_channels: list[int] = field(default_factory=lambda: [16, 32, 32, 64, 64, 64])
    temporal_strides: list[int] = field(default_factory=lambda: [1, 2, 1, 2, 1, 2])
    kernel: int = 3
    #: g(s) hidden layers, T(z) hidden layers ([] = NoNonlinearity), width m of both outputs
    g_hidden: list[int] = field(default_factory=lambda: [500, 500])
    t_hidden: list[int] = field(default_factory=lambda: [200])
    m: int = 64
    #: A.8 initialisation of g's first layer: weights +-init_gain, crossings in [-margin, 1+margin]
    init_gain: float = 10.0
    init_margin: float = 0.1
    #: timesteps per trajectory in the reconstruction term (random each step, an
    #: unbiased estimate of L_R); null = all timesteps
    recon_timesteps: int | None = None
    #: evaluate g(s) at this many knots and interpolate (see FactorizedDecoder); null = exact
    g_grid: int | None = None

    def check(self) -> None:
        super().check()
        require(self.beta >= 0, "beta", f"must be >= 0, got {self.beta}.")
        require(self.sigma2 > 0, "sigma2", f"must be > 0, got {self.sigma2}.")
        require(self.lambda_warp >= 0, "lambda_warp", f"must be >= 0, got {self.lambda_warp}.")
        require(self.k >= 1, "k", f"must be >= 1, got {self.k}.")
        require(self.m >= 1, "m", f"must be >= 1, got {self.m}.")
        require(self.recon_timesteps is None or self.recon_timesteps >= 1, "recon_timesteps",
                "must be >= 1 or null.")
        require(self.g_grid is None or self.g_grid >= 2, "g_grid", "must be >= 2 or null.")


class TimewarpVAE(LatentModel):
    """TimewarpVAE and its NoTimewarp / NoNonlinearity ablations."""

    family = "timewarp_vae"
    default_timing_noise = 0.1  # A.9: TimewarpVAE is trained with eta = 0.1; 0 is NoAugment
    config_class = TimewarpVAEConfig
    config: TimewarpVAEConfig
    decodes_any_time = True
    annealable = ("beta", "lambda_warp", "gamma", "jacobian_gamma")

    def __init__(self, config: TimewarpVAEConfig) -> None:
        super().__init__(config)
        c = config
        self.encoder = ConvEncoder(c.n_steps, c.n_channels, c.latent_dim, c.enc_channels, c.enc_strides, c.kernel)
        self.temporal = (TemporalEncoder(c.n_steps, c.n_channels, c.k, c.temporal_channels, c.temporal_strides,
                                         c.kernel) if c.warper == "learned" else None)
        self.decoder = FactorizedDecoder(c.latent_dim, c.n_channels, c.m, c.g_hidden, c.t_hidden,
                                         c.init_gain, c.init_margin, c.g_grid)

    # --- the interface -------------------------------------------------------------
    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(x)

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Canonical trajectories: f(s, z) at canonical times s (default: the grid), no warper."""
        s = grid(self.config.n_steps, z) if t is None else torch.as_tensor(t, dtype=z.dtype, device=z.device)
        return self.decoder(s.clamp(0, 1), z)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        b, n_t, d = x.shape
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        kl = kl_divergence(mu, logvar).mean()
        if self.config.warper == "dtw":
            recon = dtw_reconstruction(x, self.decode(z), self.config.sigma2)
            return self._with_jacobian(self._with_curvature(
                {"loss": recon + self.weight("beta", weights) * kl, "recon": recon, "kl": kl}, z, weights), z, weights)
        if self.config.recon_timesteps is None or self.config.recon_timesteps >= n_t:
            t = grid(n_t, x).expand(b, n_t)
            target = x
        else:
            idx = torch.randint(0, n_t, (b, self.config.recon_timesteps), device=x.device)
            t = idx.to(x.dtype) / (n_t - 1)
            target = x.gather(1, idx.unsqueeze(-1).expand(-1, -1, d))
        terms: dict[str, torch.Tensor] = {}
        if self.temporal is not None:
            theta = self.temporal(x)
            s = warp(t, theta)
            terms["warp"] = timewarp_penalty(theta).mean()
        else:
            s = t
        recon = gaussian_reconstruction(target, self.decoder(s, z), self.config.sigma2)
        loss = recon + self.weight("beta", weights) * kl
        if "warp" in terms:
            loss = loss + self.weight("lambda_warp", weights) * terms["warp"]
        return self._with_jacobian(self._with_curvature({"loss": loss, "recon": recon, "kl": kl, **terms}, z,
                                                        weights), z, weights)

    def _with_jacobian(self, terms: dict[str, torch.Tensor], z: torch.Tensor,
                       weights: Mapping[str, float] | None) -> dict[str, torch.Tensor]:
        """Add jacobian_gamma * ||J(z)|| of the canonical trajectory on the training grid (eq. 4.2
        applied to f(., z)), when jacobian_gamma > 0."""
        c = self.config
        jac_gamma = self.weight("jacobian_gamma", weights)
        if jac_gamma <= 0:
            return terms
        jac = jacobian_penalty(self.decode, z, method=c.jacobian, norm=c.jacobian_norm, eps=c.jacobian_eps,
                               columns=c.jacobian_columns, detach=c.jacobian_detach).mean()
        return {**terms, "loss": terms["loss"] + jac_gamma * jac, "jacobian": jac}

    def _with_curvature(self, terms: dict[str, torch.Tensor], z: torch.Tensor,
                        weights: Mapping[str, float] | None) -> dict[str, torch.Tensor]:
        """Add gamma * curvature of the pose f(s, z) as z moves, s held fixed (one canonical
        time per noisy embedding, uniform in [0, 1]), when gamma > 0."""
        c = self.config
        gamma = self.weight("gamma", weights)
        if c.gamma <= 0 and gamma <= 0:
            return terms
        curv = curvature_term(c, lambda zz, ss: self.decoder(ss.reshape(-1, 1), zz), z,
                              torch.rand(z.shape[0], dtype=z.dtype, device=z.device))
        return {**terms, "loss": terms["loss"] + gamma * curv, "curv": curv}

    # --- timing -----------------------------------------------------------------------
    def timing(self, x: torch.Tensor) -> torch.Tensor:
        """Warp slopes Theta (B, K) of each trajectory (all ones without a learned warper)."""
        if self.temporal is None:
            return x.new_ones(x.shape[0], self.config.k)
        return self.temporal(x)

    def decode_warped(self, z: torch.Tensor, theta: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """Trajectories f(phi(t), z) under the warps with slopes theta (B, K)."""
        t = grid(self.config.n_steps, z) if t is None else torch.as_tensor(t, dtype=z.dtype, device=z.device)
        return self.decoder(warp(t, theta), z)

    def reconstruct_warped(self, x: torch.Tensor) -> torch.Tensor:
        """Reconstruction with the trajectory's own timing: f(phi_x(t), e(x))."""
        return self.decode_warped(self.encode(x)[0], self.timing(x))

    @property
    def has_warper(self) -> bool:
        return self.temporal is not None

    @property
    def has_timing(self) -> bool:
        return self.has_warper

    def interpolate(self, x_a: torch.Tensor, x_b: torch.Tensor, alphas: torch.Tensor) -> torch.Tensor:
        """Canonical trajectories along the line between the spatial latents of two
        demonstrations (alpha 0.5 is the mean, Fig. 3.2); (len(alphas), T, D)."""
        za, zb = self.encode(x_a[None])[0], self.encode(x_b[None])[0]
        alphas = torch.as_tensor(alphas, dtype=za.dtype, device=za.device).reshape(-1, 1)
        return self.decode((1 - alphas) * za + alphas * zb)


def dtw_reconstruction(x: torch.Tensor, x_hat: torch.Tensor, sigma2: float) -> torch.Tensor:
    """A.10 loss: DTW-align each generated trajectory to its original (no gradient
    through the path), then, like the A-RMSE, average for every original timestep
    the squared errors to all generated points paired with it; mean over timesteps
    and trajectories, divided by sigma_R^2."""
    from demospace.metrics import dtw_batch

    b, n_t, _ = x.shape
    # the numba DTW runs on the CPU: the paths' weights come back as one (B, T, T') tensor
    paths = dtw_batch(x.detach().cpu().double().numpy(), x_hat.detach().cpu().double().numpy())
    weights = torch.zeros(b, n_t, x_hat.shape[1], dtype=x.dtype)
    for k in range(b):
        ia, ib = (torch.from_numpy(p) for p in paths.path(k))
        counts = torch.bincount(ia, minlength=n_t).to(x.dtype)
        weights[k].index_put_((ia, ib), 1.0 / counts[ia], accumulate=True)
    weights = weights.to(x.device)
    sq = (x.unsqueeze(2) - x_hat.unsqueeze(1)).pow(2).sum(-1)  # (B, T, T')
    return (weights * sq).sum() / (b * n_t) / sigma2

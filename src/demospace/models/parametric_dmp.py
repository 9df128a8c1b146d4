"""Parametric DMP baseline (dissertation 3.5.5, ref. [62]): one DMP per demonstration,
PCA over the DMP parameters, and decoding by rolling the DMP out again.

Two parameterisations (config `parameters`):

* ``"forcing"`` (default): the baseline the dissertation reports, as the TimewarpVAE
  reference code builds it (notebook "dynamic_movement_primitive simple"): a
  velocity-level DMP with no basis functions, parameterised by the forcing term's target
  at every sample time plus the start and goal of each channel (`dmp_forcing`); the start
  and goal entries are multiplied by `endpoint_scale` (100, the reference's value) before
  a plain Euclidean PCA, so that the PCA weighs them heavily. Decoding is the inverse
  PCA and the rollout, one matrix product per channel (the maps are linear).
* ``"weights"``: the textbook kernel DMP from `movement_primitives` (BSD-3, Fabisch):
  the standard discrete DMP (Ijspeert et al.) imitated by locally weighted regression with
  `n_weights` basis functions; p = [start (D), goal (D), weights (D x n_weights)].
  Which metric its PCA uses (config `metric`):

  - ``"euclidean"``: PCA on the raw parameter vectors. It reconstructs badly (LASA, 30
    shapes: A-RMSE ~1.2 in normalised units at every latent dimension 1..8, although the
    DMPs alone reproduce the demonstrations to ~0.02): the forcing weights have a std of
    ~4e4 and are ill-conditioned (neighbouring basis weights nearly cancel), so the
    components with the most parameter variance barely move the trajectory, and the ones
    that move it most are discarded. The reference's own kernel version (50 basis
    functions) shows the same failure (its error does not fall with the number of
    components), which is why it reported the forcing-term version.
  - ``"trajectory"``: our variant. The rollout of this DMP (zero start velocity, no
    smooth scaling, no coupling) is exactly affine in p: y = A p + b (measured to
    ~1e-14; b = 0 in fact). `fit` builds A and b once by rolling out p = 0 and the P unit
    vectors, factors AᵀA + εI = RᵀR (Cholesky, R upper triangular) and runs PCA on q = R p
    (rows: q = p Rᵀ); decoding is p = R⁻¹ q and the rollout. Then Euclidean distances
    between the q vectors are (up to ε) the distances between the rolled-out
    trajectories, so it scores like PCA on the trajectories themselves. ε = 1e-12
    trace(AᵀA) / P: AᵀA is numerically singular (its smallest eigenvalue is ~1e-17 of the
    largest), so without it Cholesky can fail; with it q -> p stays invertible, A R⁻¹ has
    singular values <= 1, and the near-null directions are ranked last. It must stay
    small: at 1e-8 it dominates and A-RMSE at latent_dim 2 on LASA rises from 0.56 to 1.24.

Decoding uses the linear maps once fitted; `dmp_rollout` is the definition they
reproduce (tests check agreement).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from sklearn.decomposition import PCA

from demospace.config import require
from demospace.errors import ConfigError, DemospaceError
from demospace.models import dmp_forcing
from demospace.models.base import LatentModel, ModelConfig, at_times

#: Tikhonov term of the trajectory metric, relative to trace(AᵀA) / n_params
_EPS = 1e-12


def _dmp_class():  # noqa: ANN202 - optional dependency
    try:
        from movement_primitives.dmp import DMP
    except ImportError:
        raise DemospaceError("the Parametric DMP baseline needs movement_primitives: "
                             "pip install 'demospace[baselines]'.") from None
    return DMP


@dataclass
class ParametricDMPConfig(ModelConfig):
    """Which DMP parameters ("forcing": the reference's forcing-term samples; "weights":
    kernel weights), the number of principal components (`latent_dim`) and the PCA's
    metric ("euclidean": raw parameters; "trajectory": distances between rollouts,
    weights only). `n_weights` is for "weights"; `endpoint_scale` for "forcing"."""

    parameters: Literal["forcing", "weights"] = "forcing"
    n_weights: int = 20
    metric: Literal["euclidean", "trajectory"] = "euclidean"
    endpoint_scale: float = 100.0

    def check(self) -> None:
        super().check()
        require(self.parameters in ("forcing", "weights"), "parameters",
                f"must be 'forcing' or 'weights', got {self.parameters!r}.")
        require(self.n_weights >= 1, "n_weights", f"must be >= 1, got {self.n_weights}.")
        require(self.metric in ("trajectory", "euclidean"), "metric",
                f"must be 'trajectory' or 'euclidean', got {self.metric!r}.")
        require(self.endpoint_scale > 0, "endpoint_scale", f"must be > 0, got {self.endpoint_scale}.")
        require(self.parameters == "weights" or self.metric == "euclidean", "metric",
                "'trajectory' is a variant of parameters: 'weights' (with the forcing-term parameters it "
                "would only be PCA on the trajectories: use family 'pca').")
        require(self.n_steps >= 3, "n_steps", f"a DMP needs at least 3 time steps, got {self.n_steps}.")


class ParametricDMP(LatentModel):
    """Deterministic (no rate): encode = DMP imitation + PCA, decode = inverse PCA + rollout.

    Buffers (float64, saved in the model folder): PCA `mean` (P,) and `components`
    (latent_dim, P) in q-space. "forcing": `scale` (P,), q = p * scale (the endpoint
    weighting); the per-channel linear maps are a function of n_steps alone
    (`dmp_forcing`). "weights": `whiten` R (P, P) with q = p Rᵀ (identity for the
    euclidean metric) and the affine rollout y = p Aᵀ + b: `rollout_matrix` A (T * D, P),
    `rollout_offset` b (T * D,).
    """

    family = "parametric_dmp"
    config_class = ParametricDMPConfig
    config: ParametricDMPConfig
    #: buffers (registered in __init__)
    mean: torch.Tensor
    components: torch.Tensor
    scale: torch.Tensor
    whiten: torch.Tensor
    rollout_matrix: torch.Tensor
    rollout_offset: torch.Tensor
    trainable = False
    torch_decoder = False
    #: folders written before `parameters` existed hold kernel-weight DMPs
    legacy_defaults = {"parameters": "weights"}

    def __init__(self, config: ParametricDMPConfig) -> None:
        super().__init__(config)
        n_params = self.n_params
        flat = config.n_steps * config.n_channels
        f64 = torch.float64
        self.register_buffer("mean", torch.zeros(n_params, dtype=f64))
        self.register_buffer("components", torch.zeros(config.latent_dim, n_params, dtype=f64))
        if config.parameters == "forcing":
            self.register_buffer("scale", torch.ones(n_params, dtype=f64))
        else:
            self.register_buffer("whiten", torch.eye(n_params, dtype=f64))
            self.register_buffer("rollout_matrix", torch.zeros(flat, n_params, dtype=f64))
            self.register_buffer("rollout_offset", torch.zeros(flat, dtype=f64))

    @property
    def forcing(self) -> bool:
        return self.config.parameters == "forcing"

    @property
    def n_params(self) -> int:
        """Length P of a DMP parameter vector: D (T + 2) ("forcing") or D (2 + n_weights) ("weights")."""
        c = self.config
        return c.n_channels * ((c.n_steps + 2) if self.forcing else (2 + c.n_weights))

    def endpoint_scale(self) -> np.ndarray:
        """(P,) weights of the parameters before the PCA ("forcing"): endpoint_scale on each
        channel's start and goal, 1 on the forcing samples."""
        c = self.config
        per_channel = np.ones(c.n_steps + 2)
        per_channel[c.n_steps:] = c.endpoint_scale
        return np.tile(per_channel, c.n_channels)

    def _new_dmp(self):  # noqa: ANN202
        c = self.config
        return _dmp_class()(n_dims=c.n_channels, execution_time=1.0, dt=1.0 / (c.n_steps - 1),
                            n_weights_per_dim=c.n_weights)

    def dmp_parameters(self, x: torch.Tensor) -> np.ndarray:
        """DMP parameters of each trajectory, (N, P): per channel [forcing samples (T), start, goal]
        ("forcing"), or [start (D), goal (D), weights] of a fitted kernel DMP ("weights")."""
        arr = x.detach().cpu().double().numpy()
        if self.forcing:
            enc = dmp_forcing.encode_matrix(self.config.n_steps)
            return np.einsum("pt,ntc->ncp", enc, arr).reshape(len(arr), -1)
        t = np.linspace(0.0, 1.0, arr.shape[1])
        dmp = self._new_dmp()
        out = []
        for y in arr:
            dmp.imitate(t, y)
            out.append(np.concatenate([y[0], y[-1], dmp.get_weights()]))
        return np.asarray(out)

    def dmp_rollout(self, params: np.ndarray) -> np.ndarray:
        """Trajectories (N, T, D) of the given parameters by integrating the DMP itself (lsim for
        "forcing", `movement_primitives` for "weights"): the definition of the decoder."""
        c = self.config
        d = c.n_channels
        params = np.asarray(params, dtype=np.float64)
        if self.forcing:
            per = params.reshape(len(params), d, c.n_steps + 2)
            return np.stack([np.stack([dmp_forcing.rollout(p) for p in row], axis=-1) for row in per])
        dmp = self._new_dmp()
        out = []
        for p in params:
            dmp.set_weights(p[2 * d:])
            dmp.configure(start_y=p[:d], goal_y=p[d:2 * d])
            _, y = dmp.open_loop()
            out.append(y[: c.n_steps])
        return np.asarray(out).reshape(len(out), c.n_steps, d)

    def affine_map(self) -> tuple[np.ndarray, np.ndarray]:
        """(A (T * D, P), b (T * D,)) with dmp_rollout(p).reshape(-1) == A p + b, from
        rollouts of p = 0 and the P unit vectors (the rollout is linear in p; "weights")."""
        p = self.n_params
        y = self.dmp_rollout(np.vstack([np.zeros(p), np.eye(p)])).reshape(p + 1, -1)
        return (y[1:] - y[0]).T, y[0]

    def rollout(self, params: np.ndarray) -> np.ndarray:
        """Trajectories (N, T, D) for the given parameters: the linear maps (equal to
        `dmp_rollout`; for "weights" once fitted, `dmp_rollout` itself before)."""
        c = self.config
        params = np.asarray(params, dtype=np.float64)
        if self.forcing:
            per = params.reshape(len(params), c.n_channels, c.n_steps + 2)
            return np.einsum("tp,ncp->ntc", dmp_forcing.rollout_matrix(c.n_steps), per)
        if not torch.any(self.rollout_matrix):
            return self.dmp_rollout(params)
        a, b = self.rollout_matrix.cpu().numpy(), self.rollout_offset.cpu().numpy()
        y = params @ a.T + b
        return y.reshape(y.shape[0], c.n_steps, c.n_channels)

    def fit(self, x: torch.Tensor) -> None:
        params = self.dmp_parameters(x)
        k = self.config.latent_dim
        if k > min(params.shape):
            raise ConfigError(f"model.latent_dim={k} exceeds what PCA can fit on {params.shape[0]} "
                              f"DMP parameter vectors of length {params.shape[1]}.")
        if self.forcing:
            scale = self.endpoint_scale()
            pca = PCA(n_components=k, svd_solver="full").fit(params * scale)
            self.scale.copy_(torch.from_numpy(scale))
        else:
            a, b = self.affine_map()
            if self.config.metric == "trajectory":
                gram = a.T @ a
                eps = _EPS * np.trace(gram) / gram.shape[0]
                r = np.linalg.cholesky(gram + eps * np.eye(gram.shape[0])).T  # upper: RᵀR = AᵀA + εI
            else:
                r = np.eye(params.shape[1])
            pca = PCA(n_components=k, svd_solver="full").fit(params @ r.T)
            self.whiten.copy_(torch.from_numpy(r))
            self.rollout_matrix.copy_(torch.from_numpy(a))
            self.rollout_offset.copy_(torch.from_numpy(b))
        self.mean.copy_(torch.from_numpy(pca.mean_))
        self.components.copy_(torch.from_numpy(pca.components_))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        p = torch.from_numpy(self.dmp_parameters(x)).to(self.mean.device)
        q = p * self.scale if self.forcing else p @ self.whiten.T
        return ((q - self.mean) @ self.components.T).to(torch.float32), None

    def latent_to_params(self, z: torch.Tensor) -> np.ndarray:
        """DMP parameters (N, P) of latents z: inverse PCA, then undo the weighting (p = q / scale,
        or p = R⁻¹ q)."""
        q = z.detach().to(self.mean.device).double() @ self.components + self.mean
        if self.forcing:
            return (q / self.scale).cpu().numpy()
        return torch.linalg.solve_triangular(self.whiten, q.T, upper=True).T.cpu().numpy()

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        y = self.rollout(self.latent_to_params(z))
        return at_times(torch.from_numpy(y).to(device=z.device, dtype=torch.float32), t)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        mse = (x - self.reconstruct(x)).pow(2).sum(-1).mean()
        return {"loss": mse, "mse": mse}

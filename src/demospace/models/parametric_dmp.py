"""Parametric DMP baseline (dissertation 3.5.5, ref. [62]): one DMP per demonstration,
PCA over the DMP parameters, and decoding by rolling the DMP out again.

The DMPs come from `movement_primitives` (BSD-3, Fabisch): a maintained, tested
implementation of the standard discrete DMP (Ijspeert et al.) with imitation by
locally weighted regression, which is all this baseline needs; writing our own
would only add an untested copy. Each demonstration becomes the parameter vector
p = [start (D), goal (D), forcing-term weights (D x n_weights)]; PCA (scikit-learn)
keeps `latent_dim` components.

Which metric the PCA uses (config `metric`):

* ``"trajectory"`` (default). The rollout of this DMP (zero start velocity, no
  smooth scaling, no coupling) is exactly affine in p: y = A p + b, with
  y the flattened (T * D) trajectory (measured to ~1e-14; b = 0 in fact). `fit`
  builds A and b once by rolling out p = 0 and the P unit vectors, factors
  AᵀA + εI = RᵀR (Cholesky, R upper triangular) and runs PCA on q = R p
  (rows: q = p Rᵀ); decoding is p = R⁻¹ q and the rollout. Then Euclidean
  distances between the q vectors are (up to ε) the distances between the
  rolled-out trajectories, so the principal components are the parameter
  directions that move the trajectory most -- the natural reading of "PCA on
  DMP parameters" for a reconstruction benchmark, where error is measured on
  trajectories. ε = 1e-12 trace(AᵀA) / P: AᵀA is numerically singular (its
  smallest eigenvalue is ~1e-17 of the largest: some weight combinations barely
  move the trajectory), so without it Cholesky can fail and R⁻¹ is not
  defined; with it q -> p stays invertible (full-rank PCA decodes exactly),
  A R⁻¹ has singular values <= 1, so the decoder never amplifies latent noise,
  and the q-coordinates of those near-null directions are so small that PCA ranks
  them last, as it should. It must stay small because those directions carry
  huge weights: on LASA the ε part is 3e-4 of the q variance at 1e-12 (results
  equal to 1e-15's to three digits), but at 1e-8 it dominates and A-RMSE at
  latent_dim 2 rises from 0.56 to 1.24.
* ``"euclidean"``: the literal version, PCA on the raw parameter vectors, kept
  for comparison. It reconstructs badly (LASA, 30 shapes: A-RMSE ~1.2 in
  normalised units at every latent dimension 1..8, although the DMPs alone
  reproduce the demonstrations to ~0.02): the forcing weights have a std of
  ~4e4 and are ill-conditioned (neighbouring basis weights nearly cancel), so
  the components with the most parameter variance barely move the trajectory,
  and the ones that move it most are discarded.

Decoding uses the affine map (one matrix product) once fitted; `dmp_rollout` is
the definition it reproduces (tests check agreement to 1e-9).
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
    """DMP resolution, the number of principal components (`latent_dim`) and the
    metric of the PCA ("trajectory": distances between rollouts; "euclidean": raw parameters)."""

    n_weights: int = 20
    metric: Literal["trajectory", "euclidean"] = "trajectory"

    def check(self) -> None:
        super().check()
        require(self.n_weights >= 1, "n_weights", f"must be >= 1, got {self.n_weights}.")
        require(self.metric in ("trajectory", "euclidean"), "metric",
                f"must be 'trajectory' or 'euclidean', got {self.metric!r}.")


class ParametricDMP(LatentModel):
    """Deterministic (no rate): encode = DMP imitation + PCA, decode = inverse PCA + rollout.

    Buffers (float64, saved in the model folder): PCA `mean` (P,) and `components`
    (latent_dim, P) in q-space, `whiten` R (P, P) with q = p Rᵀ (identity for the
    euclidean metric), and the affine rollout y = p Aᵀ + b: `rollout_matrix` A
    (T * D, P), `rollout_offset` b (T * D,).
    """

    family = "parametric_dmp"
    config_class = ParametricDMPConfig
    config: ParametricDMPConfig
    #: buffers (registered in __init__)
    mean: torch.Tensor
    components: torch.Tensor
    whiten: torch.Tensor
    rollout_matrix: torch.Tensor
    rollout_offset: torch.Tensor
    trainable = False
    torch_decoder = False

    def __init__(self, config: ParametricDMPConfig) -> None:
        super().__init__(config)
        n_params = self.n_params
        flat = config.n_steps * config.n_channels
        f64 = torch.float64
        self.register_buffer("mean", torch.zeros(n_params, dtype=f64))
        self.register_buffer("components", torch.zeros(config.latent_dim, n_params, dtype=f64))
        self.register_buffer("whiten", torch.eye(n_params, dtype=f64))
        self.register_buffer("rollout_matrix", torch.zeros(flat, n_params, dtype=f64))
        self.register_buffer("rollout_offset", torch.zeros(flat, dtype=f64))

    @property
    def n_params(self) -> int:
        """Length P of a DMP parameter vector: D (2 + n_weights)."""
        return self.config.n_channels * (2 + self.config.n_weights)

    def _new_dmp(self):  # noqa: ANN202
        c = self.config
        return _dmp_class()(n_dims=c.n_channels, execution_time=1.0, dt=1.0 / (c.n_steps - 1),
                            n_weights_per_dim=c.n_weights)

    def dmp_parameters(self, x: torch.Tensor) -> np.ndarray:
        """[start, goal, weights] of a DMP imitating each trajectory, (N, D (2 + n_weights))."""
        arr = x.detach().cpu().double().numpy()
        t = np.linspace(0.0, 1.0, arr.shape[1])
        dmp = self._new_dmp()
        out = []
        for y in arr:
            dmp.imitate(t, y)
            out.append(np.concatenate([y[0], y[-1], dmp.get_weights()]))
        return np.asarray(out)

    def dmp_rollout(self, params: np.ndarray) -> np.ndarray:
        """Trajectories (N, T, D) generated by `movement_primitives` DMPs with the given
        parameters: the definition of the decoder."""
        d = self.config.n_channels
        dmp = self._new_dmp()
        out = []
        for p in np.asarray(params, dtype=np.float64):
            dmp.set_weights(p[2 * d:])
            dmp.configure(start_y=p[:d], goal_y=p[d:2 * d])
            _, y = dmp.open_loop()
            out.append(y[: self.config.n_steps])
        return np.asarray(out).reshape(len(out), self.config.n_steps, d)

    def affine_map(self) -> tuple[np.ndarray, np.ndarray]:
        """(A (T * D, P), b (T * D,)) with dmp_rollout(p).reshape(-1) == A p + b, from
        rollouts of p = 0 and the P unit vectors (the rollout is linear in p)."""
        p = self.n_params
        y = self.dmp_rollout(np.vstack([np.zeros(p), np.eye(p)])).reshape(p + 1, -1)
        return (y[1:] - y[0]).T, y[0]

    def rollout(self, params: np.ndarray) -> np.ndarray:
        """Trajectories (N, T, D) for the given parameters: the affine map once fitted
        (equal to `dmp_rollout`), else `dmp_rollout` itself."""
        if not torch.any(self.rollout_matrix):
            return self.dmp_rollout(params)
        a, b = self.rollout_matrix.cpu().numpy(), self.rollout_offset.cpu().numpy()
        y = np.asarray(params, dtype=np.float64) @ a.T + b
        return y.reshape(y.shape[0], self.config.n_steps, self.config.n_channels)

    def fit(self, x: torch.Tensor) -> None:
        params = self.dmp_parameters(x)
        k = self.config.latent_dim
        if k > min(params.shape):
            raise ConfigError(f"model.latent_dim={k} exceeds what PCA can fit on {params.shape[0]} "
                              f"DMP parameter vectors of length {params.shape[1]}.")
        a, b = self.affine_map()
        if self.config.metric == "trajectory":
            gram = a.T @ a
            eps = _EPS * np.trace(gram) / gram.shape[0]
            r = np.linalg.cholesky(gram + eps * np.eye(gram.shape[0])).T  # upper: RᵀR = AᵀA + εI
        else:
            r = np.eye(params.shape[1])
        pca = PCA(n_components=k, svd_solver="full").fit(params @ r.T)
        self.mean.copy_(torch.from_numpy(pca.mean_))
        self.components.copy_(torch.from_numpy(pca.components_))
        self.whiten.copy_(torch.from_numpy(r))
        self.rollout_matrix.copy_(torch.from_numpy(a))
        self.rollout_offset.copy_(torch.from_numpy(b))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        q = torch.from_numpy(self.dmp_parameters(x)).to(self.whiten.device) @ self.whiten.T
        return ((q - self.mean) @ self.components.T).to(torch.float32), None

    def latent_to_params(self, z: torch.Tensor) -> np.ndarray:
        """DMP parameters (N, P) of latents z: inverse PCA, then p = R⁻¹ q."""
        q = z.detach().double() @ self.components + self.mean
        return torch.linalg.solve_triangular(self.whiten, q.T, upper=True).T.cpu().numpy()

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        y = self.rollout(self.latent_to_params(z))
        return at_times(torch.from_numpy(y).to(device=z.device, dtype=torch.float32), t)

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        mse = (x - self.reconstruct(x)).pow(2).sum(-1).mean()
        return {"loss": mse, "mse": mse}

"""Pose VAE (dissertation 2.3.2): an MLP beta-VAE of single poses, a CurvVAE when gamma > 0.

Encoder: pose (D) -> one hidden layer of 1000 ReLU units -> two linear heads (z, log sigma^2).
Decoder g: z -> one hidden layer of 1000 ReLU units -> pose (D). Loss per pose (2.3.1):

    ||x - g(z + eps)||^2 / sigma_R^2 + beta KL + gamma curvature(g at the noisy embeddings)

How single poses fit `Trajectories` (which need T >= 2): a pose is a trajectory that holds
it, e.g. the (N, 2, D) arrays `pose_trajectories` builds from N poses (or from every
timestep of a trajectory set). The trajectory interface then means: `encode` reads the
first timestep, `decode` holds the decoded pose at every requested time, and every
score the model folder records (RMSE, A-RMSE) is the per-pose error. `loss` takes
`poses_per_trajectory` random timesteps of each trajectory in the batch (1 by default:
one pose per held pose); on ordinary trajectories this trains a model of all their poses,
but the folder's trajectory scores then compare a held start pose with whole trajectories.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from demospace.config import require
from demospace.data import Trajectories
from demospace.errors import DataError
from demospace.models.base import LatentModel
from demospace.models.curvature_options import CurvatureOptions, curvature_term
from demospace.regularizers import gaussian_reconstruction, kl_divergence


def relu_mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers between consecutive `sizes` with ReLU between them (not after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class GaussianEncoder(nn.Module):
    """Shared ReLU hidden layers and two linear heads: inputs (N, d_in) -> (mu, logvar) (N, k)."""

    def __init__(self, d_in: int, latent_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.body = nn.Sequential(relu_mlp([d_in, *hidden]), nn.ReLU()) if hidden else nn.Identity()
        width = hidden[-1] if hidden else d_in
        self.mu = nn.Linear(width, latent_dim)
        self.logvar = nn.Linear(width, latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(x)
        return self.mu(h), self.logvar(h)


@dataclass
class CurvatureVAEConfig(CurvatureOptions):
    """Fields shared by the MLP CurvVAEs (pose and pose-time); defaults of section 2.3
    (gamma = 0 is a plain beta-VAE)."""

    #: weight of the KL term
    beta: float = 1e-5
    #: reconstruction variance sigma_R^2 (eq. 2.2 has none: 1)
    sigma2: float = 1.0
    #: hidden layers of the encoder (shared by both heads) and of the decoder
    enc_hidden: list[int] = field(default_factory=lambda: [1000])
    dec_hidden: list[int] = field(default_factory=lambda: [1000])

    def check(self) -> None:
        super().check()
        require(self.beta >= 0, "beta", f"must be >= 0, got {self.beta}.")
        require(self.sigma2 > 0, "sigma2", f"must be > 0, got {self.sigma2}.")
        require(all(w >= 1 for w in self.enc_hidden), "enc_hidden", "widths must be >= 1.")
        require(all(w >= 1 for w in self.dec_hidden), "dec_hidden", "widths must be >= 1.")


@dataclass
class PoseVAEConfig(CurvatureVAEConfig):
    """Section 2.3.2; `n_steps` is that of the (pose-holding) trajectories."""

    #: timesteps drawn per trajectory each step (null = all of them)
    poses_per_trajectory: int | None = 1

    def check(self) -> None:
        super().check()
        require(self.poses_per_trajectory is None or self.poses_per_trajectory >= 1, "poses_per_trajectory",
                "must be >= 1 or null.")


class PoseVAE(LatentModel):
    """MLP VAE of single poses; beta-VAE (gamma = 0) or CurvVAE (gamma > 0)."""

    family = "pose_vae"
    config_class = PoseVAEConfig
    config: PoseVAEConfig
    decodes_any_time = True
    annealable = ("beta", "gamma")

    def __init__(self, config: PoseVAEConfig) -> None:
        super().__init__(config)
        c = config
        self.encoder = GaussianEncoder(c.n_channels, c.latent_dim, c.enc_hidden)
        self.generator = relu_mlp([c.latent_dim, *c.dec_hidden, c.n_channels])

    # --- poses ------------------------------------------------------------------------
    def encode_poses(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar) (N, k) of poses (N, D)."""
        return self.encoder(p)

    def decode_poses(self, z: torch.Tensor) -> torch.Tensor:
        """Poses (N, D) of latents (N, k)."""
        return self.generator(z)

    # --- the trajectory interface -----------------------------------------------------------
    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents of the pose each trajectory holds (its first timestep)."""
        return self.encode_poses(x[:, 0])

    def decode(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        """The decoded pose held at the times t (default: the n_steps grid), (B, len(t), D)."""
        n = self.config.n_steps if t is None else torch.as_tensor(t).shape[-1]
        return self.decode_poses(z).unsqueeze(1).expand(-1, n, -1).contiguous()

    def loss(self, batch: Mapping[str, torch.Tensor],
             weights: Mapping[str, float] | None = None) -> dict[str, torch.Tensor]:
        x = batch["x"]
        b, n_t, d = x.shape
        k = self.config.poses_per_trajectory
        if k is None or k >= n_t:
            poses = x.reshape(-1, d)
        else:
            idx = torch.randint(0, n_t, (b, k))
            poses = x.gather(1, idx.unsqueeze(-1).expand(-1, -1, d)).reshape(-1, d)
        mu, logvar = self.encode_poses(poses)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = gaussian_reconstruction(poses, self.decode_poses(z), self.config.sigma2)
        kl = kl_divergence(mu, logvar).mean()
        loss = recon + self.weight("beta", weights) * kl
        terms = {"recon": recon, "kl": kl}
        gamma = self.weight("gamma", weights)
        if self.config.gamma > 0 or gamma > 0:
            curv = curvature_term(self.config, lambda zz, _t: self.decode_poses(zz), z)
            loss = loss + gamma * curv
            terms["curv"] = curv
        return {"loss": loss, **terms}


def pose_trajectories(data: Trajectories | np.ndarray, channels: Sequence[str] | None = None,
                      n_steps: int = 2) -> Trajectories:
    """Poses as `Trajectories` a `PoseVAE` trains on: each pose held for `n_steps` steps.

    `data`: poses (N, D), or trajectories (N, T, D) / `Trajectories` whose every timestep
    becomes one pose (N*T of them, in order; labels ``<label>@<step>``). Channel names,
    source and meta (e.g. the file's normalisation) are kept.
    """
    if isinstance(data, Trajectories):
        arr, chans = data.values, list(data.channels)
        labels = [f"{lab}@{j}" for lab in (data.labels or [str(i) for i in range(data.n)])
                  for j in range(data.n_steps)]
        source, meta = data.source, dict(data.meta)
    else:
        arr = np.asarray(data, dtype=np.float64)
        chans, labels, source, meta = None, None, "", {}
        if arr.ndim == 3:
            labels = [f"{i}@{j}" for i in range(arr.shape[0]) for j in range(arr.shape[1])]
        elif arr.ndim != 2:
            raise DataError(f"pose_trajectories: expected poses (N, D) or trajectories (N, T, D), "
                            f"got shape {arr.shape}.")
    poses = arr.reshape(-1, arr.shape[-1])
    if n_steps < 2:
        raise DataError(f"pose_trajectories: n_steps={n_steps}; Trajectories need at least 2.")
    if channels is not None:
        chans = list(channels)
    if chans is None:
        chans = [f"c{j}" for j in range(poses.shape[1])]
    values = np.repeat(poses[:, None, :], n_steps, axis=1)
    return Trajectories(values, tuple(chans), labels=None if labels is None else tuple(labels),
                        source=source, meta=meta)

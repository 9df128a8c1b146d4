"""Latent search: find z inside a latent box minimising an objective of the decoded trajectory.

The decoded trajectory is in physical units through `PhysicalDecoder`, a differentiable
copy of `TrainedModel.decode` (the model's own `decode`, then ``x / scale + mean`` with the
normaliser's arrays as torch tensors). The search is projected Adam on z, scaled to the box
(every restart runs in one batch), from the box centre and `restarts - 1` seeded uniform
random starts; the best final value wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demospace.errors import DemospaceError
from demospace.training import checkpoint as ckpt


class SearchError(DemospaceError, ValueError):
    """A latent search was asked for something it cannot do (bad box, bad objective ...)."""


class PhysicalDecoder:
    """z (B, k) -> trajectories (B, T, D) in physical units, differentiable in z."""

    def __init__(self, model: torch.nn.Module, scale: Sequence[float], mean: Sequence[float],
                 channels: Sequence[str], latent_dim: int, n_steps: int) -> None:
        self.model = model
        self.scale = torch.as_tensor(np.asarray(scale, dtype=np.float32))
        self.mean = torch.as_tensor(np.asarray(mean, dtype=np.float32))
        self.channels, self.latent_dim, self.n_steps = list(channels), int(latent_dim), int(n_steps)

    @classmethod
    def from_trained(cls, trained: Any) -> PhysicalDecoder:
        """From a `TrainedModel` (its model and normaliser; nothing is copied or changed)."""
        norm = trained.normalizer
        return cls(trained.model, norm.scale_, norm.mean_, trained.channels, trained.latent_dim, trained.n_steps)

    def __call__(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        return self.model.decode(z, t) / self.scale + self.mean


def physical_decoder(trained: Any) -> PhysicalDecoder:
    """A differentiable physical-units decoder of a `TrainedModel`."""
    return PhysicalDecoder.from_trained(trained)


@dataclass
class LatentBox:
    """Per-dimension bounds lo <= z <= hi."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        self.lo = np.asarray(self.lo, dtype=np.float64).reshape(-1)
        self.hi = np.asarray(self.hi, dtype=np.float64).reshape(-1)
        if self.lo.shape != self.hi.shape or self.lo.size == 0:
            raise SearchError(f"latent box: lo and hi need the same, non-zero length; got {self.lo.size} "
                              f"and {self.hi.size}.")
        if not (np.isfinite(self.lo).all() and np.isfinite(self.hi).all()) or (self.hi <= self.lo).any():
            raise SearchError(f"latent box: need finite bounds with lo < hi in every dimension; got lo "
                              f"{self.lo.tolist()}, hi {self.hi.tolist()}.")

    @property
    def dim(self) -> int:
        return int(self.lo.size)

    @classmethod
    def around(cls, centre: Sequence[float], half: Sequence[float] | float) -> LatentBox:
        c = np.asarray(centre, dtype=np.float64)
        return cls(c - half, c + half)

    @classmethod
    def from_model(cls, trained: Any, n_sigma: float = 2.0) -> LatentBox:
        """Centre ± n_sigma std of the training embeddings (metrics.json of the folder), else
        0 ± n_sigma (the prior)."""
        if n_sigma <= 0:
            raise SearchError(f"n_sigma={n_sigma} must be > 0.")
        k = trained.latent_dim
        centre, half = np.zeros(k), np.full(k, float(n_sigma))
        folder = getattr(trained, "folder", None)
        if folder is not None and (Path(folder) / ckpt.METRICS).exists():
            lat = ckpt.read_json(Path(folder) / ckpt.METRICS, "metrics").get("latent")
            if lat and len(lat.get("mean", [])) == k:
                centre = np.asarray(lat["mean"], dtype=np.float64)
                half = n_sigma * np.maximum(np.asarray(lat["std"], dtype=np.float64), 1e-6)
        return cls.around(centre, half)

    @classmethod
    def parse(cls, text: str, dim: int) -> LatentBox:
        """"LO,HI" (every dimension) or 2*dim numbers "lo1,hi1,lo2,hi2,..."."""
        try:
            vals = [float(v) for v in text.replace(" ", "").split(",") if v]
        except ValueError:
            raise SearchError(f"--box {text!r}: give LO,HI or {2 * dim} comma-separated numbers.") from None
        if len(vals) == 2:
            return cls(np.full(dim, vals[0]), np.full(dim, vals[1]))
        if len(vals) == 2 * dim:
            return cls(vals[0::2], vals[1::2])
        raise SearchError(f"--box {text!r}: give LO,HI or {2 * dim} numbers (lo1,hi1,...) for {dim} latents.")


@dataclass
class SearchResult:
    """The best latent, its objective value and trajectory, and every restart's outcome."""

    z: np.ndarray
    value: float
    trajectory: np.ndarray
    box: LatentBox
    restart_z: np.ndarray
    restart_values: np.ndarray
    history: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {"z": self.z.tolist(), "value": self.value, "box_lo": self.box.lo.tolist(),
                "box_hi": self.box.hi.tolist(), "restart_values": self.restart_values.tolist()}


def _values(objective: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    v = objective(x)
    if not torch.is_tensor(v):
        raise SearchError(f"the objective returned {type(v).__name__}; it must return a torch tensor "
                          f"(one value per trajectory, shape ({x.shape[0]},)).")
    if v.dim() == 0 and x.shape[0] == 1:
        v = v.reshape(1)
    if v.shape != (x.shape[0],):
        raise SearchError(f"the objective returned shape {tuple(v.shape)}; it must return one value per "
                          f"trajectory, shape ({x.shape[0]},), for trajectories of shape {tuple(x.shape)}.")
    return v


def search_latent(model: Any, objective: Callable[[torch.Tensor], torch.Tensor], box: LatentBox | None = None,
                  *, restarts: int = 16, steps: int = 300, lr: float = 0.05, seed: int = 0,
                  times: Sequence[float] | None = None, n_sigma: float = 2.0) -> SearchResult:
    """Minimise `objective(decode(z))` over z in `box`.

    `model`: a `TrainedModel` (decoded in physical units) or a `PhysicalDecoder` / any callable
    z (B, k) -> (B, T, D) with a `latent_dim`. `objective`: differentiable torch function of
    trajectories (B, T, D) returning (B,) (see `demospace.search.objectives`). `box`: default
    `LatentBox.from_model(model, n_sigma)`. `lr`: Adam step as a fraction of the box width,
    decayed to 1% by a cosine schedule. `times`: normalised decode times (default: the model's
    grid). Deterministic for a given seed.
    """
    decoder = model if callable(model) and not hasattr(model, "normalizer") else physical_decoder(model)
    k = int(getattr(decoder, "latent_dim", 0) or getattr(model, "latent_dim", 0))
    if box is None:
        box = LatentBox.from_model(model, n_sigma) if hasattr(model, "normalizer") else LatentBox.around(
            np.zeros(k), n_sigma)
    if k and box.dim != k:
        raise SearchError(f"latent box has {box.dim} dimensions; the model has {k} latents.")
    if restarts < 1 or steps < 0 or not lr > 0:
        raise SearchError(f"need restarts >= 1, steps >= 0 and lr > 0; got {restarts}, {steps}, {lr}.")
    t = None if times is None else torch.as_tensor(np.asarray(times, dtype=np.float32))
    lo = torch.as_tensor(box.lo, dtype=torch.float32)
    width = torch.as_tensor(box.hi - box.lo, dtype=torch.float32)
    gen = torch.Generator().manual_seed(int(seed))
    u0 = torch.rand(restarts, box.dim, generator=gen, dtype=torch.float32)
    u0[0] = 0.5  # the box centre is always one start
    u = u0.clone().requires_grad_(True)
    opt = torch.optim.Adam([u], lr=lr)
    net = getattr(decoder, "model", None)
    was_training = bool(getattr(net, "training", False))
    if net is not None:
        net.eval()
    history: list[float] = []
    try:
        for i in range(steps):
            for group in opt.param_groups:
                group["lr"] = lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * i / max(steps, 1))))
            v = _values(objective, decoder(lo + width * u, t))
            if not torch.isfinite(v).all():
                raise SearchError(f"the objective is not finite at step {i} (values {v.detach().tolist()}).")
            (grad,) = torch.autograd.grad(v.sum(), u)
            u.grad = grad
            opt.step()
            with torch.no_grad():
                u.clamp_(0.0, 1.0)
            history.append(float(v.detach().min()))
        with torch.no_grad():
            z = lo + width * u.detach()
            x = decoder(z, t)
            v = _values(objective, x)
    finally:
        if net is not None:
            net.train(was_training)
    best = int(torch.argmin(v))
    return SearchResult(z=z[best].double().numpy(), value=float(v[best]), trajectory=x[best].double().numpy(),
                        box=box, restart_z=z.double().numpy(), restart_values=v.double().numpy(),
                        history=history)

"""Latent search: find z inside a latent box minimising an objective of the decoded trajectory.

The decoded trajectory is in physical units through `TrainedModel.physical_decoder` (the
model's own decode, then the normaliser's inverse, differentiable in z). The search is
projected Adam on z, scaled to the box (every restart runs in one batch), from the box
centre and `restarts - 1` seeded uniform random starts; the best final value wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from demospace.device import module_device
from demospace.errors import DemospaceError
from demospace.latent_box import LatentBox
from demospace.trained import TrainedModel

#: z (B, k) [, t] -> trajectories (B, T, D), differentiable in z, with a `latent_dim`
Decoder = Callable[..., torch.Tensor]


class SearchError(DemospaceError, ValueError):
    """A latent search was asked for something it cannot do (bad box, bad objective ...)."""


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


#: how far from a target a found latent may land before `find-latent` warns: degrees of tilt, metres
TARGET_TOLERANCE = {"start_tilt_deg": 1.0, "start_position": 0.01, "end_position": 0.01}


def target_report(targets: dict[str, Any], achieved: dict[str, Any],
                  tolerance: dict[str, float] | None = None) -> dict[str, dict[str, Any]]:
    """Per target (``start_tilt_deg``: degrees; ``start_position`` / ``end_position``: x, y, z in metres),
    what the found trajectory achieved, the error (absolute degrees, or the distance in metres), the
    tolerance (`TARGET_TOLERANCE` by default) and whether it was met."""
    tol = {**TARGET_TOLERANCE, **(tolerance or {})}
    out: dict[str, dict[str, Any]] = {}
    for key, goal in targets.items():
        if goal is None or key not in achieved:
            continue
        got = achieved[key]
        error = float(np.linalg.norm(np.asarray(got, dtype=float) - np.asarray(goal, dtype=float)))
        out[key] = {"target": goal, "achieved": got, "error": error, "tolerance": tol[key],
                    "met": bool(error <= tol[key])}
    return out


def missed_targets(report: dict[str, dict[str, Any]]) -> list[str]:
    """One line per target of `target_report` that was missed, e.g. "start_tilt_deg: reached 19.5 for a
    target of 45 (off by 25.5 > 1)"."""
    def shown(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, float | int) else "(" + ", ".join(f"{x:.4g}" for x in v) + ")"

    return [f"{key}: reached {shown(r['achieved'])} for a target of {shown(r['target'])} (off by "
            f"{r['error']:.3g} > {r['tolerance']:g})" for key, r in report.items() if not r["met"]]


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


def search_latent(model: TrainedModel | Decoder, objective: Callable[[torch.Tensor], torch.Tensor],
                  box: LatentBox | None = None, *, restarts: int = 16, steps: int = 300, lr: float = 0.05,
                  seed: int = 0, times: Sequence[float] | None = None, n_sigma: float = 2.0) -> SearchResult:
    """Minimise `objective(decode(z))` over z in `box`.

    `model`: a `TrainedModel` (decoded in physical units) or a `PhysicalDecoder` / any callable
    z (B, k) -> (B, T, D) with a `latent_dim`. `objective`: differentiable torch function of
    trajectories (B, T, D) returning (B,) (see `demospace.search.objectives`). `box`: default
    `model.default_box(n_sigma)` (a `TrainedModel`), else 0 +- n_sigma; a dimension with
    lower == upper stays fixed. `lr`: Adam step as a fraction of the box width,
    decayed to 1% by a cosine schedule. `times`: normalised decode times (default: the model's
    grid). Deterministic for a given seed.
    """
    decoder = model.physical_decoder() if isinstance(model, TrainedModel) else model
    k = int(getattr(decoder, "latent_dim", 0))
    if box is None:
        if not n_sigma > 0:
            raise SearchError(f"n_sigma={n_sigma} must be > 0.")
        box = model.default_box(n_sigma)[0] if isinstance(model, TrainedModel) else LatentBox.around(
            np.zeros(k), n_sigma)
    if k and box.dim != k:
        raise SearchError(f"latent box has {box.dim} dimensions; the model has {k} latents.")
    if restarts < 1 or steps < 0 or not lr > 0:
        raise SearchError(f"need restarts >= 1, steps >= 0 and lr > 0; got {restarts}, {steps}, {lr}.")
    device = module_device(decoder) if isinstance(decoder, torch.nn.Module) else torch.device("cpu")
    t = None if times is None else torch.as_tensor(np.asarray(times, dtype=np.float32), device=device)
    lo = torch.as_tensor(box.lo, dtype=torch.float32, device=device)
    width = torch.as_tensor(box.hi - box.lo, dtype=torch.float32, device=device)
    gen = torch.Generator().manual_seed(int(seed))
    u0 = torch.rand(restarts, box.dim, generator=gen, dtype=torch.float32)  # on the CPU: the same starts anywhere
    u0[0] = 0.5  # the box centre is always one start
    u = u0.to(device).requires_grad_(True)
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
    z, x, v = z.cpu(), x.cpu(), v.cpu()
    return SearchResult(z=z[best].double().numpy(), value=float(v[best]), trajectory=x[best].double().numpy(),
                        box=box, restart_z=z.double().numpy(), restart_values=v.double().numpy(),
                        history=history)

"""The dissertation's measures for a model on trajectory sets: A-RMSE and rate."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from demospace.data import Trajectories
from demospace.device import module_device
from demospace.metrics import aligned_rmse, rate
from demospace.models.base import LatentModel

if TYPE_CHECKING:  # for annotations only: this module imports demospace.trained lazily (load_model)
    from demospace.trained import TrainedModel


@torch.no_grad()
def score_model(model: LatentModel, x: torch.Tensor, step_pattern: str = "symmetric1",
                batch_size: int = 512) -> dict[str, Any]:
    """A-RMSE and plain RMSE of the noiseless reconstruction (decode of the encoder
    mean; for TimewarpVAE the canonical trajectory, aligned by the A-RMSE's DTW as
    in the reference code) and the rate, all in normalised units, for normalised
    trajectories x. Models with a learned warper also get `armse_warped` /
    `rmse_warped`, the reconstruction under their own predicted timing. The model runs on
    its own device, the scores on the CPU."""
    device = module_device(model)
    was_training = model.training
    model.eval()
    warped = model.reconstruct_warped if model.has_warper else None
    mus: list[torch.Tensor] = []
    logvars: list[torch.Tensor | None] = []
    recons: list[torch.Tensor] = []
    recons_w: list[torch.Tensor] = []
    for i in range(0, len(x), batch_size):
        part = x[i:i + batch_size].to(device)
        mu, logvar = model.encode(part)
        mus.append(mu.cpu())
        logvars.append(None if logvar is None else logvar.cpu())
        recons.append(model.decode(mu).cpu())
        if warped is not None:
            recons_w.append(warped(part).cpu())
    model.train(was_training)
    x = x.cpu()
    recon = torch.cat(recons).numpy()
    xn = x.numpy()
    out: dict[str, Any] = {
        "n": int(len(x)),
        "armse": float(aligned_rmse(xn, recon, step_pattern=step_pattern)),
        "rmse": float(np.sqrt(np.mean(np.sum((xn - recon) ** 2, axis=-1)))),
    }
    if recons_w:  # second figure: reconstruction under the trajectory's own learned timing
        rw = torch.cat(recons_w).numpy()
        out["armse_warped"] = float(aligned_rmse(xn, rw, step_pattern=step_pattern))
        out["rmse_warped"] = float(np.sqrt(np.mean(np.sum((xn - rw) ** 2, axis=-1))))
    if logvars[0] is not None:
        r = rate(torch.cat(mus).numpy(), torch.cat([lv for lv in logvars if lv is not None]).numpy())
        out.update({k: float(v) for k, v in r.items()})
    return out


def evaluate_trained(trained: TrainedModel, splits: Mapping[str, Trajectories | torch.Tensor],
                     step_pattern: str = "symmetric1") -> dict[str, Any]:
    """Scores per named split. Trajectories are physical units; tensors are taken
    as already normalised."""
    out = {}
    for name, data in splits.items():
        x = data if torch.is_tensor(data) else trained.normalize(data)
        out[name] = score_model(trained.model, x, step_pattern)
    return {"units": "normalized", "step_pattern": step_pattern, "splits": out}


def latent_stats(trained: TrainedModel, data: Trajectories) -> dict[str, list[float]]:
    """Mean, std, min and max per latent of the encoder means of `data` (the
    default latent box of `demospace.latent_box.default_box`)."""
    mu, _ = trained.encode(data)
    return {"mean": mu.mean(0).tolist(), "std": mu.std(0).tolist(),
            "min": mu.min(0).tolist(), "max": mu.max(0).tolist()}

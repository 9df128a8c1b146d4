"""`TrainedModel`: a model folder loaded for use, in physical units.

This is the one place that joins a model with its normaliser; the CLI, the evaluation
code, plots, the explorer, the library, the latent search, ONNX export and the robot
pipeline all decode through it (`decode` for numpy, `physical_decoder` for a
differentiable torch module), so no consumer re-implements normalisation or decoding.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from demospace.data import Normalizer, Trajectories
from demospace.device import module_device, resolve_device
from demospace.errors import CapabilityError, CheckpointError, DataError
from demospace.latent_box import LatentBox, default_box
from demospace.models.base import LatentModel, grid_at_times
from demospace.training import checkpoint as ckpt
from demospace.training.model_folder import read_model


class PhysicalDecoder(nn.Module):
    """z (B, k) [, t (M,)] -> trajectories (B, M, D) in physical units, differentiable in z.

    The model's own decode, read at normalised times t (default: the training grid; models
    that decode only their grid are interpolated linearly, as `TrainedModel.decode` does),
    then the normaliser's inverse ``x / scale + mean``. Exportable to ONNX."""

    #: buffers (registered in __init__)
    scale: torch.Tensor
    mean: torch.Tensor

    def __init__(self, model: LatentModel, normalizer: Normalizer) -> None:
        super().__init__()
        if not model.torch_decoder:
            raise CapabilityError(f"{model.family} decodes with numpy, not torch, so it has no differentiable "
                                  "(or exportable) decoder; use a VAE or PCA model.")
        self.model = model
        self.latent_dim = model.latent_dim
        self.register_buffer("scale", torch.as_tensor(np.asarray(normalizer.scale_), dtype=torch.float32))
        self.register_buffer("mean", torch.as_tensor(np.asarray(normalizer.mean_), dtype=torch.float32))

    def forward(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        if t is None:
            y = self.model.decode(z)
        elif self.model.decodes_any_time:
            y = self.model.decode(z, t)
        else:
            y = grid_at_times(self.model.decode(z), t)
        return y / self.scale + self.mean


class TrainedModel:
    """A model, its normaliser and its config, loaded from a model folder.

    The model runs on its own device (`device`); everything this class takes and returns
    (numpy arrays, `normalize`'s tensors) is on the CPU."""

    def __init__(self, model: LatentModel, normalizer: Normalizer, config: dict[str, Any],
                 folder: Path | None = None) -> None:
        self.model, self.normalizer, self.config, self.folder = model, normalizer, config, folder
        self.model.eval()

    @classmethod
    def load(cls, folder: str | Path, device: str | torch.device = "cpu") -> TrainedModel:
        """Load config.json, normalizer.json and weights.safetensors from `folder`, onto `device`
        (cpu by default; auto, cuda, cuda:N, mps: `demospace.device.resolve_device`).

        Refuses (`CheckpointError`) weights holding NaN or inf, naming the file and the tensor,
        and a normaliser whose statistics are not finite. A relative data.source in config.json
        is read back against the folder (`demospace.training.model_folder.resolve_data_source`)."""
        folder = Path(folder)
        where = resolve_device(device)
        model, cfg = read_model(folder, kind="trajectory")
        normalizer = Normalizer.load(folder / ckpt.NORMALIZER)
        n_channels = int(model.config.n_channels)
        if n_channels and len(normalizer.channels_ or []) != n_channels:
            raise CheckpointError(f"{folder / ckpt.NORMALIZER}: {len(normalizer.channels_ or [])} channels "
                                  f"({normalizer.channels_}), but the model in config.json has {n_channels}; the "
                                  "files belong to different models. Restore normalizer.json, or retrain.")
        return cls(model.to(where), normalizer, cfg, folder)

    @property
    def device(self) -> torch.device:
        """Where the model's weights live."""
        return module_device(self.model)

    # --- facts ---------------------------------------------------------------------
    @property
    def family(self) -> str:
        return self.model.family

    @property
    def latent_dim(self) -> int:
        return self.model.latent_dim

    @property
    def channels(self) -> list[str]:
        return list(self.normalizer.channels_ or [])

    @property
    def n_steps(self) -> int:
        return int(self.model.config.n_steps)

    # --- units -----------------------------------------------------------------------
    def _values(self, data: Trajectories | np.ndarray) -> np.ndarray:
        arr = data.values if isinstance(data, Trajectories) else np.asarray(data, dtype=np.float64)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] != len(self.channels):
            raise DataError(f"trajectories must be (N, T, {len(self.channels)}) with channels "
                            f"{self.channels}; got shape {arr.shape}.")
        if isinstance(data, Trajectories) and list(data.channels) != self.channels and not all(
                c.startswith("c") for c in data.channels):
            raise DataError(f"data channels {list(data.channels)} differ from the model's "
                            f"{self.channels}.")
        if arr.shape[1] != self.n_steps:
            raise DataError(f"trajectories have {arr.shape[1]} timesteps; this model was trained "
                            f"on {self.n_steps}. Resample them (n_steps={self.n_steps}).")
        return arr

    def normalize(self, data: Trajectories | np.ndarray) -> torch.Tensor:
        """Physical units -> the model's normalised units, as a float32 tensor."""
        return torch.from_numpy(self.normalizer.transform(self._values(data)))

    def denormalize(self, x: torch.Tensor | np.ndarray) -> np.ndarray:
        """Normalised units -> physical units."""
        arr = x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)
        return self.normalizer.inverse_transform(arr)

    # --- encode / decode -----------------------------------------------------------------
    def _z(self, z: Any) -> torch.Tensor:
        zt = torch.as_tensor(np.asarray(z, dtype=np.float32))
        if zt.dim() == 1:
            zt = zt[None]
        if zt.dim() != 2 or zt.shape[1] != self.latent_dim:
            raise DataError(f"latent must have {self.latent_dim} values per row; got shape "
                            f"{tuple(zt.shape)}.")
        if not torch.isfinite(zt).all():
            raise DataError("latent contains NaN or inf.")
        return zt

    @torch.no_grad()
    def encode(self, data: Trajectories | np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Latent means and log-variances (None for PCA) of physical-unit trajectories."""
        mu, logvar = self.model.encode(self.normalize(data).to(self.device))
        return mu.cpu().numpy(), None if logvar is None else logvar.cpu().numpy()

    @torch.no_grad()
    def decode(self, z: Any, times: Any | None = None) -> np.ndarray:
        """Trajectories (B, T, D) in physical units for latents z, at normalised
        times in [0, 1] (default: the training grid)."""
        return self.denormalize(self.decode_normalized(z, times))

    @torch.no_grad()
    def decode_normalized(self, z: Any, times: Any | None = None) -> torch.Tensor:
        """Trajectories (B, T, D) in the model's normalised units, as a CPU tensor."""
        device = self.device
        t = None if times is None else torch.as_tensor(np.asarray(times, dtype=np.float32), device=device)
        return self.model.decode(self._z(z).to(device), t).cpu()

    def reconstruct(self, data: Trajectories | np.ndarray) -> np.ndarray:
        """Decode the encoder mean, in physical units."""
        return self.decode(self.encode(data)[0])

    def physical_decoder(self) -> PhysicalDecoder:
        """A differentiable torch module z [, t] -> physical-unit trajectories (shares the weights;
        on the model's device)."""
        return PhysicalDecoder(self.model, self.normalizer).to(self.device)

    def default_box(self, sigma: float = 3.0) -> tuple[LatentBox, str]:
        """Mean +- sigma std of the training embeddings (else of the prior), and where it came from."""
        return default_box(self.folder, self.latent_dim, sigma)

    def info(self) -> dict[str, Any]:
        n_params = sum(p.numel() for p in self.model.parameters())
        return {"folder": str(self.folder), "family": self.family, "latent_dim": self.latent_dim,
                "channels": self.channels, "n_steps": self.n_steps, "parameters": n_params,
                "model": self.config.get("model"), "data": self.config.get("data"),
                "train": self.config.get("train"), "created": self.config.get("created")}


def load_model(folder: str | Path, device: str | torch.device = "cpu") -> TrainedModel:
    """Load a model folder written by `demospace train` onto `device` (see `TrainedModel`)."""
    return TrainedModel.load(folder, device)

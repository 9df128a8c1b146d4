"""Trajectory data in a training run: load, split, normalise, score (the default `DataAdapter`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from demospace.data import Normalizer, Trajectories, load
from demospace.data.training_demos import training_split
from demospace.errors import ConfigError
from demospace.models.base import LatentModel
from demospace.training import checkpoint as ckpt
from demospace.training.adapter import DataAdapter
from demospace.training.run_config import DataConfig


def load_data(cfg: DataConfig) -> Trajectories:
    """The demonstrations of `data.source`, resampled to `data.n_steps`."""
    return load(cfg.source, format=cfg.format, n_steps=cfg.n_steps, **cfg.options)


def make_normalizer(cfg: DataConfig, train: Trajectories) -> Normalizer:
    """The normaliser `data.normalizer` asks for: the file's stored one, or fitted on `train`."""
    stats = train.meta.get("file_normalization")
    mode = cfg.normalizer
    if mode == "file" and stats is None:
        raise ConfigError(f"data.normalizer: 'file' asked, but {cfg.source} stores no "
                          "normalisation; use 'fit'.")
    if stats is not None and mode in ("file", "auto"):  # "file" without stats was refused above
        return Normalizer.from_stats(stats["mean"], stats["scale"], train.channels, cfg.roles,
                                     cfg.length_scale)
    return Normalizer(cfg.roles, cfg.length_scale).fit(train)


def split_data(cfg: DataConfig, data: Trajectories) -> tuple[Trajectories, Trajectories | None]:
    """(training, validation or None) by `data.val_fraction` and `data.split_seed`."""
    return training_split(data, cfg.val_fraction, cfg.split_seed)


def to_tensor(traj: Trajectories, normalizer: Normalizer) -> torch.Tensor:
    return torch.from_numpy(normalizer.transform(traj.values))


class TrajectoryData(DataAdapter):
    """Demonstrations from a file, folder or `lasa:<Shape>`; the folder gets normalizer.json."""

    kind = "trajectory"
    what = "trajectory sources"

    def load(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        cfg = self.run.data
        self.data = load_data(cfg)
        self.train, self.val = split_data(cfg, self.data)
        self.normalizer = make_normalizer(cfg, self.train)
        self.x_train = to_tensor(self.train, self.normalizer)
        self.x_val = None if self.val is None else to_tensor(self.val, self.normalizer)
        return self.x_train, self.x_val

    def model_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        return {**params, "n_steps": self.data.n_steps, "n_channels": self.data.n_channels}

    def data_facts(self) -> dict[str, Any]:
        return {"channels": list(self.data.channels), "n_demonstrations": self.data.n,
                "units": self.data.meta.get("units", "physical"),
                "file_normalization": self.data.meta.get("file_normalization")}

    def extra_config(self) -> dict[str, Any]:
        train, val = self.train, self.val
        return {"split": {"train_labels": list(train.labels) if train.labels else None,
                          "val_labels": list(val.labels) if val is not None and val.labels else None,
                          "n_train": train.n, "n_val": 0 if val is None else val.n}}

    def write_files(self, folder: Path) -> None:
        self.normalizer.save(folder / ckpt.NORMALIZER)

    def fit(self, model: LatentModel) -> None:
        model.fit(self.x_train)

    def validation(self) -> Callable[[LatentModel], dict[str, float]] | None:
        from demospace.scoring import score_model

        x_val = self.x_val
        if x_val is None:
            return None
        return lambda m: {"val_armse": score_model(m, x_val)["armse"]}

    def metrics(self, folder: Path, model: LatentModel, summary: dict[str, Any]) -> dict[str, Any]:
        from demospace.scoring import evaluate_trained, latent_stats
        from demospace.trained import TrainedModel

        trained = TrainedModel(model, self.normalizer, ckpt.read_config(folder), folder)
        splits = {"train": self.train, **({"val": self.val} if self.val else {})}
        return {**evaluate_trained(trained, splits), "training": summary,
                "latent": latent_stats(trained, self.train)}

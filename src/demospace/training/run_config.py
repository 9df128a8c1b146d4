"""Run configs: the four sections of a training run, validated, from YAML/JSON and overrides.

    data:  {source: lasa:Angle, n_steps: 200, val_fraction: 0.25, split_seed: 0, ...}
    model: {family: beta_vae, latent_dim: 3, beta: 0.01, ...}
    train: {epochs: 100, batch_size: 64, lr: 1.0e-4, anneal: {beta: 1000}, ...}
    out:   runs/my-model
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from demospace.config import from_mapping, parse_override, read_yaml, require, set_dotted, to_dict
from demospace.errors import ConfigError
from demospace.models import model_class
from demospace.training.trainer import TrainConfig


@dataclass
class DataConfig:
    """Where the demonstrations come from and how they are split and normalised."""

    #: a file or folder (relative to the current directory; the model folder's config.json
    #: stores it absolute, see `demospace.training.model_folder.portable_source`), or a
    #: loader scheme such as lasa:<Shape> or images:<set>
    source: str = ""
    format: str | None = None
    #: extra loader options, e.g. {key: train} for npz or {shape: Angle}
    options: dict[str, Any] = field(default_factory=dict)
    n_steps: int = 200
    val_fraction: float = 0.25
    split_seed: int = 0
    #: "fit" on the training split, "file" = reuse the normalisation stored in the
    #: data file (fork_yarn npz), "auto" = "file" when the file has one, else "fit"
    normalizer: Literal["auto", "fit", "file"] = "auto"
    length_scale: float = 0.08
    roles: list[str] | None = None

    def check(self) -> None:
        require(bool(self.source), "source", "is required (a file, folder, lasa:<Shape> or images:<set>).")
        require(self.n_steps >= 2, "n_steps", "must be >= 2.")
        require(0 <= self.val_fraction < 1, "val_fraction", "must be in [0, 1).")
        require(self.length_scale > 0, "length_scale", "must be > 0.")


@dataclass
class RunConfig:
    """A whole run: where the data comes from, the model, the trainer and the output folder."""

    data: DataConfig
    model: dict[str, Any]
    train: TrainConfig
    out: str = "runs/model"


def parse_run_config(raw: Mapping[str, Any], where: str = "config") -> RunConfig:
    """Validate a whole run config; errors name the key, e.g. `model.beta`."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping with sections data, model, train, out.")
    unknown = set(raw) - {"data", "model", "train", "out"}
    if unknown:
        raise ConfigError(f"{where}: unknown section(s) {sorted(unknown)}; sections are data, "
                          "model, train, out.")
    model = dict(raw.get("model") or {})
    family = model.pop("family", None)
    if family is None:
        raise ConfigError(f"{where}: model.family is required (e.g. beta_vae, pca).")
    cls = model_class(family)
    params = to_dict(from_mapping(cls.config_class, model, "model"))  # validates now
    params = {k: v for k, v in params.items() if k in model}
    return RunConfig(data=from_mapping(DataConfig, raw.get("data"), "data"),
                     model={"family": family, **params},
                     train=from_mapping(TrainConfig, raw.get("train"), "train"),
                     out=str(raw.get("out", "runs/model")))


def load_run_config(path: str | Path | None, overrides: Sequence[str] = ()) -> RunConfig:
    """Read YAML/JSON and apply `key.path=value` overrides (values parsed as YAML)."""
    raw = {} if path is None else read_yaml(path) or {}
    return parse_run_config(apply_overrides(raw, overrides), str(path or "config"))


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of `raw` with `key.path=value` overrides applied (values parsed as YAML)."""
    out = copy.deepcopy(dict(raw))
    for item in overrides:
        set_dotted(out, *parse_override(item))
    return out

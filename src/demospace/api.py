"""Python entry points that mirror the CLI: `train` and `evaluate`."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from demospace.data import Trajectories, load
from demospace.errors import ConfigError
from demospace.scoring import evaluate_trained
from demospace.trained import TrainedModel, load_model
from demospace.training.run import train_run
from demospace.training.run_config import RunConfig, load_run_config, parse_run_config


def train(config: RunConfig | Mapping[str, Any] | str | Path, resume: bool = False,
          out: str | Path | None = None, overrides: tuple[str, ...] = (), fresh: bool = False) -> Path:
    """Train from a RunConfig, a config mapping, or a YAML/JSON path; return the model folder.
    `resume` continues a run; `fresh` trains from scratch in a folder that already holds a model."""
    if isinstance(config, RunConfig):
        if overrides:
            raise ConfigError("overrides apply to a config mapping or file, not to a parsed RunConfig.")
        run = config
    elif isinstance(config, Mapping):
        run = parse_run_config(config, overrides=overrides)
    else:
        run = load_run_config(config, overrides)
    return train_run(run, resume=resume, out=out, fresh=fresh)


def evaluate(model: TrainedModel | str | Path, data: Trajectories | str | Path,
             step_pattern: str = "symmetric1", device: str = "cpu", **load_options: Any) -> dict[str, Any]:
    """A-RMSE (normalised units) and rate of `model` on `data` (physical units); a model folder
    is loaded onto `device`."""
    trained = model if isinstance(model, TrainedModel) else load_model(model, device)
    traj = data if isinstance(data, Trajectories) else load(
        data, n_steps=trained.n_steps, **load_options)
    return evaluate_trained(trained, {"data": traj}, step_pattern)

"""Config-driven training, one pipeline for every data kind:
data source -> (split, normaliser) -> model -> trainer -> model folder.

The config sections are in `demospace.training.run_config`; what depends on the kind of
data (trajectories, images) is the run's `DataAdapter` (`demospace.training.adapter`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from demospace.errors import ConfigError
from demospace.io_atomic import atomic_write_json
from demospace.models import build_model, families, model_class
from demospace.training import checkpoint as ckpt
from demospace.training.adapter import adapter_class
from demospace.training.model_folder import claim_folder, write_model_config
from demospace.training.run_config import RunConfig
from demospace.training.trainer import Trainer


def train_run(run: RunConfig, resume: bool = False, out: str | Path | None = None) -> Path:
    """Train the model described by `run` and return its model folder."""
    adapter = adapter_class(run.data.source)(run)
    model_kind = model_class(run.model["family"]).data_kind
    if model_kind != adapter.kind:
        fitting = [f for f in families() if model_class(f).data_kind == adapter.kind]
        raise ConfigError(f"model.family: {run.model['family']} is a model for {model_kind} data; {adapter.what} "
                          f"need {', '.join(fitting)} (data.source is {run.data.source!r}).")
    folder = claim_folder(Path(out or run.out), resume)
    train, val = adapter.load()
    torch.manual_seed(run.train.seed)  # weight initialisation is part of the seeded run
    params = adapter.model_params({k: v for k, v in run.model.items() if k != "family"})
    model = build_model(run.model["family"], params)
    adapter.write_files(folder)
    write_model_config(folder, run, model, adapter.data_facts(), adapter.extra_config())
    if not model.trainable:
        adapter.fit(model)
        ckpt.save_tensors(folder / ckpt.WEIGHTS, model.state_dict())
        summary: dict[str, Any] = {"steps": 0, "status": "fitted"}
    else:
        summary = Trainer(model, train, run.train, folder, evaluate=adapter.validation()).fit(resume=resume)
    atomic_write_json(folder / ckpt.METRICS, adapter.metrics(folder, model, summary))
    return folder

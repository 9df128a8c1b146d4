"""Config-driven training, one pipeline for every data kind:
data source -> (split, normaliser) -> model -> trainer -> model folder.

The config sections are in `demospace.training.run_config`; what depends on the kind of
data (trajectories, images) is the run's `DataAdapter` (`demospace.training.adapter`).

Resuming never loses a trained model: a finished run is left as it is (with a message), a
folder with weights but no checkpoint is refused (there is nothing to continue from), and
so is a config other than the one the folder was trained with (`check_resume_config`).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import torch

from demospace.config import to_dict
from demospace.errors import CheckpointError, ConfigError
from demospace.io_atomic import atomic_write_json
from demospace.models import build_model, families, model_class
from demospace.training import checkpoint as ckpt
from demospace.training.adapter import adapter_class
from demospace.training.model_folder import check_resume_config, claim_folder, has_training, write_model_config
from demospace.training.run_config import RunConfig
from demospace.training.sinks import final_metrics, flat_hparams, open_sinks
from demospace.training.trainer import EARLY_STOP, Trainer, resume_checkpoint

#: metrics.json training statuses of a run that ended
DONE = ("finished", "fitted")
_FINISHED = "{folder}: training already finished ({steps} steps); nothing to resume, the model is unchanged."


def train_run(run: RunConfig, resume: bool = False, out: str | Path | None = None, fresh: bool = False) -> Path:
    """Train the model described by `run` and return its model folder.

    `resume` continues the folder's run from its checkpoint (a finished run is left as it
    is); `fresh` trains from scratch in a folder that already holds a model, replacing it."""
    adapter = adapter_class(run.data.source)(run)
    model_kind = model_class(run.model["family"]).data_kind
    if model_kind != adapter.kind:
        fitting = [f for f in families() if model_class(f).data_kind == adapter.kind]
        raise ConfigError(f"model.family: {run.model['family']} is a model for {model_kind} data; {adapter.what} "
                          f"need {', '.join(fitting)} (data.source is {run.data.source!r}).")
    target = Path(out or run.out)
    created = not target.exists()
    folder = claim_folder(target, resume, fresh)
    try:
        return _train_in(run, adapter, folder, resume and not fresh)
    except BaseException:
        # a run that failed before anything was trained or logged (bad data, a model that cannot be built,
        # Ctrl-C while loading) leaves no folder it made; weights, a checkpoint or a log (to choose another
        # train.lr after a divergence) are kept
        if created and not has_training(folder):
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _train_in(run: RunConfig, adapter: Any, folder: Path, resuming: bool) -> Path:
    """`train_run` once the output folder is claimed."""
    previous = ckpt.read_config(folder) if resuming and (folder / ckpt.CONFIG).exists() else None
    found = resume_checkpoint(folder) if resuming else None
    train, val = adapter.load()
    torch.manual_seed(run.train.seed)  # weight initialisation is part of the seeded run
    params = adapter.model_params({k: v for k, v in run.model.items() if k != "family"})
    model = build_model(run.model["family"], params)
    trainer = (Trainer(model, train, run.train, folder, evaluate=adapter.validation())
               if model.trainable else None)
    if previous is not None:
        check_resume_config(previous, folder, run, model)
        done = _already_done(folder, found, 0 if trainer is None else trainer.total)
        if done is not None:
            print(done, file=sys.stderr)
            return folder
    adapter.write_files(folder)
    write_model_config(folder, run, model, adapter.data_facts(), adapter.extra_config())
    sink = open_sinks(folder, tensorboard=run.train.tensorboard)  # TensorBoard and the configured trackers
    try:
        if trainer is None:
            adapter.fit(model)
            ckpt.save_tensors(folder / ckpt.WEIGHTS, model.state_dict())
            summary: dict[str, Any] = {"steps": 0, "status": "fitted"}
        else:
            trainer.sink = sink
            summary = trainer.fit(resume=resuming)
        metrics = adapter.metrics(folder, model, summary)
        atomic_write_json(folder / ckpt.METRICS, metrics)
        sink.log_summary(flat_hparams({"data": to_dict(run.data), "model": run.model, "train": to_dict(run.train)}),
                         final_metrics(metrics))
    finally:
        sink.close()
    return folder


def _already_done(folder: Path, found: Path | None, total: int) -> str | None:
    """The message for a resumed run that has nothing left to do (None: train on). A folder
    with trained weights but no checkpoint to continue from is refused."""
    try:  # metrics.json is written again when the run ends: a damaged one counts as none
        training = (ckpt.read_metrics(folder) or {}).get("training") or {}
    except CheckpointError:
        training = {}
    status, steps = training.get("status"), int(training.get("steps") or 0)
    if found is not None:
        state = ckpt.read_state(found)
        steps = state["step"]
        if state.get("status") == EARLY_STOP and status == EARLY_STOP:
            return (f"{folder}: training stopped early at step {steps} (the validation score stopped improving); "
                    "nothing to resume, the model is unchanged. Pass --new-run to train again.")
        finished = status in DONE and state.get("status") == "finished" and steps >= total
        return _FINISHED.format(folder=folder, steps=steps) if finished else None
    if not (folder / ckpt.WEIGHTS).exists():
        return None  # nothing trained yet: start from step 0, nothing is lost
    if status == "fitted" or (status in DONE and total <= steps):
        return _FINISHED.format(folder=folder, steps=steps)
    more = f" to {total} steps (it has {steps})" if status in DONE else ""
    raise ConfigError(f"{folder} holds trained weights ({ckpt.WEIGHTS}) but no {ckpt.CHECKPOINT}/ to resume "
                      f"from, so --resume cannot continue it{more}. Pass --new-run to train again from scratch "
                      "(overwriting the weights), or choose another --out.")

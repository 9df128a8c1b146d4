"""Where the trainer's per-step loss terms go: a JSONL file, TensorBoard when installed, and the
optional experiment trackers MLflow (`pip install demospace[mlflow]`) and Weights & Biases
(`pip install demospace[wandb]`).

Every tracker is off unless configured (an argument of `open_sinks`, or the environment variables
`DEMOSPACE_MLFLOW_TRACKING_URI` / `DEMOSPACE_WANDB_PROJECT`); none is imported before then, so
nothing touches the network at import. W&B runs offline unless `DEMOSPACE_WANDB_MODE=online`.
A sink has `write(record)` (one step's scalars), `log_summary(hparams, metrics)` (the run's
hyperparameters and final scores, once at the end) and `close()`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol


class JsonlLog:
    """Append-only log of one JSON object per step; truncated to a step on resume."""

    def __init__(self, path: Path, resume_step: int | None = None) -> None:
        self.path = Path(path)
        if resume_step is not None and self.path.exists():
            kept = [ln for ln in self.path.read_text().splitlines()
                    if ln.strip() and _step_of(ln) <= resume_step]
            self.path.write_text("".join(ln + "\n" for ln in kept))
        elif resume_step is None:
            self.path.write_text("")
        self._f = self.path.open("a")

    def write(self, record: dict[str, Any]) -> None:
        self._f.write(json.dumps(record) + "\n")

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _step_of(line: str) -> int:
    try:
        return int(json.loads(line).get("step", -1))
    except (json.JSONDecodeError, AttributeError):
        return 1 << 62  # a torn last line is dropped


class Sink(Protocol):
    """What the trainer writes to (see the module docstring)."""

    def write(self, record: dict[str, Any]) -> None: ...

    def log_summary(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None: ...

    def close(self) -> None: ...


def flat_hparams(config: Mapping[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """A run config ({data, model, train, out}) as flat `section.key` hyperparameters that every
    tracker accepts: numbers, booleans and strings as they are, None as "none", lists and other
    values as their JSON text."""
    out: dict[str, bool | int | float | str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flat_hparams(value, f"{name}."))
        elif isinstance(value, bool | int | float | str):
            out[name] = value
        else:
            out[name] = "none" if value is None else json.dumps(value, default=str)
    return out


def final_metrics(metrics: Mapping[str, Any]) -> dict[str, float]:
    """The finite scores of a metrics.json as flat `final/<split>_<score>` numbers, e.g.
    `final/val_armse`, `final/train_kl_nats`, plus `final/training_seconds`."""
    out: dict[str, float] = {}
    for split, row in (metrics.get("splits") or {}).items():
        for key, value in row.items():
            if key != "n" and isinstance(value, int | float) and math.isfinite(value):
                out[f"final/{split}_{key}"] = float(value)
    seconds = (metrics.get("training") or {}).get("seconds")
    if isinstance(seconds, int | float):
        out["final/training_seconds"] = float(seconds)
    return out


def _scalars(record: Mapping[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in record.items()
            if k != "step" and isinstance(v, int | float) and not isinstance(v, bool)}


class TensorBoardLog:
    """Scalars to TensorBoard (with hyperparameters and final scores in its HParams tab);
    a no-op when tensorboard is not installed."""

    def __init__(self, folder: Path, enabled: bool = True) -> None:
        self.writer = None
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            return
        self.writer = SummaryWriter(log_dir=str(folder))

    def write(self, record: dict[str, Any]) -> None:
        if self.writer is None:
            return
        step = int(record["step"])
        for k, v in _scalars(record).items():
            self.writer.add_scalar(k, v, step)

    def log_summary(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """`add_hparams` into the same log folder: the HParams tab lists the run with its final scores."""
        if self.writer is None:
            return
        self.writer.add_hparams(dict(hparams), dict(metrics), run_name=".")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class MlflowLog:
    """Scalars, parameters and final scores to an MLflow run (`tracking_uri`, e.g. ``file:./mlruns``
    or an MLflow server the user runs); needs `pip install demospace[mlflow]`."""

    def __init__(self, tracking_uri: str, experiment: str = "demospace", run_name: str | None = None) -> None:
        try:
            import mlflow
        except ImportError:
            raise ImportError("MLflow tracking is configured but mlflow is not installed: "
                              "pip install demospace[mlflow]") from None
        self.mlflow = mlflow
        mlflow.set_tracking_uri(tracking_uri)
        mlflow.set_experiment(experiment)
        self.run = mlflow.start_run(run_name=run_name)

    def write(self, record: dict[str, Any]) -> None:
        values = _scalars(record)
        if values:
            self.mlflow.log_metrics({k.replace("/", "_"): v for k, v in values.items()}, step=int(record["step"]))

    def log_summary(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        self.mlflow.log_params({k: str(v)[:500] for k, v in hparams.items()})  # MLflow caps a value's length
        self.mlflow.log_metrics({k.replace("/", "_"): float(v) for k, v in metrics.items()})

    def close(self) -> None:
        self.mlflow.end_run()


class WandbLog:
    """Scalars, config and final scores to a Weights & Biases run, offline (files under `folder`,
    `wandb sync` uploads them) unless `mode="online"`; needs `pip install demospace[wandb]`."""

    def __init__(self, project: str, folder: Path, mode: str = "offline", run_name: str | None = None) -> None:
        try:
            import wandb
        except ImportError:
            raise ImportError("W&B tracking is configured but wandb is not installed: "
                              "pip install demospace[wandb]") from None
        Path(folder).mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(project=project, dir=str(folder), mode=mode, name=run_name)

    def write(self, record: dict[str, Any]) -> None:
        self.run.log(_scalars(record), step=int(record["step"]))

    def log_summary(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        self.run.config.update(dict(hparams), allow_val_change=True)
        self.run.summary.update(dict(metrics))

    def close(self) -> None:
        self.run.finish()


class Sinks:
    """Several sinks as one: what `open_sinks` returns and the trainer writes to."""

    def __init__(self, sinks: Sequence[Any]) -> None:
        self.sinks = list(sinks)

    def write(self, record: dict[str, Any]) -> None:
        for sink in self.sinks:
            sink.write(record)

    def log_summary(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        for sink in self.sinks:
            sink.log_summary(hparams, metrics)

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()


def open_sinks(folder: Path, *, tensorboard: bool = True, mlflow_uri: str | None = None,
               wandb_project: str | None = None, run_name: str | None = None,
               env: Mapping[str, str] | None = None) -> Sinks:
    """The trackers of a run writing to model folder `folder`: TensorBoard in `folder/tensorboard`
    (when `tensorboard` and installed), MLflow when `mlflow_uri` (or `$DEMOSPACE_MLFLOW_TRACKING_URI`)
    is set, W&B when `wandb_project` (or `$DEMOSPACE_WANDB_PROJECT`) is set, offline unless
    `$DEMOSPACE_WANDB_MODE` says online. Nothing else is contacted or imported."""
    env = os.environ if env is None else env
    folder = Path(folder)
    name = run_name or folder.name
    sinks: list[Any] = [TensorBoardLog(folder / "tensorboard", enabled=tensorboard)]
    uri = mlflow_uri or env.get("DEMOSPACE_MLFLOW_TRACKING_URI")
    if uri:
        sinks.append(MlflowLog(uri, env.get("DEMOSPACE_MLFLOW_EXPERIMENT", "demospace"), name))
    project = wandb_project or env.get("DEMOSPACE_WANDB_PROJECT")
    if project:
        sinks.append(WandbLog(project, folder / "wandb", env.get("DEMOSPACE_WANDB_MODE", "offline"), name))
    return Sinks(sinks)


def read_log(path: Path) -> list[dict[str, Any]]:
    """All records of a JSONL training log."""
    out = []
    for ln in Path(path).read_text().splitlines():
        if ln.strip():
            try:
                out.append(json.loads(ln))
            except json.JSONDecodeError:
                continue
    return out

"""One reader and one writer of a model folder's config, for every kind of model.

config.json names the format, the family and its config, the data (source plus facts of
the loaded set), the training config and the data kind; `read_model` rebuilds the model
from it and loads the weights, whatever the kind (trajectory or image).

Portability: a ``data.source`` that is a file or folder is written as an absolute path
(`portable_source`), so the folder works from any directory. Folders written before that
may hold a path relative to the directory training ran in; `resolve_data_source` reads
it back against the model folder and then each of its parent folders (the training
directory is usually one of them), and leaves it as written when none holds it (the
consumers then warn, naming the path). Weights that hold NaN or inf are refused on load.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import demospace
from demospace.config import to_dict
from demospace.data.training_demos import is_path_source
from demospace.errors import CheckpointError, ConfigError
from demospace.io_atomic import atomic_write_json, previous_folder
from demospace.models import build_model, model_class
from demospace.models.base import LatentModel
from demospace.training import checkpoint as ckpt
from demospace.training.run_config import RunConfig
from demospace.training.trainer import TrainConfig

#: what each data kind's folders are loaded with, for the error on a mismatch
_LOADERS = {"trajectory": "demospace.load_model (the trajectory commands: info, sample, evaluate ...)",
            "image": "demospace.images.load_image_model (demospace info / sample / jacobian)"}


#: train keys that may change on --resume: the budget (it may grow), what only shapes the output, and
#: where it runs (device, compile: the same computation; bit-exact resume is promised on one device only)
RESUMABLE_TRAIN_KEYS = ("steps", "epochs", "max_minutes", "progress", "tensorboard", "threads",
                        "log_every", "checkpoint_every", "device", "compile")
#: train keys that older folders' config.json lacks, with the value every run had before they existed
LEGACY_TRAIN_DEFAULTS: dict[str, Any] = {"lr_scale": {}, "adam_beta2": 0.999}


def has_training(folder: Path) -> bool:
    """Whether anything was trained or logged in `folder`: weights, a checkpoint, or a logged step."""
    log = folder / ckpt.LOG
    return ((folder / ckpt.WEIGHTS).exists()
            or any(p.exists() for p in (folder / ckpt.CHECKPOINT, previous_folder(folder / ckpt.CHECKPOINT)))
            or (log.exists() and log.stat().st_size > 0))


def claim_folder(folder: Path, resume: bool, fresh: bool = False) -> Path:
    """Create the output folder; one that already holds a model, or a run (its config.json: a run before
    its first checkpoint may still be going), needs `resume` (continue it) or `fresh` (a new run in it:
    its checkpoint and metrics are removed, the rest is overwritten)."""
    if folder.exists() and not resume and not fresh and (folder / ckpt.CONFIG).exists():
        raise ConfigError(f"{folder} already holds a model; pass --resume to continue it, --new-run to train "
                          "it again from scratch (overwriting it), or choose another --out.")
    if fresh:
        for old in (folder / ckpt.CHECKPOINT, previous_folder(folder / ckpt.CHECKPOINT)):
            shutil.rmtree(old, ignore_errors=True)
        (folder / ckpt.METRICS).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _plain(obj: Any) -> Any:
    """`obj` as JSON would read it back (tuples as lists, paths as strings)."""
    return json.loads(json.dumps(obj, default=str))


def resume_differences(previous: Mapping[str, Any], folder: Path, run: RunConfig,
                       model: LatentModel) -> list[str]:
    """The config keys (``data.source``, ``model.beta``, ``train.lr`` ...) in which `run` and
    `model` differ from the run that wrote `previous` (the folder's config.json); the
    budget and output keys in `RESUMABLE_TRAIN_KEYS` are not compared, nor keys the folder's
    config lacks (written by a version before they existed)."""
    previous = resolve_data_source(dict(previous), folder)
    diff: list[str] = []
    if previous.get("family") != model.family:
        diff.append("model.family")
    else:
        legacy = type(model).legacy_keys
        before = {legacy.get(k, k): v for k, v in dict(previous.get("model") or {}).items()}
        now = _plain(to_dict(model.config))
        diff += [f"model.{k}" for k in sorted(now) if k in before and now[k] != before[k]]
    data = _plain({**to_dict(run.data), "source": portable_source(run.data.source)})
    old_data = dict(previous.get("data") or {})
    diff += [f"data.{k}" for k in sorted(data) if k in old_data and data[k] != old_data[k]]
    return diff + train_differences(previous.get("train") or {}, run.train)


def train_differences(old_train: Mapping[str, Any], train: TrainConfig) -> list[str]:
    """The keys (``train.lr`` ...) in which `train` differs from the train section `old_train` of a
    folder's config.json; the resumable keys are not compared, nor keys the old section lacks, except
    those in `LEGACY_TRAIN_DEFAULTS`, which compare with the value they had before they existed."""
    now = _plain(to_dict(train))
    old = {**LEGACY_TRAIN_DEFAULTS, **dict(old_train)}
    return [f"train.{k}" for k in sorted(now) if k not in RESUMABLE_TRAIN_KEYS and k in old and now[k] != old[k]]


def check_resume_config(previous: Mapping[str, Any], folder: Path, run: RunConfig, model: LatentModel) -> None:
    """Refuse to resume `folder` with a config other than the one it was trained with."""
    diff = resume_differences(previous, folder, run, model)
    if diff:
        hint = ""
        old_train = dict(previous.get("train") or {})
        if "train.timing_noise" in diff:
            old = old_train.get("timing_noise")
            hint = (f" The folder was trained with train.timing_noise: {old}; a config that leaves the key out "
                    f"now gets the family's default ({run.train.timing_noise}), so set train.timing_noise: {old} "
                    "to continue that run.")
        if "train.lr_scale" in diff and not old_train.get("lr_scale") and run.train.recipe != "dissertation":
            old_steps = old_train.get("steps")
            hint += (f" The folder was trained before train.recipe {run.train.recipe} set train.lr_scale "
                     f"({run.train.lr_scale}); to continue that run, add --set 'train.lr_scale={{}}'"
                     + (f" and --steps {old_steps} (its schedule's length)." if old_steps else "."))
        raise ConfigError(f"{folder}: --resume with a changed config ({', '.join(diff)} differ from "
                          f"{folder / ckpt.CONFIG}); resuming would mix two runs. Only the budget "
                          "(train.steps, train.epochs, train.max_minutes) may grow. Use the folder's config, "
                          f"another --out, or --new-run to train again from scratch.{hint}")


def write_model_config(folder: Path, run: RunConfig, model: LatentModel, data_facts: Mapping[str, Any],
                       extra: Mapping[str, Any] | None = None) -> None:
    """config.json: format, kind, family and model config, data (config + `data_facts`), train.

    A data source that is a file or folder is written absolute (`portable_source`)."""
    data = {**to_dict(run.data), **dict(data_facts)}
    data["source"] = portable_source(data.get("source", ""))
    cfg = {"format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION, "kind": model.data_kind,
           "demospace_version": demospace.__version__, "family": model.family,
           "model": to_dict(model.config), "data": data,
           "train": to_dict(run.train), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
           **dict(extra or {})}
    atomic_write_json(folder / ckpt.CONFIG, cfg)


def portable_source(source: Any) -> Any:
    """An existing file or folder as an absolute path; anything else unchanged."""
    if is_path_source(source) and Path(source).exists():
        return str(Path(source).resolve())
    return source


def resolve_data_source(cfg: dict[str, Any], folder: str | Path) -> dict[str, Any]:
    """`cfg` with a relative path data.source made absolute: resolved against the model
    folder, then each of its parents, first one that exists (folders written before sources
    were stored absolute). Unchanged when the path is absolute, not a path, or found nowhere."""
    data = cfg.get("data")
    if not isinstance(data, dict):
        return cfg
    source = data.get("source")
    if not is_path_source(source) or Path(str(source)).is_absolute():
        return cfg
    here = Path(folder).absolute()
    for base in (here, *here.parents):
        if (base / str(source)).exists():
            return {**cfg, "data": {**data, "source": str((base / str(source)).resolve())}}
    return cfg


def check_finite_weights(model: LatentModel, path: Path) -> None:
    """Refuse a model whose weights (parameters or buffers) hold NaN or inf, naming the tensor."""
    bad = ckpt.first_non_finite(model.state_dict())
    if bad is not None:
        raise CheckpointError(f"{path}: tensor {bad[0]!r} holds {bad[1]} NaN or inf value(s) of {bad[2]}; "
                              "a model with non-finite weights cannot be used. Retrain it, or resume "
                              "from an intact checkpoint.")


def folder_kind(folder: str | Path) -> str:
    """The data kind ("trajectory", "image") of the model in `folder`, from its family.

    An unknown family counts as "trajectory", so the loader gives its own error."""
    cfg = ckpt.read_config(Path(folder))
    try:
        return model_class(cfg.get("family", "")).data_kind
    except ConfigError:
        return "trajectory"


def read_model(folder: str | Path, kind: str | None = None) -> tuple[LatentModel, dict[str, Any]]:
    """(model with its weights, in eval mode; config.json) of a model folder. With `kind`,
    a folder of another data kind is a `CheckpointError` that names the right loader."""
    folder = Path(folder)
    cfg = ckpt.read_config(folder)
    try:
        cls = model_class(cfg["family"])
    except ConfigError as exc:
        raise CheckpointError(f"{folder / ckpt.CONFIG}: {exc}") from None
    if kind is not None and cls.data_kind != kind:
        raise CheckpointError(f"{folder}: a {cfg['family']} {cls.data_kind} model, not a {kind} model; load it "
                              f"with {_LOADERS.get(cls.data_kind, 'its own loader')}.")
    written: dict[str, Any] = dict(cfg["model"])
    params = {cls.legacy_keys.get(k, k): v for k, v in written.items()}
    params = {**{k: v for k, v in cls.legacy_defaults.items() if k not in params}, **params}
    try:
        model = build_model(cfg["family"], params, prefix="model")
    except Exception as exc:  # written by us, but by an incompatible version
        raise CheckpointError(f"{folder / ckpt.CONFIG}: cannot build the model ({exc}).") from None
    ckpt.load_weights(model, folder / ckpt.WEIGHTS)
    check_finite_weights(model, folder / ckpt.WEIGHTS)
    model.eval()
    return model, resolve_data_source(cfg, folder)

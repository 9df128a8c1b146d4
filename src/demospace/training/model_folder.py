"""One reader and one writer of a model folder's config, for every kind of model.

config.json names the format, the family and its config, the data (source plus facts of
the loaded set), the training config and the data kind; `read_model` rebuilds the model
from it and loads the weights, whatever the kind (trajectory or image).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import demospace
from demospace.config import to_dict
from demospace.errors import CheckpointError, ConfigError
from demospace.io_atomic import atomic_write_json
from demospace.models import build_model, model_class
from demospace.models.base import LatentModel
from demospace.training import checkpoint as ckpt
from demospace.training.run_config import RunConfig

#: what each data kind's folders are loaded with, for the error on a mismatch
_LOADERS = {"trajectory": "demospace.load_model (the trajectory commands: info, sample, evaluate ...)",
            "image": "demospace.images.load_image_model (demospace info / sample / jacobian)"}


def claim_folder(folder: Path, resume: bool) -> Path:
    """Create the output folder; one that already holds a model needs `resume`."""
    if folder.exists() and any(folder.iterdir()) and not resume and (folder / ckpt.CONFIG).exists():
        raise ConfigError(f"{folder} already holds a model; pass --resume to continue it, or choose another --out.")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_model_config(folder: Path, run: RunConfig, model: LatentModel, data_facts: Mapping[str, Any],
                       extra: Mapping[str, Any] | None = None) -> None:
    """config.json: format, kind, family and model config, data (config + `data_facts`), train."""
    cfg = {"format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION, "kind": model.data_kind,
           "demospace_version": demospace.__version__, "family": model.family,
           "model": to_dict(model.config), "data": {**to_dict(run.data), **dict(data_facts)},
           "train": to_dict(run.train), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
           **dict(extra or {})}
    atomic_write_json(folder / ckpt.CONFIG, cfg)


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
    try:
        model = build_model(cfg["family"], params, prefix="model")
    except Exception as exc:  # written by us, but by an incompatible version
        raise CheckpointError(f"{folder / ckpt.CONFIG}: cannot build the model ({exc}).") from None
    ckpt.load_weights(model, folder / ckpt.WEIGHTS)
    model.eval()
    return model, cfg

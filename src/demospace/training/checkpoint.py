"""Model-folder I/O: JSON + safetensors only, written atomically, never pickle.

A model folder holds
  config.json          what was trained, on what, how (format marker + versions)
  weights.safetensors  the model's weights (latest checkpoint or final)
  normalizer.json      the data normalisation (physical <-> normalised units)
  metrics.json         evaluation results, when evaluated
  log.jsonl            one line of loss terms per step
  checkpoint/          optimiser state + RNG + step, for resuming
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from demospace.errors import CheckpointError
from demospace.io_atomic import atomic_path, atomic_write_json, find_intact, replace_folder
from demospace.training.averaging import WeightAverage
from demospace.training.param_groups import GROUP_KEYS, check_groups

FORMAT = "demospace-model"
FORMAT_VERSION = 1
CONFIG, WEIGHTS, NORMALIZER, METRICS, LOG = (
    "config.json", "weights.safetensors", "normalizer.json", "metrics.json", "log.jsonl")
CHECKPOINT = "checkpoint"
#: key prefix of an auxiliary optimiser's tensors in optimizer.safetensors
AUX_PREFIX = "aux."
#: the weight average's tensors in a checkpoint (`demospace.training.averaging`, train.ema_decay)
AVERAGE = "ema.safetensors"
#: the weights of the best validation so far, with early stopping on (train.early_stopping)
BEST = "best.safetensors"


def save_tensors(path: Path, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, str] | None = None) -> None:
    """safetensors file written atomically (contiguous CPU copies)."""
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp),
                  metadata=dict(meta or {}))


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Load a safetensors file; a missing, truncated or foreign file is a CheckpointError."""
    if not path.is_file():
        raise CheckpointError(f"{path}: file is missing; is this a demospace model folder?")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: cannot be read as safetensors ({exc}); the file is "
                              "truncated or was not written by demospace. Retrain, or resume "
                              "from an intact checkpoint.") from None


def read_json(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{path}: {what} is missing; is this a demospace model folder?")
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: {what} is not valid JSON ({exc}); the file is truncated "
                              "or not ours.") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: {what} is not a JSON object; not a demospace file.")
    return obj


def read_config(folder: Path) -> dict[str, Any]:
    """config.json of a model folder, checked to be ours and of a known version."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"{folder}: no such model folder. Train one with `demospace train`.")
    cfg = read_json(folder / CONFIG, "config.json")
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"{folder / CONFIG}: not a demospace model config (no "
                              f"\"format\": \"{FORMAT}\").")
    version = cfg.get("format_version", -1)
    if isinstance(version, bool) or not isinstance(version, int):
        raise CheckpointError(f"{folder / CONFIG}: \"format_version\" is {version!r}, not an integer; the "
                              f"file was edited or not written by demospace (this one writes {FORMAT_VERSION}). "
                              "Restore config.json or retrain with `demospace train`.")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{folder}: written by a newer demospace (format version "
                              f"{version}); upgrade demospace to load it.")
    for key in ("family", "model"):
        if key not in cfg:
            raise CheckpointError(f"{folder / CONFIG}: missing {key!r}.")
    return cfg


def optimizer_to_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split an optimiser state dict into tensors (safetensors) and JSON-ready rest."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"state.{pid}.{k}"] = v
            else:
                scalars.setdefault(str(pid), {})[k] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def optimizer_from_tensors(opt: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor],
                           rest: Mapping[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("state."):
            _, pid, name = key.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for pid, sc in rest.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(sc)
    saved = rest.get("param_groups")
    if isinstance(saved, list) and all(isinstance(g, dict) and "params" in g for g in saved):
        why = check_groups(opt.param_groups, saved)
        if why is not None:
            raise CheckpointError(why)
    ours = [{k: g[k] for k in GROUP_KEYS if k in g} for g in opt.param_groups]
    try:
        opt.load_state_dict({"state": state, "param_groups": rest["param_groups"]})
    except (KeyError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"optimiser state does not match this model ({exc}).") from None
    for group, keys in zip(opt.param_groups, ours, strict=True):  # a checkpoint from before lr_scale lacks them
        group.update(keys)
    _match_param_layouts(opt)


def _match_param_layouts(opt: torch.optim.Optimizer) -> None:
    """Lay every per-parameter state tensor (Adam's moments) out like its parameter. safetensors
    stores them contiguous, while the image convs' weights are channels-last; torch's fused Adam
    walks parameter, gradient and state in memory order, so a mismatch would pair the wrong
    elements and silently corrupt the resumed run."""
    for group in opt.param_groups:
        for param in group["params"]:
            st = opt.state.get(param, {})
            for name, value in st.items():
                if torch.is_tensor(value) and value.shape == param.shape and value.stride() != param.stride():
                    st[name] = torch.empty_like(param, dtype=value.dtype).copy_(value)


def save_checkpoint(folder: Path, model: torch.nn.Module, opt: torch.optim.Optimizer | None,
                    state: Mapping[str, Any], aux_opt: torch.optim.Optimizer | None = None,
                    average: WeightAverage | None = None, best: Mapping[str, torch.Tensor] | None = None) -> None:
    """Write weights + optimiser + RNG + trainer state as one unit: into a fresh
    temporary folder, then swapped in by renames. `aux_opt` (a model's auxiliary optimiser,
    e.g. FactorVAE's discriminator) is stored beside the main one under the prefix "aux.".
    With a weight `average`, the checkpoint keeps it too and the folder's weights are the average;
    with `best` (the best validation's weights) the checkpoint keeps those and the folder gets them."""
    folder = Path(folder)
    with replace_folder(folder / CHECKPOINT) as tmp:  # a crash mid-swap leaves the old one in .checkpoint.old
        save_tensors(tmp / WEIGHTS, model.state_dict())
        if average is not None:
            save_tensors(tmp / AVERAGE, average.state_dict())
            state = {**state, "ema_updates": average.updates}
        if best is not None:
            save_tensors(tmp / BEST, best)
        extra: dict[str, Any] = {}
        tensors = {"rng.torch": torch.get_rng_state()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():  # the sampling noise of a CUDA run
            tensors["rng.cuda"] = torch.cuda.get_rng_state()
        if opt is not None:
            opt_t, extra = optimizer_to_tensors(opt)
            tensors.update(opt_t)
        aux_extra: dict[str, Any] = {}
        if aux_opt is not None:
            aux_t, aux_rest = optimizer_to_tensors(aux_opt)
            tensors.update({f"{AUX_PREFIX}{k}": v for k, v in aux_t.items()})
            aux_extra = {"aux_optimizer": aux_rest}
        save_tensors(tmp / "optimizer.safetensors", tensors)
        atomic_write_json(tmp / "state.json", {**state, "optimizer": extra, **aux_extra})
    save_tensors(folder / WEIGHTS, best if best is not None else (model if average is None else average).state_dict())


def find_checkpoint(folder: Path) -> Path | None:
    """The intact checkpoint folder, also after a crash in the middle of a swap."""
    return find_intact(Path(folder) / CHECKPOINT, "state.json")


def load_checkpoint(ckpt: Path, model: torch.nn.Module, opt: torch.optim.Optimizer | None,
                    aux_opt: torch.optim.Optimizer | None = None,
                    average: WeightAverage | None = None) -> dict[str, Any]:
    """Restore weights, optimiser(s), weight average and RNG from `ckpt`; return the trainer state."""
    state = read_json(ckpt / "state.json", "checkpoint state")
    load_weights(model, ckpt / WEIGHTS)
    if average is not None:
        if not (ckpt / AVERAGE).is_file():
            raise CheckpointError(f"{ckpt}: train.ema_decay is on but the checkpoint has no weight average "
                                  f"({AVERAGE}); it was written without it. Resume with the folder's own "
                                  "config, or pass --new-run.")
        load_weights(average.module, ckpt / AVERAGE)
        average.updates = int(state.get("ema_updates") or 0)
    tensors = load_tensors(ckpt / "optimizer.safetensors")
    if opt is not None:
        optimizer_from_tensors(opt, tensors, state.get("optimizer", {}))
    if aux_opt is not None:
        if "aux_optimizer" not in state:
            raise CheckpointError(f"{ckpt}: the model has an auxiliary optimiser but the checkpoint stores "
                                  "none; it was written by another model. Retrain without --resume.")
        aux_t = {k[len(AUX_PREFIX):]: v for k, v in tensors.items() if k.startswith(AUX_PREFIX)}
        optimizer_from_tensors(aux_opt, aux_t, state["aux_optimizer"])
    if "rng.torch" in tensors:
        torch.set_rng_state(tensors["rng.torch"])
    if "rng.cuda" in tensors and torch.cuda.is_available():  # a CUDA run resumed on CUDA continues its noise
        torch.cuda.set_rng_state(tensors["rng.cuda"])
    return state


def load_weights(model: torch.nn.Module, path: Path) -> None:
    """Load safetensors weights into `model`, with a clear error on any mismatch."""
    tensors = load_tensors(Path(path))
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(f"{path}: weights do not match the model in config.json "
                              f"({first}).") from None

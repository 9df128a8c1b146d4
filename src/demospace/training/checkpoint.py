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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from demospace.errors import CheckpointError, TrainingError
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
        why = "is not a file" if path.exists() else "is missing"
        raise CheckpointError(f"{path}: {what} {why}; is this a demospace model folder?")
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: {what} is not valid JSON ({exc}); the file is truncated "
                              "or not ours.") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: {what} cannot be read ({exc.strerror}); check its permissions.") from None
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
    if not isinstance(cfg["family"], str):
        raise CheckpointError(f"{folder / CONFIG}: \"family\" is {json.dumps(cfg['family'])}, not a model family name; "
                              "the file was edited or not written by demospace. Restore config.json or retrain.")
    for key in ("model", "data", "train"):
        if key in cfg and not isinstance(cfg[key], dict):
            raise CheckpointError(f"{folder / CONFIG}: \"{key}\" is {json.dumps(cfg[key])}, not a JSON object; "
                                  "the file was edited or not written by demospace. Restore config.json or retrain.")
    return cfg


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _numbers(value: Any) -> bool:
    """Whether `value` is a JSON object of numbers (loss terms, scores)."""
    return isinstance(value, dict) and all(_is_number(v) for v in value.values())


_EDITED = "the file was edited or not written by demospace."


def read_state(ckpt: Path) -> dict[str, Any]:
    """A checkpoint's state.json, checked to hold what the trainer writes (`save_checkpoint`)."""
    path = Path(ckpt) / "state.json"
    state = read_json(path, "checkpoint state")
    checks: list[tuple[tuple[str, ...], str, Any]] = [
        (("step",), "a non-negative integer", lambda v: _is_int(v) and v >= 0),
        (("total_steps", "best_step", "evals_since_best", "ema_updates"), "a non-negative integer or null",
         lambda v: v is None or (_is_int(v) and v >= 0)),
        (("elapsed", "best_val"), "a number or null", lambda v: v is None or _is_number(v)),
        (("last_terms", "diverged"), "a JSON object of numbers or null", lambda v: v is None or _numbers(v)),
        (("optimizer", "aux_optimizer"), "a JSON object", lambda v: isinstance(v, dict)),
        (("status",), "a string", lambda v: isinstance(v, str))]
    for keys, want, ok in checks:
        for key in keys:
            if (key in state or key == "step") and not ok(state.get(key)):
                got = f"got {json.dumps(state[key])}" if key in state else "it is missing"
                raise CheckpointError(f"{path}: {key!r} must be {want}, {got}; {_EDITED} Restore the "
                                      "checkpoint, or pass --new-run to train again from scratch.")
    return state


def read_metrics(folder: Path) -> dict[str, Any] | None:
    """metrics.json of a model folder (None when there is none), checked to hold what training writes:
    ``splits`` {name: {score: number}}, ``training`` (steps, seconds, final_terms, diverged ...) and
    ``latent`` (mean, std, min, max: lists of numbers, one per latent). A part that is null counts as absent."""
    path = Path(folder) / METRICS
    if not path.exists():
        return None
    metrics = {k: v for k, v in read_json(path, "metrics.json").items() if v is not None}

    def bad(key: str, want: str) -> CheckpointError:
        return CheckpointError(f"{path}: {key} must be {want}; {_EDITED} Re-create it with `demospace train` "
                               "(or `demospace evaluate`), or delete it.")

    splits = metrics.get("splits", {})
    if not (isinstance(splits, dict) and all(_numbers(row) for row in splits.values())):
        raise bad("\"splits\"", "{split name: {score: number}}")
    training = metrics.get("training", {})
    if not isinstance(training, dict):
        raise bad("\"training\"", "a JSON object")
    for key, want, ok in (("steps", "a non-negative integer", lambda v: _is_int(v) and v >= 0),
                          ("total_steps", "a non-negative integer", lambda v: _is_int(v) and v >= 0),
                          ("seconds", "a number", _is_number), ("status", "a string", lambda v: isinstance(v, str)),
                          ("saved_weights", "a string", lambda v: isinstance(v, str)),
                          ("final_terms", "a JSON object of numbers", _numbers),
                          ("diverged", "a JSON object of numbers", _numbers)):
        if training.get(key) is not None and not ok(training[key]):
            raise bad(f"training.{key}", want)
    latent = metrics.get("latent", {})
    if not isinstance(latent, dict):
        raise bad("\"latent\"", "a JSON object of lists")
    lists = {k: latent[k] for k in ("mean", "std", "min", "max") if latent.get(k) is not None}
    if not all(isinstance(v, list) and all(_is_number(x) for x in v) for v in lists.values()):
        raise bad("latent.mean / std / min / max", "lists of numbers")
    if len({len(v) for v in lists.values()}) > 1:
        raise bad("latent.mean / std / min / max", "lists of one length (one value per latent)")
    return metrics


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


def _described(t: torch.Tensor) -> str:
    return f"{tuple(t.shape)} {str(t.dtype).removeprefix('torch.')}"


def optimizer_from_tensors(opt: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor],
                           rest: Mapping[str, Any], where: str = "optimizer state", prefix: str = "") -> None:
    """Load an optimiser's state from `tensors` ("state.<parameter number>.<name>") and `rest` (the
    JSON part: param_groups, scalars). Every state tensor but a step count must have its parameter's
    shape and dtype and be finite; a mismatch is a CheckpointError naming the key (`prefix` + key) in `where`."""
    fix = "Restore the checkpoint, or pass --new-run to train again from scratch."
    saved = rest.get("param_groups")
    if not (isinstance(saved, list) and all(isinstance(g, dict) and isinstance(g.get("params"), list)
                                            and all(_is_int(i) for i in g["params"]) for g in saved)):
        raise CheckpointError(f"{where}: the optimizer's param_groups in state.json are missing or malformed; "
                              f"{_EDITED} {fix}")
    params = [p for g in opt.param_groups for p in g["params"]]
    ids = [i for g in saved for i in g["params"]]
    if len(ids) != len(params):
        raise CheckpointError(f"{where}: the optimiser state is for {len(ids)} parameters, this model has "
                              f"{len(params)}; the checkpoint belongs to another model. {fix}")
    by_id = dict(zip(ids, params, strict=True))
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if not key.startswith("state."):
            continue
        _, pid, name = (key.split(".", 2) + ["", ""])[:3]
        param = by_id.get(int(pid)) if pid.isdecimal() and name else None
        if param is None:
            raise CheckpointError(f"{where}: tensor {prefix + key!r} is not \"state.<parameter number>.<name>\" "
                                  f"for a parameter of this model; {_EDITED} {fix}")
        fits = value.numel() == 1 if name == "step" else (value.shape == param.shape and value.dtype == param.dtype)
        if not fits:
            raise CheckpointError(f"{where}: tensor {prefix + key!r} is {_described(value)}, its parameter is "
                                  f"{_described(param)}; the optimiser state belongs to another model or was "
                                  f"edited, and would corrupt the weights. {fix}")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"{where}: tensor {prefix + key!r} holds NaN or inf; {fix}")
        state.setdefault(int(pid), {})[name] = value
    scalars = rest.get("scalars") or {}
    if not (isinstance(scalars, dict) and all(
            k.isdecimal() and int(k) in by_id and isinstance(v, dict) for k, v in scalars.items())):
        raise CheckpointError(f"{where}: the optimizer's scalars in state.json are not "
                              f"{{parameter number: {{name: value}}}}; {_EDITED} {fix}")
    for pid, sc in scalars.items():
        state.setdefault(int(pid), {}).update(sc)
    ours = [{k: g[k] for k in GROUP_KEYS if k in g} for g in opt.param_groups]
    try:
        why = check_groups(opt.param_groups, saved)
        if why is not None:
            raise CheckpointError(why)
        opt.load_state_dict({"state": state, "param_groups": saved})
    except (KeyError, ValueError, RuntimeError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"{where}: optimiser state does not match this model ({exc}). {fix}") from None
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
    averaged = average.state_dict() if average is not None else None
    for what, weights in (("weights", model.state_dict()), ("weight average", averaged), ("best weights", best)):
        bad = first_non_finite(weights or {})
        if bad is not None:
            raise TrainingError(f"training diverged: tensor {bad[0]!r} of the {what} holds {bad[1]} NaN or inf "
                                f"value(s) at step {state.get('step')}; nothing was written, {folder} keeps its last "
                                "good weights and checkpoint. Resume with a lower train.lr or a train.grad_clip, or "
                                "pass --new-run.")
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
    """Restore weights, optimiser(s), weight average and RNG from `ckpt`; return the trainer state
    (checked by `read_state`). Anything in the checkpoint that does not fit is a CheckpointError."""
    state = read_state(ckpt)
    load_weights(model, ckpt / WEIGHTS)
    if average is not None:
        if not (ckpt / AVERAGE).is_file():
            raise CheckpointError(f"{ckpt}: train.ema_decay is on but the checkpoint has no weight average "
                                  f"({AVERAGE}); it was written without it. Resume with the folder's own "
                                  "config, or pass --new-run.")
        load_weights(average.module, ckpt / AVERAGE)
        average.updates = int(state.get("ema_updates") or 0)
    where = ckpt / "optimizer.safetensors"
    tensors = load_tensors(where)
    if opt is not None:
        optimizer_from_tensors(opt, tensors, state.get("optimizer", {}), str(where))
    if aux_opt is not None:
        if "aux_optimizer" not in state:
            raise CheckpointError(f"{ckpt}: the model has an auxiliary optimiser but the checkpoint stores "
                                  "none; it was written by another model. Retrain without --resume.")
        aux_t = {k[len(AUX_PREFIX):]: v for k, v in tensors.items() if k.startswith(AUX_PREFIX)}
        optimizer_from_tensors(aux_opt, aux_t, state["aux_optimizer"], str(where), AUX_PREFIX)
    _set_rng(tensors, "rng.torch", torch.set_rng_state, where)
    if torch.cuda.is_available():  # a CUDA run resumed on CUDA continues its noise
        _set_rng(tensors, "rng.cuda", torch.cuda.set_rng_state, where)
    return state


def _set_rng(tensors: Mapping[str, torch.Tensor], key: str, setter: Callable[[torch.Tensor], None],
             where: Path) -> None:
    """Restore a random generator from `tensors[key]` (a uint8 vector), when there."""
    rng = tensors.get(key)
    if rng is None:
        return
    try:
        if rng.dtype != torch.uint8 or rng.dim() != 1:
            raise TypeError(f"it is {_described(rng)}, not a uint8 vector")
        setter(rng)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{where}: tensor {key!r} is not a random generator's state ({exc}); {_EDITED} "
                              "Restore the checkpoint, or pass --new-run to train again from scratch.") from None


def first_non_finite(tensors: Mapping[str, torch.Tensor]) -> tuple[str, int, int] | None:
    """(name, how many values are NaN or inf, how many values) of the first such float tensor, else None."""
    for name, tensor in tensors.items():
        if tensor.is_floating_point() or tensor.is_complex():
            bad = int((~torch.isfinite(tensor)).sum())
            if bad:
                return name, bad, tensor.numel()
    return None


def check_tensors(model: torch.nn.Module, tensors: Mapping[str, torch.Tensor], path: Path) -> None:
    """Refuse `tensors` whose names, shapes or dtypes differ from `model.state_dict()`, naming the first."""
    expected = model.state_dict()
    fix = "the file was written for another model or edited. Retrain, or restore the folder's files."
    for name in expected:
        if name not in tensors:
            raise CheckpointError(f"{path}: tensor {name!r} of the model in config.json is missing; {fix}")
    for name in tensors:
        if name not in expected:
            raise CheckpointError(f"{path}: tensor {name!r} is not part of the model in config.json; {fix}")
    for name, want in expected.items():
        got = tensors[name]
        if got.shape != want.shape or got.dtype != want.dtype:
            raise CheckpointError(f"{path}: tensor {name!r} is {_described(got)}, the model in config.json has "
                                  f"{_described(want)}; {fix}")


def load_weights(model: torch.nn.Module, path: Path) -> None:
    """Load safetensors weights into `model`, with a clear error on any mismatch (names, shapes, dtypes)."""
    tensors = load_tensors(Path(path))
    check_tensors(model, tensors, Path(path))
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(f"{path}: weights do not match the model in config.json "
                              f"({first}).") from None

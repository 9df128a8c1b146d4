"""Run configs: the four sections of a training run, validated, from YAML/JSON and overrides.

    data:  {source: lasa:Angle, n_steps: 200, val_fraction: 0.25, split_seed: 0, ...}
    model: {family: beta_vae, latent_dim: 3, beta: 0.01, ...}
    train: {epochs: 100, batch_size: 64, lr: 1.0e-4, anneal: {beta: 1000}, ...}
    out:   runs/my-model
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from demospace.config import from_mapping, parse_override, read_yaml, require, set_dotted, to_dict
from demospace.errors import ConfigError
from demospace.models import model_class
from demospace.training.recipes import recipe_keys, train_keys_set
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


#: the range of train.seed and data.split_seed (what numpy's and torch's generators accept)
SEED_MAX = 2**63 - 1
SECTIONS = ("data", "model", "train", "out")


def _section(raw: Mapping[str, Any], name: str, where: str) -> Mapping[str, Any]:
    """Section `name` of a run config: a mapping, or empty when absent or null."""
    value = raw.get(name)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: section {name!r} must be a mapping of keys to values, got {value!r}; "
                          f"e.g. {name}: {{{_EXAMPLES[name]}}}.")
    return value


_EXAMPLES = {"data": "source: lasa:Angle", "model": "family: beta_vae, latent_dim: 3", "train": "steps: 1000"}


def check_seed(value: int, key: str) -> None:
    """Refuse a seed outside 0..2**63-1 (numpy and torch overflow or refuse it later)."""
    if not 0 <= value <= SEED_MAX:
        raise ConfigError(f"{key}: {value} is out of range; use a seed between 0 and 2**63-1 ({SEED_MAX}).")


def parse_run_config(raw: Mapping[str, Any], where: str = "config", overrides: Sequence[str] = ()) -> RunConfig:
    """Validate a whole run config with `key.path=value` overrides applied; errors name the key, e.g.
    `model.beta`. A `train.recipe` replaces the schedule keys it lists in `raw`; the overrides come
    after it, so ``--set train.recipe=fast --steps 8000`` trains 8,000 steps (`demospace.training.recipes`)."""
    raw = _with_recipe(raw, overrides)
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping with sections data, model, train, out at the top level, "
                          f"got {type(raw).__name__} {raw!r:.60}.")
    unknown = sorted(str(k) for k in raw if k not in SECTIONS)
    if unknown:
        raise ConfigError(f"{where}: unknown section(s) {unknown}; sections are data, model, train, out.")
    model = dict(_section(raw, "model", where))
    family = model.pop("family", None)
    if family is None:
        raise ConfigError(f"{where}: model.family is required (e.g. beta_vae, pca).")
    if not isinstance(family, str):
        raise ConfigError(f"{where}: model.family must be a family name such as beta_vae, got {family!r}.")
    cls = model_class(family)
    params = to_dict(from_mapping(cls.config_class, model, "model"))  # validates now
    params = {k: v for k, v in params.items() if k in model}
    sections = {name: _section(raw, name, where) for name in ("data", "train")}
    for name, key in (("data", "split_seed"), ("train", "seed")):  # before the generic 64-bit check
        value = sections[name].get(key)
        if isinstance(value, int) and not isinstance(value, bool):
            check_seed(value, f"{name}.{key}")
    data = from_mapping(DataConfig, sections["data"], "data")
    scales = sections["train"].get("lr_scale")
    if isinstance(scales, Mapping):  # `--set train.lr_scale.decoder.T=5` nests the module path: join it again
        sections["train"] = {**sections["train"], "lr_scale": _dotted_leaves(scales)}
    train = from_mapping(TrainConfig, sections["train"], "train")
    if "timing_noise" not in sections["train"]:  # the family's own default, not the trainer's 0
        train = replace(train, timing_noise=cls.default_timing_noise)
    check_seed(data.split_seed, "data.split_seed")
    check_seed(train.seed, "train.seed")
    out = raw.get("out", "runs/model")
    if not isinstance(out, str | Path) or not str(out):
        raise ConfigError(f"{where}: out must be a folder path such as runs/my-model, got {out!r}.")
    return RunConfig(data=data, model={"family": family, **params}, train=train, out=str(out))


def load_run_config(path: str | Path | None, overrides: Sequence[str] = ()) -> RunConfig:
    """Read YAML/JSON and apply `key.path=value` overrides (values parsed as YAML)."""
    raw = {} if path is None else read_yaml(path)
    where = str(path or "config")
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        parse_run_config(raw, where)  # refuses it, naming the file
    return parse_run_config(raw, where, overrides)


def _dotted_leaves(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested mapping's leaves keyed by their dotted paths: {"decoder": {"T": 5}} -> {"decoder.T": 5}."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        out.update(_dotted_leaves(value, path + ".") if isinstance(value, Mapping) and value else {path: value})
    return out


def _with_recipe(raw: Any, overrides: Sequence[str]) -> Any:
    """`raw` with `overrides` applied, then the chosen recipe's keys written over its train section,
    except the keys the overrides set themselves. The recipe is the one the overrides choose, else the
    file's; an invalid one is left for `parse_run_config` to refuse by name."""
    if not isinstance(raw, Mapping):
        return raw
    merged = apply_overrides(raw, overrides)
    train = merged.get("train")
    if not isinstance(train, Mapping):
        return merged  # parse_run_config refuses a section that is not a mapping
    model = merged.get("model")
    preset = recipe_keys(train.get("recipe"), model.get("family") if isinstance(model, Mapping) else None)
    if not preset:
        return merged
    explicit = set().union(*(train_keys_set(*parse_override(item)) for item in overrides))
    preset = {k: v for k, v in preset.items() if k not in explicit}
    if "epochs" in explicit and "steps" not in explicit:
        preset["steps"] = None  # --epochs N asks for N epochs; the recipe's step budget would beat it
    merged["train"] = {**train, **preset}
    return merged


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of `raw` with `key.path=value` overrides applied (values parsed as YAML)."""
    out = copy.deepcopy(dict(raw))
    for item in overrides:
        set_dotted(out, *parse_override(item))
    return out

"""SWEEP.yaml: a base run config, a grid and/or random search over dotted config keys, and seeds.

    base: configs/fork_betavae.yaml      # a run config file, or the mapping itself
    set: {train.steps: 2000}             # optional overrides of the base (dotted keys)
    grid: {model.beta: [0.001, 0.01, 0.1], model.latent_dim: [2, 3]}
    random: {samples: 8, seed: 0, params: {train.lr: {loguniform: [1.0e-4, 1.0e-2]}}}
    seeds: 5                             # or a list [0, 1, 2]; written to train.seed
    out: runs/sweeps/beta                # the sweep folder
    backend: local                       # local | ray
    workers: 2                           # trials at once (local); 0 = in this process

Every grid point is combined with every random sample and every seed. A whole section may
be swept too, e.g. `grid: {model: [{family: beta_vae, beta: 0.01}, {family: pca}]}`: each
mapping replaces the base's section (to compare model families). Relative paths
(`base`, `data.source`, `out`) are relative to the current directory, as for `demospace train`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from demospace.config import from_mapping, parse_override, read_yaml, require, set_dotted
from demospace.errors import ConfigError
from demospace.sweep.spaces import check_distribution, grid_points, random_points
from demospace.training.recipes import recipe_keys, train_keys_set

SECTIONS = ("data", "model", "train")
#: keys that do not change what a trial computes (ignored when checking a re-run against a trial)
COSMETIC = ("out", "train.progress", "train.tensorboard")


@dataclass
class RandomSearch:
    """`samples` seeded draws of each parameter (uniform, loguniform, randint, choice)."""

    samples: int = 1
    seed: int = 0
    params: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        require(self.samples >= 1, "samples", f"must be >= 1, got {self.samples}.")
        require(bool(self.params), "params", "is empty; give at least one key, e.g. "
                "{train.lr: {loguniform: [1.0e-4, 1.0e-2]}}.")
        for key, spec in self.params.items():
            check_distribution(key, spec, f"params.{key}")


@dataclass
class Resources:
    """What one trial reserves: on a Ray cluster, `cpus` and `gpus` (fractional GPUs share one:
    0.25 runs four trials per GPU); on the local backend, `gpus` > 0 runs 1 / gpus workers per
    visible GPU, each seeing one GPU (CUDA_VISIBLE_DEVICES), and `workers` counts CPU workers.

    Torch in a trial uses `train.threads` threads (default 1): raise it with `cpus`."""

    cpus: float = 1.0
    gpus: float = 0.0

    def check(self) -> None:
        require(self.cpus > 0, "cpus", f"must be > 0, got {self.cpus}.")
        require(self.gpus >= 0, "gpus", f"must be >= 0, got {self.gpus}.")


@dataclass
class SweepFile:
    """The keys of a SWEEP.yaml file, validated like run configs."""

    base: Any = None
    set: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    #: a RandomSearch mapping (samples, seed, params); parsed in load_sweep for precise errors
    random: dict[str, Any] | None = None
    seeds: int | list[int] = 1
    seed_keys: str | list[str] = "train.seed"
    name: str | None = None
    out: str | None = None
    backend: Literal["local", "ray"] = "local"
    workers: int | None = None
    address: str | None = None
    resources: Resources = field(default_factory=Resources)

    def check(self) -> None:
        require(self.base is not None, "base", "is required: a run config file (e.g. "
                "configs/fork_betavae.yaml) or a mapping with data, model and train.")
        require(self.workers is None or self.workers >= 0, "workers", "must be >= 0 (0 = in this process).")
        if isinstance(self.seeds, int):
            require(self.seeds >= 1, "seeds", f"must be >= 1 (a count) or a list of seeds, got {self.seeds}.")
        else:
            require(len(self.seeds) >= 1, "seeds", "is an empty list; give at least one seed.")
            require(len(set(self.seeds)) == len(self.seeds), "seeds", f"has repeated values {self.seeds}.")


@dataclass
class Trial:
    """One training of a sweep: swept values, seed, the full run config and its folder name."""

    id: str
    params: dict[str, Any]
    seed: int
    config: dict[str, Any]


@dataclass
class SweepSpec:
    """A validated sweep: where it lives, what it runs and how."""

    name: str
    source: str
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    random: RandomSearch | None
    seeds: list[int]
    seed_keys: list[str]
    out: Path
    #: the `set` keys and command-line overrides already applied to `base`
    set_keys: dict[str, Any] = field(default_factory=dict)
    backend: str = "local"
    workers: int | None = None
    address: str | None = None
    resources: Resources = field(default_factory=Resources)

    @property
    def keys(self) -> list[str]:
        """The swept keys (grid first, then random), without the seed."""
        return [*self.grid, *(self.random.params if self.random else {})]

    def points(self) -> list[dict[str, Any]]:
        """Every combination of swept values (grid x random samples)."""
        grid = grid_points(self.grid) if self.grid else [{}]
        rand = (random_points(self.random.params, self.random.samples, self.random.seed)
                if self.random else [{}])
        return [{**g, **r} for g in grid for r in rand]

    def trials(self) -> list[Trial]:
        """All trials, seeds varying fastest; ids depend only on the trial's own values."""
        out, seen = [], {}
        for params in self.points():
            for seed in self.seeds:
                cfg = copy.deepcopy(self.base)
                for key, value in sorted(params.items(), key=lambda kv: kv[0] not in SECTIONS):
                    set_dotted(cfg, key, copy.deepcopy(value))  # whole sections first, then keys in them
                for key in self.seed_keys:
                    set_dotted(cfg, key, seed)
                _absolute_source(cfg)
                tid = trial_id(params, seed)
                try:
                    _refuse_keys_the_recipe_replaces(cfg, self.set_keys, params)
                except ConfigError as exc:
                    raise ConfigError(f"{self.source}: trial {tid}: {exc}") from None
                if tid in seen:
                    raise ConfigError(f"{self.source}: two trials have the same values {params} and seed "
                                      f"{seed}; remove the repeated value from grid/random.")
                seen[tid] = True
                cfg["out"] = str(self.out / "trials" / tid)
                out.append(Trial(tid, dict(params), seed, cfg))
        return out


def get_dotted(d: Mapping[str, Any], dotted: str, default: Any = None) -> Any:
    """The value at `a.b.c` in nested mapping `d`, or `default`."""
    for k in dotted.split("."):
        if not isinstance(d, Mapping) or k not in d:
            return default
        d = d[k]
    return d


def _check_key(key: str, where: str, values: Any = None) -> None:
    parts = key.split(".")
    if key in SECTIONS and values is not None:  # a whole section: each value replaces the base's
        if isinstance(values, Mapping):  # random.params: {choice: [..]}
            values = values.get("choice") if len(values) == 1 else None
        if not isinstance(values, list) or not all(isinstance(v, Mapping) for v in values):
            raise ConfigError(f"{where}.{key}: a whole section is swept with a list of mappings, e.g. "
                              f"{key}: [{{family: beta_vae, beta: 0.01}}, {{family: pca}}]; each replaces "
                              f"the base's {key} section.")
        return
    if len(parts) < 2 or parts[0] not in SECTIONS or not all(parts):
        hint = " (the sweep sets `out` itself)" if parts[0] == "out" else ""
        raise ConfigError(f"{where}.{key}: swept keys are dotted paths into a run config section "
                          f"{'/'.join(SECTIONS)}, e.g. model.beta or train.lr{hint}.")


def _absolute_source(cfg: dict[str, Any]) -> None:
    """Make a relative data.source absolute, so trials run from any directory (pool and Ray workers)."""
    source = get_dotted(cfg, "data.source")
    if isinstance(source, str) and source and Path(source).exists():
        cfg["data"]["source"] = str(Path(source).resolve())


_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]+")


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value).lower()
    if isinstance(value, int | float | str):
        return str(value)
    if isinstance(value, Mapping):
        return "+".join(f"{k}-{_fmt(v)}" for k, v in value.items())
    return json.dumps(value, separators=(",", ":"))


def trial_id(params: Mapping[str, Any], seed: int) -> str:
    """A readable, filesystem-safe folder name, e.g. `beta=0.01_latent_dim=2_seed=0`.

    Keys are shortened to their last part; a short hash of the exact values is appended
    when shortening or cleaning the name could make two trials collide."""
    last = [k.rsplit(".", 1)[-1] for k in params]
    lossy = len(set(last)) != len(last)
    names = list(params) if lossy else last
    parts = []
    for name, value in zip(names, params.values(), strict=True):
        text = f"{name}={_fmt(value)}"
        clean = _UNSAFE.sub("-", text)
        lossy = lossy or clean != text or isinstance(value, Mapping | list)
        parts.append(clean)
    parts.append(f"seed={seed}")
    tid = "_".join(parts)
    if lossy or len(tid) > 100:
        digest = hashlib.sha1(json.dumps([list(params.items()), seed], sort_keys=True,
                                         default=str).encode()).hexdigest()[:8]
        tid = f"{tid[:90]}_{digest}"
    return tid


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`key.path=value` strings (values parsed as YAML) as a mapping."""
    out = {}
    for item in items:
        key, value = parse_override(item, "train.steps=200")
        out[key] = value
    return out


def load_sweep(source: str | Path | Mapping[str, Any], out: str | Path | None = None,
               overrides: Sequence[str] = (), **options: Any) -> SweepSpec:
    """Read and validate a sweep (a SWEEP.yaml path or its mapping).

    `out` replaces the file's sweep folder, `overrides` (`key=value`) are applied to the base
    config after the file's `set`, and `options` replace top-level keys (backend, workers, seeds ...)."""
    where = str(source) if not isinstance(source, Mapping) else "sweep"
    raw = read_yaml(Path(source), "sweep file") if not isinstance(source, Mapping) else source
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping with base, grid and/or random, seeds, out.")
    raw = {**raw, **{k: v for k, v in options.items() if v is not None}}
    try:
        sf = from_mapping(SweepFile, raw, "")
        search = None if sf.random is None else from_mapping(RandomSearch, sf.random, "random")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    try:
        if isinstance(sf.base, str):
            base = read_yaml(Path(sf.base), "base config (key `base`)") or {}
        elif isinstance(sf.base, Mapping):
            base = copy.deepcopy(dict(sf.base))
        else:
            raise ConfigError(f"base must be a run config path or mapping, got {sf.base!r}.")
        if not isinstance(base, dict) or not set(base) <= {*SECTIONS, "out"}:
            raise ConfigError(f"base {sf.base if isinstance(sf.base, str) else ''} must be a run "
                              f"config with sections {', '.join(SECTIONS)}.")
        base.pop("out", None)
        set_keys = {**sf.set, **parse_overrides(overrides)}
        for key, value in set_keys.items():
            _check_key(key, "set")
            set_dotted(base, key, value)
        seed_keys = [sf.seed_keys] if isinstance(sf.seed_keys, str) else list(sf.seed_keys)
        for key in seed_keys:
            _check_key(key, "seed_keys")
        for key, values in sf.grid.items():
            _check_key(key, "grid", values)
            if not values:
                raise ConfigError(f"grid.{key}: the list of values is empty; give at least one value.")
        rand = search.params if search else {}
        for key, dist in rand.items():
            _check_key(key, "random.params", dist)
            if key in sf.grid:
                raise ConfigError(f"{key} is in both grid and random.params; keep it in one.")
        for key in seed_keys:
            if key in sf.grid or key in rand:
                raise ConfigError(f"{key} is set by `seeds`; do not sweep it in grid/random "
                                  "(use seeds: [..] instead).")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    name = sf.name or (Path(source).stem if not isinstance(source, Mapping) else "sweep")
    folder = Path(out or sf.out or Path("runs") / "sweeps" / name).resolve()
    seeds = list(range(sf.seeds)) if isinstance(sf.seeds, int) else list(sf.seeds)
    return SweepSpec(name=name, source=where, base=base, grid=dict(sf.grid), random=search,
                     seeds=seeds, seed_keys=seed_keys, out=folder, set_keys=set_keys, backend=sf.backend,
                     workers=sf.workers, address=sf.address, resources=sf.resources)


def _refuse_keys_the_recipe_replaces(cfg: Mapping[str, Any], set_keys: Mapping[str, Any],
                                     params: Mapping[str, Any]) -> None:
    """A trial's config is parsed as one mapping, where `train.recipe` replaces the schedule keys it
    lists; a `set` or swept key among them would be dropped without a word, so refuse it."""
    recipe = get_dotted(cfg, "train.recipe")
    replaced = recipe_keys(recipe, get_dotted(cfg, "model.family"))
    for how, keys in (("set", set_keys), ("swept", params)):
        for key, value in sorted(keys.items()):
            clashes = sorted(train_keys_set(key, value) & set(replaced))
            if clashes:
                raise ConfigError(
                    f"train.{clashes[0]} is {how}, but train.recipe {recipe!r} replaces it (with "
                    f"{replaced[clashes[0]]!r}); to {'sweep' if how == 'swept' else 'set'} it, use train.recipe: "
                    f"dissertation and give the recipe's other keys yourself: {replaced}.")


def changed_keys(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two run configs (cosmetic keys ignored)."""
    out = []
    for key in sorted(set(old) | set(new)):
        path = f"{prefix}{key}"
        if path in COSMETIC:
            continue
        a, b = old.get(key), new.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += changed_keys(a, b, f"{path}.")
        elif a != b:
            out.append(path)
    return out

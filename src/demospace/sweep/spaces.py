"""Search spaces: the grid (every combination) and seeded random samples over dotted config keys."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from demospace.errors import ConfigError

#: distributions a random-search parameter may be drawn from, with their arguments
DISTRIBUTIONS = {
    "uniform": "[low, high]",
    "loguniform": "[low, high] (both > 0)",
    "randint": "[low, high] (integers, both included)",
    "choice": "[value, value, ...]",
}


def grid_points(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, keys in file order (the last key varies fastest)."""
    for key, values in grid.items():
        if len(values) == 0:
            raise ConfigError(f"grid.{key}: the list of values is empty; give at least one value.")
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]


def check_distribution(key: str, spec: Any, where: str | None = None) -> None:
    """Raise ConfigError unless `spec` is a valid distribution for random.params.<key>."""
    where = where or f"random.params.{key}"
    if isinstance(spec, list):
        spec = {"choice": spec}
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise ConfigError(f"{where}: write one distribution, e.g. {{loguniform: [1.0e-4, 1.0e-2]}}; "
                          f"known: {', '.join(f'{k}: {v}' for k, v in DISTRIBUTIONS.items())}.")
    (name, args), = spec.items()
    if name not in DISTRIBUTIONS:
        raise ConfigError(f"{where}: unknown distribution {name!r}; use one of {', '.join(DISTRIBUTIONS)}.")
    if not isinstance(args, list) or not args:
        raise ConfigError(f"{where}.{name}: expected a list {DISTRIBUTIONS[name]}, got {args!r}.")
    if name == "choice":
        return
    if len(args) != 2 or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in args):
        raise ConfigError(f"{where}.{name}: expected two numbers {DISTRIBUTIONS[name]}, got {args!r}.")
    low, high = args
    if not (math.isfinite(low) and math.isfinite(high)) or low > high:
        raise ConfigError(f"{where}.{name}: need finite low <= high, got {args!r}.")
    if name == "loguniform" and low <= 0:
        raise ConfigError(f"{where}.loguniform: both bounds must be > 0, got {args!r}.")
    if name == "randint" and not all(float(a).is_integer() for a in args):
        raise ConfigError(f"{where}.randint: bounds must be integers, got {args!r}.")


def _round(x: float, digits: int = 6) -> float:
    """`x` to `digits` significant digits, so sampled values print (and name trials) short."""
    return float(f"{x:.{digits}g}")


def _draw(spec: Any, rng: np.random.Generator) -> Any:
    if isinstance(spec, list):
        spec = {"choice": spec}
    (name, args), = spec.items()
    if name == "choice":
        return args[int(rng.integers(len(args)))]
    low, high = args
    if name == "uniform":
        return _round(float(rng.uniform(low, high)))
    if name == "loguniform":
        return _round(float(math.exp(rng.uniform(math.log(low), math.log(high)))))
    return int(rng.integers(int(low), int(high) + 1))  # randint, both ends included


def random_points(params: Mapping[str, Any], samples: int, seed: int) -> list[dict[str, Any]]:
    """`samples` draws of every parameter from its distribution; the same seed gives the same draws."""
    for key, spec in params.items():
        check_distribution(key, spec)
    rng = np.random.default_rng(seed)
    return [{key: _draw(spec, rng) for key, spec in params.items()} for _ in range(samples)]

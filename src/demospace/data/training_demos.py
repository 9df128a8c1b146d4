"""The demonstrations a model folder was trained on, reloaded from the data its config names.

`demospace train` records the data section of the run (source, format, loader
options, n_steps, val_fraction, split_seed) in the folder's config.json; loading
that source again and splitting it the same way gives back the training split.

When the data cannot be loaded (most often: the file moved), the readers here say so in
one line naming the path, through a `warn` callback (default `warn_user`: a
`DataSourceWarning`), and the caller carries on without the demonstrations.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from demospace.data.loaders import load
from demospace.data.trajectories import Trajectories
from demospace.errors import DemospaceError

#: a data source naming a loader scheme (lasa:Angle, images:three_dots), not a path
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9_+.-]+:")

#: where a one-line warning about the training data goes
Warn = Callable[[str], None]


class DataSourceWarning(UserWarning):
    """The training data named by a model folder cannot be loaded (e.g. the file moved)."""


def warn_user(message: str) -> None:
    """The default `Warn`: a `DataSourceWarning`."""
    warnings.warn(message, DataSourceWarning, stacklevel=3)


def is_path_source(source: Any) -> bool:
    """Whether a data.source names a file or folder (not ``lasa:<Shape>``, ``images:<set>`` ...)."""
    return isinstance(source, str) and bool(source) and not _SCHEME.match(source)


def source_problem(section: Mapping[str, Any], exc: BaseException | None = None) -> str:
    """One line saying why the data of a config's ``data`` section cannot be used, naming it."""
    source = section.get("source")
    if not source:
        return "the model's config.json names no training data (data.source)"
    if is_path_source(source) and not Path(str(source)).exists():
        return (f"the training data {Path(str(source)).absolute()} (data.source in the model's config.json) "
                "does not exist")
    why = f": {str(exc).splitlines()[0][:200]}" if exc is not None and str(exc) else ""
    return f"the training data {source} (data.source in the model's config.json) cannot be loaded{why}"


class TrainedOn(Protocol):
    """What `load_training_demos` reads of a trained model (e.g. a `TrainedModel`)."""

    @property
    def config(self) -> Mapping[str, Any]: ...  # config.json, with its "data" section

    @property
    def n_steps(self) -> int: ...

    @property
    def channels(self) -> Sequence[str]: ...


def training_split(data: Trajectories, val_fraction: float, seed: int) -> tuple[Trajectories, Trajectories | None]:
    """(train, validation) as `demospace train` splits `data`: everything trains when
    `val_fraction` is 0, else the seeded `Trajectories.split`."""
    if val_fraction == 0:
        return data, None
    return data.split(val_fraction, seed)


def load_training_splits(section: Mapping[str, Any]) -> tuple[Trajectories, Trajectories | None]:
    """(training, validation or None) split described by a config's ``data`` section; keys it
    lacks take the loaders' and `Trajectories.split`'s defaults. Raises what the loader raises."""
    source = section.get("source")
    if not source:
        raise DemospaceError("the data section names no source.")
    load_kw = {k: section[k] for k in ("format", "n_steps") if k in section}
    data = load(str(source), **load_kw, **dict(section.get("options") or {}))
    val_fraction, seed = section.get("val_fraction", 0.25), section.get("split_seed", 0)  # split()'s defaults
    return training_split(data, float(val_fraction), int(seed))


def load_training_split(section: Mapping[str, Any]) -> Trajectories:
    """The training split of `load_training_splits`."""
    return load_training_splits(section)[0]


def load_training_demos(model: TrainedOn, warn: Warn | None = None) -> tuple[np.ndarray, list[str]] | None:
    """(values (N, T, D) physical, labels) of the model's training split, or None when the
    data named in its config cannot be loaded or no longer matches the model's grid and channels;
    then `warn` (when given) gets one line saying why, naming the data source."""
    section = dict(model.config.get("data") or {})
    try:
        train = load_training_split(section)
    except (DemospaceError, OSError, ValueError, KeyError, TypeError) as exc:
        if warn is not None:
            warn(source_problem(section, exc))
        return None
    if train.n_steps != model.n_steps or list(train.channels) != list(model.channels):
        if warn is not None:
            warn(f"the training data {section.get('source')} (data.source in the model's config.json) no longer "
                 f"matches the model: {train.n_steps} steps, channels {list(train.channels)}; the model has "
                 f"{model.n_steps} steps, channels {list(model.channels)}")
        return None
    labels = list(train.labels) if train.labels else [f"demo {i}" for i in range(train.n)]
    return np.asarray(train.values, dtype=np.float64), labels

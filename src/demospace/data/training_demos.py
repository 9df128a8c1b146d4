"""The demonstrations a model folder was trained on, reloaded from the data its config names.

`demospace train` records the data section of the run (source, format, loader
options, n_steps, val_fraction, split_seed) in the folder's config.json; loading
that source again and splitting it the same way gives back the training split.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from demospace.data.loaders import load
from demospace.data.trajectories import Trajectories
from demospace.errors import DemospaceError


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


def load_training_demos(model: TrainedOn) -> tuple[np.ndarray, list[str]] | None:
    """(values (N, T, D) physical, labels) of the model's training split, or None when the
    data named in its config cannot be loaded or no longer matches the model's grid and channels."""
    try:
        train = load_training_split(dict(model.config.get("data") or {}))
    except (DemospaceError, OSError, ValueError, KeyError, TypeError):
        return None
    if train.n_steps != model.n_steps or list(train.channels) != list(model.channels):
        return None
    labels = list(train.labels) if train.labels else [f"demo {i}" for i in range(train.n)]
    return np.asarray(train.values, dtype=np.float64), labels

"""The data-kind-specific part of a training run, behind one small interface.

`demospace.training.run.train_run` is one pipeline for every kind of data: source ->
(split, normaliser) -> model -> trainer -> model folder. What differs between
trajectories and images (how data is loaded and split, which model sizes it fills in,
which files and facts the folder gets, how a model is scored) is a `DataAdapter`,
chosen by the scheme of `data.source` from `ADAPTERS` (registered by import path, like
the model `REGISTRY`, so core code never imports a feature package).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from importlib import import_module
from pathlib import Path
from typing import Any, ClassVar

from demospace.models.base import LatentModel
from demospace.training.run_config import RunConfig
from demospace.training.trainer import Batches

#: `data.source` scheme (the text before the first ":") -> "module:Class"; any other source
#: (files, folders, lasa:<Shape> ...) is a trajectory source
ADAPTERS: dict[str, str] = {
    "images": "demospace.images.adapter:ImageData",
}
DEFAULT_ADAPTER = "demospace.training.trajectory_data:TrajectoryData"


class DataAdapter(ABC):
    """Loads one run's data and says what the pipeline needs to know about it."""

    #: the `LatentModel.data_kind` this data trains ("trajectory", "image")
    kind: ClassVar[str]
    #: the data in words, for errors ("image sets")
    what: ClassVar[str]

    def __init__(self, run: RunConfig) -> None:
        self.run = run

    @abstractmethod
    def load(self) -> tuple[Batches | Any, Batches | Any | None]:
        """Load, split (and normalise) the data: (training batches, held-out batches or None)."""

    @abstractmethod
    def model_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """The model config with the sizes the data fixes filled in (or checked)."""

    def data_facts(self) -> dict[str, Any]:
        """Facts about the loaded data for config.json's `data` block."""
        return {}

    def extra_config(self) -> dict[str, Any]:
        """Further top-level keys of config.json (e.g. the split)."""
        return {}

    def write_files(self, folder: Path) -> None:  # noqa: B027 (optional hook: most kinds write none)
        """Files of this data kind beside the weights (e.g. the normaliser)."""

    def fit(self, model: LatentModel) -> None:
        """Closed-form fit of a non-trainable model on the training data."""
        raise NotImplementedError(f"{self.kind} data has no closed-form models.")

    def validation(self) -> Callable[[LatentModel], dict[str, float]] | None:
        """The held-out score the trainer logs every `eval_every` steps (None: no held-out data)."""
        return None

    @abstractmethod
    def metrics(self, folder: Path, model: LatentModel, summary: dict[str, Any]) -> dict[str, Any]:
        """metrics.json of the finished run."""


def adapter_class(source: str) -> type[DataAdapter]:
    """The adapter for `data.source`, from its scheme."""
    scheme = source.split(":", 1)[0] if ":" in source else ""
    module, name = ADAPTERS.get(scheme, DEFAULT_ADAPTER).split(":")
    return getattr(import_module(module), name)

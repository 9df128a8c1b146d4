"""demospace: learn small, interpretable latent spaces of demonstrated trajectories.

Quick use::

    import demospace as ds
    data = ds.load("lasa:Angle")                      # Trajectories (N, 200, 2)
    folder = ds.train({"data": {"source": "lasa:Angle"},
                       "model": {"family": "beta_vae", "latent_dim": 2},
                       "train": {"epochs": 50}, "out": "runs/angle"})
    model = ds.load_model(folder)
    paths = model.decode([[0.0, 1.0]])                 # physical units
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "Trajectories": "demospace.data",
    "Normalizer": "demospace.data",
    "load": "demospace.data",
    "load_model": "demospace.trained",
    "TrainedModel": "demospace.trained",
    "train": "demospace.api",
    "evaluate": "demospace.api",
    "DemospaceError": "demospace.errors",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'demospace' has no attribute {name!r}")

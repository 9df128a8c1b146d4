"""Model families behind one `LatentModel` interface, looked up by name."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from demospace.config import from_mapping
from demospace.errors import ConfigError
from demospace.models.base import LatentModel, ModelConfig
from demospace.models.beta_vae import BetaVAE, BetaVAEConfig
from demospace.models.pca import PCAConfig, PCAModel

FAMILIES: dict[str, type[LatentModel]] = {m.family: m for m in (BetaVAE, PCAModel)}

__all__ = ["FAMILIES", "BetaVAE", "BetaVAEConfig", "LatentModel", "ModelConfig", "PCAConfig",
           "PCAModel", "build_model", "model_class"]


def model_class(family: str) -> type[LatentModel]:
    """The class registered under `family`."""
    try:
        return FAMILIES[family]
    except KeyError:
        raise ConfigError(f"model.family: unknown model family {family!r}; known families: "
                          f"{', '.join(sorted(FAMILIES))}.") from None


def build_model(family: str, params: Mapping[str, Any], prefix: str = "model") -> LatentModel:
    """Instantiate a model from its family name and (validated) config mapping."""
    cls = model_class(family)
    return cls(from_mapping(cls.config_class, params, prefix))

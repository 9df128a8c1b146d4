"""The CurvVAE penalty's options (section 2.3.1), shared by the configs of the pose CurvVAEs
and of TimewarpVAE (whose optional penalty is the one of sections 2.4.2 and 3.7)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, overload

import torch

from demospace.config import require
from demospace.models.base import ModelConfig
from demospace.regularizers import curvature_loss


@dataclass
class CurvatureOptions(ModelConfig):
    """gamma, the weight of the curvature term (0 = off), and where and how it is measured."""

    gamma: float = 0.0
    #: radius of the shell of h (absolute, or times the spread of the batch's embeddings)
    curv_radius: float = 0.01
    curv_relative: bool = False
    #: measure curvature at the noisy embeddings, or at draws from a Gaussian fitted to them
    curv_points: Literal["embeddings", "gaussian"] = "embeddings"
    curv_n_points: int = 512
    #: mean of the forward and backward lengths in the denominator (2.3.1's suggestion)
    curv_average_denominator: bool = False

    def check(self) -> None:
        super().check()
        require(self.gamma >= 0, "gamma", f"must be >= 0, got {self.gamma}.")
        require(self.curv_radius > 0, "curv_radius", f"must be > 0, got {self.curv_radius}.")
        require(self.curv_n_points >= 1, "curv_n_points", f"must be >= 1, got {self.curv_n_points}.")


@overload
def curvature_term(cfg: CurvatureOptions, decoder: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                   z: torch.Tensor, t: torch.Tensor) -> torch.Tensor: ...
@overload
def curvature_term(cfg: CurvatureOptions, decoder: Callable[[torch.Tensor, None], torch.Tensor],
                   z: torch.Tensor, t: None = None) -> torch.Tensor: ...
def curvature_term(cfg: CurvatureOptions, decoder: Callable[[torch.Tensor, Any], torch.Tensor],
                   z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
    """`curvature_loss` with the settings of `cfg`. `decoder(zz, tt)` gets times tt (N,) when
    `t` is given, and None when it is not (see `curvature_loss`)."""
    return curvature_loss(decoder, z, t, radius=cfg.curv_radius, relative=cfg.curv_relative,
                          points=cfg.curv_points, n_points=cfg.curv_n_points,
                          average_denominator=cfg.curv_average_denominator)

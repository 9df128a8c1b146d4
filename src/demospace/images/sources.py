"""`data.source: images:<name>` for run configs: the image sets a model can be trained on.

    images:three_dots  options {n_images: 500000, seed: 0}     the A.13 training cache
    images:patches     options {n_patches: 100000, seed: 0, images: [camera, ...], whiten: true}
    images:mpi3d       options {path: mpi3d_real.npz, n_images: 100000, seed: 0}   MPI3D-Multi tilings

Each returns an `ImageSet`: the training images and, for sets with ground-truth factors,
the generator the local metrics need (factors -> images).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demospace.config import from_mapping, require
from demospace.errors import ConfigError
from demospace.images.data import ImageArray
from demospace.images.patches import CLIP as PATCH_CLIP

PREFIX = "images:"


@dataclass
class ThreeDotsOptions:
    n_images: int = 500_000
    seed: int = 0

    def check(self) -> None:
        require(self.n_images >= 1, "n_images", f"must be >= 1, got {self.n_images}.")


@dataclass
class PatchOptions:
    n_patches: int = 100_000
    seed: int = 0
    images: list[str] | None = None
    whiten: bool = True
    #: pooled-pixel quantile clipped at each end before scaling to [0, 1] (0: plain min-max)
    clip: float = PATCH_CLIP

    def check(self) -> None:
        require(self.n_patches >= 1, "n_patches", f"must be >= 1, got {self.n_patches}.")
        require(0.0 <= self.clip < 0.5, "clip", f"must be in [0, 0.5), got {self.clip}.")


@dataclass
class MPI3DOptions:
    path: str = ""
    n_images: int = 100_000
    seed: int = 0

    def check(self) -> None:
        require(bool(self.path), "path", "is required: the mpi3d_real.npz file.")
        require(self.n_images >= 1, "n_images", f"must be >= 1, got {self.n_images}.")


@dataclass
class ImageSet:
    """Training images plus, when the set has ground-truth factors, how to generate from them."""

    name: str
    images: ImageArray
    options: dict[str, Any]
    #: factors (N, n_factors) int -> float32 images (N, C, H, W); None without factors
    generate: Callable[[np.ndarray], np.ndarray] | None = None
    num_values: tuple[int, ...] | None = None
    factor_names: tuple[str, ...] | None = None
    info: dict[str, Any] = field(default_factory=dict)


def is_image_source(source: str) -> bool:
    return source.startswith(PREFIX)


def _three_dots(options: Mapping[str, Any]) -> ImageSet:
    from demospace.images import three_dots as td

    opt = from_mapping(ThreeDotsOptions, options, "data.options")
    _, white = td.training_cache(opt.n_images, opt.seed)
    return ImageSet("three_dots", ImageArray(white[:, None], divisor=100.0), vars(opt), td.render,
                    (td.N_POSITIONS,) * td.N_FACTORS, td.FACTOR_NAMES)


def _patches(options: Mapping[str, Any]) -> ImageSet:
    from demospace.images.patches import natural_patches

    opt = from_mapping(PatchOptions, options, "data.options")
    patches = natural_patches(opt.n_patches, opt.seed, opt.images, opt.whiten, opt.clip)
    return ImageSet("patches", ImageArray(patches), vars(opt))


def _mpi3d(options: Mapping[str, Any]) -> ImageSet:
    from demospace.images.mpi3d import MPI3DMulti

    opt = from_mapping(MPI3DOptions, options, "data.options")
    multi = MPI3DMulti.from_file(opt.path)
    images = multi.counts(multi.sample_factors(opt.n_images, opt.seed))
    return ImageSet("mpi3d", ImageArray(images, divisor=255.0), vars(opt), multi.render, multi.num_values,
                    tuple(f"tile{k}_dof{d}" for k in range(4) for d in (1, 2)))


SOURCES: dict[str, Callable[[Mapping[str, Any]], ImageSet]] = {
    "three_dots": _three_dots, "patches": _patches, "mpi3d": _mpi3d,
}


def load_image_set(source: str, options: Mapping[str, Any] | None = None) -> ImageSet:
    """The image set named by `source` ("images:three_dots", ...) built with `options`."""
    name = source[len(PREFIX):] if is_image_source(source) else source
    if name not in SOURCES:
        raise ConfigError(f"data.source: unknown image set {source!r}; use one of "
                          f"{', '.join(PREFIX + s for s in SOURCES)}.")
    return SOURCES[name](options or {})

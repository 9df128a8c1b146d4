"""Trajectory data: the container, normalisation, augmentation and loaders."""

from demospace.data.augment import random_warp, timing_noise
from demospace.data.channels import infer_roles
from demospace.data.normalizer import Normalizer
from demospace.data.trajectories import Trajectories, resample

__all__ = ["Normalizer", "Trajectories", "infer_roles", "load", "random_warp", "resample",
           "timing_noise"]


def load(source, format=None, n_steps=200, **options):  # noqa: A002 - mirrors loaders.load
    """Load demonstrations from a file, folder or `lasa:<Shape>` (see `demospace.data.loaders`)."""
    from demospace.data.loaders import load as _load

    return _load(source, format=format, n_steps=n_steps, **options)

"""Latents to decode: the ones asked for, then seeded random draws (`demospace sample`).

Random draws are uniform in a `LatentBox` when one is given (a library entry's validated
box, where every latent may be used), else from the prior N(0, I).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from demospace.errors import DemospaceError
from demospace.latent_box import LatentBox

#: the most random latents one call draws (each decodes into a whole trajectory)
MAX_RANDOM = 1_000_000


def sample_latents(dim: int, given: Sequence[Sequence[float]] = (), n_random: int = 0, seed: int = 0,
                   box: LatentBox | None = None) -> np.ndarray:
    """(N, dim) float64: the `given` latents, then `n_random` draws (uniform in `box`, else
    N(0, I), from ``np.random.default_rng(seed)``); the origin alone when both are empty."""
    if not 0 <= n_random <= MAX_RANDOM:
        raise DemospaceError(f"--random {n_random}: give a number of latents from 0 to {MAX_RANDOM:,}.")
    if n_random and seed < 0:
        raise DemospaceError(f"--seed {seed}: give a seed >= 0.")
    if box is not None and box.dim != dim:
        raise DemospaceError(f"the latent box has {box.dim} dimensions; the model has {dim}.")
    zs = np.asarray(given, dtype=float).reshape(-1, dim)
    if n_random:
        rng = np.random.default_rng(seed)
        draws = (rng.uniform(box.lo, box.hi, (n_random, dim)) if box is not None
                 else rng.standard_normal((n_random, dim)))
        zs = np.concatenate([zs, draws])
    return zs if len(zs) else np.zeros((1, dim))

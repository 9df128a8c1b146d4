"""`sample_latents`: the latents `demospace sample` decodes."""

from __future__ import annotations

import numpy as np
import pytest

from demospace.errors import DemospaceError
from demospace.latent_box import LatentBox, default_box
from demospace.sampling import sample_latents


def test_given_latents_come_first_then_prior_draws() -> None:
    zs = sample_latents(2, [[1.0, -1.0]], n_random=3, seed=7)
    assert zs.shape == (4, 2) and zs[0].tolist() == [1.0, -1.0]
    np.testing.assert_array_equal(zs[1:], np.random.default_rng(7).standard_normal((3, 2)))
    np.testing.assert_array_equal(sample_latents(2, n_random=3, seed=7), zs[1:])  # reproducible


def test_nothing_asked_decodes_the_origin() -> None:
    assert sample_latents(3).tolist() == [[0.0, 0.0, 0.0]]


def test_draws_are_uniform_in_the_box() -> None:
    box = LatentBox((0.0, -2.0, 5.0), (1.0, -1.0, 5.0))  # the last latent is fixed
    zs = sample_latents(3, n_random=500, seed=1, box=box)
    assert zs.shape == (500, 3) and box.contains(zs).all() and (zs[:, 2] == 5.0).all()
    np.testing.assert_array_equal(zs, np.random.default_rng(1).uniform(box.lo, box.hi, (500, 3)))
    assert zs[:, 0].min() < 0.05 and zs[:, 0].max() > 0.95  # the whole box, not just its centre
    prior_box, _ = default_box(None, 2, sigma=0.5)
    assert prior_box.contains(sample_latents(2, n_random=50, box=prior_box)).all()


def test_bad_requests_are_user_errors() -> None:
    with pytest.raises(DemospaceError, match="--random -1"):
        sample_latents(2, n_random=-1)
    with pytest.raises(DemospaceError, match="box has 3 dimensions; the model has 2"):
        sample_latents(2, n_random=1, box=LatentBox((0.0,) * 3, (1.0,) * 3))

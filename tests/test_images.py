"""Image data: the exact fast three-dots renderer, natural patches, MPI3D-Multi, image sources."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from demospace.errors import ConfigError, DataError
from demospace.images import three_dots as td
from demospace.images.data import ImageArray
from demospace.images.mpi3d import FIXED, MPI3DMulti, load_subset
from demospace.images.sources import load_image_set

factor_rows = st.lists(st.integers(0, 63), min_size=6, max_size=6)


@settings(max_examples=25, deadline=None)
@given(st.lists(factor_rows, min_size=1, max_size=3))
def test_fast_render_equals_direct_10x_render(rows: list[list[int]]) -> None:
    f = np.asarray(rows)
    fast, slow = td.render(f), td.render_reference(f)
    assert fast.dtype == np.float32 and fast.shape == (len(rows), 1, 64, 64)
    assert np.array_equal(fast, slow)


def test_render_edges_and_overlaps_exactly() -> None:
    f = np.array([[0, 0, 63, 63, 0, 63], [31, 31, 32, 31, 31, 32], [5, 60, 5, 60, 5, 60]])
    assert np.array_equal(td.render(f), td.render_reference(f))


def _black_centre(img: np.ndarray) -> tuple[float, float]:
    w = 1.0 - img[0].astype(np.float64)
    ys, xs = np.mgrid[0:64, 0:64]
    return float((w * xs).sum() / w.sum()), float((w * ys).sum() / w.sum())


@pytest.mark.parametrize("fx, fy", [(10, 20), (31, 40), (50, 13)])
def test_each_disc_sits_where_its_factors_say(fx: int, fy: int) -> None:
    for disc in range(3):
        f = np.full((1, 6), 0)
        f[0] = [fx, fy] * 3  # three discs on the same spot: one disc
        img = td.render(f)[0]
        cx, cy = _black_centre(img)
        # sub-pixel coordinate 640 f / 63 -> pixel coordinate (minus half a pixel: pixel centres at +4.5 sub-pixels)
        assert cx == pytest.approx(640 * fx / 63 / 10 - 0.45, abs=0.02)
        assert cy == pytest.approx(640 * fy / 63 / 10 - 0.45, abs=0.02)
        # a disc of radius 0.08 x width: its black area is pi r^2 = pi (5.12 px)^2
        assert (1.0 - img).sum() == pytest.approx(np.pi * 5.12 ** 2, rel=0.01)
        moved = f.copy()
        moved[0, 2 * disc] = (fx + 20) % 64
        assert not np.array_equal(td.render(moved), td.render(f))


def test_union_rule_and_background() -> None:
    alone = [td.black_counts(np.array([[x, y] * 3]))[0].astype(int) for x, y in ((10, 10), (50, 10), (30, 50))]
    apart = td.black_counts(np.array([[10, 10, 50, 10, 30, 50]]))[0].astype(int)
    assert np.array_equal(apart, sum(alone))  # disjoint discs: counts add
    overlap = td.black_counts(np.array([[30, 30, 33, 30, 30, 60]]))[0].astype(int)
    a, b = (td.black_counts(np.array([[x, y] * 3]))[0].astype(int) for x, y in ((30, 30), (33, 30)))
    c = td.black_counts(np.array([[30, 60] * 3]))[0].astype(int)
    assert (overlap >= np.maximum(np.maximum(a, b), c)).all() and (overlap <= a + b + c).all()
    assert (overlap < a + b + c).any()  # the overlap is counted once (union), not twice
    img = td.render(np.array([[10, 10, 50, 10, 30, 50]]))[0, 0]
    assert img[0, 63] == 1.0 and img.min() == 0.0  # white background, black disc interiors
    assert set(np.unique(np.round(img * 100, 3))) <= set(range(101))  # grey levels are k / 100


def test_factor_errors_and_cache_is_seeded() -> None:
    with pytest.raises(DataError, match="0..63"):
        td.render(np.array([[0, 0, 0, 0, 0, 64]]))
    with pytest.raises(DataError, match=r"\(N, 6\)"):
        td.render(np.zeros((2, 5), dtype=int))
    f1, w1 = td.training_cache(50, seed=3)
    f2, w2 = td.training_cache(50, seed=3)
    assert np.array_equal(f1, f2) and np.array_equal(w1, w2)
    arr = ImageArray(w1[:, None], divisor=100.0)
    assert torch.equal(arr[torch.arange(5)], torch.from_numpy(td.render(f1[:5])))


def test_image_source_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="data.options.n_imgs"):
        load_image_set("images:three_dots", {"n_imgs": 10})
    with pytest.raises(ConfigError, match="images:three_dots"):
        load_image_set("images:four_dots", {})
    s = load_image_set("images:three_dots", {"n_images": 20, "seed": 1})
    assert s.images.shape == (20, 1, 64, 64) and s.num_values == (64,) * 6


def test_natural_patches_from_bundled_photographs() -> None:
    pytest.importorskip("skimage")
    from demospace.images.patches import PHOTOGRAPHS, natural_patches

    p = natural_patches(200, seed=0, images=["camera", "grass"])
    assert p.shape == (200, 1, 16, 16) and p.dtype == np.float32
    assert 0.0 <= p.min() and p.max() <= 1.0 and p.std() > 0
    assert np.array_equal(p, natural_patches(200, seed=0, images=["camera", "grass"]))
    assert len(PHOTOGRAPHS) == 10
    with pytest.raises(ConfigError, match="unknown photograph"):
        natural_patches(10, images=["lena"])



def test_natural_patches_keep_their_contrast() -> None:
    """A plain min-max over all photographs (clip 0, the reference's rule) is set by a few extreme
    edges (moon) and leaves SD 0.025; clipping 0.1 % of the pooled pixels at each end keeps ~4x more."""
    pytest.importorskip("skimage")
    from demospace.images.patches import natural_patches, prepared_photographs

    plain, clipped = natural_patches(4000, seed=1, clip=0.0), natural_patches(4000, seed=1)
    assert plain.std() < 0.035 and clipped.std() > 0.07
    imgs = prepared_photographs(clip=0.001)
    pooled = np.concatenate([i.ravel() for i in imgs])
    assert pooled.min() == 0.0 and pooled.max() == 1.0
    assert 0.0015 < np.mean((pooled == 0.0) | (pooled == 1.0)) < 0.0025  # 0.1 % at each end
    with pytest.raises(ConfigError, match="clip"):
        natural_patches(10, clip=0.6)
    with pytest.raises(ConfigError, match="clip"):
        load_image_set("images:patches", {"n_patches": 10, "clip": -1})

def _mpi3d_file(tmp_path, sizes=(4, 2, 2, 1, 3, 5, 5), side=8):
    n = int(np.prod(sizes))
    imgs = np.zeros((n, side, side, 3), np.uint8)
    imgs[:, :, :, 0] = (np.arange(n) % 251)[:, None, None]  # red channel = image index mod 251
    imgs[:, 0::2, 0::2, 1] = 7  # the pixels every-other-pixel downsampling keeps
    path = tmp_path / "mpi3d_real.npz"
    np.savez(path, images=imgs)
    return path, sizes


def test_mpi3d_multi_subset_and_tiling(tmp_path) -> None:
    path, sizes = _mpi3d_file(tmp_path)
    sub = load_subset(path, sizes, FIXED)
    bases = np.prod(sizes) // np.cumprod(sizes)
    first = int(np.dot(list(FIXED) + [0, 0], bases))
    assert sub.shape == (5, 5, 8, 8, 3)
    assert sub[2, 3, 0, 0, 0] == (first + 2 * 5 + 3) % 251  # dof1, dof2 of the fixed object
    multi = MPI3DMulti(sub)
    f = np.array([[0, 0, 1, 1, 2, 2, 4, 4]])
    img = multi.counts(f)[0]  # (3, 8, 8): four 4x4 tiles
    assert img.shape == (3, 8, 8) and (img[1] == 7).all()  # only kept pixels
    tile = {k: int(sub[f[0, 2 * k], f[0, 2 * k + 1], 0, 0, 0]) for k in range(4)}
    assert img[0, 0, 0] == tile[0] and img[0, 4, 0] == tile[1] and img[0, 0, 4] == tile[2] and img[0, 4, 4] == tile[3]
    assert multi.render(f).dtype == np.float32 and multi.render(f).max() <= 1.0


def test_mpi3d_errors(tmp_path) -> None:
    path, sizes = _mpi3d_file(tmp_path)
    with pytest.raises(DataError, match="factor sizes"):
        load_subset(path)  # the real sizes do not match the tiny file
    with pytest.raises(DataError, match="not found"):
        load_subset(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, pictures=np.zeros((2, 8, 8, 3), np.uint8))
    with pytest.raises(DataError, match="no array 'images'"):
        load_subset(other, sizes)
    with pytest.raises(DataError, match=r"\(N, 8\)"):
        MPI3DMulti(load_subset(path, sizes)).counts(np.zeros((1, 4), int))

"""The three-dots images of dissertation 4.5.1 / A.13, rendered exactly and fast.

64 x 64 grey images, white background (1.0), three black discs (0.0) of radius 0.08 x the
width. Six integer factors (x0, y0, x1, y1, x2, y2), each 0..63; factor f puts a centre at
f / 63 of the width (x from the left, y from the top), so edge discs are clipped; discs may
overlap and their union is black. Like the reference, the image is rendered at 10x
resolution (640 x 640 sub-pixels, sub-pixel (i, j) at coordinates (i, j), the OpenCV
convention) and every 10 x 10 block is averaged, which gives grey edge pixels; a grey
level is therefore always a multiple of 1/100.

A sub-pixel is black when it lies in a disc, tested in exact integer arithmetic:
(i - 640 f/63)^2 + (j - 640 g/63)^2 <= 51.2^2  <=>  25 [(63 i - 640 f)^2 + (63 j - 640 g)^2] <= 16128^2.

Speed (the local metrics render hundreds of thousands of images): every pixel holds its
100 sub-pixels as a 100-bit mask (two uint64 words, sub-rows 0-4 and 5-9). A table
(computed once, 9 MB) holds the 12 x 12-pixel window of masks of a disc at each of the
64 x 64 positions; an image is the OR of three windows, and its grey level is
1 - popcount / 100: exactly the 10x render (tested against `render_reference`).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from demospace.errors import DataError
from demospace.progress import progress_bar

SIDE = 64
UPSCALE = 10
N_POSITIONS = 64
N_FACTORS = 6
RADIUS = 0.08
FACTOR_NAMES = ("x0", "y0", "x1", "y1", "x2", "y2")
#: sub-pixels per image side, and the integer form of the inside test (see the module doc)
_FINE = SIDE * UPSCALE
_DEN = N_POSITIONS - 1
_R_SCALED = round(RADIUS * _FINE * _DEN * 5)  # 51.2 * 63 * 5 = 16128: the radius in units of 1/315 sub-pixel
_R2 = _R_SCALED ** 2
_WINDOW = 12  # pixels a disc can touch along one axis (diameter 10.24 pixels)
_PAD = 6  # canvas margin so that clipped windows need no special case


def _inside(i: np.ndarray, j: np.ndarray, fx: np.ndarray | np.integer, fy: np.ndarray | np.integer) -> np.ndarray:
    """Exact test: is sub-pixel (i, j) inside the disc of factors (fx, fy)? (broadcasting ints)"""
    dx = _DEN * i.astype(np.int64) - _FINE * fx.astype(np.int64)
    dy = _DEN * j.astype(np.int64) - _FINE * fy.astype(np.int64)
    return 25 * (dx * dx + dy * dy) <= _R2


def window_start(f: np.ndarray | int) -> np.ndarray:
    """First pixel (may be negative) of the 12-pixel window of a disc at factor f."""
    f = np.asarray(f, dtype=np.int64)
    # floor((640 f / 63 - 51.2) / 10) in integers: floor((640 * 5 f - 16128) / (63 * 5 * 10))
    return np.floor_divide(_FINE * 5 * f - _R_SCALED, _DEN * 5 * UPSCALE)


@functools.cache
def _mask_table() -> np.ndarray:
    """(64, 64, 2, 12, 12) uint64: for x-factor f and y-factor g, the sub-pixel masks of the
    disc's window, indexed [word, row, column]."""
    f = np.arange(N_POSITIONS)
    start = window_start(f)  # (64,)
    sub = np.arange(_WINDOW * UPSCALE)  # sub-pixel offsets inside a window
    coords = start[:, None] * UPSCALE + sub[None, :]  # (64, 120) absolute sub-pixel coordinates
    dx = (_DEN * coords - _FINE * f[:, None]).astype(np.int64)  # (64 f, 120 i)
    dx2 = 25 * dx * dx
    weights = (np.uint64(1) << np.arange(50, dtype=np.uint64)).reshape(5, 10)  # bit of (sub-row, sub-col)
    table = np.zeros((N_POSITIONS, N_POSITIONS, 2, _WINDOW, _WINDOW), dtype=np.uint64)
    for g in range(N_POSITIONS):
        inside = (dx2[:, None, :] + dx2[g][None, :, None]) <= _R2  # (64 f, 120 j, 120 i)
        blocks = inside.reshape(N_POSITIONS, _WINDOW, UPSCALE, _WINDOW, UPSCALE)  # f, row, sr, col, sc
        blocks = blocks.transpose(0, 1, 3, 2, 4).astype(np.uint64)  # f, row, col, sr, sc
        table[:, g, 0] = (blocks[..., :5, :] * weights).sum(axis=(-2, -1), dtype=np.uint64)
        table[:, g, 1] = (blocks[..., 5:, :] * weights).sum(axis=(-2, -1), dtype=np.uint64)
    return table


def check_factors(factors: np.ndarray) -> np.ndarray:
    """`factors` as an (N, 6) int64 array, or a DataError saying what is wrong."""
    arr = np.asarray(factors)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != N_FACTORS:
        raise DataError(f"three-dots factors must be (N, 6) (x0, y0, x1, y1, x2, y2); got shape {arr.shape}.")
    if arr.size and (not np.issubdtype(arr.dtype, np.integer) and not np.all(np.mod(arr, 1) == 0)):
        raise DataError("three-dots factors must be integers 0..63.")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= N_POSITIONS):
        raise DataError(f"three-dots factors must be in 0..{N_POSITIONS - 1}; got {arr.min()}..{arr.max()}.")
    return arr


def black_counts(factors: np.ndarray, chunk: int = 256, progress: bool | None = None) -> np.ndarray:
    """Black sub-pixels per pixel (0..100), (N, 64, 64) uint8, for factors (N, 6)
    (`progress`: a tqdm bar; default on from 50,000 images)."""
    fac = check_factors(factors)
    table = _mask_table()
    out = np.empty((len(fac), SIDE, SIDE), dtype=np.uint8)
    size = SIDE + 2 * _PAD
    buffer = np.zeros((min(chunk, len(fac)), size, size, 2), dtype=np.uint64)  # reused: no page faults per chunk
    show = len(fac) >= 50_000 if progress is None else progress
    bar = progress_bar(len(fac), desc="three-dots images", unit="img", enabled=show, leave=False)
    for lo in range(0, len(fac), chunk):
        part = fac[lo:lo + chunk]
        n = len(part)
        bar.update(n)
        canvas = buffer[:n]
        canvas.fill(0)
        # windows[n, r, c] is the 12 x 12 block of the canvas starting at pixel (r, c): (n, 65, 65, 2, 12, 12)
        windows = sliding_window_view(canvas, (_WINDOW, _WINDOW), axis=(1, 2), writeable=True)
        idx = np.arange(n)
        for d in range(3):
            fx, fy = part[:, 2 * d], part[:, 2 * d + 1]
            windows[idx, window_start(fy) + _PAD, window_start(fx) + _PAD] |= table[fx, fy]
        bits = np.bitwise_count(canvas[:, _PAD:_PAD + SIDE, _PAD:_PAD + SIDE])
        out[lo:lo + n] = bits[..., 0] + bits[..., 1]
    bar.close()
    return out


def render(factors: np.ndarray) -> np.ndarray:
    """Images (N, 1, 64, 64) float32 in [0, 1] for integer factors (N, 6) in 0..63
    (order x0, y0, x1, y1, x2, y2; x from the left, y from the top)."""
    return counts_to_images(100 - black_counts(factors))


def counts_to_images(white: np.ndarray) -> np.ndarray:
    """White sub-pixel counts (N, 64, 64) uint8 -> images (N, 1, 64, 64) float32 (count / 100)."""
    return (white.astype(np.float64) / (UPSCALE * UPSCALE)).astype(np.float32)[:, None]


def render_reference(factors: np.ndarray) -> np.ndarray:
    """The slow direct 10x render (a 640 x 640 boolean canvas per image, averaged over 10 x 10
    blocks): the definition `render` is tested against."""
    fac = check_factors(factors)
    i = np.arange(_FINE)
    out = np.empty((len(fac), 1, SIDE, SIDE), dtype=np.float32)
    for n, row in enumerate(fac):
        black = np.zeros((_FINE, _FINE), dtype=bool)
        for d in range(3):
            black |= _inside(i[None, :], i[:, None], np.int64(row[2 * d]), np.int64(row[2 * d + 1]))
        white = (~black).reshape(SIDE, UPSCALE, SIDE, UPSCALE).mean(axis=(1, 3))
        out[n, 0] = white.astype(np.float32)
    return out


def sample_factors(n: int, seed: int = 0) -> np.ndarray:
    """n factor rows, each factor independent and uniform on 0..63 (seeded), (n, 6) int64."""
    return np.random.default_rng(seed).integers(0, N_POSITIONS, size=(n, N_FACTORS))


def training_cache(n_images: int = 500_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The seeded training cache of A.13: (factors (N, 6) uint8, white counts (N, 64, 64) uint8).

    Stored as counts (1 byte a pixel) rather than floats: 500,000 images take 2 GB instead of 8;
    `counts_to_images` (or `demospace.images.data.CountImages`) turns them into float32."""
    if n_images < 1:
        raise DataError(f"three-dots n_images must be >= 1, got {n_images}.")
    factors = sample_factors(n_images, seed)
    return factors.astype(np.uint8), (100 - black_counts(factors)).astype(np.uint8)

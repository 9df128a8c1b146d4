"""16 x 16 grey patches of natural photographs (the natural-image experiment, 4.5.1 / A.14).

The dissertation crops Olshausen & Field's ten whitened 512 x 512 natural scenes; those are
not shipped by any package, so we use the photographs bundled inside scikit-image's wheel
(`PHOTOGRAPHS`: read from the installed package, nothing is downloaded) and prepare them the
same way: each photograph in grey, whitened with Olshausen & Field's zero-phase filter
R(f) = f exp(-(f / f0)^4) (f0 = 200 cycles per 512 pixels, scaled to the image) and scaled to
unit variance, then the whole set min-max scaled to [0, 1] (the reference implementation's
normalisation, needed by the Bernoulli loss), then random 16 x 16 crops, the same number
from every photograph (100,000 in all in A.14).

One departure, to keep the patches' contrast: before the min-max scaling the pooled whitened
pixels are clipped at their `clip` and 1 - `clip` quantiles (default 0.1 %). A few bundled
photographs have extreme edges after whitening (moon: -19 to +20 SD), so the reference's plain
min-max (`clip=0`) squeezes every patch into SD 0.025 around 0.5, and VAEs trained on that
collapse (KL 0-2 nats); clipping 0.2 % of the pixels gives SD 0.09.
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib import resources

import numpy as np

from demospace.errors import ConfigError, DataError

#: scikit-image's bundled photographs of natural scenes / objects (file in skimage/data)
PHOTOGRAPHS: dict[str, str] = {
    "camera": "camera.png", "astronaut": "astronaut.png", "chelsea": "chelsea.png", "coffee": "coffee.png",
    "coins": "coins.png", "grass": "grass.png", "gravel": "gravel.png", "brick": "brick.png",
    "moon": "moon.png", "rocket": "rocket.jpg",
}
PATCH = 16


def _skimage():
    try:
        import skimage.color
        import skimage.io
    except ImportError:
        raise DataError("natural-image patches need scikit-image: pip install 'demospace[images]'.") from None
    return skimage


def photograph(name: str) -> np.ndarray:
    """A bundled photograph as grey float64 in [0, 1], (H, W)."""
    if name not in PHOTOGRAPHS:
        raise ConfigError(f"data.options.images: unknown photograph {name!r}; bundled: {', '.join(PHOTOGRAPHS)}.")
    sk = _skimage()
    path = resources.files("skimage") / "data" / PHOTOGRAPHS[name]
    if not path.is_file():
        raise DataError(f"{path}: not found in the installed scikit-image; reinstall scikit-image.")
    img = np.asarray(sk.io.imread(str(path)))
    if img.ndim == 3:
        img = sk.color.rgb2gray(img[..., :3])
    img = img.astype(np.float64)
    return img / 255.0 if img.max() > 1.0 else img


def whiten(img: np.ndarray) -> np.ndarray:
    """Olshausen & Field's whitening / low-pass filter in the frequency domain, unit variance."""
    h, w = img.shape
    # frequencies in cycles per 512 pixels, the units of the 512 x 512 originals' f0 = 200
    f = np.hypot(np.fft.fftfreq(h)[:, None] * 512, np.fft.fftfreq(w)[None, :] * 512)
    filt = f * np.exp(-(f / 200.0) ** 4)
    out = np.real(np.fft.ifft2(np.fft.fft2(img - img.mean()) * filt))
    return out / out.std()


#: fraction of the pooled pixels clipped at each end before the min-max scaling
CLIP = 0.001


def prepared_photographs(names: Sequence[str] | None = None, whitened: bool = True,
                         clip: float = CLIP) -> list[np.ndarray]:
    """The photographs, whitened (optional), clipped at the pooled `clip` / 1 - `clip` quantiles
    and min-max scaled together to [0, 1] (`clip=0`: plain min-max, the reference's rule)."""
    if not 0.0 <= clip < 0.5:
        raise ConfigError(f"data.options.clip: must be in [0, 0.5), got {clip}.")
    imgs = [photograph(n) for n in (names or list(PHOTOGRAPHS))]
    if whitened:
        imgs = [whiten(i) for i in imgs]
    if clip > 0:
        lo, hi = (float(v) for v in np.quantile(np.concatenate([i.ravel() for i in imgs]), [clip, 1.0 - clip]))
    else:
        lo, hi = min(float(i.min()) for i in imgs), max(float(i.max()) for i in imgs)
    return [(np.clip(i, lo, hi) - lo) / (hi - lo) for i in imgs]


def natural_patches(n_patches: int = 100_000, seed: int = 0, images: Sequence[str] | None = None,
                    whitened: bool = True, clip: float = CLIP) -> np.ndarray:
    """Random 16 x 16 crops, as many from each photograph, float32 (n_patches, 1, 16, 16) in [0, 1]."""
    from sklearn.feature_extraction.image import extract_patches_2d

    if n_patches < 1:
        raise ConfigError(f"data.options.n_patches: must be >= 1, got {n_patches}.")
    prepared = prepared_photographs(images, whitened, clip)
    per = np.full(len(prepared), n_patches // len(prepared))
    per[: n_patches % len(prepared)] += 1
    out = [extract_patches_2d(img, (PATCH, PATCH), max_patches=int(k), random_state=seed * 1000 + i)
           for i, (img, k) in enumerate(zip(prepared, per, strict=True)) if k]
    patches = np.concatenate(out).astype(np.float32)[:, None]
    return patches[np.random.default_rng(seed).permutation(len(patches))]

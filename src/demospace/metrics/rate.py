"""Model rate: the KL term of the (beta-)VAE objective, reported in bits.

Why: in the rate-distortion view of section 3.5.3, a model's reconstruction
error (distortion, see A-RMSE) is only comparable between models of similar
rate, i.e. similar information passed through the latent bottleneck. The rate
is ``E_x[ KL(q(z|x) || N(0, I)) ]`` for the diagonal-Gaussian encoder
``q(z|x) = N(mu(x), diag(exp(logvar(x))))``.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from demospace.errors import DataError

__all__ = ["kl_nats", "rate"]


def _as_float64(x: Any, name: str, where: str) -> np.ndarray:
    torch = sys.modules.get("torch")  # a tensor can only exist if torch is imported
    if torch is not None and isinstance(x, torch.Tensor):
        x = x.detach().to(device="cpu", dtype=torch.float64).numpy()
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise DataError(f"{where}: `{name}` must hold real numbers, got dtype {arr.dtype}. "
                        "Pass a float array or tensor.")
    arr = arr.astype(np.float64, copy=False)
    if arr.ndim == 0:
        raise DataError(f"{where}: `{name}` is a scalar. "
                        "Pass (N, L) encoder outputs, or (L,) for a single sample.")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = [int(k) for k in np.argwhere(bad)[0]]
        raise DataError(f"{where}: `{name}` contains NaN or inf (first at index {idx}). "
                        "Check the encoder outputs (a diverged model gives non-finite values).")
    return arr


def kl_nats(mu: Any, logvar: Any) -> np.ndarray:
    """Per-sample ``KL(q(z|x) || N(0, I)) = 0.5 * sum_l (mu^2 + exp(logvar) - 1 - logvar)``
    in nats, summed over the last (latent) axis.

    ``mu`` and ``logvar`` have the same shape (N, L) (or (L,) for one sample);
    numpy arrays or torch tensors in, float64 numpy array of shape (N,) out.
    """
    where = "kl_nats"
    m = _as_float64(mu, "mu", where)
    lv = _as_float64(logvar, "logvar", where)
    if m.shape != lv.shape:
        raise DataError(f"{where}: `mu` has shape {m.shape} but `logvar` has shape {lv.shape}. "
                        "Pass the two encoder heads for the same samples (same shape).")
    return 0.5 * np.sum(m * m + np.exp(lv) - 1.0 - lv, axis=-1)


def rate(mu: Any, logvar: Any) -> dict[str, float]:
    """The model rate, averaged over samples, in bits and in nats.

    Returns ``{"rate_bits", "kl_nats", "log2_kl_nats"}``:

    * ``rate_bits`` = mean KL / ln 2: the true rate in bits (what we report);
    * ``kl_nats`` = mean KL in nats (printed beside it);
    * ``log2_kl_nats`` = log2(mean KL in nats), for comparison with the
      dissertation only: the "Rate" column of its Table 3.1 matches log2 of the
      KL in nats as computed by the reference code (e.g. a KL of 15.5 nats
      appears as 3.95), not KL / ln 2 (which would be 22.3 bits). We report
      true bits and give the nats beside them. ``-inf`` when the KL is 0.
    """
    kl = float(np.mean(kl_nats(mu, logvar)))
    return {
        "rate_bits": kl / math.log(2.0),
        "kl_nats": kl,
        "log2_kl_nats": math.log2(kl) if kl > 0 else float("-inf"),
    }

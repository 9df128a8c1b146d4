"""`Normalizer`: the dissertation's per-dataset normalisation (sections 3.5.1, 3.5.2).

Fit on training data only. Every channel is mean-centred. Position channels share
one factor chosen so that E[sum of squared positions] equals the number of
position channels. Quaternion channels are first made sign-consistent (flipped
into the hemisphere of their principal axis), then centred and multiplied by
``length_scale`` (metres, default 0.08: the size of a fork) times the same factor,
so orientation errors are measured like position errors at that lever arm.
Other channels are standardised one by one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.channels import POSITION, QUATERNION, ROLES, infer_roles
from demospace.data.trajectories import Trajectories, as_real
from demospace.errors import CheckpointError, DataError
from demospace.io_atomic import atomic_write_json

#: below this mean square (units^2) a channel group is taken as constant and left unscaled,
#: so degenerate training data cannot produce an overflowing scale factor
_TINY = 1e-20


def _quat_groups(roles: Sequence[str]) -> list[list[int]]:
    q = [j for j, r in enumerate(roles) if r == QUATERNION]
    return [q[k:k + 4] for k in range(0, len(q), 4)]


def _as_array(x: Trajectories | np.ndarray) -> np.ndarray:
    arr = as_real(x.values if isinstance(x, Trajectories) else x, "Normalizer")
    if arr.ndim != 3:
        raise DataError(f"Normalizer expects (N, T, D) trajectories, got shape {arr.shape}.")
    return arr


class Normalizer:
    """Fit / transform / inverse_transform, scikit-learn style, saved as JSON.

    Parameters: ``roles`` (one of "position", "quaternion", "other" per channel,
    or a mapping from channel name to role; default: inferred from names) and
    ``length_scale`` for quaternion channels.
    """

    def __init__(self, roles: Sequence[str] | Mapping[str, str] | None = None,
                 length_scale: float = 0.08) -> None:
        if not (np.isfinite(length_scale) and length_scale > 0):
            raise DataError(f"length_scale={length_scale} must be a positive number of metres.")
        self.roles = roles
        self.length_scale = float(length_scale)
        self.channels_: list[str] | None = None

    # --- fitting ---------------------------------------------------------------
    def _resolve_roles(self, channels: Sequence[str]) -> list[str]:
        if self.roles is None:
            roles = infer_roles(channels)
        elif isinstance(self.roles, Mapping):
            unknown = set(self.roles) - set(channels)
            if unknown:
                raise DataError(f"roles name unknown channels {sorted(unknown)}; channels are "
                                f"{list(channels)}.")
            inferred = infer_roles(channels)
            roles = [self.roles.get(c, inferred[j]) for j, c in enumerate(channels)]
        else:
            roles = list(self.roles)
            if len(roles) != len(channels):
                raise DataError(f"{len(roles)} roles for {len(channels)} channels; give one role "
                                "per channel.")
        for r in roles:
            if r not in ROLES:
                raise DataError(f"unknown channel role {r!r}; use one of {ROLES}.")
        groups = _quat_groups(roles)
        if any(g != list(range(g[0], g[0] + 4)) for g in groups):
            raise DataError(f"quaternion channels must come in consecutive groups of 4; got roles "
                            f"{roles} for channels {list(channels)}.")
        return roles

    def fit(self, data: Trajectories | np.ndarray, channels: Sequence[str] | None = None) -> Normalizer:
        """Learn mean, scale and quaternion reference axes from training data."""
        arr = _as_array(data)
        if channels is None:
            channels = data.channels if isinstance(data, Trajectories) else [
                f"c{j}" for j in range(arr.shape[2])]
        self.channels_ = list(channels)
        roles = self._resolve_roles(self.channels_)
        self.roles_ = roles
        flat = arr.reshape(-1, arr.shape[2])
        self.quat_groups_ = _quat_groups(roles)
        self.quat_reference_ = []
        for g in self.quat_groups_:
            q = flat[:, g]
            _, vecs = np.linalg.eigh(q.T @ q)
            ref = vecs[:, -1]
            # keep the hemisphere most samples are already in, so consistent data is untouched
            if np.sum(np.sign(q @ ref)) < 0:
                ref = -ref
            self.quat_reference_.append(ref.tolist())
        flat = self._flip(flat)
        mean = flat.mean(axis=0)
        centred = flat - mean
        pos = [j for j, r in enumerate(roles) if r == POSITION]
        quat = [j for j, r in enumerate(roles) if r == QUATERNION]
        if pos:
            msq = float(np.mean(np.sum(centred[:, pos] ** 2, axis=1)))
            factor = np.sqrt(len(pos) / msq) if msq > _TINY else 1.0
        elif quat:
            msq = float(np.mean(np.sum(centred[:, quat] ** 2, axis=1))) * self.length_scale ** 2
            factor = np.sqrt(len(quat) / msq) if msq > _TINY else 1.0
        else:
            factor = 1.0
        scale = np.ones(len(roles))
        for j, r in enumerate(roles):
            if r == POSITION:
                scale[j] = factor
            elif r == QUATERNION:
                scale[j] = factor * self.length_scale
            else:
                sd = float(centred[:, j].std())
                scale[j] = 1.0 / sd if sd ** 2 > _TINY else 1.0
        self.mean_ = mean
        self.scale_ = scale
        self.factor_ = float(factor)
        return self

    @classmethod
    def from_stats(cls, mean: Sequence[float], scale: Sequence[float], channels: Sequence[str],
                   roles: Sequence[str] | None = None, length_scale: float = 0.08) -> Normalizer:
        """A normaliser with given per-channel mean and scale (e.g. the one a dataset
        file was already normalised with), so results are in that file's units."""
        norm = cls(roles=roles, length_scale=length_scale)
        norm.channels_ = list(channels)
        norm.roles_ = norm._resolve_roles(norm.channels_)
        mean_a = np.asarray(mean, dtype=np.float64).reshape(-1)
        scale_a = np.asarray(scale, dtype=np.float64).reshape(-1)
        if mean_a.shape != (len(channels),) or scale_a.shape != (len(channels),):
            raise DataError(f"mean and scale need {len(channels)} values each, got "
                            f"{mean_a.shape} and {scale_a.shape}.")
        with np.errstate(over="ignore", divide="ignore"):
            inverse_finite = np.isfinite(1.0 / scale_a).all()
        if not (np.isfinite(scale_a).all() and inverse_finite and np.isfinite(mean_a).all()):
            raise DataError("normalisation scale must be finite with a finite inverse (not zero or tiny), "
                            "mean finite.")
        norm.mean_, norm.scale_ = mean_a, scale_a
        pos = [j for j, r in enumerate(norm.roles_) if r == POSITION]
        norm.factor_ = float(scale_a[pos[0]]) if pos else 1.0
        norm.quat_groups_ = _quat_groups(norm.roles_)
        norm.quat_reference_ = []
        for g in norm.quat_groups_:
            ref = mean_a[g] / (np.linalg.norm(mean_a[g]) or 1.0)
            norm.quat_reference_.append(ref.tolist())
        return norm

    # --- transforms --------------------------------------------------------------
    def _check_fitted(self) -> list[str]:
        """The fitted channel names; a DataError if the normaliser is not fitted."""
        if self.channels_ is None:
            raise DataError("Normalizer is not fitted: call fit(train_trajectories) first.")
        return self.channels_

    def _flip(self, flat: np.ndarray) -> np.ndarray:
        out = flat.copy()
        for g, ref in zip(self.quat_groups_, self.quat_reference_, strict=True):
            sign = np.where(out[:, g] @ np.asarray(ref) < 0, -1.0, 1.0)
            out[:, g] *= sign[:, None]
        return out

    def sign_consistent(self, data: np.ndarray) -> np.ndarray:
        """Quaternions flipped into the reference hemisphere (same rotations); other
        channels unchanged. ``inverse_transform(transform(x))`` returns this."""
        self._check_fitted()
        arr = np.asarray(data, dtype=np.float64)
        return self._flip(arr.reshape(-1, arr.shape[-1])).reshape(arr.shape)

    def _check_width(self, arr: np.ndarray) -> None:
        channels = self._check_fitted()
        if arr.shape[-1] != len(channels):
            raise DataError(f"data has {arr.shape[-1]} channels, the normaliser was fitted on "
                            f"{len(channels)} ({channels}).")

    def transform(self, data: Trajectories | np.ndarray) -> Any:
        """Physical units -> normalised units (float32); Trajectories in, Trajectories out."""
        self._check_fitted()
        arr = data.values if isinstance(data, Trajectories) else as_real(data, "Normalizer.transform")
        self._check_width(arr)
        out = ((self.sign_consistent(arr) - self.mean_) * self.scale_).astype(np.float32)
        return data.with_values(out) if isinstance(data, Trajectories) else out

    def inverse_transform(self, data: Trajectories | np.ndarray) -> Any:
        """Normalised units -> physical units (float64 arrays; Trajectories stay float32)."""
        self._check_fitted()
        arr = data.values if isinstance(data, Trajectories) else np.asarray(data, dtype=np.float64)
        self._check_width(arr)
        out = np.asarray(arr, dtype=np.float64) / self.scale_ + self.mean_
        return data.with_values(out) if isinstance(data, Trajectories) else out

    # --- persistence ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        self._check_fitted()
        return {"kind": "demospace-normalizer", "version": 1, "channels": self.channels_,
                "roles": self.roles_, "length_scale": self.length_scale,
                "mean": self.mean_.tolist(), "scale": self.scale_.tolist(),
                "factor": self.factor_, "quat_groups": self.quat_groups_,
                "quat_reference": self.quat_reference_}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "normalizer") -> Normalizer:
        try:
            if d.get("kind") != "demospace-normalizer":
                raise KeyError("kind")
            if not (isinstance(d["channels"], list) and all(isinstance(c, str) for c in d["channels"])):
                raise DataError("channels: must be a list of channel names")
            norm = cls.from_stats(d["mean"], d["scale"], d["channels"], d["roles"],
                                  d["length_scale"])
            norm.factor_ = float(d["factor"])
            if not np.isfinite(norm.factor_):
                raise DataError(f"factor: {norm.factor_} is not finite")
            groups = _quat_groups(norm.roles_)
            if d["quat_groups"] != groups:
                raise DataError(f"quat_groups: {d['quat_groups']} are not the quaternion channels of roles "
                                f"{norm.roles_} ({groups})")
            norm.quat_groups_ = groups
            refs = np.asarray(d["quat_reference"], dtype=np.float64)
            if refs.shape != (len(groups), 4) and not (refs.size == 0 and not groups):
                raise DataError(f"quat_reference: need {len(groups)} axes of 4 values, got shape {refs.shape}")
            if not np.isfinite(refs).all():
                raise DataError("quat_reference: not finite")
            norm.quat_reference_ = [list(map(float, r)) for r in d["quat_reference"]]
        except (KeyError, TypeError, AttributeError, ValueError, DataError) as exc:
            raise CheckpointError(f"{where}: not a demospace normaliser (missing or bad {exc}). "
                                  "Re-create the model folder with `demospace train`.") from None
        return norm

    def save(self, path: str | Path) -> None:
        """Write the JSON form atomically: a crash leaves the old file or the new one, never half of one."""
        atomic_write_json(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Normalizer:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise CheckpointError(f"{p}: normaliser file is missing.") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CheckpointError(f"{p}: not valid JSON ({exc}); the file may be truncated or not ours. "
                                  "Re-create the model folder with `demospace train`.") from None
        except OSError as exc:
            raise CheckpointError(f"{p}: the normaliser cannot be read ({exc.strerror}); check the path and "
                                  "its permissions.") from None
        if not isinstance(d, dict):
            raise CheckpointError(f"{p}: not a demospace normaliser.")
        return cls.from_dict(d, where=str(p))

"""The `Trajectories` container: demonstrations resampled onto a common time grid."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demospace.errors import DataError

DEFAULT_STEPS = 200
#: the most values (demonstrations x timesteps x channels) a resampled dataset may hold: 2**26,
#: 256 MiB as float32 (about 1.3 GB at the peak of resampling); more is refused, with the size named
MAX_VALUES = 2**26
#: the largest single stored array a loader reads (raw recordings, before resampling to `MAX_VALUES`)
MAX_STORED_BYTES = 4 * 2**30


def _fail(where: str, problem: str, fix: str) -> DataError:
    return DataError(f"{where}: {problem}. {fix}")


def as_real(values: Any, where: str, dtype: Any = np.float64) -> np.ndarray:
    """`values` as a real `dtype` array; complex values are refused (NumPy would silently drop
    the imaginary part), as are values that are not numbers (TypeError/ValueError propagate)."""
    arr = np.asarray(values)
    if np.iscomplexobj(arr):
        raise _fail(where, f"values are complex numbers (dtype {arr.dtype})",
                    "Store real numbers only, e.g. the real part or the magnitude, as float arrays.")
    if arr.dtype.kind in _NOT_NUMBERS:  # NumPy would convert them silently (True -> 1, a date -> ns since 1970)
        raise _fail(where, f"values are {_NOT_NUMBERS[arr.dtype.kind]} (dtype {arr.dtype}), not numbers",
                    "Store the recordings as float (or integer) arrays.")
    out = np.asarray(arr, dtype=dtype)
    if out.dtype.kind == "f" and arr.dtype.kind == "f" and out.dtype.itemsize < arr.dtype.itemsize:
        big = np.isfinite(arr) & ~np.isfinite(out)  # finite in the file, beyond the narrower float's range
        if big.any():
            index = tuple(int(i) for i in np.argwhere(big)[0])
            raise _fail(where, f"value {arr[index]:.6g} at index {index} is beyond {out.dtype}'s range "
                        f"(+-{np.finfo(out.dtype).max:.3g})", "Rescale the data (e.g. to metres) before loading.")
    return out


#: dtype kinds that NumPy casts to floats but that hold no measurements
_NOT_NUMBERS = {"b": "booleans", "M": "dates", "m": "time differences", "S": "bytes", "U": "text"}


def check_size(n: int, n_steps: int, n_channels: int, where: str) -> None:
    """Refuse a resampled dataset of more than `MAX_VALUES` values, naming its size."""
    total = n * n_steps * n_channels
    if total > MAX_VALUES:
        raise _fail(where, f"{n} demonstrations x {n_steps} steps x {n_channels} channels = {total:,} values "
                    f"({total * 4 / 2**30:.1f} GiB as float32) is more than the limit of {MAX_VALUES:,} values "
                    f"({MAX_VALUES * 4 // 2**20} MiB)",
                    f"Resample to fewer steps (at most {max(2, MAX_VALUES // max(1, n * n_channels)):,} here).")


def check_stored_size(shape: Sequence[int], itemsize: int, where: str) -> None:
    """Refuse a stored array larger than `MAX_STORED_BYTES` before it is read, so a small file whose
    header claims a huge shape never makes NumPy allocate it. (`MAX_VALUES` bounds the dataset after
    resampling, `check_size`; a raw recording may be much longer than that.)"""
    shape = tuple(int(x) for x in shape)
    nbytes = math.prod(shape) * int(itemsize)  # Python ints: no overflow
    if nbytes > MAX_STORED_BYTES:
        raise _fail(where, f"the stored array has shape {shape} ({nbytes / 2**30:,.1f} GiB), more than the "
                    f"{MAX_STORED_BYTES // 2**30} GiB this loader reads into memory",
                    "Store fewer or shorter demonstrations, or check that the file is not corrupt (a small "
                    "file whose header claims this shape is).")


def resample(values: np.ndarray, timestamps: np.ndarray, n_steps: int = DEFAULT_STEPS) -> np.ndarray:
    """Linearly interpolate one recording (T_i, D) sampled at `timestamps` onto
    `n_steps` equally spaced times from its first to its last timestamp."""
    t = as_real(timestamps, "timestamps")
    grid = np.linspace(t[0], t[-1], n_steps)
    v = as_real(values, "values")
    out = np.empty((n_steps, v.shape[1]), dtype=np.float64)
    for c in range(v.shape[1]):
        out[:, c] = np.interp(grid, t, v[:, c])
    return out


def check_recording(
    values: Any, timestamps: Any | None, where: str, n_channels: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Validate one recording and return it as float64 (T_i, D) with its timestamps."""
    try:
        v = as_real(values, where)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, DataError):
            raise
        raise _fail(where, f"values are not numeric ({exc})", "Store numbers only.") from None
    if v.ndim == 1:
        v = v[:, None]
    if v.ndim != 2:
        raise _fail(where, f"expected a (time, channels) array, got shape {v.shape}",
                    "Store one 2-D array per demonstration.")
    if v.shape[1] == 0:
        raise _fail(where, f"has no channels (shape {v.shape})",
                    "Store at least one channel per sample, or choose a key that holds the data.")
    if n_channels is not None and v.shape[1] != n_channels:
        raise _fail(where, f"has {v.shape[1]} channels but earlier demonstrations have {n_channels}",
                    "Every demonstration must record the same channels.")
    if v.shape[0] < 2:
        raise _fail(where, f"has {v.shape[0]} sample(s); at least 2 are needed to interpolate",
                    "Remove this demonstration or record it for longer.")
    bad = ~np.isfinite(v)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise _fail(where, f"contains NaN or inf (first at sample {row}, channel {col})",
                    "Interpolate or drop the missing samples before loading.")
    big = np.abs(v) > np.finfo(np.float32).max  # finite here, inf in the float32 the models train in
    if big.any():
        row, col = np.argwhere(big)[0]
        raise _fail(where, f"value {v[row, col]:.6g} at sample {row}, channel {col} is beyond float32's range "
                    f"(+-{np.finfo(np.float32).max:.3g})", "Rescale the data (e.g. to metres) before loading.")
    if timestamps is None:
        t = np.linspace(0.0, 1.0, v.shape[0])
    else:
        try:
            t = as_real(timestamps, f"{where}, timestamps").reshape(-1)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, DataError):
                raise
            raise _fail(where, f"timestamps are not numeric ({exc})", "Store numbers only.") from None
        if t.shape[0] != v.shape[0]:
            raise _fail(where, f"has {t.shape[0]} timestamps for {v.shape[0]} samples",
                        "Give exactly one timestamp per sample.")
        if not np.isfinite(t).all():
            raise _fail(where, "timestamps contain NaN or inf", "Fix the time column.")
        steps = np.diff(t)
        if (steps <= 0).any():
            i = int(np.argmax(steps <= 0))
            raise _fail(where, f"timestamps are not strictly increasing (sample {i + 1}: "
                        f"{t[i + 1]!r} after {t[i]!r})",
                        "Sort the samples by time and drop duplicated timestamps.")
    return v, t


@dataclass(frozen=True)
class Trajectories:
    """N demonstrations on a common grid of T equally spaced times in [0, 1].

    values: (N, T, D) float32; channels: D names; labels: optional N strings
    (recording ids or classes); timestamps: the original, ragged timestamps of
    each recording (None when the source had none); meta: facts about the
    source, e.g. a normalisation already applied by the file.
    """

    values: np.ndarray
    channels: tuple[str, ...]
    labels: tuple[str, ...] | None = None
    timestamps: tuple[np.ndarray, ...] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = self.source or "trajectories"
        v = as_real(self.values, where, np.float32)
        if v.ndim != 3:
            raise _fail(where, f"values must be (N, T, D), got shape {v.shape}", "Reshape the array.")
        if v.shape[0] == 0:
            raise _fail(where, "the dataset is empty", "Provide at least one demonstration.")
        if v.shape[1] < 2:
            raise _fail(where, f"{v.shape[1]} timestep(s) per demonstration", "Use at least 2.")
        if v.shape[2] == 0:
            raise _fail(where, f"values have no channels (shape {v.shape})",
                        "Give at least one channel per sample.")
        if not np.isfinite(v).all():
            raise _fail(where, "values contain NaN or inf", "Clean the data before loading.")
        object.__setattr__(self, "values", v)
        channels = tuple(str(c) for c in self.channels)
        if len(channels) != v.shape[2]:
            raise _fail(where, f"{len(channels)} channel names for {v.shape[2]} channels",
                        "Give one name per channel.")
        if len(set(channels)) != len(channels):
            raise _fail(where, f"duplicate channel names {channels}", "Make channel names unique.")
        object.__setattr__(self, "channels", channels)
        if self.labels is not None:
            labels = tuple(str(x) for x in self.labels)
            if len(labels) != v.shape[0]:
                raise _fail(where, f"{len(labels)} labels for {v.shape[0]} demonstrations",
                            "Give one label per demonstration.")
            object.__setattr__(self, "labels", labels)
        if self.timestamps is not None:
            ts = tuple(np.asarray(t, dtype=np.float64) for t in self.timestamps)
            if len(ts) != v.shape[0]:
                raise _fail(where, f"{len(ts)} timestamp arrays for {v.shape[0]} demonstrations",
                            "Give one timestamp array per demonstration.")
            object.__setattr__(self, "timestamps", ts)

    @classmethod
    def from_recordings(
        cls,
        recordings: Sequence[Any],
        channels: Sequence[str] | None = None,
        timestamps: Sequence[Any] | None = None,
        labels: Sequence[str] | None = None,
        n_steps: int = DEFAULT_STEPS,
        source: str = "",
        meta: dict[str, Any] | None = None,
    ) -> Trajectories:
        """Validate ragged recordings (each (T_i, D)) and resample them to `n_steps`
        equally spaced times by linear interpolation in time."""
        where = source or "recordings"
        if n_steps < 2:
            raise _fail(where, f"n_steps={n_steps}", "Resample to at least 2 timesteps.")
        if len(recordings) == 0:
            raise _fail(where, "the dataset is empty (no demonstrations)",
                        "Check the path and the keys you asked for.")
        if timestamps is not None and len(timestamps) != len(recordings):
            raise _fail(where, f"{len(timestamps)} timestamp arrays for {len(recordings)} recordings",
                        "Give one timestamp array per recording.")
        names = [str(x) for x in labels] if labels is not None else None
        out, kept_t, n_channels = [], [], None
        for i, rec in enumerate(recordings):
            tag = f"{where}, demonstration {i}" + (f" ({names[i]})" if names else "")
            v, t = check_recording(rec, None if timestamps is None else timestamps[i], tag, n_channels)
            if n_channels is None:  # before resampling anything: the whole output's size
                check_size(len(recordings), n_steps, v.shape[1], where)
            n_channels = v.shape[1]
            out.append(resample(v, t, n_steps))
            kept_t.append(t)
        if channels is None:
            channels = [f"c{j}" for j in range(out[0].shape[1])]  # all recordings have n_channels (checked)
        return cls(np.stack(out), tuple(channels), labels=None if names is None else tuple(names),
                   timestamps=tuple(kept_t) if timestamps is not None else None,
                   source=source, meta=dict(meta or {}))

    # --- shape -----------------------------------------------------------------
    @property
    def n(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.values.shape[1])

    @property
    def n_channels(self) -> int:
        return int(self.values.shape[2])

    @property
    def times(self) -> np.ndarray:
        """The common normalised time grid, (T,) in [0, 1]."""
        return np.linspace(0.0, 1.0, self.n_steps, dtype=np.float32)

    def __len__(self) -> int:
        return self.n

    def subset(self, index: Sequence[int] | np.ndarray) -> Trajectories:
        """The demonstrations at `index`, keeping names, labels and timestamps."""
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        return Trajectories(
            self.values[idx], self.channels,
            labels=None if self.labels is None else tuple(self.labels[i] for i in idx),
            timestamps=None if self.timestamps is None else tuple(self.timestamps[i] for i in idx),
            source=self.source, meta=dict(self.meta),
        )

    def with_values(self, values: np.ndarray) -> Trajectories:
        """The same demonstrations with new values of the same shape (e.g. normalised)."""
        return Trajectories(values, self.channels, self.labels, self.timestamps, self.source,
                            dict(self.meta))

    def split(self, val_fraction: float = 0.25, seed: int = 0) -> tuple[Trajectories, Trajectories]:
        """Seeded random train/validation split (a permutation from `numpy.random.default_rng(seed)`).

        The first `round(N * (1 - val_fraction))` demonstrations of the permutation
        train, the rest validate; 240 fork demonstrations give 180 / 60.
        """
        if not 0.0 < val_fraction < 1.0:
            raise DataError(f"val_fraction={val_fraction} must lie strictly between 0 and 1.")
        n_train = int(round(self.n * (1.0 - val_fraction)))
        if n_train < 1 or n_train >= self.n:
            raise DataError(f"{self.source or 'dataset'}: {self.n} demonstrations cannot be split "
                            f"with val_fraction={val_fraction}; use more data or another fraction.")
        perm = np.random.default_rng(seed).permutation(self.n)
        return self.subset(np.sort(perm[:n_train])), self.subset(np.sort(perm[n_train:]))

    def __repr__(self) -> str:
        return (f"Trajectories(n={self.n}, steps={self.n_steps}, channels={list(self.channels)}, "
                f"source={self.source!r})")

"""Load demonstrations from a NumPy ``.npz`` archive (never unpickling anything)."""

from __future__ import annotations

import re
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.trajectories import DEFAULT_STEPS, Trajectories, as_real, check_stored_size
from demospace.errors import DataError

_DEMO_KEY = re.compile(r"demo_(\d+)")
_DEFAULT_CHANNELS = {
    2: ("x", "y"),
    3: ("x", "y", "z"),
    7: ("x", "y", "z", "rw", "rx", "ry", "rz"),
}


def _default_channels(d: int) -> tuple[str, ...]:
    return _DEFAULT_CHANNELS.get(d, tuple(f"c{j}" for j in range(d)))


def _check_header(archive: zipfile.ZipFile, key: str, where: str) -> None:
    """Refuse a member whose .npy header declares more values than the size limit, before
    NumPy allocates them (a tiny file can claim terabytes)."""
    try:
        info = archive.getinfo(f"{key}.npy")
    except KeyError:
        return  # not an .npy member: NumPy reads it (or reports it) itself
    with archive.open(info) as fp:
        major, _ = np.lib.format.read_magic(fp)
        read_header = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(fp)
    check_stored_size(shape, dtype.itemsize, f"{where}, key {key!r}")


def _read(data: Any, key: str, where: str) -> np.ndarray:
    """One array of the archive; object (pickled) and oversized arrays are refused."""
    try:
        _check_header(data.zip, key, where)
        return data[key]
    except DataError:
        raise
    except MemoryError:
        raise DataError(f"{where}: key {key!r} is too large to load into memory. Store fewer or "
                        "shorter demonstrations (split the file).") from None
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise DataError(
                f"{where}: key {key!r} holds an object (pickled) array. demospace never loads "
                "pickles (allow_pickle=False) because unpickling a file can run arbitrary code "
                "(security). Save ragged demonstrations as separate numeric arrays "
                "demo_0, demo_1, ... (and optional time_0, time_1, ...) instead."
            ) from None
        raise DataError(f"{where}: key {key!r} cannot be read ({exc}). "
                        "Re-save the file with numpy.savez.") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise DataError(f"{where}: key {key!r} cannot be read; the file looks truncated or "
                        f"corrupt ({exc}). Re-save it with numpy.savez.") from None


def _numbers(data: Any, key: str, where: str) -> np.ndarray:
    """A normalisation array of the archive as float64 numbers, flattened."""
    arr = _read(data, key, where)
    try:
        return as_real(arr, f"{where}, {key}").reshape(-1)
    except DataError:
        raise
    except (TypeError, ValueError):
        raise DataError(f"{where}: {key!r} is not numeric (dtype {arr.dtype}). Store one number "
                        "per channel, shape (1, D).") from None


def _normalization(
    data: Any, files: list[str], where: str, d: int
) -> tuple[np.ndarray, np.ndarray] | None:
    if "pose_mean" not in files and "pose_scaling" not in files:
        return None
    if "pose_mean" not in files or "pose_scaling" not in files:
        raise DataError(f"{where}: has only one of 'pose_mean' / 'pose_scaling'. Store both "
                        "(shape (1, D)) or neither.")
    mean = _numbers(data, "pose_mean", where)
    scale = _numbers(data, "pose_scaling", where)
    if mean.shape[0] != d or scale.shape[0] != d:
        raise DataError(f"{where}: pose_mean has {mean.shape[0]} and pose_scaling "
                        f"{scale.shape[0]} entries but the demonstrations have {d} channels. "
                        "Store one mean and one scale per channel, shape (1, D).")
    if not (np.isfinite(mean).all() and np.isfinite(scale).all()) or (scale == 0).any():
        raise DataError(f"{where}: pose_mean / pose_scaling contain NaN, inf or a zero scale. "
                        "Fix the normalisation stored in the file.")
    return mean, scale


def load_npz(
    path: str | Path,
    key: str = "train",
    n_steps: int = DEFAULT_STEPS,
    physical: bool = True,
) -> Trajectories:
    """Load an ``.npz`` archive as :class:`Trajectories`.

    Layouts: a 3-D array (N, T, D) under `key` (labels from ``<key>_names_info``), or,
    when `key` is absent, ragged 2-D arrays ``demo_0, demo_1, ...`` with optional
    timestamps ``time_0, time_1, ...``. Channel names come from a ``channels`` array
    when present. If the file holds ``pose_mean`` / ``pose_scaling`` the stored values
    are normalised; `physical=True` converts them back (values / scale + mean).
    """
    p = Path(path).expanduser()
    where = str(p)
    if not p.exists():
        raise DataError(f"{where}: file not found. Check the path.")
    if p.is_dir():
        raise DataError(f"{where}: is a folder, not an .npz file. Give the path of the file.")
    try:
        with p.open("rb") as fh:
            magic = fh.read(6)
    except OSError as exc:
        raise DataError(f"{where}: cannot be read ({exc.strerror or exc}).") from None
    if magic.startswith(b"\x80"):
        raise DataError(f"{where}: is a pickle; demospace never loads pickles "
                        "(allow_pickle=False) because unpickling can run arbitrary code "
                        "(security). Save the data with numpy.savez.")
    if not (magic.startswith(b"PK") or magic.startswith(b"\x93NUMPY")):
        raise DataError(f"{where}: is not a NumPy .npz archive (no zip header). Save the data "
                        "with numpy.savez.")
    try:
        data = np.load(p, allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise DataError(f"{where}: is a pickled file; demospace never loads pickles "
                            "(allow_pickle=False) because unpickling can run arbitrary code "
                            "(security). Save the data with numpy.savez.") from None
        raise DataError(f"{where}: is not a NumPy .npz archive ({exc}). "
                        "Save the data with numpy.savez.") from None
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        raise DataError(f"{where}: is not a readable NumPy .npz archive ({exc}). "
                        "Save the data with numpy.savez.") from None
    if isinstance(data, np.ndarray):
        raise DataError(f"{where}: is a single .npy array, not an .npz archive. Save it with "
                        f"numpy.savez(path, {key}=array) so the data has a key.")
    with data:
        files = list(data.files)
        demo_keys = sorted((k for k in files if _DEMO_KEY.fullmatch(k)),
                           key=lambda k: int(k.split("_")[1]))
        timestamps: list[np.ndarray] | None = None
        if key in files:
            arr = _read(data, key, where)
            if arr.ndim != 3:
                raise DataError(f"{where}: key {key!r} has shape {arr.shape}; expected a 3-D "
                                "(demonstrations, time, channels) array. Reshape it, or store "
                                "ragged demonstrations as demo_0, demo_1, ...")
            recordings = [np.asarray(x) for x in arr]
            layout = "array"
            labels = None
            names_key = f"{key}_names_info"
            if names_key in files:
                labels = [str(x) for x in np.asarray(_read(data, names_key, where)).reshape(-1)]
                if len(labels) != len(recordings):
                    raise DataError(f"{where}: {names_key!r} has {len(labels)} entries for "
                                    f"{len(recordings)} demonstrations. Store one name each.")
        elif demo_keys:
            layout = "ragged"
            recordings = [np.asarray(_read(data, k, where)) for k in demo_keys]
            labels = list(demo_keys)
            time_keys = [f"time_{k.split('_')[1]}" for k in demo_keys]
            present = [t for t in time_keys if t in files]
            if present:
                missing = [t for t in time_keys if t not in files]
                if missing:
                    raise DataError(f"{where}: has timestamps for some demonstrations but not "
                                    f"for {missing}. Store time_i for every demo_i or for none.")
                timestamps = [np.asarray(_read(data, t, where)) for t in time_keys]
        else:
            raise DataError(f"{where}: has no key {key!r} and no ragged demo_0, demo_1, ... "
                            f"keys. The file has keys {files}; pass key=<one of them>.")
        d = recordings[0].shape[1] if recordings and recordings[0].ndim == 2 else 1
        if "channels" in files:
            channels = [str(c) for c in np.asarray(_read(data, "channels", where)).reshape(-1)]
            if len(channels) != d:
                raise DataError(f"{where}: 'channels' has {len(channels)} names but the "
                                f"demonstrations have {d} channels. Store one name per channel.")
        else:
            channels = list(_default_channels(d))
        norm = _normalization(data, files, where, d)

    meta: dict[str, Any] = {"format": "npz", "layout": layout}
    if layout == "array":
        meta["key"] = key
    if norm is None:
        meta["units"] = "as stored"
    else:
        mean, scale = norm
        meta["file_normalization"] = {"mean": [float(x) for x in mean],
                                      "scale": [float(x) for x in scale]}
        if physical:
            converted = []
            for i, rec in enumerate(recordings):
                try:
                    v = as_real(rec, f"{where}, demonstration {i}")
                except DataError:
                    raise
                except (TypeError, ValueError):
                    converted.append(rec)  # from_recordings reports it with its demo
                    continue
                if v.ndim == 1:
                    v = v[:, None]
                if v.ndim != 2 or v.shape[1] != d:
                    name = labels[i] if labels else str(i)
                    raise DataError(f"{where}, demonstration {i} ({name}): shape {v.shape} does "
                                    f"not match the {d} normalised channels. Every demonstration "
                                    "must record the same channels.")
                converted.append(v / scale + mean)
            recordings = converted
            meta["units"] = "physical"
        else:
            meta["units"] = "normalized"
    return Trajectories.from_recordings(recordings, channels=channels, timestamps=timestamps,
                                        labels=labels, n_steps=n_steps, source=where, meta=meta)

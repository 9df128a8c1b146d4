"""Load robomimic HDF5 datasets (``data/demo_*/obs/<key>`` or ``data/demo_*/actions``)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.trajectories import DEFAULT_STEPS, Trajectories, as_real, check_stored_size
from demospace.errors import DataError, DemospaceError

_DEMO = re.compile(r"demo_(\d+)")


def _h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise DemospaceError("Reading robomimic .hdf5 files needs h5py. Install it with "
                             "`pip install demospace[formats]`.") from None
    return h5py


def _read_array(h5py: Any, group: Any, name: str, where: str) -> np.ndarray:
    obj = group[name]
    if not isinstance(obj, h5py.Dataset):
        raise DataError(f"{where}: {name!r} is a group, not an array; it holds "
                        f"{sorted(obj.keys())}. Choose one of those keys.")
    if obj.shape is None:  # a null dataspace (h5py.Empty): a name without values
        raise DataError(f"{where}: {name!r} is an empty dataset (no dataspace: it stores no values). "
                        "Write the demonstration's array into it, or choose another key.")
    check_stored_size(obj.shape, obj.dtype.itemsize, f"{where}: {name!r}")
    try:
        arr = as_real(obj[()], f"{where}: {name!r}")
    except DataError:
        raise
    except (TypeError, ValueError):
        raise DataError(f"{where}: {name!r} is not numeric (dtype {obj.dtype}). "
                        "Choose a numeric key.") from None
    except OSError as exc:
        raise DataError(f"{where}: {name!r} cannot be read ({exc}); the file may be "
                        "truncated.") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    elif arr.ndim != 2:
        raise DataError(f"{where}: {name!r} has shape {arr.shape}; expected (time, channels). "
                        "Choose a low-dimensional key (not images).")
    return arr


def _collect(
    h5py: Any, fh: Any, where: str, keys: list[str], key: str | None, filter_key: str | None
) -> tuple[list[np.ndarray], list[str] | None, list[str], Any]:
    """Read the chosen arrays of every demo of an open robomimic file."""
    if "data" not in fh or not isinstance(fh["data"], h5py.Group):
        raise DataError(f"{where}: has no 'data' group (top-level keys: {sorted(fh.keys())}). "
                        "A robomimic file stores demonstrations as data/demo_0, ...")
    data = fh["data"]
    demos = sorted((k for k in data.keys() if _DEMO.fullmatch(k)),
                   key=lambda k: int(k.split("_")[1]))
    if filter_key is not None:
        mask = fh.get("mask")
        if mask is not None and not isinstance(mask, h5py.Group):
            raise DataError(f"{where}: 'mask' is an array, not a group of filter keys "
                            "(mask/<key>, each an array of demo names). Fix the file or pass "
                            "filter_key=None.")
        if mask is None or filter_key not in mask:
            have = sorted(mask.keys()) if mask is not None else []
            raise DataError(f"{where}: has no filter key mask/{filter_key}; available: "
                            f"{have}. Pass one of them or filter_key=None.")
        entry = mask[filter_key]
        if not isinstance(entry, h5py.Dataset):
            raise DataError(f"{where}: mask/{filter_key} is a group (holding "
                            f"{sorted(entry.keys())}), not an array of demo names. Fix the mask "
                            "or pass another filter_key.")
        check_stored_size(entry.shape or (), entry.dtype.itemsize, f"{where}: mask/{filter_key}")
        chosen = {x.decode() if isinstance(x, bytes) else str(x)
                  for x in np.asarray(entry[()]).reshape(-1)}
        unknown = sorted(chosen - set(demos))
        if unknown:
            raise DataError(f"{where}: mask/{filter_key} names demos {unknown} that are not "
                            "in data/. Fix the mask.")
        demos = [d for d in demos if d in chosen]
    if not demos:
        raise DataError(f"{where}: data/ holds no demo_* groups (empty dataset; it has "
                        f"{sorted(data.keys())}). Check that this is a robomimic dataset.")
    recordings, channels = [], None
    for name in demos:
        demo = data[name]
        tag = f"{where}, demo {name!r}"
        if not isinstance(demo, h5py.Group):
            raise DataError(f"{tag}: is not a group. Store each demonstration as a group.")
        if key is not None:
            if key not in demo:
                raise DataError(f"{tag}: has no key {key!r}; available: "
                                f"{sorted(demo.keys())}. Pass key=<one of them>.")
            arr = _read_array(h5py, demo, key, tag)
            names = [f"{key}[{j}]" for j in range(arr.shape[1])]
        else:
            if "obs" not in demo:
                raise DataError(f"{tag}: has no 'obs' group; available: "
                                f"{sorted(demo.keys())}. Pass key=<one of them>, "
                                "e.g. key='actions'.")
            obs = demo["obs"]
            if not isinstance(obs, h5py.Group):
                raise DataError(f"{tag}: 'obs' is an array, not a group of observations. "
                                "Pass key='obs' to load it directly.")
            parts = []
            for k in keys:
                if k not in obs:
                    raise DataError(f"{tag}: has no observation {k!r}; available obs keys: "
                                    f"{sorted(obs.keys())}. Pass obs_keys=[...] from those.")
                parts.append(_read_array(h5py, obs, k, f"{tag}, obs"))
            lengths = {a.shape[0] for a in parts}
            if len(lengths) > 1:
                raise DataError(f"{tag}: observations {keys} have different lengths "
                                f"{[a.shape[0] for a in parts]}. Choose keys recorded at "
                                "the same rate.")
            arr = np.concatenate(parts, axis=1)
            names = [f"{k}[{j}]" for k, a in zip(keys, parts, strict=True)
                     for j in range(a.shape[1])]
        if channels is None:
            channels = names
        recordings.append(arr)
    env_args = data.attrs.get("env_args")
    return recordings, channels, demos, env_args


def load_robomimic(
    path: str | Path,
    obs_keys: Sequence[str] | str = ("robot0_eef_pos",),
    key: str | None = None,
    n_steps: int = DEFAULT_STEPS,
    filter_key: str | None = None,
) -> Trajectories:
    """Load a robomimic HDF5 file, one demonstration per ``data/demo_*`` group.

    By default the observation arrays ``obs/<k>`` for `obs_keys` are concatenated
    along the channels (names ``<k>[j]``); with `key` (e.g. ``"actions"``) the array
    ``data/demo_*/<key>`` is loaded instead. Demos are sorted numerically and labelled
    by name; `filter_key` restricts them to ``mask/<filter_key>``. Samples are taken
    as equally spaced (robomimic stores no timestamps).
    """
    h5py = _h5py()
    p = Path(path).expanduser()
    where = str(p)
    if not p.exists():
        raise DataError(f"{where}: file not found. Check the path.")
    if p.is_dir():
        raise DataError(f"{where}: is a folder. Give the path of the robomimic .hdf5 file.")
    keys = [obs_keys] if isinstance(obs_keys, str) else [str(k) for k in obs_keys]
    if key is None and not keys:
        raise DataError(f"{where}: obs_keys is empty. Name at least one observation key, or "
                        "pass key='actions'.")
    try:
        fh = h5py.File(p, "r")
    except OSError as exc:
        raise DataError(f"{where}: is not a readable HDF5 file ({exc}). Give a robomimic "
                        ".hdf5 dataset.") from None
    try:
        with fh:
            recordings, channels, demos, env_args = _collect(h5py, fh, where, keys, key,
                                                             filter_key)
    except (OSError, KeyError, RuntimeError) as exc:
        raise DataError(f"{where}: cannot be read ({exc}); the file may be truncated or "
                        "corrupt. Re-download or re-export it.") from None
    meta: dict[str, Any] = {"format": "robomimic"}
    if key is not None:
        meta["key"] = key
    else:
        meta["obs_keys"] = keys
    if filter_key is not None:
        meta["filter_key"] = filter_key
    if env_args is not None:
        meta["env_args"] = env_args.decode() if isinstance(env_args, bytes) else str(env_args)
    n_ch = {r.shape[1] for r in recordings}
    if len(n_ch) > 1:
        channels = None  # from_recordings names the inconsistent demo
    return Trajectories.from_recordings(recordings, channels=channels, labels=demos,
                                        n_steps=n_steps, source=where, meta=meta)

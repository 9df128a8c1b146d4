"""Load LeRobot (v2 / v3) parquet episodes: one demonstration per ``episode_index``."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.trajectories import DEFAULT_STEPS, Trajectories
from demospace.errors import DataError, DemospaceError


def _pyarrow() -> tuple[Any, Any]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise DemospaceError("Reading LeRobot parquet files needs pyarrow. Install it with "
                             "`pip install demospace[formats]`.") from None
    return pa, pq


def _natural(p: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(p))]


def _parquet_files(p: Path) -> tuple[list[Path], Path]:
    """The parquet files to read and the dataset root (where meta/ may live)."""
    if not p.exists():
        raise DataError(f"{p}: not found. Give a LeRobot dataset folder or a .parquet file.")
    if p.is_file():
        if p.suffix.lower() != ".parquet":
            raise DataError(f"{p}: is not a .parquet file. Give a LeRobot dataset folder or "
                            "one of its data/**/*.parquet files.")
        root = next((a for a in p.parents if (a / "meta" / "info.json").is_file()), p.parent)
        return [p], root
    base = p / "data" if (p / "data").is_dir() else p
    files = [f for f in base.rglob("*.parquet") if f.is_file()
             and (base is not p or "meta" not in f.relative_to(p).parts)]
    if not files:
        raise DataError(f"{p}: no .parquet files under {base} (empty dataset). Give the root "
                        "of a LeRobot dataset (with data/chunk-*/...parquet).")
    return sorted(files, key=_natural), p


def _channel_names(root: Path, state_key: str, d: int) -> tuple[list[str], dict[str, Any]]:
    default = [f"state_{j}" for j in range(d)]
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        return default, {}
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{info_path}: cannot be read as JSON ({exc}). Fix or remove the "
                        "file.") from None
    meta: dict[str, Any] = {}
    if isinstance(info, dict):
        for k in ("codebase_version", "fps", "robot_type"):
            if k in info:
                meta[k] = info[k]
        names = info.get("features", {}).get(state_key, {}) if isinstance(
            info.get("features"), dict) else {}
        names = names.get("names") if isinstance(names, dict) else None
        if isinstance(names, dict) and len(names) == 1:  # e.g. {"motors": [...]}
            names = next(iter(names.values()))
        if isinstance(names, list) and all(isinstance(n, str) for n in names):
            if len(names) == d and len(set(names)) == d:
                return list(names), meta
            warnings.warn(f"{info_path}: features[{state_key!r}]['names'] has {len(names)} "
                          f"names for {d} state channels; using state_0 ... instead.",
                          stacklevel=3)
    return default, meta


def _state_matrix(pa: Any, col: Any, f: Path, state_key: str) -> np.ndarray:
    """The state column of one file as a float64 (rows, D) array."""
    col = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    if col.null_count:
        row = int(np.argmax(np.asarray(col.is_null().to_numpy(zero_copy_only=False))))
        raise DataError(f"{f}, row {row} (counting from 0): {state_key!r} is null. Drop or fill "
                        "the missing frames.")
    t = col.type
    try:
        if pa.types.is_fixed_size_list(t):
            vals = col.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
            return vals.reshape(len(col), t.list_size)
        if pa.types.is_list(t) or pa.types.is_large_list(t):
            lengths = np.asarray(col.value_lengths().to_numpy(zero_copy_only=False))
            if len(lengths) and (lengths != lengths[0]).any():
                row = int(np.argmax(lengths != lengths[0]))
                raise DataError(f"{f}, row {row} (counting from 0): {state_key!r} has "
                                f"{lengths[row]} values but earlier rows have {lengths[0]} "
                                "(inconsistent channel counts). Store the same channels in "
                                "every frame.")
            d = int(lengths[0]) if len(lengths) else 0
            vals = col.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
            return vals.reshape(len(col), d)
        if pa.types.is_integer(t) or pa.types.is_floating(t):
            return col.to_numpy(zero_copy_only=False).astype(np.float64)[:, None]
    except DataError:
        raise
    except (TypeError, ValueError, pa.ArrowException):
        pass
    raise DataError(f"{f}: column {state_key!r} has type {t}; expected a list of numbers per "
                    "row. Choose a numeric state_key.")


def load_lerobot(
    path: str | Path,
    state_key: str = "observation.state",
    n_steps: int = DEFAULT_STEPS,
) -> Trajectories:
    """Load LeRobot parquet episodes as :class:`Trajectories`.

    `path` is a dataset folder (all ``*.parquet`` under ``data/``, or under the folder
    itself), or one parquet file. Rows are grouped by ``episode_index`` (episodes in
    increasing index, rows in file order, which must have strictly increasing
    ``timestamp``); values come from `state_key`. Channel names are read from
    ``meta/info.json`` features[state_key]["names"] when present, else ``state_0``...
    """
    pa, pq = _pyarrow()
    p = Path(path).expanduser()
    files, root = _parquet_files(p)
    needed = [state_key, "timestamp", "episode_index"]
    # per episode: list of (file, first row in file, values, timestamps)
    episodes: dict[int, list[tuple[Path, np.ndarray, np.ndarray, np.ndarray]]] = {}
    d_first: tuple[int, Path] | None = None
    for f in files:
        try:
            schema = pq.read_schema(f)
            missing = [c for c in needed if c not in schema.names]
            if missing:
                raise DataError(f"{f}: missing column(s) {missing}; the file has columns "
                                f"{schema.names}. Pass state_key=<one of them> or give a "
                                "LeRobot episode file.")
            table = pq.read_table(f, columns=needed)
        except (OSError, pa.ArrowException) as exc:
            raise DataError(f"{f}: is not a readable parquet file ({exc}).") from None
        if table.num_rows == 0:
            continue
        state = _state_matrix(pa, table.column(state_key), f, state_key)
        if d_first is None:
            d_first = (state.shape[1], f)
        elif state.shape[1] != d_first[0]:
            raise DataError(f"{f}: {state_key!r} has {state.shape[1]} channels but "
                            f"{d_first[1]} has {d_first[0]} (inconsistent channel counts). "
                            "Load files of one dataset only.")
        cols = {}
        for c in ("timestamp", "episode_index"):
            arr = table.column(c).combine_chunks()
            if arr.null_count:
                row = int(np.argmax(arr.is_null().to_numpy(zero_copy_only=False)))
                raise DataError(f"{f}, row {row} (counting from 0): {c!r} is null. Fill it.")
            try:
                cols[c] = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.float64)
            except (TypeError, ValueError):
                raise DataError(f"{f}: column {c!r} has type {arr.type}; expected "
                                "numbers.") from None
        ts, ep = cols["timestamp"], cols["episode_index"]
        bad = ~np.isfinite(state)
        if bad.any():
            row, ch = (int(x) for x in np.argwhere(bad)[0])
            raise DataError(f"{f}, row {row} (counting from 0): {state_key!r} channel {ch} is "
                            "NaN or inf. Interpolate or drop the missing frames.")
        if not np.isfinite(ts).all():
            row = int(np.argmax(~np.isfinite(ts)))
            raise DataError(f"{f}, row {row} (counting from 0): timestamp is NaN or inf. Fix it.")
        bad = ~np.isfinite(ep) | (ep != np.round(ep)) | (ep < 0) | (ep >= 2**53)
        if bad.any():
            row = int(np.argmax(bad))
            raise DataError(f"{f}, row {row} (counting from 0): episode_index {float(ep[row])!r} is "
                            "not a whole number in [0, 2**53); episode_index must hold whole "
                            "numbers 0, 1, 2, ... Fix the column.")
        rows = np.arange(table.num_rows)
        for e in dict.fromkeys(ep.astype(np.int64).tolist()):
            m = ep == e
            episodes.setdefault(int(e), []).append((f, rows[m], state[m], ts[m]))
    if not episodes:
        raise DataError(f"{p}: the parquet files hold no rows (empty dataset). Check the path.")
    recordings, stamps, labels = [], [], []
    for e in sorted(episodes):
        parts = episodes[e]
        values = np.concatenate([x[2] for x in parts])
        t = np.concatenate([x[3] for x in parts])
        where = [(x[0], r) for x in parts for r in x[1]]
        if len(t) < 2:
            f, r = where[0]
            raise DataError(f"{f}, episode {e}: has {len(t)} frame(s); at least 2 samples are "
                            "needed to interpolate. Drop this episode.")
        steps = np.diff(t)
        if (steps <= 0).any():
            i = int(np.argmax(steps <= 0)) + 1
            f, r = where[i]
            raise DataError(f"{f}, episode {e}, row {r} (counting from 0): timestamp {t[i]!r} "
                            f"is not greater than the previous frame's {t[i - 1]!r} (timestamps "
                            "must increase within an episode). Sort the frames by time and "
                            "drop duplicates.")
        recordings.append(values)
        stamps.append(t)
        labels.append(f"episode_{e}")
    channels, meta = _channel_names(root, state_key, recordings[0].shape[1])
    meta = {"format": "lerobot", "state_key": state_key,
            "episode_index": sorted(episodes), **meta}
    return Trajectories.from_recordings(recordings, channels=channels, timestamps=stamps,
                                        labels=labels, n_steps=n_steps, source=str(p), meta=meta)

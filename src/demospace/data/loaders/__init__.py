"""Dataset loaders: each returns :class:`~demospace.data.trajectories.Trajectories`.

``load(source)`` picks the loader from `format` or from the source itself:
``.npz`` -> npz, a folder of ``.csv`` files (or one ``.csv``) -> csv, ``.hdf5`` /
``.h5`` -> robomimic, a parquet file or a folder with parquet files -> lerobot, and
``lasa:<Shape>`` (or ``lasa:all``) -> LASA.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

from demospace.data.loaders.csv import load_csv_folder
from demospace.data.loaders.lasa import lasa_shapes, load_lasa
from demospace.data.loaders.lerobot import load_lerobot
from demospace.data.loaders.npz import load_npz
from demospace.data.loaders.robomimic import load_robomimic
from demospace.data.trajectories import DEFAULT_STEPS, Trajectories
from demospace.errors import DataError

__all__ = [
    "FORMATS",
    "detect_format",
    "lasa_shapes",
    "load",
    "load_csv_folder",
    "load_lasa",
    "load_lerobot",
    "load_npz",
    "load_robomimic",
]

FORMATS: tuple[str, ...] = ("npz", "csv", "robomimic", "lerobot", "lasa")

_LOADERS: dict[str, Callable[..., Trajectories]] = {
    "npz": load_npz,
    "csv": load_csv_folder,
    "robomimic": load_robomimic,
    "lerobot": load_lerobot,
    "lasa": load_lasa,
}
_ALIASES = {"hdf5": "robomimic", "h5": "robomimic", "parquet": "lerobot"}
_SUFFIXES = {".npz": "npz", ".csv": "csv", ".hdf5": "robomimic", ".h5": "robomimic",
             ".parquet": "lerobot"}


def _is_lasa(source: str | Path) -> bool:
    return isinstance(source, str) and source.strip().lower().startswith("lasa:")


def detect_format(source: str | Path) -> str:
    """The name (one of :data:`FORMATS`) of the loader that reads `source`."""
    if _is_lasa(source):
        return "lasa"
    p = Path(source).expanduser()
    known = ", ".join(FORMATS)
    if not p.exists():
        raise DataError(f"{p}: not found. Check the path (for LASA write 'lasa:<Shape>', "
                        "e.g. 'lasa:Angle').")
    if p.is_file():
        fmt = _SUFFIXES.get(p.suffix.lower())
        if fmt is None:
            raise DataError(f"{p}: cannot tell the format from the extension {p.suffix!r}. "
                            f"Use .npz, .csv, .hdf5/.h5 or .parquet, or pass format=<one of "
                            f"{known}>.")
        return fmt
    if (p / "meta" / "info.json").is_file() or any((p / "data").rglob("*.parquet")):
        return "lerobot"
    if any(f.suffix.lower() == ".csv" for f in p.iterdir() if f.is_file()):
        return "csv"
    if any(p.rglob("*.parquet")):
        return "lerobot"
    raise DataError(f"{p}: the folder has no .csv or .parquet files, so its format cannot be "
                    f"detected. Point at a data file or pass format=<one of {known}>.")


def load(
    source: str | Path,
    format: str | None = None,
    n_steps: int = DEFAULT_STEPS,
    **options: Any,
) -> Trajectories:
    """Load a dataset with the loader named by `format` (one of :data:`FORMATS`), or
    the one detected from `source`; `options` go to that loader (e.g. ``key="test"``)."""
    if format is None:
        fmt = detect_format(source)
    else:
        fmt = _ALIASES.get(str(format).strip().lower(), str(format).strip().lower())
        if fmt not in _LOADERS:
            raise DataError(f"unknown dataset format {format!r}. Known formats: "
                            f"{', '.join(FORMATS)}.")
    loader = _LOADERS[fmt]
    params = inspect.signature(loader).parameters
    first = next(iter(params))
    bad = sorted(k for k in options if k not in params or k == first)
    if bad:
        accepted = [k for k in params if k not in (first, "n_steps")]
        raise DataError(f"{fmt} loader: unknown option(s) {bad}. Accepted options: {accepted}.")
    if fmt == "lasa":
        shape = str(source).strip()
        if _is_lasa(shape):
            shape = shape.split(":", 1)[1].strip()
        shapes = [x.strip() for x in shape.split(",")]
        return load_lasa(shapes[0] if len(shapes) == 1 else shapes, n_steps=n_steps, **options)
    return loader(source, n_steps=n_steps, **options)

"""Load a folder of ``.csv`` files, one demonstration per file (no pandas needed)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.trajectories import DEFAULT_STEPS, Trajectories
from demospace.errors import DataError

TIME_COLUMNS = ("t", "time", "timestamp")


def _csv_files(p: Path) -> list[Path]:
    if not p.exists():
        raise DataError(f"{p}: folder not found. Check the path.")
    if p.is_file():
        if p.suffix.lower() != ".csv":
            raise DataError(f"{p}: is not a .csv file. Give a folder of .csv files, one "
                            "demonstration per file.")
        return [p]
    files = sorted((f for f in p.iterdir() if f.is_file() and f.suffix.lower() == ".csv"),
                   key=lambda f: f.name)
    if not files:
        raise DataError(f"{p}: the folder has no .csv files (empty dataset). Put one "
                        "demonstration per .csv file (header row, a time column, channels).")
    return files


def _read_header(f: Path, reader: Any) -> list[str]:
    for row in reader:
        if any(cell.strip() for cell in row):
            header = [cell.strip() for cell in row]
            break
    else:
        raise DataError(f"{f}: the file is empty. It needs a header row naming the columns "
                        "(e.g. time,x,y) followed by one row per sample.")
    if any(not h for h in header):
        raise DataError(f"{f}, line {reader.line_num}: the header has an empty column name "
                        f"({header}). Name every column.")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise DataError(f"{f}, line {reader.line_num}: duplicate column names {dup} in the "
                        "header. Make the column names unique.")
    if len(header) == 1 and any(sep in header[0] for sep in ";\t|"):
        raise DataError(f"{f}, line {reader.line_num}: the header {header[0]!r} looks "
                        "separated by ';', tabs or '|'. Use commas to separate the columns.")
    return header


def _parse_file(
    f: Path, columns: Sequence[str], time_col: str | None, expected_header: list[str] | None
) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    """Parse one file; return its values (T, D), timestamps (T,) or None, and header."""
    try:
        with f.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = _read_header(f, reader)
            if expected_header is not None and sorted(header) != sorted(expected_header):
                raise DataError(f"{f}: has columns {header} but the first file has "
                                f"{expected_header} (inconsistent channels). Give every file "
                                "the same columns, or pass channels=[...] to select them.")
            wanted = list(columns) + ([time_col] if time_col is not None else [])
            missing = [c for c in wanted if c not in header]
            if missing:
                raise DataError(f"{f}: missing column(s) {missing}; the file has columns "
                                f"{header}. Rename the columns or pass channels=[...] / "
                                "time_column=... to select the ones to load.")
            idx = [header.index(c) for c in columns]
            t_idx = header.index(time_col) if time_col is not None else None
            rows: list[list[float]] = []
            times: list[float] = []
            prev_t, prev_line = None, 0
            for row in reader:
                line = reader.line_num
                if not any(cell.strip() for cell in row):
                    continue  # blank line
                if len(row) != len(header):
                    raise DataError(f"{f}, line {line}: has {len(row)} values but the header "
                                    f"has {len(header)} columns. Give every row one value per "
                                    "column.")
                vals = []
                for name, j in zip(list(columns) + ([time_col] if t_idx is not None else []),
                                   idx + ([t_idx] if t_idx is not None else []), strict=True):
                    cell = row[j].strip()
                    try:
                        if "_" in cell:  # Python's 1_000; a CSV writer never writes it (a typo, or a name)
                            raise ValueError(cell)
                        x = float(cell)
                    except ValueError:
                        raise DataError(f"{f}, line {line}, column {name!r}: {cell!r} is not a "
                                        "number. Fix or remove this row.") from None
                    if not math.isfinite(x):
                        raise DataError(f"{f}, line {line}, column {name!r}: value {cell!r} is "
                                        "NaN or infinite. Interpolate or drop the missing "
                                        "samples before loading.")
                    vals.append(x)
                if t_idx is not None:
                    t = vals.pop()
                    if prev_t is not None and t <= prev_t:
                        raise DataError(f"{f}, line {line}: time {t!r} in column {time_col!r} "
                                        f"is not greater than {prev_t!r} on line {prev_line} "
                                        "(time must be strictly increasing). Sort the rows by "
                                        "time and drop duplicated timestamps.")
                    prev_t, prev_line = t, line
                    times.append(t)
                rows.append(vals)
    except UnicodeDecodeError:
        raise DataError(f"{f}: is not a UTF-8 text file. Save it as UTF-8 CSV.") from None
    except csv.Error as exc:
        raise DataError(f"{f}: malformed CSV ({exc}). Save it as plain comma-separated "
                        "values.") from None
    except OSError as exc:
        raise DataError(f"{f}: cannot be read ({exc.strerror or exc}).") from None
    if len(rows) < 2:
        raise DataError(f"{f}: has {len(rows)} data row(s); at least 2 samples are needed to "
                        "interpolate. Remove this file or record the demonstration for longer.")
    values = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(columns))
    return values, (np.asarray(times) if t_idx is not None else None), header


def load_csv_folder(
    folder: str | Path,
    time_column: str | None = None,
    channels: Sequence[str] | None = None,
    n_steps: int = DEFAULT_STEPS,
) -> Trajectories:
    """Load every ``.csv`` file of `folder` (sorted by name) as one demonstration.

    Each file has a header row, an optional time column (`time_column`, or when None
    the first of ``t``, ``time``, ``timestamp``, case-insensitive; without one samples
    are taken as equally spaced) and numeric channel columns (`channels`, default all
    other columns of the first file). Labels are the file stems. A single ``.csv``
    file is also accepted.
    """
    p = Path(folder).expanduser()
    files = _csv_files(p)
    first = files[0]
    try:
        with first.open(newline="", encoding="utf-8-sig") as fh:
            header = _read_header(first, csv.reader(fh))
    except UnicodeDecodeError:
        raise DataError(f"{first}: is not a UTF-8 text file. Save it as UTF-8 CSV.") from None
    except csv.Error as exc:
        raise DataError(f"{first}: malformed CSV ({exc}).") from None
    if time_column is None:
        lower = {h.lower(): h for h in header}
        time_col = next((lower[c] for c in TIME_COLUMNS if c in lower), None)
    else:
        time_col = str(time_column)
        if time_col not in header:
            raise DataError(f"{first}: has no time column {time_col!r}; its columns are "
                            f"{header}. Pass time_column=<one of them>, or None to auto-detect "
                            f"({', '.join(TIME_COLUMNS)}).")
    if channels is None:
        cols = [h for h in header if h != time_col]
        expected = header
        if not cols:
            raise DataError(f"{first}: has no channel columns besides the time column "
                            f"{time_col!r}. Add at least one numeric column.")
    else:
        cols = [str(c) for c in channels]
        expected = None
        if not cols:
            raise DataError(f"{p}: channels=[] selects no columns. Name at least one column.")
        if time_col in cols:
            raise DataError(f"{p}: column {time_col!r} is the time column and cannot also be a "
                            "channel. Remove it from channels or pass another time_column.")
    recordings, stamps = [], []
    for f in files:
        v, t, _ = _parse_file(f, cols, time_col, expected)
        recordings.append(v)
        stamps.append(t)
    meta: dict[str, Any] = {"format": "csv", "time_column": time_col,
                            "files": [f.name for f in files]}
    return Trajectories.from_recordings(
        recordings, channels=cols, timestamps=stamps if time_col is not None else None,
        labels=[f.stem for f in files], n_steps=n_steps, source=str(p), meta=meta)

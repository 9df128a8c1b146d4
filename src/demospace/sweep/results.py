"""results.csv (and results.parquet when pyarrow is installed): one row per trial.

Columns: trial, status, every swept key (dotted, e.g. `model.beta`), seed, the final
metrics of each split as `<split>_<metric>` (train_armse, val_armse, val_rate_bits ...),
steps, train_seconds (the trainer's own time), wall_seconds (all attempts), attempts,
error, folder (relative to the sweep folder).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from demospace.errors import DemospaceError
from demospace.io_atomic import atomic_write_bytes

RESULTS = "results.csv"
PARQUET = "results.parquet"
#: per-split metrics in the order they appear as columns (others follow, sorted)
METRIC_ORDER = ("n", "armse", "rmse", "rate_bits", "kl_nats", "log2_kl_nats")
SPLIT_ORDER = ("train", "val")


def _cell(value: Any) -> Any:
    """A CSV-ready value: scalars as they are, lists and mappings as JSON."""
    if isinstance(value, list | tuple | dict):
        return json.dumps(value, separators=(",", ":"))
    return value


def trial_row(trial_id: str, params: Mapping[str, Any], seed: int, folder: str,
              state: Mapping[str, Any] | None, metrics: Mapping[str, Any] | None) -> dict[str, Any]:
    """One results row from a trial's record (trial.json) and metrics (metrics.json)."""
    status = (state or {}).get("status", "pending")
    row: dict[str, Any] = {"trial": trial_id, "status": status}
    row.update({k: _cell(v) for k, v in params.items()})
    row["seed"] = seed
    if metrics and status == "finished":
        for split, scores in (metrics.get("splits") or {}).items():
            for name, value in scores.items():
                row[f"{split}_{name}"] = value
        training = metrics.get("training") or {}
        row["steps"] = training.get("steps")
        row["train_seconds"] = training.get("seconds")
    row["wall_seconds"] = (state or {}).get("wall_seconds")
    row["attempts"] = len((state or {}).get("attempts", []))
    row["error"] = (state or {}).get("error")
    row["folder"] = folder
    return row


def _metric_sort(col: str) -> tuple[int, int, str]:
    split, _, name = col.partition("_")
    s = SPLIT_ORDER.index(split) if split in SPLIT_ORDER else len(SPLIT_ORDER)
    m = METRIC_ORDER.index(name) if name in METRIC_ORDER else len(METRIC_ORDER)
    return s, m, col


def columns(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[str]:
    """The results columns for `rows` of a sweep over `keys`, in a stable order."""
    head = ["trial", "status", *keys, "seed"]
    tail = ["steps", "train_seconds", "wall_seconds", "attempts", "error", "folder"]
    seen = {c for r in rows for c in r} - set(head) - set(tail)
    return [*head, *sorted(seen, key=_metric_sort), *tail]


def write_results(folder: Path, rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> Path:
    """Write results.csv atomically (and results.parquet if pyarrow is available); return the CSV path."""
    cols = columns(rows, keys)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: "" if row.get(c) is None else row.get(c) for c in cols})
    path = Path(folder) / RESULTS
    atomic_write_bytes(path, buf.getvalue().encode())
    return path


def write_parquet(folder: Path) -> Path | None:
    """results.parquet beside results.csv, when pyarrow is installed (demospace[formats])."""
    try:
        import pyarrow.csv as pa_csv
        import pyarrow.parquet as pq
    except ImportError:
        return None
    path = Path(folder) / PARQUET
    try:
        pq.write_table(pa_csv.read_csv(Path(folder) / RESULTS), path)
    except Exception:  # the CSV is the record; a parquet copy that cannot be made is left out
        path.unlink(missing_ok=True)
        return None
    return path


def _parse(text: str) -> Any:
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text in ("True", "False"):
        return text == "True"
    return text


def read_results(folder: Path) -> list[dict[str, Any]]:
    """The rows of a sweep folder's results.csv, numbers parsed, empty cells as None."""
    path = Path(folder) / RESULTS
    if not path.is_file():
        raise DemospaceError(f"{path}: no results.csv; is {folder} a sweep folder? Run "
                             "`demospace sweep SWEEP.yaml` first.")
    with path.open(newline="") as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]

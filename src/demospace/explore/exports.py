"""Reading an explorer export back: the model it came from and its latent.

The explorer's Export writes a JSON document (``kind: demospace-trajectory``, see
`Explorer.export_document`) and/or a CSV (columns time, [time_s], the channels, z1..zk,
model_id). `read_export` turns either into the `ModelSource` it names (a library entry,
``model_id: library:<name>``, else a model folder) and the latent, so a later step
(`demospace robot plan <export>`) runs exactly that motion:

    src, z = read_export("exports/fork_20250101-120000_001.json")
    check_latent(src, z)            # the box and limits that apply now
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from demospace.explore.core import EXPORT_KIND
from demospace.explore.errors import ExplorerError
from demospace.library.errors import SafetyError
from demospace.library.registry import Library
from demospace.library.source import ModelSource, check_latent_values, open_source

#: suffixes of the files the explorer exports
EXPORT_SUFFIXES = (".json", ".csv")
_Z_COLUMN = re.compile(r"^z(\d+)$")


def is_export(path: str | Path) -> bool:
    """Whether `path` is a file an explorer export could be (.json or .csv); says nothing of its content."""
    p = Path(path)
    return p.is_file() and p.suffix.lower() in EXPORT_SUFFIXES


def read_export(path: str | Path, library: str | Path | Library | None = None,
                verify: bool = True) -> tuple[ModelSource, np.ndarray]:
    """(the model source an explorer export names, its latent z (d,)).

    ``model_id: library:<name>`` opens the entry in `library` when given, else in the library
    the export was made from (JSON) when it still exists, else in $DEMOSPACE_LIBRARY (or
    ~/.demospace/library); any other model_id is a model folder (`open_source`, so the model
    folder inside an entry opens as the entry). With `verify` (default), the model must still
    decode the exported trajectory (a different model under the same name is refused with a
    `SafetyError`). The latent is not checked against the box here: that is the caller's
    `check_latent(src, z)`, so an explicit override stays possible."""
    p = Path(path)
    if not p.is_file():
        raise ExplorerError(f"{p}: no such export file (the explorer writes .json and .csv files into its "
                            "--export-dir).")
    if p.suffix.lower() == ".json":
        doc = _read_json(p)
    elif p.suffix.lower() == ".csv":
        doc = _read_csv(p)
    else:
        raise ExplorerError(f"{p}: not an explorer export; give the .json or .csv file its Export wrote.")
    model_id = doc["model_id"]
    if model_id.startswith("library:"):
        lib = library
        if lib is None and doc.get("library") and Path(doc["library"]).is_dir():
            lib = Path(doc["library"])
        # an entry name only: a folder of that name in the working directory is not the entry (its box would
        # not apply); a removed entry is refused, never replaced by whatever else answers to the name
        name = model_id[len("library:"):]
        lib_obj = lib if isinstance(lib, Library) else Library(lib)
        if not lib_obj.has(name):
            raise ExplorerError(f"{p}: the export was made from the library entry {name!r}, which {lib_obj.root} "
                                "does not hold (removed, or another library): pass --library with the library it "
                                "came from, or export the motion again.")
        src = open_source(lib_obj.get(name).path)
    else:
        src = open_source(model_id, library)
    z = check_latent_values(doc["latent"], src.box.dim, f"{p}: latent")[0]
    if verify:
        _verify(p, src, z, doc)
    return src, z


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ExplorerError(f"{path}: not valid JSON ({exc}); give the file the explorer's Export wrote.") from None
    if not isinstance(doc, dict) or doc.get("kind") != EXPORT_KIND:
        raise ExplorerError(f"{path}: not an explorer export (no \"kind\": \"{EXPORT_KIND}\").")
    if not isinstance(doc.get("model_id"), str) or not isinstance(doc.get("latent"), list):
        raise ExplorerError(f"{path}: an explorer export needs model_id (text) and latent (numbers).")
    for key, ok, what in (("library", lambda v: v is None or isinstance(v, str), "a folder (text) or null"),
                          ("channels", lambda v: isinstance(v, list) and all(isinstance(c, str) for c in v),
                           "a list of channel names"),
                          ("trajectory", lambda v: isinstance(v, list), "a list of rows of numbers"),
                          ("time", lambda v: isinstance(v, list), "a list of numbers")):
        if key in doc and not ok(doc[key]):
            raise ExplorerError(f"{path}: {key} must be {what}; got {json.dumps(doc[key])[:80]}. Give the file the "
                                "explorer's Export wrote.")
    return doc


def _read_csv(path: Path) -> dict[str, Any]:
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ExplorerError(f"{path}: not a CSV file ({exc}).") from None
    names = list(rows[0]) if rows else []
    zcols = sorted((c for c in names if _Z_COLUMN.match(c)), key=lambda c: int(c[1:]))
    if not rows or "model_id" not in names or not zcols or "time" not in names:
        raise ExplorerError(f"{path}: not an explorer export CSV (it needs the columns time, z1..zk and model_id).")
    model_ids = {r["model_id"] for r in rows}
    if len(model_ids) != 1:
        raise ExplorerError(f"{path}: the rows name {len(model_ids)} models; an export holds one motion.")
    try:
        latents = {tuple(float(r[c]) for c in zcols) for r in rows}
        channels = [c for c in names if c not in ("time", "time_s", "model_id", *zcols)]
        trajectory = [[float(r[c]) for c in channels] for r in rows]
        times = [float(r["time"]) for r in rows]
    except (TypeError, ValueError):
        raise ExplorerError(f"{path}: a value in the export is not a number.") from None
    if len(latents) != 1:
        raise ExplorerError(f"{path}: the rows hold {len(latents)} different latents; an export holds one motion.")
    return {"model_id": model_ids.pop(), "latent": list(latents.pop()), "channels": channels,
            "trajectory": trajectory, "time": times}


def _verify(path: Path, src: ModelSource, z: np.ndarray, doc: dict[str, Any]) -> None:
    """Refuse an export whose trajectory the model no longer decodes (another model under that name)."""
    from demospace.trained import load_model

    if "trajectory" not in doc or "time" not in doc:
        return
    trained = load_model(src.model_folder)
    try:
        want = np.asarray(doc["trajectory"], dtype=float)
        times = np.asarray(doc["time"], dtype=float)
    except (TypeError, ValueError):
        raise ExplorerError(f"{path}: the exported trajectory is not numeric.") from None
    if list(doc.get("channels", trained.channels)) != trained.channels or want.shape != (len(times),
                                                                                        len(trained.channels)):
        raise SafetyError(f"{path}: the export's channels {doc.get('channels')} do not match {src.model_id}'s "
                          f"{trained.channels}; it was made with another model.")
    got = trained.decode(z[None], times)[0]
    scale = max(float(np.abs(want).max(initial=0.0)), 1e-9)
    if not (np.isfinite(got).all() and np.allclose(got, want, rtol=1e-4, atol=1e-5 * scale)):
        raise SafetyError(f"{path}: {src.model_id} no longer decodes the exported trajectory (largest difference "
                          f"{float(np.nanmax(np.abs(got - want))):.3g}); the export was made with another model. "
                          "Export the motion again from the explorer.")

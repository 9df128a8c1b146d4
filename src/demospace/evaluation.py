"""What `demospace evaluate` scores a model on: data loaded in the right units, split like training.

Two guesses, both made here so every caller makes them the same way:

* units: a file that stores no normalisation, scored against a model trained on a
  file that did, holds values in the model's normalised units (`guess_units`);
* splits: the very dataset the model was trained on (same file and array key, or the
  same ``lasa:`` shape) is split as training split it, so the scores are the model's
  train and validation scores (`is_training_data`); any other data is one split ``data``.

Scores are in the model's normalised units; `with_millimetres` adds them in millimetres
where the normaliser knows the position scale (`mm_per_unit`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from demospace.data import Trajectories, load
from demospace.data.channels import POSITION, QUATERNION
from demospace.data.training_demos import training_split
from demospace.errors import DemospaceError

if TYPE_CHECKING:
    from demospace.trained import TrainedModel

#: accepted values of `units`: guess, physical units, or already in the model's normalised units
UNITS = ("auto", "physical", "normalized")


@dataclass(frozen=True)
class EvaluationData:
    """Named splits to score (Trajectories in physical units, tensors already normalised)
    and a note for the user when the units were guessed."""

    splits: dict[str, Trajectories | torch.Tensor]
    note: str | None = None


def _check_units(units: str) -> None:
    if units not in UNITS:
        raise DemospaceError(f"--units {units!r}: use auto, physical or normalized.")


def guess_units(units: str, file_has_stats: bool, trained_on_normalized_file: bool) -> str:
    """"physical" or "normalized" for `units` (one of `UNITS`); "auto" means normalised only when
    the file stores no normalisation but the model's training file did."""
    _check_units(units)
    if units == "auto":
        return "normalized" if trained_on_normalized_file and not file_has_stats else "physical"
    return units


def is_training_data(data: str | Path, key: str | None, section: Mapping[str, Any]) -> bool:
    """Whether `data` (with array `key`) is the very dataset described by a model config's
    ``data`` `section`: the same ``lasa:`` name, or the same file with the same key."""
    source = str(section.get("source", ""))
    if source.lower().startswith("lasa:") or str(data).lower().startswith("lasa:"):
        return str(data).lower() == source.lower()
    try:
        same_file = Path(data).resolve() == Path(source).resolve()
    except OSError:
        return False
    trained_key = (section.get("options") or {}).get("key", "train")
    return same_file and (key or "train") == trained_key


def evaluation_data(trained: TrainedModel, data: str | Path, key: str | None = None, fmt: str | None = None,
                    units: str = "auto") -> EvaluationData:
    """Load `data` (file, folder or ``lasa:<Shape>``; `key` and loader `fmt` as for
    `demospace.data.load`) on `trained`'s time grid and name its splits: ``data`` for values
    in normalised units or data the model was not trained on, else ``train`` / ``val`` split
    as training did (just ``data`` when training held nothing out)."""
    _check_units(units)  # before the (possibly slow) load
    section = trained.config.get("data") or {}
    traj = load(str(data), format=fmt, n_steps=trained.n_steps, **({"key": key} if key is not None else {}))
    has_stats = traj.meta.get("file_normalization") is not None
    guessed = units == "auto"
    units = guess_units(units, has_stats, section.get("file_normalization") is not None)
    if units == "normalized":
        # the model's channel and timestep checks before any torch op (a wrong channel count
        # would otherwise surface as a convolution shape error)
        values = trained._values(traj)
        raw = trained.normalizer.transform(values) if has_stats else values
        note = (f"{data} stores no normalisation; its values are taken to be in the model's normalised "
                "units, like its training file (--units physical to override).") if guessed else None
        return EvaluationData({"data": torch.from_numpy(np.asarray(raw, dtype=np.float32))}, note)
    val_fraction = float(section.get("val_fraction", 0) or 0)
    if val_fraction > 0 and is_training_data(data, key, section):
        train, val = training_split(traj, val_fraction, int(section.get("split_seed", 0)))
        if val is not None:
            return EvaluationData({"train": train, "val": val})
    return EvaluationData({"data": traj})


#: score keys that are distances in normalised units (and get a ``*_mm`` twin)
DISTANCES = ("armse", "rmse", "armse_warped", "rmse_warped")


def mm_per_unit(normalizer: Any) -> float | None:
    """Millimetres per normalised unit of A-RMSE / RMSE, or None when the normaliser does not know it.

    Known for pose data only: positions plus a quaternion, every channel one of the two, sharing
    the normaliser's one position factor (quaternions times its length_scale, so an orientation
    error counts as the displacement of a point at that lever arm). Poses are in metres by
    demospace's convention (`POSE_CHANNELS`, the length_scale in metres), so a distance d in
    normalised units is 1000 d / factor mm. Position-only data (LASA's handwriting, ...) has no
    stated unit, so it gets None rather than a guess."""
    roles = list(getattr(normalizer, "roles_", None) or [])
    scale = np.asarray(getattr(normalizer, "scale_", []), dtype=float)
    if (POSITION not in roles or QUATERNION not in roles or any(r not in (POSITION, QUATERNION) for r in roles)
            or scale.shape != (len(roles),)):
        return None
    pos = scale[[j for j, r in enumerate(roles) if r == POSITION]]
    quat = scale[[j for j, r in enumerate(roles) if r == QUATERNION]]
    factor = float(pos[0])
    lever = float(getattr(normalizer, "length_scale", 0.0))
    if not (np.isfinite(factor) and factor > 0 and np.allclose(pos, factor, rtol=1e-6)
            and np.allclose(quat, factor * lever, rtol=1e-6)):
        return None
    return 1000.0 / factor


def with_millimetres(scores: Mapping[str, Any], normalizer: Any) -> dict[str, Any]:
    """A copy of `scores` (``{"splits": {name: {"armse": ...}}}``) with ``armse_mm`` (and the
    other distances in mm) in each split and ``mm_per_unit`` at the top, when `mm_per_unit` knows it."""
    factor = mm_per_unit(normalizer)
    out = dict(scores)
    if factor is None:
        return out
    out["splits"] = {name: {**row, **{f"{k}_mm": row[k] * factor for k in DISTANCES if k in row}}
                     for name, row in (scores.get("splits") or {}).items()}
    out["mm_per_unit"] = factor
    return out

"""The one resolver of a model: every command that takes one (info, evaluate, report,
sweep-latent, search, sample, explore, export-onnx, robot plan) opens it here.

`open_source` resolves a model folder, an entry folder or an entry name to a
`ModelSource`: the model folder plus the latent box that applies to it (the
validated box and limits of a validated entry, else the default candidate box); the
model folder inside an entry opens as the entry, so its box cannot be bypassed.
`load_source` also loads the model; `check_latent` refuses latents outside a validated box.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.latent_box import LatentBox, default_box
from demospace.library.errors import LibraryError, SafetyError
from demospace.library.registry import ENTRY_JSON, MODEL_DIR, Library, LibraryEntry
from demospace.library.safety import SafetyLimits, trajectory_failures
from demospace.training import checkpoint as ckpt

if TYPE_CHECKING:
    from demospace.trained import TrainedModel


@dataclass
class ModelSource:
    """A model folder, or a library entry, with the latent box that applies to it."""

    model_folder: Path
    entry: LibraryEntry | None
    box: LatentBox
    box_note: str
    limits: SafetyLimits | None

    @property
    def validated(self) -> bool:
        return self.entry is not None and self.entry.validated

    @property
    def model_id(self) -> str:
        """``library:<name>`` for an entry, else the model folder's absolute path."""
        return f"library:{self.entry.name}" if self.entry is not None else str(self.model_folder.absolute())

    @property
    def library_root(self) -> Path | None:
        """The library folder holding the entry (None for a plain model folder)."""
        return None if self.entry is None else self.entry.path.absolute().parent


def open_source(source: str | Path | ModelSource, library: str | Path | Library | None = None,
                sigma: float = 3.0) -> ModelSource:
    """Resolve a model folder, an entry folder, or an entry name (in `library`, default
    $DEMOSPACE_LIBRARY or ~/.demospace/library) to the model and the box that applies.

    The box belongs to the model wherever it is reached from: the model folder inside a
    library entry (``<library>/<name>/model``) opens as that entry, validated box and limits
    included. A path wins over an entry name of the same spelling."""
    if isinstance(source, ModelSource):
        return source
    lib = library if isinstance(library, Library) else Library(library)
    p = Path(source)
    entry: LibraryEntry | None = None
    if (p / ENTRY_JSON).is_file():
        entry = LibraryEntry.read(p)
    elif (p / ckpt.CONFIG).is_file():
        entry = _enclosing_entry(p)
        if entry is None:
            try:
                dim = int(ckpt.read_config(p)["model"]["latent_dim"])
            except (KeyError, TypeError, ValueError):
                raise LibraryError(f"{p / ckpt.CONFIG}: no model.latent_dim; re-create the folder with "
                                   "`demospace train`.") from None
            box, note = default_box(p, dim, sigma)
            return ModelSource(p, None, box, f"not validated; {note}", None)
    elif lib.has(str(source)):
        entry = lib.get(str(source))
    elif p.is_dir():
        ckpt.read_config(p)  # a folder without config.json: the model folder reader says what is missing
        raise LibraryError(f"{p}: not a model folder.")
    else:
        names = lib.names()
        close = difflib.get_close_matches(str(source), names, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise LibraryError(f"{source}: no such model folder, library entry folder or entry of the library "
                           f"{lib.root} ({'entries: ' + ', '.join(names) if names else 'it is empty'}).{hint} "
                           "Train a model with `demospace train`, or pass --library (or set $DEMOSPACE_LIBRARY).")
    if entry.validated:
        rep = entry.report() or {}
        return ModelSource(entry.model_folder, entry, entry.box(), "validated box (section 5.4 checks)",
                           SafetyLimits.from_dict(rep["limits"], f"{entry.report_path}: limits"))
    box, note = default_box(entry.model_folder, entry.latent_dim, sigma)
    return ModelSource(entry.model_folder, entry, box, f"not validated; {note}", None)


def _enclosing_entry(folder: Path) -> LibraryEntry | None:
    """The library entry whose model folder `folder` is (``<entry>/model``), else None."""
    real = folder.resolve()
    parent = real.parent
    if real.name != MODEL_DIR or not (parent / ENTRY_JSON).is_file():
        return None
    entry = LibraryEntry.read(parent)
    return entry if entry.model_folder.resolve() == real else None


def load_source(source: str | Path | ModelSource, library: str | Path | Library | None = None,
                sigma: float = 3.0, device: str = "cpu") -> tuple[ModelSource, TrainedModel]:
    """`open_source`, then load its model onto `device` (`TrainedModel.load`: refuses non-finite
    weights)."""
    from demospace.trained import load_model

    src = open_source(source, library, sigma)
    return src, load_model(src.model_folder, device)


def check_latent(source: str | Path | ModelSource, z: Any, library: str | Path | Library | None = None,
                 trained: TrainedModel | None = None, check_trajectory: bool = True,
                 allow_outside_box: bool = False) -> list[str]:
    """Refuse latents outside a validated box (and, with `check_trajectory`, latents whose
    decoded trajectory breaks the entry's limits) with a `SafetyError` saying why.

    Plain model folders and unvalidated entries have no validated box: only the
    shape and finiteness of z are checked. z is (d,) or (N, d). `allow_outside_box` lets latents
    outside the box through (the entry's trajectory limits still apply: a motion outside the box is
    checked, not waved through). Returns how the latents leave the box that applies (the validated
    one, else the default candidate box; empty when inside), for the caller to record."""
    src = open_source(source, library)
    zs = check_latent_values(z, src.box.dim, "latent")
    per_row = [src.box.violations(row) for row in zs]
    outside = [v for bad in per_row for v in bad]
    if not src.validated:
        return outside
    name = src.entry.name if src.entry else str(src.model_folder)
    for row, bad in zip(zs, per_row, strict=True):
        if bad and not allow_outside_box:
            raise SafetyError(f"latent {np.round(row, 6).tolist()} is outside the validated box of {name!r} "
                              f"({'; '.join(bad)}). Choose a latent with {src.box.describe()} "
                              f"(`demospace library show {name}`).")
    if check_trajectory and src.limits is not None:
        from demospace.trained import load_model

        model = trained if trained is not None else load_model(src.model_folder)
        roles = list(getattr(model.normalizer, "roles_", []))
        traj = model.decode(zs)
        for row, tr in zip(zs, traj, strict=True):
            why = trajectory_failures(tr, model.channels, roles, src.limits)
            if why:
                raise SafetyError(f"latent {np.round(row, 6).tolist()} of {name!r}: the trajectory "
                                  f"{'; '.join(why)}. Choose another latent inside the validated box.")
    return outside


def check_latent_values(z: Any, dim: int, where: str = "latent") -> np.ndarray:
    """z as a float (N, dim) array; wrong shape or non-finite values are a `SafetyError`."""
    try:
        arr = np.asarray(z, dtype=float)
    except (TypeError, ValueError):
        raise SafetyError(f"{where}: expected {dim} numbers, got {z!r}.") from None
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise SafetyError(f"{where}: this model has {dim} latent dimensions; got shape "
                          f"{tuple(np.shape(z))}.")
    if not np.isfinite(arr).all():
        raise SafetyError(f"{where}: contains NaN or inf.")
    return arr

"""A folder-based library of trained models with task descriptions and validated latent boxes.

Layout of a library root (default ``$DEMOSPACE_LIBRARY`` or ``~/.demospace/library``)::

    <root>/<name>/entry.json            name, task, tags, dataset, family, created, validation summary
    <root>/<name>/model/                a copy of the model folder (no optimiser checkpoint)
    <root>/<name>/demos.npz             training demonstrations (physical units) and their latents, if loadable
    <root>/<name>/validation/report.json, regions.png   written by `validate`

Entries are written to a temporary folder and renamed into place, so a crash
never leaves half an entry. Nothing is pickled.
"""

from __future__ import annotations

import difflib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demospace.library.box import LatentBox, check_latent_values, default_box
from demospace.library.errors import LibraryError, SafetyError
from demospace.library.safety import SafetyLimits, trajectory_failures
from demospace.training import checkpoint as ckpt

ENTRY_JSON, MODEL_DIR, DEMOS, VALIDATION_DIR = "entry.json", "model", "demos.npz", "validation"
_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,63}$")
_COPY = (ckpt.CONFIG, ckpt.WEIGHTS, ckpt.NORMALIZER, ckpt.METRICS, ckpt.LOG)


def default_root() -> Path:
    """``$DEMOSPACE_LIBRARY`` or ``~/.demospace/library``."""
    env = os.environ.get("DEMOSPACE_LIBRARY")
    return Path(env) if env else Path.home() / ".demospace" / "library"


def slug(text: str) -> str:
    """A valid entry name made from `text` (lower case, [a-z0-9._-])."""
    s = re.sub(r"[^a-z0-9._-]+", "-", text.lower()).strip("-._")
    return (s or "model")[:64]


@dataclass
class LibraryEntry:
    """One model of the library; `path` is its folder."""

    name: str
    path: Path
    task: str = ""
    tags: list[str] = field(default_factory=list)
    dataset: str = ""
    family: str = ""
    latent_dim: int = 0
    channels: list[str] = field(default_factory=list)
    created: str = ""
    source: str = ""
    validation: dict[str, Any] | None = None

    @property
    def model_folder(self) -> Path:
        return self.path / MODEL_DIR

    @property
    def report_path(self) -> Path:
        return self.path / VALIDATION_DIR / "report.json"

    @property
    def validated(self) -> bool:
        return bool(self.validation) and self.report_path.exists()

    def report(self) -> dict[str, Any] | None:
        """The validation report, or None when the entry is not validated."""
        if not self.validated:
            return None
        try:
            return json.loads(self.report_path.read_text())
        except json.JSONDecodeError:
            raise LibraryError(f"{self.report_path}: damaged validation report; run "
                               f"`demospace library validate {self.name}` again.") from None

    def box(self, sigma: float = 3.0) -> LatentBox:
        """The validated box, or the default candidate box when not validated."""
        rep = self.report()
        if rep is not None:
            return LatentBox.from_dict(rep["validated_box"], f"{self.report_path}: validated_box")
        return default_box(self.model_folder, self.latent_dim, sigma)[0]

    def limits(self) -> SafetyLimits | None:
        rep = self.report()
        return None if rep is None else SafetyLimits.from_dict(rep["limits"], f"{self.report_path}: limits")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "demospace-library-entry", "version": 1, "name": self.name, "task": self.task,
                "tags": self.tags, "dataset": self.dataset, "family": self.family,
                "latent_dim": self.latent_dim, "channels": self.channels, "created": self.created,
                "source": self.source, "validation": self.validation}

    @classmethod
    def read(cls, folder: Path) -> LibraryEntry:
        path = folder / ENTRY_JSON
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise LibraryError(f"{folder}: not a library entry ({ENTRY_JSON} is missing).") from None
        except json.JSONDecodeError as exc:
            raise LibraryError(f"{path}: not valid JSON ({exc}); remove the entry and add it again.") from None
        if not isinstance(d, dict) or d.get("kind") != "demospace-library-entry":
            raise LibraryError(f"{path}: not a demospace library entry.")
        keys = ("task", "tags", "dataset", "family", "latent_dim", "channels", "created", "source", "validation")
        return cls(name=str(d.get("name", folder.name)), path=folder, **{k: d[k] for k in keys if k in d})

    def write(self) -> None:
        ckpt.atomic_write_json(self.path / ENTRY_JSON, self.to_dict())

    def summary(self) -> str:
        state = "validated" if self.validated else "not validated"
        tags = f" [{', '.join(self.tags)}]" if self.tags else ""
        return f"{self.name:<24} {self.family:<14} d={self.latent_dim}  {state:<13} {self.task}{tags}"


class Library:
    """The registry: `add`, `get`, `entries`, `remove`, `validate`, `search`."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else default_root()

    def __repr__(self) -> str:
        return f"Library({str(self.root)!r})"

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if (p / ENTRY_JSON).is_file())

    def entries(self) -> list[LibraryEntry]:
        return [LibraryEntry.read(self.root / n) for n in self.names()]

    def get(self, name: str) -> LibraryEntry:
        folder = self.root / str(name)
        if not _NAME.match(str(name)) or not (folder / ENTRY_JSON).is_file():
            names = self.names()
            close = difflib.get_close_matches(str(name), names, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            known = f" Entries: {', '.join(names)}." if names else " The library is empty."
            raise LibraryError(f"no library entry {name!r} in {self.root}.{hint}{known} "
                               "Add one with `demospace library add MODEL --task ...`.")
        return LibraryEntry.read(folder)

    def add(self, model: str | Path, task: str, tags: Iterable[str] = (), name: str | None = None,
            dataset: str | None = None, demos: bool = True) -> LibraryEntry:
        """Copy model folder `model` into the library with its task description and tags."""
        from demospace.trained import load_model

        folder = Path(model)
        trained = load_model(folder)  # refuses missing or foreign folders with a clear message
        if not task or not task.strip():
            raise LibraryError("--task is required: say what the model does, e.g. \"pick up banana slice\".")
        name = name or slug(folder.resolve().name)
        if not _NAME.match(name):
            raise LibraryError(f"entry name {name!r}: use 1-64 characters a-z 0-9 . _ -, starting with a "
                               f"letter or digit (e.g. {slug(name)!r}).")
        if (self.root / name).exists():
            raise LibraryError(f"library entry {name!r} already exists in {self.root}; choose another --name "
                               f"or `demospace library remove {name}` first.")
        data = trained.config.get("data") or {}
        dataset = dataset or str(data.get("source", ""))
        if data.get("options"):
            dataset += " " + json.dumps(data["options"], sort_keys=True)
        tag_list = sorted({t.strip() for t in tags if t and t.strip()})
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=self.root, prefix=f".{name}."))
        try:
            (tmp / MODEL_DIR).mkdir()
            for f in _COPY:
                if (folder / f).exists():
                    shutil.copy2(folder / f, tmp / MODEL_DIR / f)
            if demos:
                _store_demos(trained, tmp / DEMOS)
            entry = LibraryEntry(name=name, path=tmp, task=task.strip(), tags=tag_list, dataset=dataset.strip(),
                                 family=trained.family, latent_dim=trained.latent_dim,
                                 channels=trained.channels, created=time.strftime("%Y-%m-%dT%H:%M:%S"),
                                 source=str(folder.resolve()))
            entry.write()
            os.replace(tmp, self.root / name)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        entry.path = self.root / name
        return entry

    def remove(self, name: str) -> None:
        entry = self.get(name)
        trash = self.root / f".{entry.name}.removing.{os.getpid()}"
        os.replace(entry.path, trash)
        shutil.rmtree(trash, ignore_errors=True)

    def validate(self, name: str, limits: SafetyLimits, n_samples: int = 10_000, seed: int = 0,
                 sigma: float = 3.0, box: LatentBox | None = None) -> tuple[LibraryEntry, Any]:
        """Validate an entry against `limits`; writes validation/report.json + regions.png and
        records the validated box in entry.json. Returns the entry and the `ValidationResult`."""
        from demospace.library.report import write_report
        from demospace.library.validate import validate_model
        from demospace.trained import load_model

        entry = self.get(name)
        trained = load_model(entry.model_folder)
        note = "given"
        if box is None:
            box, note = default_box(entry.model_folder, trained.latent_dim, sigma)
        result = validate_model(trained, limits, box, n_samples=n_samples, seed=seed)
        tmp = entry.path / f".{VALIDATION_DIR}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        write_report(result, tmp, {"entry": entry.name, "candidate_box_from": note,
                                   "created": time.strftime("%Y-%m-%dT%H:%M:%S")})
        final = entry.path / VALIDATION_DIR
        old = entry.path / f".{VALIDATION_DIR}.old"
        shutil.rmtree(old, ignore_errors=True)
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
        entry.validation = {"validated_box": result.validated.to_dict(), "limits": limits.to_dict(),
                            "failure_fraction": result.failure_fraction,
                            "volume_fraction": result.validated.volume_fraction(result.candidate),
                            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
        entry.write()
        return entry, result

    def search(self, text: str | None = None, tags: Sequence[str] = ()) -> list[LibraryEntry]:
        """Entries whose name, task or dataset contains `text` (case-insensitive) and that
        carry every tag in `tags`."""
        needle = (text or "").lower().strip()
        want = {t.lower().strip() for t in tags if t.strip()}
        out = []
        for e in self.entries():
            hay = " ".join([e.name, e.task, e.dataset, *e.tags]).lower()
            if needle and not all(w in hay for w in needle.split()):
                continue
            if not want <= {t.lower() for t in e.tags}:
                continue
            out.append(e)
        return out


def _store_demos(trained: Any, path: Path) -> bool:
    """Save the training split (physical units), its latents and labels; False when the
    training data cannot be loaded from the model's config (e.g. the file moved)."""
    loaded = load_training_demos(trained)
    if loaded is None:
        return False
    values, labels = loaded
    mu, _ = trained.encode(values)
    np.savez_compressed(path, trajectories=values.astype(np.float32), latents=mu.astype(np.float32),
                        labels=np.asarray(labels, dtype=str))
    return True


def load_training_demos(trained: Any) -> tuple[np.ndarray, list[str]] | None:
    """(values (N, T, D) physical, labels) of the model's training split, or None when the
    data named in its config cannot be loaded."""
    from demospace.config import from_mapping
    from demospace.errors import DemospaceError
    from demospace.training.run import DataConfig, load_data, split_data

    raw = dict(trained.config.get("data") or {})
    fields = set(DataConfig.__dataclass_fields__)
    try:
        cfg = from_mapping(DataConfig, {k: v for k, v in raw.items() if k in fields}, "data")
        data = load_data(cfg)
        train, _ = split_data(cfg, data)
    except (DemospaceError, OSError, ValueError, KeyError):
        return None
    if train.n_steps != trained.n_steps or list(train.channels) != trained.channels:
        return None
    labels = list(train.labels) if train.labels else [f"demo {i}" for i in range(train.n)]
    return np.asarray(train.values, dtype=np.float64), labels


# --- what the explorer, `sample` and `export-onnx` open ---------------------------------------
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
        return f"library:{self.entry.name}" if self.entry is not None else str(self.model_folder)


def open_source(source: str | Path | ModelSource, library: str | Path | Library | None = None,
                sigma: float = 3.0) -> ModelSource:
    """Resolve a model folder, an entry folder, or an entry name (in `library`)."""
    if isinstance(source, ModelSource):
        return source
    lib = library if isinstance(library, Library) else Library(library)
    p = Path(source)
    entry: LibraryEntry | None = None
    if (p / ENTRY_JSON).is_file():
        entry = LibraryEntry.read(p)
    elif (p / ckpt.CONFIG).is_file():
        try:
            dim = int(ckpt.read_config(p)["model"]["latent_dim"])
        except (KeyError, TypeError, ValueError):
            raise LibraryError(f"{p / ckpt.CONFIG}: no model.latent_dim; re-create the folder with "
                               "`demospace train`.") from None
        box, note = default_box(p, dim, sigma)
        return ModelSource(p, None, box, f"not validated; {note}", None)
    elif _NAME.match(str(source)) and (lib.root / str(source) / ENTRY_JSON).is_file():
        entry = lib.get(str(source))
    else:
        names = lib.names()
        raise LibraryError(f"{source}: neither a model folder (with {ckpt.CONFIG}) nor an entry of the library "
                           f"{lib.root} ({'entries: ' + ', '.join(names) if names else 'empty'}). Train a "
                           "model with `demospace train`, or pass --library.")
    if entry.validated:
        rep = entry.report() or {}
        return ModelSource(entry.model_folder, entry, entry.box(), "validated box (section 5.4 checks)",
                           SafetyLimits.from_dict(rep["limits"], f"{entry.report_path}: limits"))
    box, note = default_box(entry.model_folder, entry.latent_dim, sigma)
    return ModelSource(entry.model_folder, entry, box, f"not validated; {note}", None)


def check_latent(source: str | Path | ModelSource, z: Any, library: str | Path | Library | None = None,
                 trained: Any = None, check_trajectory: bool = True) -> None:
    """Refuse latents outside a validated box (and, with `check_trajectory`, latents whose
    decoded trajectory breaks the entry's limits) with a `SafetyError` saying why.

    Plain model folders and unvalidated entries have no validated box: only the
    shape and finiteness of z are checked. z is (d,) or (N, d)."""
    src = open_source(source, library)
    zs = check_latent_values(z, src.box.dim, "latent")
    if not src.validated:
        return
    name = src.entry.name if src.entry else str(src.model_folder)
    for row in zs:
        bad = src.box.violations(row)
        if bad:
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

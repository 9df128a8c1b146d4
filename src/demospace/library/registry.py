"""A folder-based library of trained models with task descriptions and validated latent boxes.

Layout of a library root (default ``$DEMOSPACE_LIBRARY`` or ``~/.demospace/library``)::

    <root>/<name>/entry.json            name, task, tags, dataset, family, created, validation summary
    <root>/<name>/model/                a copy of the model folder (no optimiser checkpoint)
    <root>/<name>/demos.npz             training demonstrations (physical units) and their latents, if loadable
    <root>/<name>/validation/report.json, regions.png   written by `validate`

Entries are written to a temporary folder and renamed into place, so a crash
never leaves half an entry; `validate` swaps in a new validation/ folder with the
checkpoint's crash-safe folder swap (`demospace.io_atomic.replace_folder`). Nothing
is pickled. Opening a model folder or an entry for use is `demospace.library.source`.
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
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.data.training_demos import Warn, load_training_demos, warn_user
from demospace.io_atomic import atomic_write_json, find_intact, replace_folder
from demospace.latent_box import LatentBox, LatentBoxError, default_box
from demospace.library.errors import LibraryError
from demospace.library.safety import SafetyLimits
from demospace.library.validate import ValidationResult, validate_model
from demospace.library.validation_report import REPORT_JSON, write_report
from demospace.training import checkpoint as ckpt

if TYPE_CHECKING:
    from demospace.trained import TrainedModel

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
        """validation/report.json, or the previous report a crash in the middle of `validate` left aside."""
        folder = find_intact(self.path / VALIDATION_DIR, REPORT_JSON) or self.path / VALIDATION_DIR
        return folder / REPORT_JSON

    @property
    def validated(self) -> bool:
        """Whether entry.json records a validation (its report must then be there: `report`)."""
        return bool(self.validation)

    def report(self) -> dict[str, Any] | None:
        """The validation report, or None when the entry is not validated. A validation that entry.json
        records but whose report is gone is a `LibraryError`, never an unvalidated entry (which has no box
        to enforce)."""
        if not self.validated:
            return None
        try:
            return json.loads(self.report_path.read_text())
        except FileNotFoundError:
            raise LibraryError(f"{self.report_path}: the validation report of {self.name!r} is missing, though "
                               f"{self.path / ENTRY_JSON} records a validation; its validated box cannot be "
                               f"enforced. Run `demospace library validate {self.name}` again.") from None
        except json.JSONDecodeError:
            raise LibraryError(f"{self.report_path}: damaged validation report; run "
                               f"`demospace library validate {self.name}` again.") from None

    def box(self, sigma: float = 3.0) -> LatentBox:
        """The validated box, or the default candidate box when not validated."""
        rep = self.report()
        if rep is not None:
            try:
                return LatentBox.from_dict(rep["validated_box"], f"{self.report_path}: validated_box")
            except LatentBoxError as exc:  # a damaged report is the library's problem, named as such
                raise LibraryError(f"{exc} Run `demospace library validate {self.name}` again.") from None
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
        atomic_write_json(self.path / ENTRY_JSON, self.to_dict())

    def summary(self) -> str:
        state = ("not validated" if not self.validated else
                 "validated" if self.report_path.is_file() else "report lost")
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

    def has(self, name: str) -> bool:
        """Whether `name` is a valid entry name with an entry in this library."""
        return bool(_NAME.match(str(name))) and (self.root / str(name) / ENTRY_JSON).is_file()

    def get(self, name: str) -> LibraryEntry:
        folder = self.root / str(name)
        if not self.has(name):
            names = self.names()
            close = difflib.get_close_matches(str(name), names, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            known = f" Entries: {', '.join(names)}." if names else " The library is empty."
            raise LibraryError(f"no library entry {name!r} in {self.root}.{hint}{known} "
                               "Add one with `demospace library add MODEL --task ...`.")
        return LibraryEntry.read(folder)

    def add(self, model: str | Path, task: str, tags: Iterable[str] = (), name: str | None = None,
            dataset: str | None = None, demos: bool = True, warn: Warn | None = None) -> LibraryEntry:
        """Copy model folder `model` into the library with its task description and tags.

        Refuses folders that are missing, foreign or hold non-finite weights (naming the file
        and tensor). The copy's config.json names its training data by absolute path; when that
        data cannot be loaded, the entry is added without demonstrations and `warn` (default:
        a `DataSourceWarning`) gets one line naming the path."""
        from demospace.trained import load_model

        folder = Path(model)
        trained = load_model(folder)  # refuses missing or foreign folders, and non-finite weights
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
            _portable_config(tmp / MODEL_DIR, trained.config)
            if demos:
                _store_demos(trained, tmp / DEMOS, warn_user if warn is None else warn)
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
                 sigma: float = 3.0, box: LatentBox | None = None) -> tuple[LibraryEntry, ValidationResult]:
        """Validate an entry against `limits`; writes validation/report.json + regions.png and
        records the validated box in entry.json. Returns the entry and the `ValidationResult`."""
        from demospace.trained import load_model

        entry = self.get(name)
        trained = load_model(entry.model_folder)
        note = "given"
        if box is None:
            box, note = default_box(entry.model_folder, trained.latent_dim, sigma)
        result = validate_model(trained, limits, box, n_samples=n_samples, seed=seed)
        with replace_folder(entry.path / VALIDATION_DIR) as tmp:  # a crash mid-swap keeps the old report findable
            write_report(result, tmp, {"entry": entry.name, "candidate_box_from": note,
                                       "created": time.strftime("%Y-%m-%dT%H:%M:%S")})
        entry.validation = {"validated_box": result.validated.to_dict(), "limits": limits.to_dict(),
                            "failure_fraction": result.failure_fraction,
                            "volume_fraction": result.validated.volume_fraction(result.candidate),
                            "timing": limits.timing()["mode"], "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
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


def _portable_config(copy: Path, config: dict[str, Any]) -> None:
    """Rewrite the copied config.json with the data source as the loaded model resolved it
    (absolute), so the entry does not depend on where the original folder was."""
    raw = ckpt.read_config(copy)
    source = (config.get("data") or {}).get("source")
    if isinstance(raw.get("data"), dict) and source is not None and raw["data"].get("source") != source:
        atomic_write_json(copy / ckpt.CONFIG, {**raw, "data": {**raw["data"], "source": source}})


def _store_demos(trained: TrainedModel, path: Path, warn: Warn) -> bool:
    """Save the training split (physical units), its latents and labels; False (and one line
    to `warn`) when the training data cannot be loaded from the model's config (e.g. the file moved)."""
    loaded = load_training_demos(trained, lambda why: warn(f"{why}; the entry is added without its training "
                                                           "demonstrations (the explorer will not show the "
                                                           "nearest one)."))
    if loaded is None:
        return False
    values, labels = loaded
    mu, _ = trained.encode(values)
    np.savez_compressed(path, trajectories=values.astype(np.float32), latents=mu.astype(np.float32),
                        labels=np.asarray(labels, dtype=str))
    return True

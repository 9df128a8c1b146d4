"""`Explorer`: what the explorer's web page asks the server for, without the HTTP.

Decodes latents through `demospace.trained.TrainedModel` (the one implementation
of normalisation and decoding), finds the nearest training demonstration, the
timing of TimewarpVAE models, checks the latent box and the safety limits, and
writes exports.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import re
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.channels import POSITION, QUATERNION, quaternion_order
from demospace.data.training_demos import load_training_demos
from demospace.errors import DemospaceError
from demospace.explore.errors import ExplorerError, RequestError
from demospace.io_atomic import atomic_write_new
from demospace.library.registry import DEMOS, ENTRY_JSON, Library
from demospace.library.safety import path_speed, trajectory_failures
from demospace.library.source import ModelSource, open_source
from demospace.training import checkpoint as ckpt

#: said with a decode or export after the entry's validation changed on disk
REVALIDATED = ("the library entry was validated again since the page loaded; this used its new box and limits. "
               "Reload the page to see them.")
#: the "kind" of an export's JSON document (read back by `demospace.explore.exports.read_export`)
EXPORT_KIND = "demospace-trajectory"


def _finite_list(arr: np.ndarray, digits: int = 9) -> list:
    return np.round(np.asarray(arr, dtype=float), digits).tolist()


class Explorer:
    """A model (folder or library entry) opened for interactive decoding."""

    def __init__(self, source: str | Path | ModelSource, library: str | Path | Library | None = None,
                 export_dir: str | Path = "exports", duration: float | None = None, demos: bool = True,
                 device: str = "cpu") -> None:
        from demospace.trained import load_model

        self.source = open_source(source, library)
        self.trained = load_model(self.source.model_folder, device)
        self.box = self.source.box
        self.limits = self.source.limits
        self.roles = list(getattr(self.trained.normalizer, "roles_", []) or ["other"] * len(self.trained.channels))
        self.export_dir = Path(export_dir)
        lim_dur = self.limits.duration if self.limits is not None else None
        self.duration = duration if duration is not None else lim_dur
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ExplorerError(f"--duration {self.duration}: must be a positive number of seconds.")
        if self.limits is not None:
            self.limits.check_playback(self.duration)  # its speeds and exported times must stay validated
        self.grid = np.linspace(0.0, 1.0, self.trained.n_steps)
        self._lock = threading.Lock()
        self._source_lock = threading.RLock()
        self._stamp = self._entry_stamp()
        self._model_stamp = self._model_files_stamp()
        #: counts the entry's re-reads (`refresh`), so that a cached page description can tell it is stale
        self.revision = 0
        self._counter = itertools.count(1)
        self.demo_values: np.ndarray | None = None
        self.demo_latents: np.ndarray | None = None
        self.demo_labels: list[str] = []
        self.demo_note = "demonstrations not loaded"
        self.demo_theta: np.ndarray | None = None
        #: one-line warnings for the person starting the explorer (e.g. training data not found)
        self.warnings: list[str] = []
        if demos:
            self._load_demos()

    # --- set-up ------------------------------------------------------------------------
    def _load_demos(self) -> None:
        entry = self.source.entry
        if entry is not None and (entry.path / DEMOS).is_file():
            with np.load(entry.path / DEMOS, allow_pickle=False) as f:
                self.demo_values = f["trajectories"].astype(np.float64)
                self.demo_latents = f["latents"].astype(np.float64)
                self.demo_labels = [str(s) for s in f["labels"]]
            self.demo_note = f"{len(self.demo_labels)} training demonstrations (stored in the library entry)"
        else:
            loaded = load_training_demos(self.trained, self.warnings.append)
            if loaded is None:
                why = self.warnings[-1] if self.warnings else "the data named in the model's config cannot be loaded"
                self.demo_note = f"training demonstrations not loaded ({why}); nearest-demonstration features are off"
                self.warnings[-1:] = [f"{why}; the explorer runs without the nearest training demonstration."]
                return
            self.demo_values, self.demo_labels = loaded
            self.demo_latents = self.trained.encode(self.demo_values)[0].astype(np.float64)
            self.demo_note = f"{len(self.demo_labels)} training demonstrations (from the model's data source)"
        if self.has_timing:
            import torch

            with torch.no_grad():
                theta = self.trained.model.timing(self.trained.normalize(self.demo_values))
            self.demo_theta = theta.numpy()

    @property
    def has_timing(self) -> bool:
        """TimewarpVAE with a learned warper: timing comes from a demonstration's warp."""
        return self.trained.model.has_timing

    @property
    def kind(self) -> str:
        """How the page plots: 'path2d', 'pose3d', 'path3d' or 'series'."""
        pos = [j for j, r in enumerate(self.roles) if r == POSITION]
        if len(pos) == 3 and self.roles.count(QUATERNION) >= 4:
            return "pose3d"
        if len(pos) == 3:
            return "path3d"
        if len(pos) == 2 or len(self.roles) == 2:
            return "path2d"
        return "series"

    def info(self) -> dict[str, Any]:
        """Everything the page needs once: model facts, box, limits, demonstration latents."""
        t = self.trained
        return {"model_id": self.source.model_id, "family": t.family, "latent_dim": t.latent_dim,
                "channels": t.channels, "roles": self.roles, "n_steps": t.n_steps, "kind": self.kind,
                "box": self.box.to_dict(), "box_note": self.source.box_note, "validated": self.source.validated,
                "limits": None if self.limits is None else self.limits.to_dict(),
                "task": self.source.entry.task if self.source.entry else "",
                "duration": self.duration, "has_timing": self.has_timing,
                "position_index": [j for j, r in enumerate(self.roles) if r == POSITION],
                "quaternion_index": quaternion_order(t.channels, self.roles) or [],
                "centre": _finite_list(self.box.centre),
                "demos": {"note": self.demo_note, "labels": self.demo_labels,
                          "latents": [] if self.demo_latents is None else _finite_list(self.demo_latents, 6)}}

    def _entry_stamp(self) -> tuple[Any, ...] | None:
        """What identifies the entry's validation on disk (entry.json and the report: inode, size, mtime)."""
        entry = self.source.entry
        if entry is None:
            return None
        out: list[Any] = []
        for path in (entry.path / ENTRY_JSON, entry.report_path):
            try:
                st = path.stat()
                out.append((st.st_ino, st.st_size, st.st_mtime_ns))
            except OSError:
                out.append(None)
        return tuple(out)

    def _model_files_stamp(self) -> tuple[Any, ...] | None:
        """What identifies the entry's model on disk (its config, weights and normalizer: inode, size, mtime);
        None for a model folder outside a library, whose box is the loaded model's own."""
        if self.source.entry is None:
            return None
        out: list[Any] = []
        for name in (ckpt.CONFIG, ckpt.WEIGHTS, ckpt.NORMALIZER):
            try:
                st = (self.source.model_folder / name).stat()
                out.append((st.st_ino, st.st_size, st.st_mtime_ns))
            except OSError:
                out.append(None)
        return tuple(out)

    def refresh(self) -> bool:
        """Re-read the library entry when its validation changed on disk since it was read (`demospace
        library validate` while the explorer runs): decodes and exports then use the box and limits that
        hold now. True when it changed. An entry that can no longer be read (removed, report lost) or whose
        new limits do not hold at this explorer's duration is a `RequestError` 409: nothing is exported; so is
        an entry whose model files were replaced (this explorer keeps decoding the model it loaded)."""
        with self._source_lock:
            if self._model_files_stamp() != self._model_stamp:
                # the box and limits on disk now belong to another model than the one this explorer decodes
                raise RequestError(409, f"the library entry's model ({self.source.model_folder}) was replaced on "
                                        "disk since the explorer started; it decodes the model it loaded, which the "
                                        "entry's validation no longer describes. Restart the explorer.")
            stamp = self._entry_stamp()
            if stamp == self._stamp:
                return False
            assert self.source.entry is not None
            try:
                src = open_source(self.source.entry.path)
                if src.limits is not None:
                    src.limits.check_playback(self.duration)
            except DemospaceError as exc:
                raise RequestError(409, f"the library entry changed on disk since the explorer started and cannot "
                                        f"be used as it is now: {exc} Restart the explorer.") from None
            self.source, self.box, self.limits, self._stamp = src, src.box, src.limits, stamp
            self.revision += 1
            return True

    # --- requests ------------------------------------------------------------------------
    def parse_z(self, payload: Any) -> np.ndarray:
        """The latent of a request body ``{"z": [...]}``; RequestError 400/422 when malformed."""
        if not isinstance(payload, dict) or "z" not in payload:
            raise RequestError(400, 'expected a JSON object {"z": [numbers]}.')
        z = payload["z"]
        d = self.trained.latent_dim
        if not isinstance(z, list) or len(z) != d:
            raise RequestError(400, f"z must be a list of {d} numbers (this model has {d} latent dimensions); "
                                    f"got {json.dumps(z)[:80]}.")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in z):
            raise RequestError(400, f"z must hold numbers only; got {json.dumps(z)[:80]}.")
        try:
            arr = np.asarray(z, dtype=float)
        except OverflowError:  # an integer beyond a float's range
            raise RequestError(400, "z holds a number too large for a float.") from None
        if not np.isfinite(arr).all():
            raise RequestError(400, "z contains NaN or infinity.")
        # far outside the box is a client error; slightly outside is decoded (and flagged)
        span = np.maximum(self.box.widths, 1e-9)
        if ((arr < self.box.lo - 10 * span) | (arr > self.box.hi + 10 * span)).any():
            raise RequestError(422, f"z is far outside the latent box ({self.box.describe()}).")
        return arr

    def decode(self, z: np.ndarray) -> dict[str, Any]:
        """The trajectory of one latent (physical units) with its speed, timing, box and
        safety status and the nearest training demonstration."""
        changed = self.refresh()
        traj = self._decoded(z)
        out: dict[str, Any] = {"z": _finite_list(z), "times": _finite_list(self.grid, 6),
                               "trajectory": _finite_list(traj), "inside_box": bool(self.box.contains(z)[0]),
                               "box_violations": self.box.violations(z)}
        duration = self.duration or 1.0
        if POSITION in self.roles:
            out["speed"] = _finite_list(path_speed(traj, self.roles, duration), 6)
            out["speed_unit"] = "m/s" if self.duration else "m per unit time"
        out["safety"] = self._safety(traj)
        nearest = self.nearest(z)
        out["nearest"] = nearest
        if nearest is not None and self.demo_theta is not None:
            out["timing"] = self._timing(traj, nearest["index"], duration)
        if changed:
            out["note"] = REVALIDATED
        return out

    def _decoded(self, z: np.ndarray) -> np.ndarray:
        """The trajectory (T, D) of one latent; RequestError 422 when it holds NaN or inf (fails closed:
        such a motion is neither shown nor exported)."""
        with self._lock:
            traj = self.trained.decode(z[None])[0]
        if not np.isfinite(traj).all():
            raise RequestError(422, "the model decodes NaN or inf for this latent; it cannot be shown or exported.")
        return traj

    def _safety(self, traj: np.ndarray) -> dict[str, Any]:
        if self.limits is None:
            return {"checked": False, "ok": None, "reasons": []}
        reasons = trajectory_failures(traj, self.trained.channels, self.roles, self.limits)
        return {"checked": True, "ok": not reasons, "reasons": reasons}

    def nearest(self, z: np.ndarray) -> dict[str, Any] | None:
        """The training demonstration whose latent is nearest to z (Euclidean)."""
        if self.demo_latents is None or len(self.demo_latents) == 0:
            return None
        dist = np.linalg.norm(self.demo_latents - z, axis=1)
        i = int(dist.argmin())
        assert self.demo_values is not None
        return {"index": i, "label": self.demo_labels[i], "distance": float(dist[i]),
                "latent": _finite_list(self.demo_latents[i], 6), "trajectory": _finite_list(self.demo_values[i], 6)}

    def _timing(self, traj: np.ndarray, index: int, duration: float) -> dict[str, Any]:
        """Real times at which the canonical path's points are reached under the nearest
        demonstration's learned warp, and the speed along the path with that timing."""
        import torch

        from demospace.nn.timewarp import invert_warp

        assert self.demo_theta is not None
        theta = torch.as_tensor(self.demo_theta[index:index + 1])
        real = invert_warp(torch.as_tensor(self.grid), theta)[0].numpy().astype(float)
        real = np.maximum.accumulate(np.clip(real, 0.0, 1.0))
        pos = traj[:, [j for j, r in enumerate(self.roles) if r == POSITION]]
        dt = np.maximum(np.diff(real) * duration, 1e-9)
        speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / dt if pos.shape[1] else np.zeros(len(dt))
        return {"demo": index, "real_time": _finite_list(real * duration, 6), "speed": _finite_list(speed, 6)}

    # --- export ---------------------------------------------------------------------------
    def export(self, z: np.ndarray, formats: Any = ("csv", "json")) -> dict[str, Any]:
        """Write the trajectory of z as CSV and/or JSON into the export folder; refused
        (RequestError 403, with the reason) outside the latent box or when a limit fails."""
        if isinstance(formats, str):
            formats = [formats]
        if (not isinstance(formats, list | tuple) or not formats or not all(isinstance(f, str) for f in formats)
                or not set(formats) <= {"csv", "json"}):
            raise RequestError(400, 'formats must be a list drawn from "csv" and "json".')
        changed = self.refresh()  # the box and limits that hold now, not those read at start
        with self._source_lock:  # and the same ones throughout: a concurrent refresh waits for this export
            return self._export(z, formats, changed)

    def _export(self, z: np.ndarray, formats: Any, changed: bool) -> dict[str, Any]:
        bad = self.box.violations(z)
        which = "validated box" if self.source.validated else "explorer's latent box (not validated)"
        if bad:
            raise RequestError(403, f"export refused: the latent lies outside the {which}: {'; '.join(bad)}.")
        traj = self._decoded(z)
        safety = self._safety(traj)
        if safety["checked"] and not safety["ok"]:
            raise RequestError(403, f"export refused: the trajectory {'; '.join(safety['reasons'])}.")
        doc = self.export_document(z, traj, safety)
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", (self.source.entry.name if self.source.entry
                                                  else self.source.model_folder.name))[:40] or "model"
        wanted = [f for f in ("json", "csv") if f in formats]
        body = {"json": json.dumps(doc, indent=1), "csv": self.export_csv(doc) if "csv" in wanted else ""}
        files = self._write_new(stem, {f: body[f] for f in wanted})
        result: dict[str, Any] = {"ok": True, "validated": self.source.validated}
        if changed:
            result["note"] = REVALIDATED
        if "json" in wanted:
            result["json"] = doc
        if "csv" in wanted:
            result["csv"] = body["csv"]
        result["files"] = files
        return result

    def _write_new(self, stem: str, texts: dict[str, str]) -> dict[str, str]:
        """Write each text to <stem>_<time>_<n>.<format> in the export folder, complete or not at all,
        under names no other export holds (another explorer may export into the same folder at the same
        second): n counts up until every name is free."""
        when = time.strftime("%Y%m%d-%H%M%S")
        for _ in range(10_000):
            name = f"{stem}_{when}_{next(self._counter):03d}"
            files: dict[str, str] = {}
            try:
                for fmt, text in texts.items():
                    path = self.export_dir / f"{name}.{fmt}"
                    if not atomic_write_new(path, text.encode()):
                        break
                    files[fmt] = str(path)
                else:
                    return files
            except BaseException:  # a full disk, ...: no export is left half made (one format without the other)
                for written in files.values():
                    Path(written).unlink(missing_ok=True)
                raise
            for written in files.values():  # a name was taken: give up this name's other files
                Path(written).unlink(missing_ok=True)
        raise ExplorerError(f"{self.export_dir}: no free export name for {stem}_{when}; clear the folder.")

    def export_document(self, z: np.ndarray, traj: np.ndarray, safety: dict[str, Any]) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "kind": EXPORT_KIND, "version": 1, "model_id": self.source.model_id,
            "model_folder": str(self.source.model_folder.absolute()), "family": self.trained.family,
            "library": None if self.source.library_root is None else str(self.source.library_root),
            "task": self.source.entry.task if self.source.entry else "",
            "latent": _finite_list(z, 12), "channels": self.trained.channels,
            "validated": self.source.validated, "latent_box": self.box.to_dict(), "box_note": self.source.box_note,
            "limits": None if self.limits is None else self.limits.to_dict(), "safety": safety,
            "time": _finite_list(self.grid, 9), "time_unit": "normalised [0, 1] (canonical time)",
            "trajectory": _finite_list(traj, 12), "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if self.duration:
            doc["time_s"] = _finite_list(self.grid * self.duration, 9)
        return doc

    @staticmethod
    def export_csv(doc: dict[str, Any]) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        zs = [f"z{i + 1}" for i in range(len(doc["latent"]))]
        secs = "time_s" in doc
        w.writerow(["time", *(["time_s"] if secs else []), *doc["channels"], *zs, "model_id"])
        for i, (t, row) in enumerate(zip(doc["time"], doc["trajectory"], strict=True)):
            w.writerow([f"{t:.9g}", *([f"{doc['time_s'][i]:.9g}"] if secs else []),
                        *(f"{v:.12g}" for v in row), *(f"{v:.12g}" for v in doc["latent"]), doc["model_id"]])
        return buf.getvalue()

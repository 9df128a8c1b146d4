"""Run a sweep, resumably: plan what each trial needs, hand the rest to a backend, record results.

Re-running a sweep skips finished trials (metrics.json says training finished), continues
unfinished ones from their last checkpoint (the trainer's exact resume), keeps failed trials
as failed unless `retry_failed`, and runs the ones never started. results.csv is rewritten
after every trial, so it is current even if the sweep is killed.
"""

from __future__ import annotations

import contextlib
import copy
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from demospace.config import set_dotted
from demospace.errors import ConfigError, DemospaceError
from demospace.io_atomic import atomic_write_json
from demospace.sweep.backends import make_backend
from demospace.sweep.progress import SweepProgress
from demospace.sweep.results import trial_row, write_parquet, write_results
from demospace.sweep.spec import SweepSpec, Trial, changed_keys, load_sweep
from demospace.sweep.trial import (
    checkpoint_step,
    is_finished,
    pid_lock,
    read_metrics,
    read_state,
    record_failure,
    write_state,
)
from demospace.training import checkpoint as ckpt

SWEEP_JSON = "sweep.json"
LOCK = ".sweep.lock"


@dataclass
class SweepPlan:
    """What a (re-)run does with each trial: skip it (finished / failed), or run it (fresh or resumed)."""

    spec: SweepSpec
    finished: list[Trial] = field(default_factory=list)
    failed: list[Trial] = field(default_factory=list)
    invalid: dict[str, str] = field(default_factory=dict)
    run: list[Trial] = field(default_factory=list)
    resume_step: dict[str, int] = field(default_factory=dict)

    def folder(self, trial: Trial) -> Path:
        return self.spec.out / "trials" / trial.id

    def describe(self) -> list[str]:
        """One line per trial: its id and what this run does with it."""
        lines = []
        finished = {t.id for t in self.finished}
        failed = {t.id for t in self.failed}
        for t in self.spec.trials():
            if t.id in finished:
                what = "skip (finished)"
            elif t.id in self.invalid:
                what = f"fail (invalid config: {self.invalid[t.id]})"
            elif t.id in failed:
                what = "skip (failed before; --retry-failed to run it again)"
            elif self.resume_step.get(t.id):
                what = f"resume from step {self.resume_step[t.id]}"
            else:
                what = "run"
            lines.append(f"{t.id}: {what}")
        return lines


@dataclass
class SweepResult:
    """The end of a sweep run: counts, the results table and where it is."""

    folder: Path
    results: Path
    rows: list[dict[str, Any]]
    counts: dict[str, int]

    @property
    def ok(self) -> bool:
        """True when every trial finished."""
        return self.counts.get("finished", 0) == len(self.rows)


def task_for(trial: Trial, folder: Path) -> dict[str, Any]:
    """The picklable task a worker runs for `trial` (its own progress bar is off: the sweep has one)."""
    config = copy.deepcopy(trial.config)
    set_dotted(config, "train.progress", False)
    return {"id": trial.id, "params": trial.params, "seed": trial.seed, "config": config, "folder": str(folder)}


def plan_sweep(spec: SweepSpec, retry_failed: bool = False) -> SweepPlan:
    """Decide, from the sweep folder on disk, what each trial needs; writes nothing."""
    from demospace.training.model_folder import train_differences
    from demospace.training.run_config import parse_run_config

    plan = SweepPlan(spec)
    trials = spec.trials()
    for trial in trials:
        folder = plan.folder(trial)
        task = task_for(trial, folder)
        try:
            run = parse_run_config(task["config"], where=f"trial {trial.id}")
        except ConfigError as exc:
            plan.invalid[trial.id] = str(exc)
            plan.failed.append(trial)
            continue
        state = read_state(folder)
        has_model = (folder / ckpt.CONFIG).exists() or ckpt.find_checkpoint(folder) is not None
        if state is not None and has_model:
            diff = changed_keys(state.get("config", {}), task["config"])
            if not diff and (folder / ckpt.CONFIG).exists():  # the same mapping, resolved otherwise (a recipe changed)
                diff = train_differences(ckpt.read_config(folder).get("train") or {}, run.train)
            if diff:
                raise ConfigError(
                    f"{spec.source}: trial {trial.id} in {folder} was trained with a different config "
                    f"({', '.join(diff)} changed). Continuing it would mix two configs: use another sweep "
                    f"folder (--out), or delete {folder} to train it again.")
        if is_finished(folder):
            plan.finished.append(trial)
        elif (state is not None and state.get("status") == "failed" and not retry_failed
              and not changed_keys(state.get("config", {}), task["config"])):  # else: a new config, run it
            plan.failed.append(trial)
        else:
            plan.run.append(trial)
            plan.resume_step[trial.id] = checkpoint_step(folder)
    if trials and len(plan.invalid) == len(trials):
        first = next(iter(plan.invalid.values()))
        raise ConfigError(f"{spec.source}: no trial has a valid config; the first error: {first}")
    return plan


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on the sweep folder (released by the OS even on SIGKILL)."""
    folder.mkdir(parents=True, exist_ok=True)

    def busy(pid: str) -> DemospaceError:
        return DemospaceError(f"{folder}: another sweep is running in this folder (pid {pid}); wait for it "
                              "or choose another --out.")
    with pid_lock(folder / LOCK, 0.0, busy):
        yield


def _write_sweep_json(spec: SweepSpec) -> None:
    trials = spec.trials()
    info = {"name": spec.name, "source": spec.source, "keys": spec.keys, "seeds": spec.seeds,
            "seed_keys": spec.seed_keys, "base": spec.base, "grid": spec.grid,
            "random": None if spec.random is None else {"samples": spec.random.samples, "seed": spec.random.seed,
                                                         "params": spec.random.params},
            "trials": [{"id": t.id, "params": t.params, "seed": t.seed} for t in trials]}
    atomic_write_json(spec.out / SWEEP_JSON, info)


def read_sweep_json(folder: Path) -> dict[str, Any]:
    """sweep.json of a sweep folder (its keys, seeds and trials)."""
    path = Path(folder) / SWEEP_JSON
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DemospaceError(f"{path}: not found; is {folder} a sweep folder (made by `demospace sweep`)?") from None
    except json.JSONDecodeError as exc:
        raise DemospaceError(f"{path}: not valid JSON ({exc}); re-run the sweep to rewrite it.") from None


def _row(plan: SweepPlan, trial: Trial, state: Mapping[str, Any] | None,
         metrics: Mapping[str, Any] | None) -> dict[str, Any]:
    folder = plan.folder(trial)
    return trial_row(trial.id, trial.params, trial.seed, str(folder.relative_to(plan.spec.out)), state, metrics)


def run_sweep(sweep: SweepSpec | str | Path | Mapping[str, Any], *, out: str | Path | None = None,
              backend: str | None = None, workers: int | None = None, address: str | None = None,
              cpus_per_trial: float | None = None, gpus_per_trial: float | None = None,
              retry_failed: bool = False, progress: bool = True, overrides: Sequence[str] = ()) -> SweepResult:
    """Run (or continue) a sweep and return its results; arguments given here replace the file's."""
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(
        sweep, out=out, overrides=overrides, backend=backend, workers=workers, address=address)
    if isinstance(sweep, SweepSpec) and any(v is not None for v in (out, backend, workers, address)):
        raise ConfigError("run_sweep: pass out/backend/workers/address to load_sweep, not with a SweepSpec.")
    cpus = spec.resources.cpus if cpus_per_trial is None else cpus_per_trial
    gpus = spec.resources.gpus if gpus_per_trial is None else gpus_per_trial
    with _locked(spec.out):
        plan = plan_sweep(spec, retry_failed)
        _write_sweep_json(spec)
        rows: dict[str, dict[str, Any]] = {}
        finished = {t.id for t in plan.finished}
        for trial in spec.trials():
            folder = plan.folder(trial)
            state: dict[str, Any] | None
            if trial.id in plan.invalid:
                state = record_failure(task_for(trial, folder), plan.invalid[trial.id])
            else:
                state = read_state(folder)
                if trial.id in finished and state is not None and state.get("status") != "finished":
                    state["status"], state["error"] = "finished", None  # killed after metrics.json was written
                    write_state(folder, state)
            rows[trial.id] = _row(plan, trial, state, read_metrics(folder))
        results = write_results(spec.out, list(rows.values()), spec.keys)
        bar = SweepProgress(len(rows), finished=len(plan.finished), failed=len(plan.failed), enabled=progress,
                            desc=f"sweep {spec.name}")
        by_id = {t.id: t for t in plan.run}
        try:
            if plan.run:
                with make_backend(spec.backend, spec.workers, spec.address, cpus, gpus) as be:
                    left = len(plan.run)
                    bar.set_running(min(left, be.slots))
                    tasks = [task_for(t, plan.folder(t)) for t in plan.run]
                    for task, outcome in be.run(tasks):
                        trial = by_id[task["id"]]
                        state = {k: v for k, v in outcome.items() if k not in ("metrics", "busy")}
                        # workers without the shared folder; a busy trial belongs to another process
                        if not outcome.get("busy") and read_state(plan.folder(trial)) != state:
                            write_state(plan.folder(trial), state)
                        rows[trial.id] = _row(plan, trial, state, outcome.get("metrics"))
                        write_results(spec.out, list(rows.values()), spec.keys)
                        left -= 1
                        bar.ended(outcome)
                        bar.set_running(min(left, be.slots))
        finally:
            bar.close()
            for trial in plan.run:  # after an interrupt: what the trials left on disk
                if rows[trial.id]["status"] in ("pending", "running"):
                    folder = plan.folder(trial)
                    rows[trial.id] = _row(plan, trial, read_state(folder), read_metrics(folder))
                    if rows[trial.id]["status"] == "running":  # its worker was stopped with the sweep
                        rows[trial.id]["status"] = "stopped"
            write_results(spec.out, list(rows.values()), spec.keys)
            write_parquet(spec.out)
    counts: dict[str, int] = {}
    for row in rows.values():
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    return SweepResult(spec.out, results, list(rows.values()), counts)

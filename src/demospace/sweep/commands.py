"""`demospace sweep` and `demospace sweep-report`, added to the CLI by `register(app)`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from demospace.cli_support import user_errors
from demospace.errors import ConfigError

if TYPE_CHECKING:
    from demospace.sweep.runner import SweepPlan

#: what Ctrl-C during a sweep prints (exit code 130)
INTERRUPTED = ("interrupted: finished trials are kept and unfinished ones checkpointed; run the same "
               "command again to continue.")


def parse_seeds(text: str | None) -> int | list[int] | None:
    """`--seeds 5` (seeds 0..4) or `--seeds 0,3,7` (those seeds)."""
    if text is None:
        return None
    try:
        vals = [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: give a count (5) or comma-separated integers (0,3,7).") from None
    if not vals:
        raise ConfigError(f"--seeds {text!r}: give a count (5) or comma-separated integers (0,3,7).")
    return vals[0] if len(vals) == 1 and "," not in text else vals


def sweep(
    sweep_file: Annotated[Path, typer.Argument(metavar="SWEEP.yaml", help="Base config, grid/random, seeds.")],
    out: Annotated[Path | None, typer.Option(help="Sweep folder (overrides `out`).")] = None,
    backend: Annotated[str | None, typer.Option(help="local (default) or ray.")] = None,
    workers: Annotated[int | None, typer.Option(help="Trials at once on this machine (0 = in this process).")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster: auto or ray://host:10001 (default: start "
                                                     "a local Ray).")] = None,
    cpus_per_trial: Annotated[float | None, typer.Option(help="Ray: CPUs each trial reserves.")] = None,
    gpus_per_trial: Annotated[float | None, typer.Option(help="Ray: GPUs each trial reserves.")] = None,
    seeds: Annotated[str | None, typer.Option(help="Seeds: a count (5) or a list (0,3,7).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a base key: --set train.steps=200")] = None,
    retry_failed: Annotated[bool, typer.Option(help="Run trials that failed before again.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only list the trials, what a run would do and how "
                                                            "long it would take (timed on a few seconds of one "
                                                            "trial's training when none has finished yet).")]
    = False,
    progress: Annotated[bool, typer.Option(help="Show the live progress bar.")] = True,
) -> None:
    """Run many trainings (grid/random search x seeds); re-running continues where it stopped."""
    from demospace.sweep.runner import plan_sweep, run_sweep
    from demospace.sweep.spec import load_sweep

    with user_errors(INTERRUPTED):
        spec = load_sweep(sweep_file, out=out, overrides=tuple(set_ or ()), backend=backend, workers=workers,
                          address=address, seeds=parse_seeds(seeds))
        plan = plan_sweep(spec, retry_failed)
        resumed = sum(1 for s in plan.resume_step.values() if s)
        typer.echo(f"sweep {spec.name}: {len(spec.trials())} trials ({len(spec.points())} settings x "
                   f"{len(spec.seeds)} seeds) in {spec.out}")
        before = len(plan.failed) - len(plan.invalid)
        typer.echo(f"  {len(plan.finished)} finished, {before} failed before, {len(plan.invalid)} with an invalid "
                   f"config, {len(plan.run)} to run ({resumed} from a checkpoint); backend {spec.backend}")
        if dry_run:
            for line in plan.describe():
                typer.echo(f"  {line}")
            typer.echo(f"  estimate: {estimate(plan)}")
            return
        result = run_sweep(spec, cpus_per_trial=cpus_per_trial, gpus_per_trial=gpus_per_trial,
                           retry_failed=retry_failed, progress=progress)
        typer.echo(", ".join(f"{n} {s}" for s, n in sorted(result.counts.items())) + f"; results: {result.results}")
        for row in result.rows:
            if row["status"] != "finished":
                typer.echo(f"  {row['status']}: {row['trial']}: {row['error']}")
        typer.echo(f"table and plots: demospace sweep-report {result.folder}")
        if not result.ok:
            raise typer.Exit(1)


def _trial_steps(config: dict[str, Any]) -> int | None:
    steps = (config.get("train") or {}).get("steps")
    return int(steps) if isinstance(steps, int) else None


def _seconds_per_step(plan: SweepPlan) -> tuple[float, int | None, str] | None:
    """(seconds per training step, a trial's total steps when known, how it was measured), from the
    finished trials' metrics.json, else from a few seconds of the first trial to run (in a temporary
    folder: the sweep folder is not touched)."""
    import json
    import tempfile

    timed = []
    for trial in plan.finished:
        try:
            tr = json.loads((plan.folder(trial) / "metrics.json").read_text()).get("training") or {}
        except (OSError, ValueError):
            continue
        if tr.get("steps") and tr.get("seconds"):
            timed.append((float(tr["seconds"]) / int(tr["steps"]), tr.get("total_steps")))
    if timed:
        rate = sum(t for t, _ in timed) / len(timed)
        return rate, timed[0][1], f"from {len(timed)} finished trial(s)"
    if not plan.run:
        return None
    from demospace.api import train
    from demospace.config import set_dotted
    from demospace.sweep.runner import task_for

    config = task_for(plan.run[0], plan.folder(plan.run[0]))["config"]
    for key, value in (("train.max_minutes", 0.05), ("train.tensorboard", False), ("train.progress", False)):
        set_dotted(config, key, value)
    with tempfile.TemporaryDirectory() as tmp:
        folder = train(config, out=Path(tmp) / "probe")
        tr = json.loads((folder / "metrics.json").read_text()).get("training") or {}
    if not tr.get("steps"):
        return None  # a fitted model (PCA): no steps to time
    return float(tr["seconds"]) / int(tr["steps"]), tr.get("total_steps"), f"timed on {tr['steps']} steps here"


def estimate(plan: SweepPlan) -> str:
    """A rough wall-time estimate of running `plan` on this machine, one line."""
    import os

    if not plan.run:
        return "nothing to run."
    from demospace.errors import DemospaceError

    try:
        measured = _seconds_per_step(plan)
    except DemospaceError as exc:
        return f"unknown: timing the first trial failed ({exc})."
    if measured is None:
        return "unknown (no trial trains by steps, or none could be timed)."
    rate, total, how = measured
    spec = plan.spec
    remaining = []
    for trial in plan.run:
        steps = _trial_steps(trial.config) or total
        if steps is not None:
            remaining.append(max(0, int(steps) - (plan.resume_step.get(trial.id) or 0)))
    if not remaining:
        return "unknown (the trials' step counts depend on their data)."
    workers = spec.workers if spec.workers is not None else (os.cpu_count() or 1)
    if spec.backend == "local":
        slots = max(1, min(workers, len(plan.run)))
    else:
        slots = max(1, len(plan.run) if spec.workers is None else spec.workers)
    total_s = rate * sum(remaining)
    wall = total_s / slots
    return (f"about {_duration(wall)} of wall time ({len(remaining)} trial(s), {sum(remaining):,} steps at "
            f"{1000 * rate:.1f} ms/step {how}, {slots} at a time; evaluation and data loading not counted).")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def sweep_report(
    sweep_dir: Annotated[Path, typer.Argument(help="Sweep folder (holds results.csv).")],
    by: Annotated[list[str] | None, typer.Option(help="Group by this key (repeat); default: every swept key.")] = None,
    metric: Annotated[list[str] | None, typer.Option(help="Metric column (repeat), e.g. val_armse.")] = None,
    out: Annotated[Path | None, typer.Option(help="Report folder (default SWEEP_DIR/report).")] = None,
    plots: Annotated[bool, typer.Option(help="Also draw the PNG plots.")] = True,
) -> None:
    """Aggregated Markdown table (mean, std, SE, mean ± 3 SE, count) and plots of a sweep's results."""
    from demospace.sweep.summary import write_sweep_report

    with user_errors(INTERRUPTED):
        path = write_sweep_report(sweep_dir, by=by, metrics=metric, out=out, plots=plots)
        typer.echo(path.read_text())
        typer.echo(f"report: {path}")


def register(app: typer.Typer) -> None:
    """Add the `sweep` and `sweep-report` commands to `app`."""
    app.command("sweep")(sweep)
    app.command("sweep-report")(sweep_report)

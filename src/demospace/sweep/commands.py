"""`demospace sweep` and `demospace sweep-report`, added to the CLI by `register(app)`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from demospace.cli_support import user_errors
from demospace.errors import ConfigError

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
    dry_run: Annotated[bool, typer.Option(help="Only list the trials and what a run would do.")] = False,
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

"""`demospace library ...` and `demospace export-onnx` (thin: parse, call, print).

Registered by `demospace.cli` through `register(app)`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from demospace.cli_support import MODEL_HELP, LibraryOpt, echo_json, parse_floats, user_errors, warn

library_app = typer.Typer(add_completion=False, no_args_is_help=True,
                          help="A library of trained models with task descriptions and validated latent boxes.")



def _axis(text: str | None, flag: str) -> list[float] | None:
    """A direction given as x,y,z, or None when the flag is not given."""
    return None if text is None else parse_floats(text, flag, 3, example="0,0,-1")


def _workspace(text: str) -> dict[str, tuple[float, float]]:
    from demospace.library.errors import LimitsError

    out = {}
    for part in text.split(","):
        if not part.strip():
            continue
        try:
            ch, rng = part.split("=", 1)
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise LimitsError(f"--workspace {text!r}: write channel=min:max pairs, e.g. x=0.2:0.6,y=0.5:0.9.") from None
        out[ch.strip()] = (lo, hi)
    return out


@library_app.command("add")
def add(
    model: Annotated[Path, typer.Argument(help="Model folder written by `demospace train`.")],
    task: Annotated[str, typer.Option(help="What the model does, e.g. \"pick up banana slice\".")],
    tag: Annotated[list[str] | None, typer.Option("--tag", "--tags", help="A tag; repeat or comma-separate.")] = None,
    name: Annotated[str | None, typer.Option(help="Entry name (default: from the folder name).")] = None,
    dataset: Annotated[str | None, typer.Option(help="Dataset description (default: the training source).")] = None,
    library: LibraryOpt = None,
) -> None:
    """Copy a model folder into the library with its task, tags and training demonstrations."""
    from demospace.library import Library

    with user_errors():
        tags = [t for item in (tag or []) for t in item.split(",")]
        entry = Library(library).add(model, task=task, tags=tags, name=name, dataset=dataset, warn=warn)
        typer.echo(f"added {entry.name!r} to {entry.path.parent} ({entry.family}, {entry.latent_dim} latents)")
        typer.echo(f"next: demospace library validate {entry.name} --workspace ... --max-speed ... --duration ...")


@library_app.command("list")
def list_(library: LibraryOpt = None,
          as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """All entries: name, family, latent size, validated or not, task and tags."""
    from demospace.library import Library

    with user_errors():
        lib = Library(library)
        entries = lib.entries()
        if as_json:
            echo_json([e.to_dict() for e in entries])
            return
        if not entries:
            typer.echo(f"the library {lib.root} is empty; add a model with `demospace library add MODEL --task ...`.")
        for e in entries:
            typer.echo(e.summary())


@library_app.command("show")
def show(name: Annotated[str, typer.Argument(help="Entry name.")], library: LibraryOpt = None,
         as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """One entry: task, dataset, model, latent box and its validation report."""
    from demospace.library import Library, SafetyLimits

    with user_errors():
        e = Library(library).get(name)
        rep = e.report()
        if as_json:
            echo_json({**e.to_dict(), "path": str(e.path), "report": rep})
            return
        typer.echo(f"{e.name}: {e.task}")
        typer.echo(f"  tags: {', '.join(e.tags) or '-'}   dataset: {e.dataset or '-'}")
        typer.echo(f"  model: {e.family}, {e.latent_dim} latents, channels {', '.join(e.channels)}  ({e.model_folder})")
        typer.echo(f"  added {e.created} from {e.source}")
        if rep is None:
            typer.echo(f"  not validated; default box {e.box().describe()}")
            return
        typer.echo(f"  validated box: {e.box().describe()}  ({100 * rep['volume_fraction']:.1f} % of the candidate "
                   f"box {json.dumps(rep['candidate_box'])})")
        limits = SafetyLimits.from_dict(rep["limits"], f"{e.report_path}: limits")
        typer.echo(f"  limits: {limits.describe()}")
        typer.echo(f"  timing: {limits.timing_summary()}")
        frac = ", ".join(f"{k} {100 * v:.2f} %" for k, v in rep["failure_fraction"].items())
        typer.echo(f"  failures in the candidate box: {frac}")
        typer.echo(f"  rounds: {len(rep['rounds'])} x {rep['n_samples_per_round']} samples; report "
                   f"{e.report_path}, picture {e.report_path.parent / rep['picture']}")


@library_app.command("remove")
def remove(name: Annotated[str, typer.Argument(help="Entry name.")], library: LibraryOpt = None) -> None:
    """Delete an entry (its copy of the model folder and its report)."""
    from demospace.library import Library

    with user_errors():
        Library(library).remove(name)
        typer.echo(f"removed {name!r}")


@library_app.command("validate")
def validate(
    name: Annotated[str, typer.Argument(help="Entry name.")],
    limits: Annotated[Path | None, typer.Option(help="YAML/JSON limits file (keys: workspace, max_speed, "
                                                "max_accel, duration, cone_axis, cone_angle, tool_axis).")] = None,
    workspace: Annotated[str | None, typer.Option(help="Position limits, e.g. x=0.2:0.6,y=0.5:0.9,z=0:0.2.")] = None,
    max_speed: Annotated[float | None, typer.Option(help="Max speed along the path (m/s), at the nominal "
                                                    "--duration.")] = None,
    max_accel: Annotated[float | None, typer.Option(help="Max acceleration along the path (m/s^2), at the nominal "
                                                    "--duration.")] = None,
    duration: Annotated[float | None, typer.Option(help="Nominal uniform execution time (s) for the path's "
                                                   "speed/acceleration; the executed timing is the planner's "
                                                   "(`demospace robot plan`).")] = None,
    cone_axis: Annotated[str | None, typer.Option(help="Orientation cone axis, world frame, e.g. 0,0,-1.")] = None,
    cone_angle: Annotated[float | None, typer.Option(help="Orientation cone half-angle (degrees).")] = None,
    tool_axis: Annotated[str | None, typer.Option(help="Tool axis in the tool frame (default 0,0,1).")] = None,
    samples: Annotated[int, typer.Option(help="Latents per round (grid + random).")] = 10_000,
    seed: Annotated[int, typer.Option(help="Seed of the random samples.")] = 0,
    sigma: Annotated[float, typer.Option(help="Candidate box: mean +- sigma std of the training latents.")] = 3.0,
    library: LibraryOpt = None,
) -> None:
    """Sample the latent box, check the limits on the decoded paths, shrink the box until every sample passes.

    Validates the path (workspace, orientation, and speed/acceleration at a nominal uniform
    --duration); the executed timing is the planner's (`demospace robot plan` enforces the joint
    limits). NaN or inf in a decoded path is a failure."""
    from demospace.library import Library, SafetyLimits

    with user_errors():
        raw: dict[str, Any] = SafetyLimits.load(limits).to_dict() if limits is not None else {}
        flags = {"workspace": _workspace(workspace) if workspace else None, "max_speed": max_speed,
                 "max_accel": max_accel, "duration": duration, "cone_axis": _axis(cone_axis, "--cone-axis"),
                 "cone_angle": cone_angle, "tool_axis": _axis(tool_axis, "--tool-axis")}
        raw.update({k: v for k, v in flags.items() if v is not None})
        lim = SafetyLimits.from_dict(raw, "limits")
        if samples < 10_000:
            typer.secho(f"note: {samples} samples per round; section 5.4 validation uses at least 10,000.",
                        fg=typer.colors.YELLOW, err=True)
        entry, result = Library(library).validate(name, lim, n_samples=samples, seed=seed, sigma=sigma)
        frac = ", ".join(f"{k} {100 * v:.2f} %" for k, v in result.failure_fraction.items())
        typer.echo(f"limits: {lim.describe()}")
        typer.echo(f"timing: {lim.timing_summary()}")
        typer.echo(f"candidate box: {result.candidate.describe()}")
        typer.echo(f"failures in it: {frac}")
        typer.echo(f"validated box: {result.validated.describe()} "
                   f"({100 * result.validated.volume_fraction(result.candidate):.1f} % of the volume; "
                   f"{len(result.rounds)} round(s) of {samples} samples, {result.seconds:.1f} s)")
        typer.echo(f"report: {entry.report_path}")


@library_app.command("search")
def search(
    text: Annotated[str | None, typer.Argument(help="Words to find in name, task, dataset or tags.")] = None,
    tag: Annotated[list[str] | None, typer.Option("--tag", help="Required tag; repeat for several.")] = None,
    library: LibraryOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Entries matching TEXT (every word, case-insensitive) and carrying every --tag."""
    from demospace.library import Library

    with user_errors():
        found = Library(library).search(text, tag or [])
        if as_json:
            echo_json([e.to_dict() for e in found])
            return
        if not found:
            typer.echo("no matching entries")
        for e in found:
            typer.echo(e.summary())


def register(app: typer.Typer) -> None:
    """Add `library ...` and `export-onnx` to `app`."""
    app.add_typer(library_app, name="library")

    @app.command("export-onnx")
    def export_onnx_cmd(
        source: Annotated[str, typer.Argument(help=MODEL_HELP)],
        out: Annotated[Path | None, typer.Option(help="Output .onnx file (default NAME.onnx).")] = None,
        library: LibraryOpt = None,
        opset: Annotated[int | None, typer.Option(help="ONNX opset (default: the exporter's).")] = None,
        check: Annotated[bool, typer.Option(help="Compare onnxruntime with PyTorch (1e-5).")] = True,
    ) -> None:
        """The decoder (latent + time -> trajectory in physical units, and an inside_box flag per latent) as ONNX,
        the latent box also in its metadata."""
        from demospace.library.onnx_export import export_onnx
        from demospace.library.source import open_source

        with user_errors():
            from demospace.cli import working

            src = open_source(source, library)
            with working("exporting to ONNX" + (" and checking it against PyTorch" if check else "")):
                path = export_onnx(src, out, opset=opset, check=check)
            typer.echo(f"wrote {path} (inputs z [batch, {src.box.dim}] and t [steps] in [0, 1]; outputs trajectory "
                       f"[batch, steps, channels] in physical units and inside_box [batch]: false for a latent "
                       f"outside the box, whose trajectory must not be used)")
            typer.echo(f"latent box ({'validated' if src.validated else 'NOT validated'}): {src.box.describe()}")

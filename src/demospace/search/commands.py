"""`demospace find-latent` (and its deprecated old name `search`), added to the CLI by `register(app)`."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from demospace.cli_support import MODEL_HELP, DeviceOpt, LibraryOpt, parse_floats, user_errors, warn
from demospace.errors import DemospaceError

if TYPE_CHECKING:
    from demospace.latent_box import LatentBox


def find_latent(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    start_tilt: Annotated[float | None, typer.Option(help="Target start-pose tilt, degrees off vertical.")] = None,
    start_pos: Annotated[str | None, typer.Option(help="Target start position x,y,z (metres).")] = None,
    end_pos: Annotated[str | None, typer.Option(help="Target end position x,y,z (metres).")] = None,
    axis: Annotated[str, typer.Option(help="Body axis whose tilt is measured (fork_yarn: the fork's long axis, "
                                           "body -z, from the prong tips towards the hand).")]
    = "0,0,-1",
    pos_weight: Annotated[float, typer.Option(help="Weight of squared position errors (per m^2) against "
                                                   "squared tilt errors (per degree^2): 1e4 = 1 cm ~ 1 degree.")]
    = 1e4,
    approach_heading: Annotated[float | None, typer.Option(
        help="2.5.3: keep the approach (start to lowest point, seen from above) within --heading-tolerance of "
             "this compass heading (degrees anticlockwise from +x).")] = None,
    heading_tolerance: Annotated[float, typer.Option(help="Degrees of slack of --approach-heading.")] = 15.0,
    level_prongs: Annotated[bool, typer.Option("--level-prongs/--no-level-prongs", help="2.5.3: no prong tipped "
                                                "lower than another at the start (the fork's across-the-prongs "
                                                "axis, body x, within --level-tolerance of horizontal).")] = False,
    level_tolerance: Annotated[float, typer.Option(help="Degrees of slack of --level-prongs.")] = 5.0,
    tilt_away: Annotated[bool, typer.Option("--tilt-away/--no-tilt-away", help="2.5.3: the fork's handle "
                                            "(--lean-axis) leans away from the point it comes down on.")] = False,
    lean_axis: Annotated[str, typer.Option(help="Body axis from the prong tips towards the hand, for --tilt-away "
                                                "(fork_yarn as the yarn scene reads it: 0,0,-1).")] = "0,0,-1",
    constraint_weight: Annotated[float, typer.Option(help="Weight of the constraints' squared violations "
                                                          "(degrees^2) against the targets.")] = 10.0,
    box: Annotated[str | None, typer.Option(help="Latent box LO,HI or lo1,hi1,lo2,hi2,... (default: a validated "
                                                 "entry's box, else training latents' mean ± n-sigma std; always "
                                                 "kept inside a validated box).")] = None,
    n_sigma: Annotated[float, typer.Option(help="Half-width of the default box in training-latent std.")] = 2.0,
    restarts: Annotated[int, typer.Option(help="Random restarts (one is the box centre).")] = 16,
    iterations: Annotated[int | None, typer.Option(help="Adam iterations per restart (default 300).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", hidden=True, help="Deprecated: --iterations.")] = None,
    lr: Annotated[float, typer.Option(help="Adam step, as a fraction of the box width.")] = 0.05,
    seed: Annotated[int, typer.Option(help="Seed of the random restarts.")] = 0,
    out: Annotated[list[Path] | None, typer.Option(
        help="Write the found trajectory (.csv or .npz, physical units, time in seconds over --duration) or "
             "the result (.json); repeat for several.")] = None,
    duration: Annotated[float, typer.Option(help="Seconds the motion is assumed to take, for the time column "
                                                 "of --out.")] = 1.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout instead of the "
                                                         "lines.")] = False,
    library: LibraryOpt = None,
    legacy_json: Annotated[Path | None, typer.Argument(hidden=True, metavar="", show_default=False)] = None,
    device: DeviceOpt = "auto",
) -> None:
    """Find a latent inside a box whose trajectory meets start-tilt / start / end targets.

    For a validated library entry the search stays inside its validated box (a --box is cut to
    it), and the found latent must pass the entry's limits. Warns when the found motion misses a
    target by more than 1 degree / 1 cm (e.g. the box holds no such motion)."""
    import numpy as np
    import torch

    from demospace.cli import deprecated_alias, emit_result
    from demospace.latent_box import LatentBox
    from demospace.library.source import check_latent, load_source
    from demospace.search import missed_targets, objectives, search_latent, target_report

    with user_errors():
        n_iter = deprecated_alias("--steps", "--iterations", steps, iterations)
        if not (np.isfinite(duration) and duration > 0):
            raise DemospaceError(f"--duration {duration}: give a positive number of seconds.")
        src, trained = load_source(model, library, device=device)
        ch = trained.channels
        tilt_axis = parse_floats(axis, "--axis", 3)
        handle_axis = parse_floats(lean_axis, "--lean-axis", 3)
        terms: list[tuple[float, objectives.Objective]] = []
        if start_tilt is not None:
            if not 0 <= start_tilt <= 90:
                raise DemospaceError(f"--start-tilt {start_tilt}: give degrees off vertical in [0, 90].")
            terms.append((1.0, objectives.start_tilt(start_tilt, ch, tilt_axis)))
        if start_pos is not None:
            terms.append((pos_weight, objectives.start_position(parse_floats(start_pos, "--start-pos", 3), ch)))
        if end_pos is not None:
            terms.append((pos_weight, objectives.end_position(parse_floats(end_pos, "--end-pos", 3), ch)))
        if not terms:
            raise DemospaceError("give at least one target: --start-tilt, --start-pos or --end-pos.")
        if not (np.isfinite(constraint_weight) and constraint_weight > 0):
            raise DemospaceError(f"--constraint-weight {constraint_weight}: give a positive weight.")
        wanted = {"approach_heading_deg": approach_heading is not None, "prong_roll_deg": level_prongs,
                  "lean_from_approach_deg": tilt_away}
        try:
            if approach_heading is not None:
                terms.append((constraint_weight, objectives.approach_heading(approach_heading, ch,
                                                                            heading_tolerance)))
            if level_prongs:
                terms.append((constraint_weight, objectives.level_prongs(ch, level_tolerance)))
            if tilt_away:
                terms.append((constraint_weight, objectives.tilt_away(ch, handle_axis)))
        except objectives.ObjectiveError as exc:
            raise DemospaceError(f"constraints: {exc}") from None
        latent_box = LatentBox.parse(box, trained.latent_dim) if box else (
            src.box if src.validated else trained.default_box(n_sigma)[0])
        if src.validated:
            latent_box = _inside(latent_box, src.box)
        res = search_latent(trained, objectives.combine(*terms), latent_box, restarts=restarts,
                            lr=lr, seed=seed, steps=300 if n_iter is None else n_iter)
        check_latent(src, res.z, trained=trained)  # a validated entry's limits hold for the result
        facts = {**res.summary(), "model": src.model_id}
        if objectives.quaternion_channels_present(ch):
            q = torch.as_tensor(res.trajectory[0, objectives.quaternion_channels(ch)])
            facts["start_tilt_deg"] = float(objectives.tilt_degrees(q, tilt_axis))
        if objectives.position_channels_present(ch):
            pi = objectives.position_channels(ch)
            facts["start_position"] = res.trajectory[0, pi].tolist()
            facts["end_position"] = res.trajectory[-1, pi].tolist()
        if any(wanted.values()):
            report = objectives.constraint_report(res.trajectory, ch, approach_heading, heading_tolerance,
                                                  level_tolerance, handle_axis)
            facts["constraints"] = {k: v for k, v in report.items() if wanted[k]}
        facts["targets"] = target_report({"start_tilt_deg": start_tilt, "start_position": _floats(start_pos),
                                          "end_position": _floats(end_pos)}, facts)
        paths = list(out or [])
        for path in paths:
            if path.suffix.lower() != ".json":
                from demospace.data.writers import write_trajectories

                times = np.linspace(0, 1, len(res.trajectory)) * duration
                write_trajectories(path, times, res.trajectory, ch, res.z, duration=duration)
        json_paths = [p for p in paths if p.suffix.lower() == ".json"]

        def human() -> None:
            typer.echo(f"z = {np.array2string(res.z, precision=4, separator=', ')}   objective = {res.value:.6g}")
            for key in ("start_tilt_deg", "start_position", "end_position"):
                if key in facts:
                    val = facts[key]
                    shown = f"{val:.3f}" if isinstance(val, float) else ", ".join(f"{v:.4f}" for v in val)
                    typer.echo(f"{key}: {shown}")
            typer.echo(f"box: lo {np.round(latent_box.lo, 4).tolist()}  hi {np.round(latent_box.hi, 4).tolist()}")
            for path in paths:
                if path.suffix.lower() != ".json":
                    typer.echo(f"wrote {path}")

        emit_result(facts, as_json=as_json, out=json_paths[0] if json_paths else None, legacy=legacy_json,
                    human=human)
        for path in json_paths[1:]:
            emit_result(facts, as_json=False, out=path, legacy=None, human=lambda: None)
        for key, rep in facts.get("constraints", {}).items():
            if not rep["met"]:
                warn(f"find-latent broke a constraint: {key} is {rep['value']:.1f}. The box may hold no motion "
                     "that meets the targets and the constraints together: widen it, add --restarts, or relax "
                     "the tolerance.")
        for line in missed_targets(facts["targets"]):
            warn(f"find-latent missed a target: {line}. The box may hold no such motion: widen it "
                 "(--box, --n-sigma) or add --restarts / --iterations.")


def _floats(text: str | None) -> list[float] | None:
    return None if text is None else parse_floats(text, "target", 3)


def _inside(box: LatentBox, validated: LatentBox) -> LatentBox:
    """`box` cut to the `validated` box; a `DemospaceError` when they do not overlap."""
    import numpy as np

    from demospace.latent_box import LatentBox

    lo, hi = np.maximum(box.lo, validated.lo), np.minimum(box.hi, validated.hi)
    if (lo > hi).any():
        raise DemospaceError(f"--box does not overlap the validated box ({validated.describe()}).")
    return LatentBox(tuple(lo), tuple(hi))


@functools.wraps(find_latent)
def search(*args: object, **kwargs: object) -> None:
    """Deprecated name of `find-latent` (kept for one release)."""
    warn("`demospace search` is now `demospace find-latent` (text search of the library is `demospace "
         "library search`); the old name goes in the next release.")
    find_latent(*args, **kwargs)  # type: ignore[arg-type]


def register(app: typer.Typer) -> None:
    """Add `demospace find-latent` (and its deprecated alias `search`) to the CLI."""
    app.command("find-latent")(find_latent)
    app.command("search", hidden=True, help="Deprecated: use `demospace find-latent`.")(search)

"""`demospace search`, added to the CLI by `register(app)`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from demospace.cli_support import MODEL_HELP, LibraryOpt, parse_floats, user_errors
from demospace.errors import DemospaceError

if TYPE_CHECKING:
    from demospace.latent_box import LatentBox


def search(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    start_tilt: Annotated[float | None, typer.Option(help="Target start-pose tilt, degrees off vertical.")] = None,
    start_pos: Annotated[str | None, typer.Option(help="Target start position x,y,z (metres).")] = None,
    end_pos: Annotated[str | None, typer.Option(help="Target end position x,y,z (metres).")] = None,
    axis: Annotated[str, typer.Option(help="Body axis whose tilt is measured (fork_yarn: the fork is body y).")]
    = "0,1,0",
    pos_weight: Annotated[float, typer.Option(help="Weight of squared position errors (per m^2) against "
                                                   "squared tilt errors (per degree^2): 1e4 = 1 cm ~ 1 degree.")]
    = 1e4,
    box: Annotated[str | None, typer.Option(help="Latent box LO,HI or lo1,hi1,lo2,hi2,... (default: a validated "
                                                 "entry's box, else training latents' mean ± n-sigma std; always "
                                                 "kept inside a validated box).")] = None,
    n_sigma: Annotated[float, typer.Option(help="Half-width of the default box in training-latent std.")] = 2.0,
    restarts: Annotated[int, typer.Option(help="Random restarts (one is the box centre).")] = 16,
    steps: Annotated[int, typer.Option(help="Adam steps per restart.")] = 300,
    lr: Annotated[float, typer.Option(help="Adam step, as a fraction of the box width.")] = 0.05,
    seed: Annotated[int, typer.Option(help="Seed of the random restarts.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Write the found trajectory (.csv or .npz, physical units).")]
    = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the result as JSON.")] = None,
    library: LibraryOpt = None,
) -> None:
    """Find a latent inside a box whose trajectory meets start-tilt / start / end targets.

    For a validated library entry the search stays inside its validated box (a --box is cut to
    it), and the found latent must pass the entry's limits."""
    import numpy as np
    import torch

    from demospace.latent_box import LatentBox
    from demospace.library.source import check_latent, load_source
    from demospace.search import objectives, search_latent

    with user_errors():
        src, trained = load_source(model, library)
        ch = trained.channels
        tilt_axis = parse_floats(axis, "--axis", 3)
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
        latent_box = LatentBox.parse(box, trained.latent_dim) if box else (
            src.box if src.validated else trained.default_box(n_sigma)[0])
        if src.validated:
            latent_box = _inside(latent_box, src.box)
        res = search_latent(trained, objectives.combine(*terms), latent_box, restarts=restarts, steps=steps,
                            lr=lr, seed=seed)
        check_latent(src, res.z, trained=trained)  # a validated entry's limits hold for the result
        facts = {**res.summary(), "model": src.model_id}
        if objectives.quaternion_channels_present(ch):
            q = torch.as_tensor(res.trajectory[0, objectives.quaternion_channels(ch)])
            facts["start_tilt_deg"] = float(objectives.tilt_degrees(q, tilt_axis))
        if objectives.position_channels_present(ch):
            pi = objectives.position_channels(ch)
            facts["start_position"] = res.trajectory[0, pi].tolist()
            facts["end_position"] = res.trajectory[-1, pi].tolist()
        typer.echo(f"z = {np.array2string(res.z, precision=4, separator=', ')}   objective = {res.value:.6g}")
        for key in ("start_tilt_deg", "start_position", "end_position"):
            if key in facts:
                val = facts[key]
                shown = f"{val:.3f}" if isinstance(val, float) else ", ".join(f"{v:.4f}" for v in val)
                typer.echo(f"{key}: {shown}")
        typer.echo(f"box: lo {np.round(latent_box.lo, 4).tolist()}  hi {np.round(latent_box.hi, 4).tolist()}")
        if out is not None:
            from demospace.data.writers import write_trajectories

            times = np.linspace(0, 1, len(res.trajectory))
            typer.echo(f"wrote {write_trajectories(out, times, res.trajectory, ch, res.z)}")
        if json_out is not None:
            json_out.write_text(json.dumps(facts, indent=2))


def _inside(box: LatentBox, validated: LatentBox) -> LatentBox:
    """`box` cut to the `validated` box; a `DemospaceError` when they do not overlap."""
    import numpy as np

    from demospace.latent_box import LatentBox

    lo, hi = np.maximum(box.lo, validated.lo), np.minimum(box.hi, validated.hi)
    if (lo > hi).any():
        raise DemospaceError(f"--box does not overlap the validated box ({validated.describe()}).")
    return LatentBox(tuple(lo), tuple(hi))


def register(app: typer.Typer) -> None:
    """Add `demospace search` to the CLI."""
    app.command("search")(search)

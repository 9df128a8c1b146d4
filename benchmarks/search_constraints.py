"""Latent search with the 2.5.3 constraints on the fork model: start tilts of 30, 45, 60 degrees.

2.5.3 chose CurvVAE latents that approach the food from about the same cardinal direction, with
no prong tipped lower than another, tilted away from the food, with the prongs 30, 45 and 60
degrees off vertical. For each target tilt this runs `find-latent`'s search twice on the fork
model, with the start tilt alone and with the three constraints (`search.objectives`:
`approach_heading` at the demonstrations' median approach heading, `level_prongs`,
`tilt_away`), in the model's 2- and 3-sigma boxes, and reports the tilt reached and each
constraint's value; writes its section of docs/BENCHMARKS.md and a picture of the start poses.

    .venv/bin/python benchmarks/search_constraints.py [--model pretrained/fork_timewarpvae_b0.01] [--restarts 16]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from _doc import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"
FIG = ROOT / "docs" / "figures" / "search_constraints.png"
TILTS = (30.0, 45.0, 60.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "pretrained" / "fork_timewarpvae_b0.01"))
    ap.add_argument("--restarts", type=int, default=16)
    ap.add_argument("--no-doc", action="store_true", help="Print only; leave docs/BENCHMARKS.md alone.")
    args = ap.parse_args()

    from demospace.data import load
    from demospace.search import objectives as ob
    from demospace.search import search_latent
    from demospace.trained import load_model

    torch.set_num_threads(1)
    trained = load_model(args.model)
    ch = trained.channels
    demos = torch.as_tensor(load(str(FORK)).values, dtype=torch.float64)
    heading = float(np.median(ob.approach_heading_degrees(demos, ch).numpy()))
    qi = ob.quaternion_channels(ch)
    demo_tilt = ob.tilt_degrees(demos[:, 0, qi]).numpy()
    rows, found = [], {}
    for n_sigma in (2.0, 3.0):
        box = trained.default_box(n_sigma)[0]
        for tilt in TILTS:
            for kind in ("tilt only", "tilt + constraints"):
                terms = [(1.0, ob.start_tilt(tilt, ch))]
                if kind != "tilt only":
                    terms += [(10.0, ob.approach_heading(heading, ch)), (10.0, ob.level_prongs(ch)),
                              (10.0, ob.tilt_away(ch))]
                res = search_latent(trained, ob.combine(*terms), box, restarts=args.restarts, seed=0)
                x = torch.as_tensor(res.trajectory)
                rep = ob.constraint_report(x, ch, heading=heading)
                reached = float(ob.tilt_degrees(x[0, qi]))
                rows.append((n_sigma, tilt, kind, reached, rep))
                found[(n_sigma, tilt, kind)] = res.trajectory
    lines = [f"- Command: `.venv/bin/python benchmarks/search_constraints.py --model {Path(args.model).name} "
             f"--restarts {args.restarts}`",
             f"- Machine: {machine()}; 1 thread.",
             f"- Model: `{Path(args.model).name}` ({trained.family}); constraints: approach heading within "
             f"{ob.HEADING_TOLERANCE:.0f} deg of the demonstrations' median {heading:.0f} deg (from +x), prongs' "
             f"across axis (body x) within {ob.LEVEL_TOLERANCE:.0f} deg of horizontal, fork axis (body y) leaning "
             "away from the lowest point (> 90 deg from the approach, seen from above); weight 10 per degree^2.",
             f"- The demonstrations start {np.median(demo_tilt):.0f} deg off vertical (body y; 5-95 %: "
             f"{np.quantile(demo_tilt, 0.05):.0f}-{np.quantile(demo_tilt, 0.95):.0f} deg).", "",
             "| box | target tilt | search | tilt reached | heading (deg) | prong roll (deg) | lean from approach (deg) "
             "| all constraints met |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n_sigma, tilt, kind, reached, rep in rows:
        h, r, lean = (rep[k] for k in ("approach_heading_deg", "prong_roll_deg", "lean_from_approach_deg"))
        ok = all(v["met"] for v in rep.values())
        lines.append(f"| {n_sigma:.0f} sigma | {tilt:.0f} | {kind} | {reached:.1f} | {h['value']:.0f} | "
                     f"{r['value']:.1f} | {lean['value']:.0f} | {'yes' if ok else 'no'} |")
    plain = [(reached, rep) for _, tilt, kind, reached, rep in rows if kind == "tilt only"]
    hit = sum(abs(reached - tilt) <= 1.0 for _, tilt, kind, reached, _ in rows if kind == "tilt only")
    toward = sum(rep["lean_from_approach_deg"]["value"] < 90 for _, rep in plain)
    ok = [reached for *_, kind, reached, rep in rows if kind != "tilt only" and all(v["met"] for v in rep.values())]
    lines += ["", f"Reading: with the tilt alone the search reaches the target (within 1 deg) in {hit} of {len(plain)} "
              f"runs, but {toward} of {len(plain)} of those starts lean towards the point the fork comes down on, "
              "and most approach from another heading or tip a prong; with the constraints, the largest tilt "
              f"that meets all three is {max(ok) if ok else float('nan'):.0f} deg ({len(ok)} of {len(plain)} "
              "constrained runs meet them all). So this model's tilted starts lean the wrong way: the 2.5.3 "
              "choice (30 / 45 / 60 deg, leaning away) is not in the fork_yarn model's box; it was made on "
              "chapter 2's banana-skewering data, which we do not have. The constrained search says so instead "
              "of returning a start that breaks them (`find-latent` warns). The 30 / 45 / 60 example is tested "
              "on a decoder whose answers are known in closed form (`tests/test_search.py`).", "",
              f"![start poses](figures/{FIG.name})"]
    _figure(found, trained, heading)
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_section("search_constraints", "## Latent search with the 2.5.3 constraints\n\n" + text)


def _figure(found: dict, trained: object, heading: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demospace.search import objectives as ob
    from demospace.viz.figure import save_figure
    from demospace.viz.poses import draw_pose

    ch = trained.channels  # type: ignore[attr-defined]
    pi, qi = ob.position_channels(ch), ob.quaternion_channels(ch)
    fig = plt.figure(figsize=(12, 4.2))
    colours = {30.0: "tab:blue", 45.0: "tab:orange", 60.0: "tab:red"}
    for k, kind in enumerate(("tilt only", "tilt + constraints")):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        pts = []
        for tilt in TILTS:
            x = found[(3.0, tilt, kind)]
            ax.plot(*x[:, pi].T, color=colours[tilt], lw=1, alpha=0.7, label=f"target {tilt:.0f} deg")
            draw_pose(ax, x[0, pi], x[0, qi], colours[tilt], length=0.06)
            pts.append(x[:, pi])
        p = np.concatenate(pts)
        lo, hi = p.min(0), p.max(0)
        c, h = (lo + hi) / 2, float((hi - lo).max()) / 2 + 0.02
        ax.set_xlim(c[0] - h, c[0] + h)
        ax.set_ylim(c[1] - h, c[1] + h)
        ax.set_zlim(c[2] - h, c[2] + h)
        ax.set_title(f"{kind} (3-sigma box); heading target {heading:.0f} deg", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="upper left")
    save_figure(fig, FIG)


if __name__ == "__main__":
    main()

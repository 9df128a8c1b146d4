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
    axis = ob.FORK_HANDLE  # the prongs' line, and the handle's direction for the lean (tasks/yarn/scene.py)
    demo_tilt = ob.tilt_degrees(demos[:, 0, qi], axis).numpy()
    demo_lean = ob.lean_degrees(demos, ch, axis).numpy()
    rows, found = [], {}
    for n_sigma in (2.0, 3.0):
        box = trained.default_box(n_sigma)[0]
        for tilt in TILTS:
            for kind in ("tilt only", "tilt + constraints"):
                terms = [(1.0, ob.start_tilt(tilt, ch, axis))]
                if kind != "tilt only":
                    terms += [(10.0, ob.approach_heading(heading, ch)), (10.0, ob.level_prongs(ch)),
                              (10.0, ob.tilt_away(ch, axis))]
                res = search_latent(trained, ob.combine(*terms), box, restarts=args.restarts, seed=0)
                x = torch.as_tensor(res.trajectory)
                rep = ob.constraint_report(x, ch, heading=heading, axis=axis)
                reached = float(ob.tilt_degrees(x[0, qi], axis))
                rows.append((n_sigma, tilt, kind, reached, rep))
                found[(n_sigma, tilt, kind)] = res.trajectory
    lines = [f"- Command: `.venv/bin/python benchmarks/search_constraints.py --model {Path(args.model).name} "
             f"--restarts {args.restarts}`",
             f"- Machine: {machine()}; 1 thread.",
             f"- Model: `{Path(args.model).name}` ({trained.family}); constraints: approach heading within "
             f"{ob.HEADING_TOLERANCE:.0f} deg of the demonstrations' median {heading:.0f} deg (from +x), prongs' "
             f"across axis (body x) within {ob.LEVEL_TOLERANCE:.0f} deg of horizontal, the handle (body -z, the "
             "yarn scene's reading of the frame) leaning away from the lowest point (> 90 deg from the approach, "
             "seen from above); tilt: the prongs' line (body z) off vertical; weight 10 per degree^2.",
             f"- The demonstrations start with the prongs {np.median(demo_tilt):.0f} deg off vertical (5-95 %: "
             f"{np.quantile(demo_tilt, 0.05):.0f}-{np.quantile(demo_tilt, 0.95):.0f} deg); "
             f"{np.mean(demo_lean > 90):.0%} of them lean away from where they come down (median "
             f"{np.median(demo_lean):.0f} deg).", "",
             "| box | target tilt | search | tilt reached | heading (deg) | prong roll (deg) | lean from approach (deg) "
             "| all constraints met |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n_sigma, tilt, kind, reached, rep in rows:
        h, r, lean = (rep[k] for k in ("approach_heading_deg", "prong_roll_deg", "lean_from_approach_deg"))
        ok = all(v["met"] for v in rep.values())
        lines.append(f"| {n_sigma:.0f} sigma | {tilt:.0f} | {kind} | {reached:.1f} | {h['value']:.0f} | "
                     f"{r['value']:.1f} | {lean['value']:.0f} | {'yes' if ok else 'no'} |")
    plain = [(reached, rep) for _, tilt, kind, reached, rep in rows if kind == "tilt only"]
    met_all = {(n, t): all(v["met"] for v in rep.values()) for n, t, kind, _, rep in rows if kind != "tilt only"}
    close = {(n, t): abs(r - t) <= 1.0 for n, t, kind, r, _ in rows if kind != "tilt only"}
    both = [f"{t:.0f} deg ({n:.0f} sigma)" for (n, t) in met_all if met_all[(n, t)] and close[(n, t)]]
    plain_ok = sum(all(v["met"] for v in rep.values()) for *_, kind, _, rep in rows if kind == "tilt only")
    lines += ["", f"Reading: with the tilt alone {plain_ok} of {len(plain)} found starts meet all three constraints; "
              f"with them, the target tilt (within 1 deg) and all three constraints together are reached for "
              f"{', '.join(both) if both else 'none of the targets'}. The text's targets were chosen on chapter 2's "
              "banana-skewering data, which we do not have, so this is the method on fork_yarn, not a reproduction; "
              "`find-latent` warns when a constraint or target is missed. The 30 / 45 / 60 example is also tested "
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
            draw_pose(ax, x[0, pi], x[0, qi], colours[tilt], axis=ob.FORK_HANDLE, length=0.06)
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

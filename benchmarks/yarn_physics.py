"""How the yarn's physical parameters change whether real demonstrations lift it (3.7 scene tuning).

Every fork demonstration picked its yarn up in the real world, so a faithful scene should let a
demonstration lift the yarn when the yarn lies where that demonstration was made for. This probe
measures that for a set of yarn parameter settings: `--demos` demonstrations spread over the
training file, each at its geometric label (`labels.demo_string_pose`, the rule the 1NN baseline
uses) and three poses 10 mm beside it, two trial seeds each (seeds no benchmark or search
trial uses). It does not look at the yarn benchmark's nine poses. The success rate and the number
of demonstrations that lift the yarn at least once are reported with a Wilson 95 % interval,
and the section `yarn_physics` of docs/BENCHMARKS.md is written.

    .venv/bin/python benchmarks/yarn_physics.py [--demos 16] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section
from yarn_task import wilson

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"
OFFSETS = ((0.0, 0.0), (0.01, 0.0), (0.0, 0.01), (-0.01, -0.01))  # m, beside the label
SEEDS = (3_000_011, 3_000_012)

#: (name, yarn overrides): the scene before 2026-12-18, the shipped one, and the sweep that chose it
SETTINGS: tuple[tuple[str, dict[str, float]], ...] = (
    ("before 2026-12-18 (2 g, k 2e-4)", {"mass": 0.002, "stiffness": 2e-4, "damping": 2e-5}),
    ("2 g, k 2e-5", {"mass": 0.002, "stiffness": 2e-5, "damping": 2e-6}),
    ("2 g, k 2e-6", {"mass": 0.002, "stiffness": 2e-6, "damping": 2e-7}),
    ("0.25 g, k 5e-6", {"mass": 0.00025, "stiffness": 5e-6, "damping": 5e-7}),
    ("0.25 g, k 1e-6", {"mass": 0.00025, "stiffness": 1e-6, "damping": 1e-7}),
    ("shipped (`YarnGeometry` defaults)", {}),
    ("0.25 g, k 2e-7", {"mass": 0.00025, "stiffness": 2e-7, "damping": 2e-8}),
    ("shipped, armature 2e-9", {"armature": 2e-9}),
)


def load_demos(path: Path) -> np.ndarray:
    """The fork demonstrations in metres and unit quaternions (the file's normalisation undone)."""
    d = np.load(path)
    return d["train"] / d["pose_scaling"] + d["pose_mean"]


def jobs_for(demos: np.ndarray, picks: list[int], floor_radius: float) -> list[tuple[int, tuple[float, float, float]]]:
    """(demo index, string pose) pairs: each label and the poses beside it, pulled onto the floor."""
    from demospace.tasks.yarn.labels import demo_string_pose

    out = []
    limit = floor_radius - 0.0051
    for i in picks:
        lab = demo_string_pose(demos[i])
        for ox, oy in OFFSETS:
            dx, dy = lab.dx + ox, lab.dy + oy
            r = math.hypot(dx, dy)
            if r > limit:
                dx, dy = dx * limit / r, dy * limit / r
            out.append((i, (dx, dy, lab.theta)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--demos", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-doc", action="store_true", help="Print only; leave docs/BENCHMARKS.md alone.")
    args = ap.parse_args()

    from demospace.progress import progress_bar
    from demospace.tasks.pool import RolloutPool
    from demospace.tasks.yarn.scene import SceneSpec
    from demospace.tasks.yarn.sim import StringPose
    from demospace.tasks.yarn.task import YarnTask

    demos = load_demos(args.data)
    picks = [int(i) for i in np.linspace(5, len(demos) - 1, args.demos).round()]
    base = SceneSpec()
    cases = jobs_for(demos, picks, base.plate.floor_radius)
    n = len(cases) * len(SEEDS)
    rows = []
    t0 = time.perf_counter()
    bar = progress_bar(n * len(SETTINGS), desc="yarn physics", unit="rollout")
    for name, over in SETTINGS:
        spec = dataclasses.replace(base, yarn=dataclasses.replace(base.yarn, **over))
        task = YarnTask(spec=spec)
        jobs = [(demos[i], StringPose(*pose), s) for i, pose in cases for s in SEEDS]
        with RolloutPool(task, args.workers) as pool:
            res = pool.run(jobs, bar.update)
        wins = np.array([r.success for r in res]).reshape(len(picks), -1)
        unstable = sum(not r.stable for r in res)
        rows.append((name, spec.yarn, int(wins.sum()), int((wins.sum(1) > 0).sum()), unstable))
    bar.close()
    wall = time.perf_counter() - t0

    y0 = base.yarn
    lines = [f"- Command: `.venv/bin/python benchmarks/yarn_physics.py --demos {args.demos} --workers {args.workers}`",
             f"- Machine: {machine()}; {args.workers} worker processes; {wall / 60:.1f} min.",
             f"- {args.demos} demonstrations (indices {picks[0]}-{picks[-1]}, evenly spaced), each at its geometric label "
             f"and 3 poses 10 mm beside it, {len(SEEDS)} trial seeds each: {n} rollouts per setting. Success: the "
             "yarn's centre of mass ends more than 40 mm above the floor. Only the yarn changes between rows "
             f"(shipped: {y0.capsules} capsules, {1e3 * y0.length:.0f} mm, radius {1e3 * y0.radius:.1f} mm, "
             f"mass {1e3 * y0.mass:g} g, joint stiffness {y0.stiffness:g} N m/rad, damping {y0.damping:g}, "
             f"armature {y0.armature:g} kg m^2).", "",
             "| yarn | success | 95 % CI (Wilson) | demonstrations that lift it at least once | unstable rollouts |",
             "| --- | --- | --- | --- | ---: |"]
    for name, _, k, lifted, unstable in rows:
        lo, hi = wilson(k, n)
        lines.append(f"| {name} | {k}/{n} = {k / n:.0%} | {lo:.0%} - {hi:.0%} | {lifted}/{len(picks)} | {unstable} |")
    lines += ["", "Reading: see the hand-written notes below the table."]
    text = "## Yarn physics: do the demonstrations lift the yarn where they were made for? (3.7 scene)\n\n" \
        + "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_section("yarn_physics", text)


if __name__ == "__main__":
    main()

"""The yarn task on the simulated Gen3 against the mocap fork (tasks/yarn/arm.py).

For fork demonstrations, each with a string pose it suits (given as DEMO:DX,DY,THETA, else the
demonstration's simulated label, `tasks/yarn/labels.py`), roll the yarn out on the same seeds three ways: the mocap fork along
the demonstration in the task's 4 s; the mocap fork along the same path at the arm plan's timing
(separates the effect of the slower, retimed motion from tracking); and the fork following the
simulated arm (PID tracking). Also reports the plan's duration, the tracking error (simulated
fork tip against the commanded path), the start sampling (tries, rejections by reason) and wall
time, and whether the default hold (fingertips on the handle's end) finds any start. Prints a
table, writes its section of docs/BENCHMARKS.md and, with --json, the numbers.

    .venv/bin/python benchmarks/yarn_arm.py [--cases 25 10:-0.00357,0.05146,0.0266 202] [--seeds 10]
        [--grip-depth -0.08] [--limits driver] [--json out.json] [--no-doc]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from _doc import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"


def _case(text: str, labels: list[Any]) -> tuple[int, Any]:
    from demospace.tasks.yarn.sim import StringPose

    demo, _, pose = text.partition(":")
    i = int(demo)
    return i, (StringPose(*(float(v) for v in pose.split(","))) if pose else labels[i])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["25", "10:-0.00357,0.05146,0.0266", "202"])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--grip-depth", type=float, default=-0.08, help="the hold the arm runs (fork_tool grip_depth)")
    ap.add_argument("--limits", choices=["driver", "dissertation"], default="driver")
    ap.add_argument("--tries", type=int, default=60)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-doc", action="store_true", help="Print only; leave docs/BENCHMARKS.md alone.")
    args = ap.parse_args()

    from demospace.data import load
    from demospace.tasks.errors import TaskError
    from demospace.tasks.yarn.arm import (
        GRIP_DEPTH,
        arm_placement,
        arm_robot,
        arm_trials,
        commanded_path,
        fork_tool,
        sample_start,
    )
    from demospace.tasks.yarn.labels import LabelCache
    from demospace.tasks.yarn.sim import YarnSim
    from demospace.tasks.yarn.task import YarnTask

    data = load(str(FORK)).values.astype(np.float64)
    labels = [None if f is None else f[0] for f in LabelCache().lookup(data, YarnTask().spec)]
    seeds = list(range(args.seeds))
    sim = YarnSim()
    placement = arm_placement()
    default_robot = arm_robot(placement)
    tool = fork_tool(grip_depth=args.grip_depth)
    rows = []
    for text in args.cases:
        i, pose = _case(text, labels)
        path = data[i]
        row: dict[str, Any] = {"demo": i, "pose": [pose.dx, pose.dy, pose.theta]}
        t0 = time.perf_counter()
        row["mocap_4s"] = float(np.mean([sim.rollout(path, pose, s, duration=4.0).success for s in seeds]))
        row["mocap_wall_s"] = time.perf_counter() - t0
        try:
            _, st = sample_start(path, default_robot, placement, tries=args.tries)
            row["default_hold"] = f"start after {st.tries} tries"
        except TaskError as exc:
            row["default_hold"] = str(exc).split(" (", 1)[1].split(")")[0]
        try:
            rep = arm_trials(path, pose, seeds, placement=placement, tool=tool, tries=args.tries, limits=args.limits)
        except TaskError as exc:
            row["arm_error"] = str(exc)
            rows.append(row)
            print(row, flush=True)
            continue
        d = rep.to_dict()
        timed = commanded_path(rep.plan, path, rep.times)
        row["mocap_plan_timing"] = float(np.mean([sim.rollout(timed, pose, s, duration=float(rep.times[-1])).success
                                                  for s in seeds]))
        row.update({"arm": d["success_rate"], "duration_s": d["duration_s"], "tracking": d["tracking_error"],
                    "pid_tracking_max_mm": d["simulation"]["tracking_error_max_mm"],
                    "sampling": d["start_sampling"], "arm_wall_s": d["wall_s"]})
        rows.append(row)
        print(row, flush=True)
    lines = [f"- Command: `.venv/bin/python benchmarks/yarn_arm.py --cases {' '.join(args.cases)} --seeds {args.seeds} "
             f"--grip-depth {args.grip_depth} --limits {args.limits} --tries {args.tries}`",
             f"- Machine: {machine()}; sequential, 1 thread.",
             f"- Seeds 0-{args.seeds - 1} (the yarn's resting angles), the same for the three ways of moving the fork; "
             f"the arm holds the fork with fork_tool(grip_depth={args.grip_depth}) and plans under the Gen3's "
             f"{args.limits} limits; the last column tries the bare hold (grip_depth={GRIP_DEPTH}).", "",
             "| demo | string pose | mocap, 4 s | mocap, plan timing | on the arm | plan s | track max / rms mm | "
             "start tries (rejected) | arm wall s | bare hold |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pose = ", ".join(f"{v:.4f}" for v in r["pose"])
        if "arm_error" in r:
            lines.append(f"| {r['demo']} | {pose} | {r['mocap_4s']:.0%} | - | no start: {r['arm_error'][:120]} | | | | "
                         f"| {r['default_hold']} |")
            continue
        rej = ", ".join(f"{n} {k}" for k, n in r["sampling"]["rejected"].items()) or "none"
        lines.append(f"| {r['demo']} | {pose} | {r['mocap_4s']:.0%} | {r['mocap_plan_timing']:.0%} | {r['arm']:.0%} | "
                     f"{r['duration_s']:.1f} | {r['tracking']['position_max_mm']:.2f} / "
                     f"{r['tracking']['position_rms_mm']:.2f} | {r['sampling']['tries']} ({rej}) | "
                     f"{r['arm_wall_s']:.1f} | {r['default_hold']} |")
    ran = [r for r in rows if "arm_error" not in r]
    if ran:
        n = args.seeds * len(ran)
        arm = round(sum(r["arm"] for r in ran) * args.seeds)
        mocap = round(sum(r["mocap_plan_timing"] for r in ran) * args.seeds)
        lines += ["", f"Reading: on the simulated arm {arm}/{n} trials lift the yarn, against {mocap}/{n} for the "
                  "mocap fork along the same path at the plan's timing: the difference is what tracking (IK, "
                  "spline, PID) changes; the mocap column at 4 s shows what the slower retimed motion changes."]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_section("yarn_arm", "## Yarn pick-up on the simulated Gen3 (3.7)\n\n" + text)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

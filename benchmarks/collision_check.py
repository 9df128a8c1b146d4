"""What the joint path's collision check costs, and how densely it looks.

For fork demonstrations placed in the Gen3 workspace (default placement, fork-in-gripper tool), after
IK and a joint spline, the time of `plan.check_joint_path` (median of --repeats calls) at the default
10 mm clearance and at 0 mm, with the configurations it visits and the most any point of the arm moves
between two of them (its bound), beside the reference measured in the same run: the same checker on 4
configurations per waypoint interval (the check before 2026-12-24), with the largest motion of the
gripper's centre between two of those.

    .venv/bin/python benchmarks/collision_check.py [--paths 4] [--repeats 3] [--waypoints 20 200]

Writes its section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--waypoints", type=int, nargs="+", default=[20, 200],
                    help="poses kept of each 200-step demonstration (few poses: long waypoint intervals)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    import mujoco
    import torch

    from demospace.data import load
    from demospace.robot.errors import RobotError
    from demospace.robot.ik import IKOptions, solve_path
    from demospace.robot.model import RobotModel
    from demospace.robot.placement import Placement, smooth_poses
    from demospace.robot.plan import check_joint_path
    from demospace.robot.retime import JointPath

    torch.set_num_threads(1)
    robot = RobotModel.gen3()
    checker = robot.collisions()
    gid = robot.mj.geom("demospace_gripper").id
    d = mujoco.MjData(robot.mj)

    def gripper(q: np.ndarray) -> np.ndarray:
        d.qpos[:] = q
        mujoco.mj_kinematics(robot.mj, d)
        return d.geom_xpos[gid].copy()

    data = load(str(FORK)).values.astype(np.float64)
    placement = Placement.centered(data)
    idx = np.linspace(0, len(data) - 1, args.paths).round().astype(int)
    rows, skipped = [], []
    for n, i in ((n, i) for n in args.waypoints for i in idx):
        keep = np.linspace(0, data.shape[1] - 1, n).round().astype(int)
        target = placement.apply(smooth_poses(data[i], 21)[keep])
        try:
            ik = solve_path(robot, target)
        except RobotError as exc:  # few poses far apart: IK may find no joint path without jumps
            print(f"{n} poses of demo {i}: skipped ({exc})", flush=True)
            skipped.append(f"{n} poses of demo {i}")
            continue
        path = JointPath(np.linspace(0, 1, len(target)), ik.q, segments=max(1, min(13, len(target) - 3)))
        old = path(np.linspace(0.0, 1.0, 4 * (len(target) - 1) + 1))
        old_secs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            checker.check(old)
            old_secs.append(time.perf_counter() - t0)
        old_move = 1e3 * float(np.linalg.norm(np.diff([gripper(q) for q in old], axis=0), axis=1).max())
        for clearance in (0.01, 0.0):
            secs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                rep = check_joint_path(robot, path, IKOptions(clearance=clearance), len(target))
                secs.append(time.perf_counter() - t0)
            rows.append((n, int(i), clearance, statistics.median(secs), rep, statistics.median(old_secs), len(old),
                         old_move))
            print(f"{n} poses of demo {i}, clearance {1e3 * clearance:.0f} mm: {statistics.median(secs):.3f} s, "
                  f"{rep['configurations_checked']} configurations, max motion "
                  f"{rep['max_motion_between_checks_mm']:.2f} mm; old {statistics.median(old_secs):.3f} s, "
                  f"{len(old)} configurations, gripper moved up to {old_move:.1f} mm", flush=True)

    lines = ["## Collision check of the joint path: cost and density", "",
             f"Fork demonstrations {idx.tolist()} ({' or '.join(map(str, args.waypoints))} of their 200 poses, "
             "Savitzky-Golay window 21, default "
             "placement, fork-in-gripper tool), IK and a joint spline; `check_joint_path` timed (median of "
             f"{args.repeats}) beside the same checker on 4 configurations per waypoint interval (the check "
             "before 2026-12-24), measured in the same run.", "",
             "| poses | demo | clearance | time | configurations | max motion between checks (bound) | old: time | "
             "old: configurations | old: gripper centre moved up to | time ratio |",
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for n, i, clearance, secs, rep, old_secs, old_n, old_move in rows:
        lines.append(f"| {n} | {i} | {1e3 * clearance:.0f} mm | {secs:.3f} s | {rep['configurations_checked']:,} | "
                     f"{rep['max_motion_between_checks_mm']:.2f} mm | {old_secs:.3f} s | {old_n} | "
                     f"{old_move:.1f} mm | {secs / old_secs:.1f}x |")
    lines += [""]
    if skipped:
        lines.append(f"- Skipped (IK found no joint path without jumps between so few poses): {', '.join(skipped)}.")
    lines += [f"- Machine: {machine()}; 1 torch thread; load average (1 min) {os.getloadavg()[0]:.2f} at "
              "the end (other processes share these CPUs).",
              f"- Command: `.venv/bin/python benchmarks/collision_check.py --paths {args.paths} --repeats "
              f"{args.repeats} --waypoints {' '.join(map(str, args.waypoints))}`; date: {datetime.date.today().isoformat()}."]
    if not args.no_write:
        write_section("collision_check", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

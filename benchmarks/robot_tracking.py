"""Simulated tracking of retimed fork paths: MuJoCo at 500 Hz with the PID joint controller.

For fork demonstrations planned with C_warp = 0.05 (default placement and tool, 100-point grid; the
planner's defaults: rest-to-rest under the Gen3 ROS 2 driver's limits, or --limits / --boundary),
simulate with inverse-dynamics feedforward, gravity-only feedforward and pure PID (inertia-shaped
gains, 8 Hz) and, for reference in the same run, per-joint diagonal gains with inverse-dynamics
feedforward; report the tool-tip tracking error against the planned tool path, the error against
the target poses, torque saturation, and simulation speed (wall time / simulated time, median of
--repeats). Writes its section of docs/BENCHMARKS.md.

    .venv/bin/python benchmarks/robot_tracking.py [--paths 4] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from _doc import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"
MODES = (("inverse_dynamics", "inertia"), ("gravity", "inertia"), ("none", "inertia"), ("inverse_dynamics", "diagonal"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paths", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limits", choices=["dissertation", "driver"], default="driver",
                    help="joint limits: the Gen3 ROS 2 driver's (the planner's default) or A.11.2's")
    ap.add_argument("--boundary", choices=["rest", "free"], default="rest")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    import mujoco

    from demospace.data import load
    from demospace.robot.model import RobotModel
    from demospace.robot.placement import Placement
    from demospace.robot.plan import plan_path
    from demospace.robot.simulate import simulate

    data = load(str(FORK)).values.astype(np.float64)
    placement = Placement.centered(data)
    idx = np.linspace(0, len(data) - 1, args.paths).round().astype(int)
    stats: dict[tuple[str, str], list[dict]] = {m: [] for m in MODES}
    speed: list[float] = []
    dev: list[float] = []
    for i in idx:
        plan = plan_path(data[i], robot=RobotModel.gen3(limits=args.limits), placement=placement, c_warp=0.05,
                         smooth=21, boundary=args.boundary)
        dev.append(plan.path_deviation()["max_mm"])
        for ff, gains in MODES:
            walls = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                sim = simulate(plan, feedforward=ff, gains=gains)
                walls.append(time.perf_counter() - t0)
            stats[(ff, gains)].append(sim.summary())
            if (ff, gains) == MODES[0]:
                speed.append(statistics.median(walls) / plan.duration)
        print(f"demo {i}: {plan.duration:.2f} s, " + ", ".join(
            f"{ff}/{g} {stats[(ff, g)][-1]['tracking_error_max_mm']:.2f} mm" for ff, g in MODES), flush=True)
    rows = []
    for ff, gains in MODES:
        s = stats[(ff, gains)]
        rows.append(f"| {ff} | {gains} | {max(r['tracking_error_max_mm'] for r in s):.2f} mm | "
                    f"{statistics.median(r['tracking_error_rms_mm'] for r in s):.3f} mm | "
                    f"{max(r['target_error_max_mm'] for r in s):.2f} mm | "
                    f"{100 * max(r['saturated_fraction'] for r in s):.1f} % |")
    text = f"""## Simulated tracking (MuJoCo, PID at 500 Hz)

{args.paths} fork demonstrations (indices {idx.tolist()}, Savitzky-Golay window 21), planned with C_warp = 0.05 on a
100-point grid (default placement, fork-in-gripper tool with 0.925 kg payload), simulated at 500 Hz control with 4
physics substeps, PID with 8 Hz closed-loop bandwidth, torques clipped to the A.11.2 limits. Plans: {args.boundary} ends,
{'the Gen3 ROS 2 driver speed and acceleration limits' if args.limits == 'driver' else 'A.11.2 speed limits'} (`--limits {args.limits} --boundary {args.boundary}`). Tracking error: tool tip
vs the planned tool path; target error: tool tip vs the target poses (includes the joint-spline fit to the IK
waypoints, max {max(dev):.2f} mm here).

| feedforward | gains | tracking error, worst max | tracking error, median RMS | target error, worst max | ticks saturated, worst |
| --- | --- | ---: | ---: | ---: | ---: |
{chr(10).join(rows)}

- Reference in the same run: per-joint (diagonal) gains, the usual servo design, against the mass-matrix-shaped
  gains used by default.
- Simulation speed: median wall time / simulated time {statistics.median(speed):.3f} (inverse-dynamics feedforward,
  inertia gains; {args.repeats} repeats), i.e. {1 / statistics.median(speed):.1f}x faster than real time, 1 thread.
- machine: {platform.machine()}, {os.cpu_count()} CPUs ({platform.system()} {platform.release()}), Python
  {platform.python_version()}, mujoco {mujoco.__version__}; load average (1 min) {os.getloadavg()[0]:.2f} at the end.
- command: `.venv/bin/python benchmarks/robot_tracking.py --paths {args.paths} --repeats {args.repeats}`;
  date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_write:
        write_section("robot_tracking", text)


if __name__ == "__main__":
    main()

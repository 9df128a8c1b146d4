"""How much faster a time-warping budget lets the Gen3 run a path, and how fast the retimer is.

For fork-data paths placed in the Gen3 workspace (default placement, fork-in-gripper tool),
after IK and a 33-piece joint spline, on a 100-point grid:
  T(C_warp = 0)        uniform scaling, closed form
  T(C_warp = 0.05)     IPOPT (the dissertation's budget, A.11.2)
  T(C_warp = inf)      IPOPT, against toppra (TOPP-RA, seidel) on the same problem as reference
and the solve times: first call in the process (CasADi builds the problem, then caches it),
then the median of --repeats warm calls, each next to toppra's time measured in the same run.
Paths: the fork demonstrations themselves (raw Vicon recordings, Savitzky-Golay window 21),
or, with --model, paths decoded from a trained model at seeded standard-normal latents
(no smoothing). The dissertation reports 1.8x for its letter-A path (3.6).

    .venv/bin/python benchmarks/retime_ratio.py [--paths 8] [--repeats 5] [--model runs/fork]

Writes its section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"


def toppra_solve(robot, path, grid: int) -> tuple[float, float]:
    """(duration, seconds) of TOPP-RA with joint speed + torque limits, rest to rest."""
    import toppra.algorithm as ta
    import toppra.constraint as tc
    from test_robot_retime import _ToppraPath

    t0 = time.perf_counter()
    vlim = np.stack([-robot.velocity_limits, robot.velocity_limits], 1)
    tlim = np.stack([-robot.torque_limits, robot.torque_limits], 1)
    cons = [tc.JointVelocityConstraint(vlim),
            tc.JointTorqueConstraint(lambda q, qd, qdd: robot.inverse_dynamics(q, qd, qdd)[0], tlim, np.zeros(7),
                                     discretization_scheme=tc.DiscretizationType.Interpolation)]
    gp = np.linspace(0.0, 1.0, grid)
    sd = ta.TOPPRA(cons, _ToppraPath(path), gridpoints=gp, solver_wrapper="seidel").compute_parameterization(0, 0)[1]
    return float(np.sum(2 * np.diff(gp) / (sd[1:] + sd[:-1]))), time.perf_counter() - t0


LIMIT_TEXT = {"dissertation": "A.11.2 limits (1.39/1.22 rad/s, 32/13 Nm)",
              "driver": "the Gen3 ROS 2 driver's limits (0.8727 rad/s, 1.0/10.0 rad/s^2) and A.11.2 torques"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paths", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--grid", type=int, default=100)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--limits", choices=["dissertation", "driver"], default="dissertation",
                    help="joint limits: A.11.2 (speed, torque) or the Gen3 ROS 2 driver's (speed, acceleration)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    from demospace.data import load
    from demospace.robot.ik import solve_path
    from demospace.robot.model import RobotModel
    from demospace.robot.placement import Placement, smooth_poses
    from demospace.robot.plan import model_poses
    from demospace.robot.retime import JointPath, gen3_limits, retime

    # A.11.2's speed and torque limits (the dissertation's ratio); the CLI's default is the ROS 2 driver's
    robot = RobotModel.gen3(limits=args.limits)
    if args.model is None:
        data = load(str(FORK)).values.astype(np.float64)
        placement = Placement.centered(data)
        idx = np.linspace(0, len(data) - 1, args.paths).round().astype(int)
        paths = [(f"demo {i}", smooth_poses(data[i], 21)) for i in idx]
        what = f"{args.paths} fork demonstrations (indices {idx.tolist()}), Savitzky-Golay window 21"
    else:
        from demospace.trained import load_model

        tm = load_model(args.model)
        placement = Placement.centered(model_poses(tm, np.zeros(tm.latent_dim)))
        zs = np.random.default_rng(0).standard_normal((args.paths, tm.latent_dim))
        paths = [(f"z {np.round(z, 2).tolist()}", model_poses(tm, z)) for z in zs]
        what = f"{args.paths} paths decoded by {tm.family} from {args.model} at seeded N(0, 1) latents"

    from demospace.robot.errors import RobotError

    rows, cold, skipped = [], None, []
    t_ours_inf, t_toppra, t_ours_w = [], [], []
    for name, poses in paths:
        target = placement.apply(poses)
        try:
            ik = solve_path(robot, target)
        except RobotError as exc:  # a sampled latent may decode outside the reachable workspace
            print(f"{name}: skipped ({exc})", flush=True)
            skipped.append(name)
            continue
        path = JointPath(np.linspace(0, 1, len(target)), ik.q, segments=(args.grid - 1) // 3)
        if cold is None:  # first IPOPT call in this process: includes CasADi's problem construction
            t0 = time.perf_counter()
            retime(path, gen3_limits(robot, 0.05), grid=args.grid)
            cold = time.perf_counter() - t0
        res, secs = {}, {}
        for c in (0.0, 0.05, math.inf):
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res[c] = retime(path, gen3_limits(robot, c), grid=args.grid)
                times.append(time.perf_counter() - t0)
            secs[c] = statistics.median(times)
        # the oracle problem: rest to rest, no safety margin, no midpoint constraints
        ours_inf, topp, ours_inf_s, topp_s = [], [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            o = retime(path, gen3_limits(robot, math.inf), grid=args.grid, boundary="rest", safety=0.0,
                       midpoints=False)
            ours_inf_s.append(time.perf_counter() - t0)
            ours_inf.append(o.duration / o.slowdown)
            d, s = toppra_solve(robot, path, args.grid)
            topp.append(d)
            topp_s.append(s)
        t_ours_inf.append(statistics.median(ours_inf_s))
        t_toppra.append(statistics.median(topp_s))
        t_ours_w.append(secs[0.05])
        rows.append({"name": name, "T0": res[0.0].duration, "T05": res[0.05].duration, "Tinf": res[math.inf].duration,
                     "ratio": res[0.0].duration / res[0.05].duration, "warp": res[0.05].warp_cost(),
                     "oracle_ours": ours_inf[0], "oracle_toppra": topp[0],
                     "s0": secs[0.0], "s05": secs[0.05], "sinf": secs[math.inf],
                     "margin": min(res[0.05].check["speed_margin"], res[0.05].check["torque_margin"]),
                     "slow": res[0.05].slowdown, "manip": ik.min_manipulability})
        r = rows[-1]
        print(f"{name}: T0 {r['T0']:.3f}  T0.05 {r['T05']:.3f}  ratio {r['ratio']:.2f}  Tinf {r['Tinf']:.3f}  "
              f"oracle ours {r['oracle_ours']:.4f} toppra {r['oracle_toppra']:.4f}  solve {r['s05']:.3f} s", flush=True)

    ratios = [r["ratio"] for r in rows]
    rel = [r["oracle_ours"] / r["oracle_toppra"] - 1 for r in rows]
    lines = [f"| {r['name']} | {r['T0']:.3f} s | {r['T05']:.3f} s | **{r['ratio']:.2f}x** | {r['Tinf']:.3f} s | "
             f"{r['warp']:.4f} | {100 * (r['oracle_ours'] / r['oracle_toppra'] - 1):+.3f} % | "
             f"{1e3 * r['s0']:.0f} / {1e3 * r['s05']:.0f} / {1e3 * r['sinf']:.0f} ms | {r['margin']:.3f} | "
             f"{r['manip']:.3f} |" for r in rows]
    title = " (paths decoded from a trained model)" if args.model else " (fork demonstrations)"
    text = f"""## Retiming: time-warp budget speed-up and solve time{title}

{what}{f"; {len(skipped)} of them skipped because IK found no joint path ({', '.join(skipped)})" if skipped else ""}; placed by the default `Placement.centered` (0.75 m in front of the Gen3, 0.2 m up, demo +y -> robot +x),
fork-in-gripper tool (0.27 m, 0.925 kg payload), DLS IK with rejection-sampled starts, 33-piece least-squares
joint spline, {args.grid}-point grid, {LIMIT_TEXT[args.limits]}, free end speeds, 1 % safety
margin, checked on a {10 * (args.grid - 1) + 1}-point grid. Times are medians of {args.repeats} warm calls.

| path | T(C=0) | T(C=0.05) | T(0) / T(0.05) | T(C=inf) | warp cost at 0.05 | C=inf vs toppra | solve C=0 / 0.05 / inf | worst margin | min manipulability |
| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |
{chr(10).join(lines)}

- T(C=0) / T(C=0.05): median **{statistics.median(ratios):.2f}x** (range {min(ratios):.2f}-{max(ratios):.2f}); the
  dissertation reports 1.8x for its letter-A path (different path and robot set-up, so only the order of
  magnitude is comparable).
- C=inf oracle (rest to rest, no safety margin, no midpoint constraints; toppra `Interpolation` torque
  discretisation, seidel LPs, same spline and grid): ours minus toppra, median {100 * statistics.median(rel):+.3f} %,
  worst |diff| {100 * max(abs(v) for v in rel):.3f} % (target 0.5 %; negative = IPOPT found a faster feasible timing).
- Solve time, C=0.05, {args.grid}-point grid: first call in the process {cold:.2f} s (CasADi builds and caches the
  problem), warm median {statistics.median(t_ours_w):.3f} s (target < 1 s). Reference measured in the same run:
  toppra solves the C=inf problem in {1e3 * statistics.median(t_toppra):.1f} ms vs {1e3 * statistics.median(t_ours_inf):.0f} ms
  for IPOPT on the same problem ({statistics.median(t_ours_inf) / statistics.median(t_toppra):.0f}x slower; toppra
  cannot express the warp budget, which is what IPOPT is for). IPOPT/MUMPS run single-threaded
  (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}); times include MuJoCo inverse dynamics along the
  path and the fine-grid check.
- machine: {machine()}; load average (1 min) {os.getloadavg()[0]:.2f} at the end (other processes share these CPUs).
- command: `.venv/bin/python benchmarks/retime_ratio.py --paths {args.paths} --repeats {args.repeats}"""
    text += f" --model {args.model}`" if args.model else "`"
    text += f"; date: {time.strftime('%Y-%m-%d')}.\n"
    print(text)
    if not args.no_write:
        # the model-decoded paths get their own section beside the demonstrations' one
        write_section("retime_ratio_model" if args.model else "retime_ratio", text, script="retime_ratio")


if __name__ == "__main__":
    main()

"""What the trajectory controller's interpolation between exported points does to a plan's limits.

For fork demonstrations planned with the planner's defaults (rest to rest, C_warp 0.05, the Gen3
ROS 2 driver's limits, 100-point grid, Savitzky-Golay window 21), each for an export rate: the peak
joint acceleration and speed at the exported points and of the quintic the joint_trajectory_controller
fits through them (`demospace.robot.interpolation.peaks`), before the planner's slow-down for the
controller (the timing the retiming returned) and after it (the plan), as a fraction of the limit;
the slow-down; and whether the plan made for 100 Hz passes the checks when exported at other rates.

    .venv/bin/python benchmarks/controller_interpolation.py [--paths 8] [--rates 50 100 250 1000]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"


def _ratios(timing, rate: float, vel: np.ndarray, acc: np.ndarray) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Peak |acceleration| and |speed| / limit at the points sampled at `rate` and of their quintic."""
    from demospace.robot.interpolation import peaks

    smp = timing.sample_rate(rate)
    pk = peaks(smp["t"], smp["q"], smp["qd"], smp["qdd"])
    return {"points_acc": float(np.max(np.abs(smp["qdd"]) / acc)), "quintic_acc": float(np.max(pk.acceleration / acc)),
            "points_vel": float(np.max(np.abs(smp["qd"]) / vel)), "quintic_vel": float(np.max(pk.velocity / vel))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paths", type=int, default=8)
    ap.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 250.0, 1000.0])
    args = ap.parse_args()
    t0 = time.perf_counter()
    from demospace.data import load
    from demospace.robot.errors import RobotError
    from demospace.robot.placement import Placement
    from demospace.robot.plan import plan_path

    data = load(str(FORK)).values.astype(np.float64)
    placement = Placement.centered(data)
    idx = np.linspace(0, len(data) - 1, args.paths).round().astype(int)
    rows: dict[float, list[dict[str, float]]] = {r: [] for r in args.rates}
    cross: dict[float, int] = {r: 0 for r in args.rates}
    for i in idx:
        for rate in args.rates:
            plan = plan_path(data[i], placement=placement, smooth=21, rate=rate)
            vel, acc = plan.robot.velocity_limits, plan.robot.acceleration_limits
            slow = float(plan.timing.check["controller_slowdown"])
            before = dataclasses.replace(plan.timing, sd=plan.timing.sd * slow)  # the retiming's own timing
            rows[rate].append({**{f"before_{k}": v for k, v in _ratios(before, rate, vel, acc).items()},
                               **{f"after_{k}": v for k, v in _ratios(plan.timing, rate, vel, acc).items()},
                               "slowdown": slow, "duration": plan.duration})
            if rate == 100.0:
                for other in args.rates:
                    try:
                        plan.verify(other)
                        cross[other] += 1
                    except RobotError:
                        pass
        print(f"demo {i}: " + ", ".join(f"{r:g} Hz x{rows[r][-1]['slowdown']:.4f}" for r in args.rates), flush=True)

    def med_max(key: str, rate: float) -> str:
        vals = [r[key] for r in rows[rate]]
        return f"{statistics.median(vals):.3f} / {max(vals):.3f}"

    lines = [
        "## Between the exported points: the controller's interpolation and the planner's slow-down for it",
        "",
        f"{args.paths} fork demonstrations (indices {idx.tolist()}), planned with the planner's defaults (rest to rest, "
        "C_warp 0.05, the Gen3 ROS 2 driver's limits, 100-point grid, Savitzky-Golay window 21) for each export "
        "rate. Peak joint acceleration and speed as a fraction of the limit (median / worst over the paths), at the "
        "exported points and of the quintic a joint_trajectory_controller fits through them "
        "(`demospace.robot.interpolation.peaks`: exact for the acceleration), for the retiming's own timing "
        "(before) and for the plan, slowed until the quintic keeps the limit with the fine check's margin "
        "(`plan.fit_to_controller`, after).",
        "",
        "| export rate | acceleration at the points, before | quintic's acceleration, before | quintic's "
        "acceleration, after | quintic's speed, after | slow-down (median / worst) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for rate in args.rates:
        slows = [r["slowdown"] for r in rows[rate]]
        lines.append(f"| {rate:g} Hz | {med_max('before_points_acc', rate)} | {med_max('before_quintic_acc', rate)} | "
                     f"{med_max('after_quintic_acc', rate)} | {med_max('after_quintic_vel', rate)} | "
                     f"{statistics.median(slows):.4f} / {max(slows):.4f} |")
    if 100.0 in args.rates:
        lines += ["", "A plan made for 100 Hz, exported at another rate (checked again there; a refusal names the rate "
                  "to plan for): " + ", ".join(f"{r:g} Hz passes for {cross[r]} of {args.paths}" for r in args.rates)
                  + "."]
    lines += [
        "",
        f"- Machine: {machine()}. Run time {(time.perf_counter() - t0) / 60:.1f} min.",
        f"- Command: `.venv/bin/python benchmarks/controller_interpolation.py --paths {args.paths} --rates "
        f"{' '.join(f'{r:g}' for r in args.rates)}`; date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("controller_interpolation", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

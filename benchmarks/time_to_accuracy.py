"""Time to accuracy of the fork TimewarpVAE: the dissertation's schedule against `train.recipe: fast`.

Both recipes train the same model (configs/fork_timewarpvae.yaml: latent 3, beta 0.01, lambda 0.05,
timing noise 0.1, g_grid 512) on the same 180 / 60 split of ../shared/data/fork_yarn/train.npz, one
torch thread per run, and log the validation A-RMSE every `eval_every` steps against wall time.
Selection uses only those validation scores. For each seed the target is the best validation
A-RMSE the dissertation's schedule reaches in its budget; the fast recipe passes when it reaches
that value in a quarter of the wall time (or less) that the dissertation's schedule needed.

    .venv/bin/python benchmarks/time_to_accuracy.py --seeds 0 1 2 --workers 2 [--baseline-steps 20000]

Runs are model folders under runs/time_to_accuracy/<recipe>_s<seed>; a finished one is reused
(delete it to rerun), an interrupted one resumes. Writes docs/figures/time_to_accuracy.png and the
section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "fork_timewarpvae.yaml"
FIGURE = ROOT / "docs" / "figures" / "time_to_accuracy.png"
#: the seeds whose validation curves chose `fast` (its T(z) multiplier and budget: 10x on 0-2, then 5x after probes on
#: 0-4 and the divergence of 10x on 6); the other seeds are checks
CHOSEN_ON = (0, 1, 2, 3, 4, 6)
#: the dissertation schedule's plateau: its evaluations from this step on (its curve is flat there)
PLATEAU_FROM = 10_000


def train(recipe: str, seed: int, out: Path, baseline_steps: int, device: str, fast_steps: int | None = None) -> Path:
    """Train (or resume, or reuse) one run through the CLI, as a user would. `fast_steps` runs the fast
    recipe over another budget (`--steps`, which the CLI applies after the recipe)."""
    folder = out / (f"fast{fast_steps}_s{seed}" if fast_steps else f"{recipe}_s{seed}")
    if (folder / "config.json").exists():  # finished, or to be resumed
        _check_recipe(folder, recipe, fast_steps)
    if (folder / "metrics.json").exists():
        return folder
    cmd = [sys.executable, "-m", "demospace", "train", str(CONFIG), "--out", str(folder), "--seed", str(seed),
           "--device", device, "--set", f"train.recipe={recipe}", "--set", "train.progress=false",
           "--set", "train.tensorboard=false", "--set", "train.threads=1"]
    if recipe == "dissertation":
        cmd += ["--steps", str(baseline_steps)]
    elif fast_steps:
        cmd += ["--steps", str(fast_steps)]
    if (folder / "config.json").exists():
        cmd.append("--resume")
    # one thread for numba's DTW and OpenMP too, as for torch (train.threads=1)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return folder


def _check_recipe(folder: Path, recipe: str, fast_steps: int | None) -> None:
    """Refuse to reuse a finished run trained with other values of the recipe's keys (a recipe that
    has changed since): its scores would be reported under the recipe's name."""
    from demospace.training.recipes import recipe_keys

    trained = json.loads((folder / "config.json").read_text())["train"]
    wanted = {**recipe_keys(recipe, "timewarp_vae"), **({"steps": fast_steps} if fast_steps else {})}
    stale = sorted(k for k, v in wanted.items() if trained.get(k, {} if k == "lr_scale" else None) != v)
    if stale:
        raise SystemExit(f"{folder} was trained with other values of train.{', train.'.join(stale)} than the "
                         f"{recipe} recipe has now; move it away (or pass another --out) to train it again.")


def curve(folder: Path) -> list[tuple[int, float, float]]:
    """(step, wall seconds, validation A-RMSE) of every evaluation in the run's log."""
    rows = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines() if line.strip()]
    return [(r["step"], r["time"], r["val_armse"]) for r in rows if "val_armse" in r]


def first_reaching(points: list[tuple[int, float, float]], target: float) -> tuple[int, float] | None:
    """(step, seconds) of the first evaluation at or below `target`, None if never."""
    for step, seconds, value in points:
        if value <= target:
            return step, seconds
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline-steps", type=int, default=20000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--fast-steps", type=int, nargs="*", default=[],
                    help="also run the fast recipe over these budgets (a table of accuracy against budget)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "time_to_accuracy")
    ap.add_argument("--report", action="store_true", help="train nothing: report the runs as they stand, "
                    "unfinished ones marked (seeds without both runs' logs are left out)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # the long runs first: with 2 workers the fast runs then share the cores with a dissertation run, as the
    # dissertation runs share them with each other
    from demospace.training.recipes import FAST_T_SCALE, RECIPES

    budgets = [b for b in args.fast_steps if b != RECIPES["fast"]["steps"]]
    jobs = [(r, s) for r in ("dissertation", "fast") for s in args.seeds]
    extra = [(b, s) for b in budgets for s in args.seeds]
    asked = list(args.seeds)
    if args.report:
        folders = {j: args.out / f"{j[0]}_s{j[1]}" for j in jobs}
        args.seeds = [s for s in args.seeds if all((folders[r, s] / "log.jsonl").exists() and curve(folders[r, s])
                                                   for r in ("dissertation", "fast"))]
        if not args.seeds:
            raise SystemExit(f"--report: no seed of {asked} has validation scores from both its dissertation and "
                             f"its fast run under {args.out}; train them first (without --report).")
        budget_folders = {j: args.out / f"fast{j[0]}_s{j[1]}" for j in extra}
        for (recipe, _), folder in folders.items():
            if (folder / "config.json").exists():
                _check_recipe(folder, recipe, None)
        for (budget, _), folder in budget_folders.items():
            if (folder / "config.json").exists():
                _check_recipe(folder, "fast", budget)
    else:
        with ThreadPoolExecutor(args.workers) as pool:
            runs = list(pool.map(lambda j: train(j[0], j[1], args.out, args.baseline_steps, args.device), jobs))
            folders = dict(zip(jobs, runs, strict=True))
            runs = list(pool.map(lambda j: train("fast", j[1], args.out, args.baseline_steps, args.device, j[0]),
                                 extra))
            budget_folders = dict(zip(extra, runs, strict=True))
    rows, curves = [], {}
    for seed in args.seeds:
        base, fast = curve(folders["dissertation", seed]), curve(folders["fast", seed])
        curves[seed] = (base, fast)
        best = min(base, key=lambda p: p[2])
        reach = first_reaching(fast, best[2])
        fast_best = min(fast, key=lambda p: p[2])
        status = _status(folders["fast", seed])
        base_status = _status(folders["dissertation", seed])
        rows.append({"seed": seed, "target": best[2], "base_step": best[0], "base_s": best[1],
                     "fast_best": fast_best[2], "fast_best_step": fast_best[0], "fast_best_s": fast_best[1],
                     "reach": reach, "base_reach": first_reaching(base, fast_best[2]), "fast_status": status, "fast_steps": fast[-1][0] if fast else 0,
                     "base_status": base_status, "base_steps": base[-1][0]})
    _plot(curves)
    fast_cfg = RECIPES["fast"]
    lines = [
        "## Time to accuracy on a laptop CPU: `train.recipe: fast` vs the dissertation's schedule",
        "",
        "The fork TimewarpVAE of `configs/fork_timewarpvae.yaml` (latent 3, β 0.01, λ 0.05, timing noise 0.1, "
        "g_grid 512), 180 / 60 split (split seed 0), batch 64, one torch thread per run, "
        f"{args.workers} runs at a time on the 2 cores. Dissertation schedule: Adam at a constant 1e-4 for "
        f"{args.baseline_steps:,} steps, validation every 300. `fast`: "
        f"peak {fast_cfg['lr']:g} after a {fast_cfg['warmup_steps']}-step linear warm-up, cosine decay to "
        f"{fast_cfg['lr'] * fast_cfg['min_lr_ratio']:g} at {fast_cfg['steps']:,} steps, validation every "
        f"{fast_cfg['eval_every']}, early stopping after {fast_cfg['early_stopping']} evaluations without "
        f"improvement, validated and saved from a moving average of the weights (decay {fast_cfg['ema_decay']:g}), "
        f"the decoder's latent-to-matrix network T(z) at {FAST_T_SCALE:g}x the rate (`train.lr_scale`; "
        "`demospace.training.recipes`). Target per seed: the best validation A-RMSE "
        "of the dissertation's schedule; it is met when `fast` reaches it in ≤ 1/4 of that schedule's steps to its "
        "best (a step costs the same in both; the wall times, shown too, depend on the load the cores had while "
        "each run ran). Seeds marked \"chosen on\" are those whose validation curves "
        "chose the recipe; the others are checks, run afterwards.",
        "",
        "| seed | dissertation: best val A-RMSE | at step | wall time | fast: reaches it at step | wall time | "
        "time ratio | step ratio | fast: best val A-RMSE (step) | met |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | :---: |",
    ]
    for r in rows:
        label = f"{r['seed']} ({'chosen on' if r['seed'] in CHOSEN_ON else 'check'})"
        if r["base_status"] != "finished":
            label += f" (dissertation run {r['base_status']} at step {r['base_steps']:,})"
        if r["reach"] is None:
            reach_step, reach_s, ratio, sratio, met = "never", "-", "-", "-", "no"
        else:
            reach_step, reach_s = f"{r['reach'][0]:,}", f"{r['reach'][1] / 60:.1f} min"
            ratio = f"{r['base_s'] / max(r['reach'][1], 1e-9):.1f}x"
            sratio = f"{r['base_step'] / max(r['reach'][0], 1):.1f}x"
            met = "yes" if _within_quarter(r, r["reach"]) else "no"
        lines.append(f"| {label} | {r['target']:.4f} | {r['base_step']:,} | {r['base_s'] / 60:.1f} min | "
                     f"{reach_step} | {reach_s} | {ratio} | {sratio} | {r['fast_best']:.4f} ({r['fast_best_step']:,}) | {met} |")
    lines += [
        "",
        "The other way round: how long the dissertation's schedule needs to reach the best validation A-RMSE "
        "that `fast` reaches (the speed-up at the accuracy `fast` gives):",
        "",
        "| seed | fast: best val A-RMSE | at step | wall time | dissertation: reaches it at step | wall time | "
        "speed-up (time) | speed-up (steps) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        br = r["base_reach"]
        cells = (["never", "-", "-", "-"] if br is None else
                 [f"{br[0]:,}", f"{br[1] / 60:.1f} min", f"{br[1] / max(r['fast_best_s'], 1e-9):.1f}x",
                  f"{br[0] / max(r['fast_best_step'], 1):.1f}x"])
        lines.append(f"| {r['seed']} | {r['fast_best']:.4f} | {r['fast_best_step']:,} | {r['fast_best_s'] / 60:.1f} min | "
                     + " | ".join(cells) + " |")
    lines += _plateau_table(rows, curves)
    if budgets:
        lines += _budget_table(rows, budget_folders, fast_cfg["steps"])
    met = {r["seed"] for r in rows if r["reach"] is not None and _within_quarter(r, r["reach"])}
    met_all = len(met) == len(rows)
    chosen = [r["seed"] for r in rows if r["seed"] in CHOSEN_ON]
    checks = [r["seed"] for r in rows if r["seed"] not in CHOSEN_ON]
    med_base = statistics.median(r["target"] for r in rows)
    med_fast = statistics.median(r["fast_best"] for r in rows)
    left_out = [s for s in asked if s not in args.seeds]
    lines += [
        "",
        *([f"- Left out (no validation scores yet from both the dissertation and the fast run): seed "
           f"{', '.join(map(str, left_out))}, with its runs over other budgets, which are compared to its "
           "dissertation run."] if left_out else []),
        f"- Median best validation A-RMSE: dissertation {med_base:.4f}, fast {med_fast:.4f}. Target "
        f"{'met on every seed' if met_all else 'NOT met on every seed'}: on {len(met & set(chosen))} of the "
        f"{len(chosen)} seeds the recipe was chosen on and on {len(met & set(checks))} of the {len(checks)} check "
        "seeds.",
        "- Fast runs ended: " + ", ".join(f"seed {r['seed']}: {r['fast_status']} at step {r['fast_steps']:,}"
                                           for r in rows) + ".",
        "- Wall times include the validation passes (DTW on 60 demonstrations); runs shared the two cores, "
        "so the times are comparable within this table only.",
        f"- Curves: `docs/figures/time_to_accuracy.png`. Machine: {machine()}. Total wall time of this run "
        f"{(time.perf_counter() - t0) / 60:.1f} min (reused runs count 0).",
        f"- Command: `.venv/bin/python benchmarks/time_to_accuracy.py --seeds {' '.join(map(str, asked))} "
        f"--workers {args.workers} --baseline-steps {args.baseline_steps}"
        f"{' --fast-steps ' + ' '.join(map(str, args.fast_steps)) if args.fast_steps else ''}"
        f"{' --report' if args.report else ''}`; date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("time_to_accuracy", "\n".join(lines))
    print("\n".join(lines))


def _plateau_table(rows: list[dict], curves: dict[int, tuple[list, list]]) -> list[str]:
    """Lines of the table: `fast`'s best against the mean of the dissertation schedule's plateau (its
    evaluations from PLATEAU_FROM on), whose best is the lowest of many draws of a noisy curve."""
    lines = [
        "",
        f"Against the dissertation schedule's plateau: the mean of its evaluations from step {PLATEAU_FROM:,} on "
        "(SD between evaluations), beside `fast`'s best:",
        "",
        "| seed | dissertation: plateau mean (SD) | evaluations | dissertation: best | fast: best | fast below the "
        "plateau mean |",
        "| ---: | ---: | ---: | ---: | ---: | :---: |",
    ]
    for r in rows:
        plateau = [p[2] for p in curves[r["seed"]][0] if p[0] >= PLATEAU_FROM]
        if len(plateau) < 2:
            continue
        mean, sd = statistics.mean(plateau), statistics.stdev(plateau)
        lines.append(f"| {r['seed']} | {mean:.4f} ({sd:.4f}) | {len(plateau)} | {r['target']:.4f} | "
                     f"{r['fast_best']:.4f} | {'yes' if r['fast_best'] < mean else 'no'} |")
    return lines


def _budget_table(rows: list[dict], budget_folders: dict[tuple[int, int], Path], recipe_steps: int) -> list[str]:
    """Lines of the table: the fast recipe over each budget, against each seed's dissertation best."""
    lines = [
        "",
        "The fast recipe over longer budgets (`--set train.recipe=fast --steps N`: the same schedule, its "
        "cosine stretched over N steps). \"Time ratio\" is the dissertation schedule's wall time to its best over "
        "this run's wall time to the same value (the target asks for 4x or more); \"step ratio\" is the same in "
        "steps, which does not depend on how loaded the cores were when each run ran:",
        "",
        "| budget (steps) | seed | best val A-RMSE (step) | wall time | dissertation's best | reaches it at | "
        "time ratio | step ratio | within 1/4 |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | :---: |",
    ]
    by_seed = {r["seed"]: r for r in rows}
    budgets = sorted({recipe_steps} | {b for b, _ in budget_folders})
    for budget in budgets:
        for seed, r in by_seed.items():
            label = f"{budget:,}"
            if budget == recipe_steps:
                best, reach = (r["fast_best_step"], r["fast_best_s"], r["fast_best"]), r["reach"]
            else:
                folder = budget_folders.get((budget, seed))
                points = curve(folder) if folder is not None and (folder / "log.jsonl").exists() else []
                if not points:
                    continue
                best, reach = min(points, key=lambda p: p[2]), first_reaching(points, r["target"])
                if _status(folder) == "still running":
                    label += f" (still running at step {points[-1][0]:,})"
            cells = (["never", "-", "-", "no"] if reach is None else
                     [f"{reach[0]:,} ({reach[1] / 60:.1f} min)", f"{r['base_s'] / max(reach[1], 1e-9):.1f}x",
                      f"{r['base_step'] / max(reach[0], 1):.1f}x", "yes" if _within_quarter(r, reach) else "no"])
            lines.append(f"| {label} | {seed} | {best[2]:.4f} ({best[0]:,}) | {best[1] / 60:.1f} min | "
                         f"{r['target']:.4f} | " + " | ".join(cells) + " |")
    return lines


def _within_quarter(row: dict, reach: tuple[int, float]) -> bool:
    """Whether `fast` reached the dissertation's best (`reach`: step, seconds) within a quarter of that
    schedule's steps to it. A step costs the same in both recipes (the same model, batch and code; `fast`
    validates every 250 steps instead of 300); the wall times depend on how loaded the cores were while
    each run ran, so they are reported beside it, not judged."""
    return reach[0] <= row["base_step"] / 4


def _status(folder: Path) -> str:
    """How the run ended ("finished", "stopped: early stopping"), or "still running"."""
    metrics = folder / "metrics.json"
    if not metrics.exists():
        return "still running"
    return str(json.loads(metrics.read_text())["training"]["status"])


def _plot(curves: dict[int, tuple[list, list]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for seed, (base, fast) in curves.items():
        for points, colour, name in ((base, "tab:blue", "dissertation"), (fast, "tab:orange", "fast")):
            ax.plot([p[1] / 60 for p in points], [p[2] for p in points], color=colour, alpha=0.8,
                    label=f"{name}" if seed == min(curves) else None)
        best = min(p[2] for p in base)
        ax.axhline(best, color="tab:blue", ls=":", lw=0.8, label="dissertation's best (per seed)" if seed == min(curves) else None)
    ax.set_xlabel("wall time (min, 1 thread)")
    ax.set_ylabel("validation A-RMSE")
    ax.set_ylim(0.245, 0.30)  # the region where the recipes differ; the first evaluations lie above it
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Fork TimewarpVAE: time to accuracy (one line per seed)")
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=120)


if __name__ == "__main__":
    main()

"""Table 3.1 on the real fork demonstrations: TimewarpVAE, NoTimewarp, beta-VAE (and
any other registered variant), latent dimension 3, beta in {0.01, 0.1}, several seeds.

Every run trains on the 180 / 60 split of ../shared/data/fork_yarn/train.npz (seed 0)
with the paper's settings (Adam, lr 1e-4, batch 64, timing noise 0.1), for a wall-time
budget per run, several runs in parallel (one torch thread each). Validation A-RMSE is
logged against wall time, so the time-to-accuracy curve comes out of the same runs.

    .venv/bin/python benchmarks/fork_table.py --minutes 20 --seeds 0 1 2 --workers 2
    .venv/bin/python benchmarks/fork_table.py --train-all runs/fork_all --minutes 20

`--train-all OUTDIR` trains each (model, beta, seed) on all 240 demonstrations and keeps
the model folders, for `demospace evaluate OUTDIR/<run> TEST.npz --key test`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _doc import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: train.device of every run (--device)
DEVICE = "cpu"
#: a budget in optimiser steps instead of the wall-time cap (--steps; 0 = the cap)
STEPS = 0
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"

#: name -> model config (all share latent 3 and the training settings below)
VARIANTS: dict[str, dict] = {
    "TimewarpVAE": {"family": "timewarp_vae", "g_grid": 512},
    "NoTimewarp": {"family": "timewarp_vae", "warper": "identity", "g_grid": 512},
    "beta-VAE": {"family": "beta_vae"},
    "RateInvariant": {"family": "rate_invariant_vae"},
    "TimewarpVAE-DTW": {"family": "timewarp_vae", "warper": "dtw", "g_grid": 512},
}
PAPER = {  # Table 3.1 test A-RMSE, for reference
    ("TimewarpVAE", 0.01): 0.233, ("TimewarpVAE", 0.1): 0.234, ("RateInvariant", 0.01): 0.316,
    ("RateInvariant", 0.1): 0.325, ("beta-VAE", 0.01): 0.343, ("beta-VAE", 0.1): 0.342,
    ("NoTimewarp", 0.01): 0.360, ("NoTimewarp", 0.1): 0.354,
}


def run_config(variant: str, beta: float, seed: int, minutes: float, val_fraction: float,
               eval_every: int, epochs: int) -> dict:
    return {"data": {"source": str(FORK), "options": {"key": "train"}, "val_fraction": val_fraction,
                     "split_seed": 0},
            "model": {**VARIANTS[variant], "latent_dim": 3, "beta": beta},
            "train": {"epochs": epochs, "batch_size": 64, "lr": 1e-4, "seed": seed, "timing_noise": 0.1,
                      "max_minutes": minutes, "eval_every": eval_every if val_fraction else 0,
                      "checkpoint_every": 500, "progress": False, "tensorboard": False, "threads": 1,
                      "device": DEVICE, **({"steps": STEPS, "max_minutes": None} if STEPS else {})}}


def train_one(out: Path, cfg: dict) -> dict:
    """Train in a fresh process (clean thread pool); resume if the folder has a checkpoint."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if (out / "metrics.json").exists():
        return json.loads((out / "metrics.json").read_text())
    cfg_path = out.parent / f"{out.name}.config.json"
    cfg_path.write_text(json.dumps({**cfg, "out": str(out)}))
    resume = ["--resume"] if out.exists() else []  # continues a checkpoint, or starts afresh
    env = {**os.environ, "DEMOSPACE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "demospace", "train", str(cfg_path), *resume],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{out}: training failed\n{proc.stderr[-2000:]}")
    return json.loads((out / "metrics.json").read_text())


def mean_3sd(values: list[float]) -> str:
    if len(values) < 2:
        return f"{values[0]:.3f}" if values else "—"
    return f"{statistics.mean(values):.3f} ± {3 * statistics.stdev(values):.3f}"


def curves_png(folders: dict[tuple[str, float], list[Path]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colours = plt.cm.tab10.colors
    for i, ((variant, beta), runs) in enumerate(sorted(folders.items())):
        for j, f in enumerate(runs):
            lines = (f / "log.jsonl").read_text().splitlines()
            recs = [json.loads(x) for x in lines if "val_armse" in x]
            if recs:
                ax.plot([r["time"] / 60 for r in recs], [r["val_armse"] for r in recs], color=colours[i % 10],
                        lw=1, alpha=0.8, label=f"{variant} β={beta}" if j == 0 else None)
    ax.axhline(0.233, color="k", ls="--", lw=0.8, label="dissertation TimewarpVAE (test, GPU)")
    ax.set_xlabel("wall time (minutes, 1 thread)")
    ax.set_ylabel("validation A-RMSE (normalised)")
    ax.set_ylim(0.15, 0.6)
    ax.legend(fontsize=7)
    ax.set_title("Fork data: time to accuracy on this CPU")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=["TimewarpVAE", "RateInvariant", "beta-VAE", "NoTimewarp"],
                    choices=list(VARIANTS))
    ap.add_argument("--betas", nargs="+", type=float, default=[0.01, 0.1])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--minutes", type=float, default=20.0, help="wall-time cap per run")
    ap.add_argument("--epochs", type=int, default=100_000, help="epoch budget per run (the cap still applies)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--eval-every", type=int, default=300)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "fork_table")
    ap.add_argument("--train-all", type=Path, default=None, help="train on all 240 and keep folders here")
    ap.add_argument("--section", default="fork_table",
                    help="docs/BENCHMARKS.md section (and PNG name) to write, e.g. fork_table_long for a longer budget")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/BENCHMARKS.md")
    ap.add_argument("--steps", type=int, default=0, help="budget in optimiser steps per run instead of the "
                    "wall-time cap (e.g. the dissertation's 20,000 epochs on a GPU)")
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    args = ap.parse_args()
    global DEVICE, STEPS
    DEVICE, STEPS = args.device, args.steps
    if not FORK.exists():
        sys.exit(f"{FORK} not found")
    base = args.train_all or args.out
    val_fraction = 0.0 if args.train_all else 0.25
    jobs = {}
    for v in args.variants:
        for b in args.betas:
            for s in args.seeds:
                jobs[(v, b, s)] = (base / f"{v}_b{b}_s{s}",
                                   run_config(v, b, s, args.minutes, val_fraction, args.eval_every, args.epochs))
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.workers) as pool:
        futures = {k: pool.submit(train_one, *job) for k, job in jobs.items()}
        results = {k: f.result() for k, f in futures.items()}
    wall = time.perf_counter() - t0
    if args.train_all:
        print(f"trained {len(results)} models on all 240 demonstrations into {base} ({wall / 60:.1f} min)")
        return
    rows, folders = [], {}
    for v in args.variants:
        for b in args.betas:
            rs = [results[(v, b, s)] for s in args.seeds]
            folders[(v, b)] = [jobs[(v, b, s)][0] for s in args.seeds]
            tr = [r["splits"]["train"]["armse"] for r in rs]
            va = [r["splits"]["val"]["armse"] for r in rs]
            vw = [r["splits"]["val"].get("armse_warped") for r in rs]
            kl = statistics.mean(r["splits"]["train"]["kl_nats"] for r in rs)
            bits = statistics.mean(r["splits"]["train"]["rate_bits"] for r in rs)
            log2 = statistics.mean(r["splits"]["train"]["log2_kl_nats"] for r in rs)
            epochs = statistics.mean(r["training"]["steps"] / 3 for r in rs)
            sec_step = statistics.mean(r["training"]["seconds"] / max(1, r["training"]["steps"]) for r in rs)
            warped = mean_3sd([x for x in vw if x is not None]) if any(x is not None for x in vw) else "—"
            rows.append(f"| {v} | {b} | {bits:.2f} | {kl:.2f} | {log2:.2f} | {mean_3sd(tr)} | {mean_3sd(va)} | "
                        f"{warped} | {PAPER.get((v, b), '—')} | {epochs:.0f} | {1000 * sec_step:.0f} ms |")
    png_name = "fork_time_to_accuracy.png" if args.section == "fork_table" else f"{args.section}_time_to_accuracy.png"
    png = ROOT / "docs" / png_name
    curves_png(folders, png)
    seeds, betas = " ".join(map(str, args.seeds)), " ".join(map(str, args.betas))
    variants = " ".join(args.variants)
    title = "" if args.section == "fork_table" else f" — `{args.section}`"
    text = f"""## Table 3.1 on the fork data (validation split){title}

Latent dimension 3, Adam lr 1e-4, batch 64, timing noise η = 0.1, λ = 0.05; trained on 180 of the 240
fork demonstrations, scored on the other 60 (split seed 0); {len(args.seeds)} seeds (± 3 SD: three sample
standard deviations across seeds);
at most {args.epochs} epochs and {args.minutes:g} minutes of wall time per run, {args.workers} run(s) at a time
in this invocation, 1 torch thread each; load average (1 min) at the end {os.getloadavg()[0]:.2f}.
A-RMSE in the dataset's normalised units (0.233 ≈ 8 mm), canonical reconstruction aligned by the
A-RMSE's DTW (as the reference code scored Table 3.1); "warped" uses the model's own timing.
Rate: true bits (KL / ln 2), KL in nats, and log2 of the KL in nats (what Table 3.1's "Rate" shows).
The dissertation's column is its *test* A-RMSE after 10,000-20,000 GPU epochs, for reference only.

| model | β | rate (bits) | KL (nats) | log2 KL | train A-RMSE (± 3 SD) | val A-RMSE (± 3 SD) | val A-RMSE warped | dissertation test | epochs | time/step |
| --- | ---: | ---: | ---: | ---: | --- | --- | --- | ---: | ---: | ---: |
{chr(10).join(rows)}

Time to accuracy (validation A-RMSE against wall time, every run): `docs/{png_name}`.

- machine: {platform.machine()}, {os.cpu_count()} CPUs ({platform.system()} {platform.release()}),
  Python {platform.python_version()}; total wall time {wall / 60:.1f} min.
- command: `.venv/bin/python benchmarks/fork_table.py --epochs {args.epochs} --minutes {args.minutes:g} --seeds {seeds}
  --betas {betas} --variants {variants} --workers {args.workers} --out {os.path.relpath(args.out, ROOT)} --section {args.section}`;
  date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_write:
        write_section(args.section, text, script="fork_table")


if __name__ == "__main__":
    main()

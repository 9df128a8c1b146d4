"""Fig. 3.11 analogue on the LASA handwriting data: A-RMSE (train and held-out)
against latent dimension for TimewarpVAE, beta-VAE, PCA and Parametric DMP.

All 30 LASA shapes x 7 demonstrations (210 trajectories of 2-D positions, 200 steps),
split 75 / 25 (seed 0), normalised so that E[x^2 + y^2] = 2 on the training split
(dissertation 3.5.2). The VAEs train for a fixed wall-time budget each, several in
parallel (one torch thread each); PCA and DMP are fitted in closed form.

    .venv/bin/python benchmarks/lasa_latent_dims.py --dims 1 2 3 4 6 8 --minutes 3 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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
PNG = ROOT / "docs" / "lasa_latent_dims.png"

MODELS = {
    "TimewarpVAE": {"family": "timewarp_vae", "g_grid": 512},
    "beta-VAE": {"family": "beta_vae"},
    "PCA": {"family": "pca"},
    "Parametric DMP": {"family": "parametric_dmp"},
}


def config(model: str, dim: int, minutes: float, seed: int) -> dict:
    trainable = MODELS[model]["family"] in ("timewarp_vae", "beta_vae")
    train = {"epochs": 100_000, "batch_size": 64, "lr": 1e-3, "seed": seed, "max_minutes": minutes,
             "timing_noise": 0.1 if trainable else 0.0, "progress": False, "tensorboard": False,
             "checkpoint_every": 2000, "threads": 1, "anneal": {"beta": 500}, "device": DEVICE,
             **({"steps": STEPS, "max_minutes": None} if STEPS else {})}
    return {"data": {"source": "lasa:all", "val_fraction": 0.25, "split_seed": 0},
            "model": {**MODELS[model], "latent_dim": dim, **({"beta": 0.01} if trainable else {})},
            "train": train if trainable else {"progress": False}}


def run(out: Path, cfg: dict) -> dict:
    if (out / "metrics.json").exists():
        return json.loads((out / "metrics.json").read_text())
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.parent / f"{out.name}.config.json"
    path.write_text(json.dumps({**cfg, "out": str(out)}))
    resume = ["--resume"] if out.exists() else []  # continues a checkpoint, or starts afresh
    env = {**os.environ, "DEMOSPACE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "demospace", "train", str(path), *resume],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{out}: {proc.stderr[-2000:]}")
    return json.loads((out / "metrics.json").read_text())


def plot(results: dict, dims: list[int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for split, ax in zip(("train", "val"), axes, strict=True):
        for model in MODELS:
            ys = [results[(model, d)]["splits"][split]["armse"] for d in dims if (model, d) in results]
            ax.plot(dims[: len(ys)], ys, "o-", label=model)
        ax.set_xlabel("latent dimension")
        ax.set_title("training" if split == "train" else "held-out (25 %)")
        ax.set_yscale("log")
    axes[0].set_ylabel("A-RMSE (normalised)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(PNG, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dims", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6, 7, 8])
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "lasa_latent_dims")
    ap.add_argument("--steps", type=int, default=0, help="budget in optimiser steps per run instead of the "
                    "wall-time cap (e.g. the dissertation's 20,000 epochs on a GPU)")
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    args = ap.parse_args()
    global DEVICE, STEPS
    DEVICE, STEPS = args.device, args.steps
    jobs = {(m, d): (args.out / f"{m.replace(' ', '_')}_d{d}", config(m, d, args.minutes, args.seed))
            for m in args.models for d in args.dims}
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.workers) as pool:
        futures = {k: pool.submit(run, *v) for k, v in jobs.items()}
        results = {k: f.result() for k, f in futures.items()}
    plot(results, args.dims)
    header = "| model | " + " | ".join(f"d={d}" for d in args.dims) + " |"
    rows = [header, "| --- |" + " ---: |" * len(args.dims)]
    for m in args.models:
        for split in ("train", "val"):
            cells = [f"{results[(m, d)]['splits'][split]['armse']:.3f}" for d in args.dims]
            rows.append(f"| {m} ({'train' if split == 'train' else 'held-out'}) | " + " | ".join(cells) + " |")
    text = f"""## A-RMSE against latent dimension on LASA (Fig. 3.11 analogue)

All 30 LASA shapes (210 demonstrations, 2-D, 200 steps), 75 / 25 split (seed 0); VAEs: Adam lr 1e-3,
batch 64, timing noise 0.1, β = 0.01 annealed over 500 steps, {args.minutes:g} min of wall time each
(1 torch thread, {args.workers} in parallel); PCA and Parametric DMP (20 weights per dimension) fitted in
closed form. A-RMSE in normalised units (E[x² + y²] = 2 on the training split). Plot: `docs/lasa_latent_dims.png`.

{chr(10).join(rows)}

- machine: {platform.machine()}, {os.cpu_count()} CPUs ({platform.system()} {platform.release()}), Python
  {platform.python_version()}; total wall time {(time.perf_counter() - t0) / 60:.1f} min; seed {args.seed}.
- command: `.venv/bin/python benchmarks/lasa_latent_dims.py --dims {' '.join(map(str, args.dims))} --minutes {args.minutes:g} --workers {args.workers}`; date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    write_section("lasa_latent_dims", text)


if __name__ == "__main__":
    main()

"""Fig. 3.11 and Fig. 3.12 analogues on the LASA handwriting data: A-RMSE (train and
held-out) and rate against latent dimension.

Fig. 3.11: TimewarpVAE, beta-VAE, Rate-Invariant VAE, PCA and Parametric DMP (the
reference's forcing-term version; our kernel-weight, trajectory-metric version as a
labelled variant). Fig. 3.12: TimewarpVAE and its ablations NoAugment (timing noise 0),
NoNonlinearity (T(z) linear), NoTimewarp (identity warper) and TimewarpVAE-DTW.

All 30 LASA shapes x 7 demonstrations (210 trajectories of 2-D positions, 200 steps),
split 75 / 25 (seed 0), normalised so that E[x^2 + y^2] = 2 on the training split
(dissertation 3.5.2). The VAEs train as 3.5.5 trains them (Adam lr 1e-3, batch 64) for
`--epochs` each, capped at `--minutes` of wall time (the epochs reached are reported);
`--full-budget` is the dissertation's 20,000 epochs with no cap (for a GPU: add
`--device cuda`). Several runs in parallel, one torch thread each; PCA and DMP are fitted
in closed form. Finished runs are reused, so an interrupted invocation continues.

    .venv/bin/python benchmarks/lasa_latent_dims.py --dims 1 2 3 4 6 8 --epochs 1000 --minutes 4 --workers 2
    .venv/bin/python benchmarks/lasa_latent_dims.py --full-budget --device cuda --workers 4
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _doc import write_section  # noqa: E402
from _train import train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: train.device of every run (--device)
DEVICE = "cpu"
#: a budget in optimiser steps instead of the wall-time cap (--steps; 0 = the cap)
STEPS = 0

#: name -> (model config, timing noise eta); eta None for the closed-form fits
MODELS: dict[str, tuple[dict, float | None]] = {
    "TimewarpVAE": ({"family": "timewarp_vae", "g_grid": 512}, 0.1),
    "beta-VAE": ({"family": "beta_vae"}, 0.1),
    "RateInvariant": ({"family": "rate_invariant_vae"}, 0.1),
    "PCA": ({"family": "pca"}, None),
    "Parametric DMP": ({"family": "parametric_dmp"}, None),
    "Parametric DMP (ours: kernel weights, trajectory metric)":
        ({"family": "parametric_dmp", "parameters": "weights", "metric": "trajectory"}, None),
    "NoAugment": ({"family": "timewarp_vae", "g_grid": 512}, 0.0),
    "NoNonlinearity": ({"family": "timewarp_vae", "g_grid": 512, "t_hidden": []}, 0.1),
    "NoTimewarp": ({"family": "timewarp_vae", "g_grid": 512, "warper": "identity"}, 0.1),
    "TimewarpVAE-DTW": ({"family": "timewarp_vae", "g_grid": 512, "warper": "dtw"}, 0.1),
}
FIGURES = {
    "Fig. 3.11": ["TimewarpVAE", "beta-VAE", "RateInvariant", "PCA", "Parametric DMP",
                  "Parametric DMP (ours: kernel weights, trajectory metric)"],
    "Fig. 3.12": ["TimewarpVAE", "NoAugment", "NoNonlinearity", "NoTimewarp", "TimewarpVAE-DTW"],
}
#: the dissertation's budget (3.5.5): 20,000 epochs, Adam lr 1e-3, batch 64
FULL_EPOCHS = 20_000


def config(model: str, dim: int, epochs: int, minutes: float | None, seed: int) -> dict:
    spec, eta = MODELS[model]
    trainable = eta is not None
    train = {"epochs": epochs, "batch_size": 64, "lr": 1e-3, "seed": seed, "max_minutes": minutes,
             "timing_noise": eta or 0.0, "progress": False, "tensorboard": False,
             "checkpoint_every": 2000, "threads": 1, "anneal": {"beta": 500}, "device": DEVICE,
             **({"steps": STEPS, "max_minutes": None} if STEPS else {})}
    return {"data": {"source": "lasa:all", "val_fraction": 0.25, "split_seed": 0},
            "model": {**spec, "latent_dim": dim, **({"beta": 0.01} if trainable else {})},
            "train": train if trainable else {"progress": False}}


def run(out: Path, cfg: dict) -> dict:
    return train_config({**cfg, "out": str(out)})


def plot(results: dict, dims: list[int], figure: str, models: list[str], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for split, ax in zip(("train", "val"), axes, strict=True):
        for model in models:
            pts = [(d, results[(model, d)]["splits"][split]["armse"]) for d in dims if (model, d) in results]
            if pts:
                ax.plot(*zip(*pts, strict=True), "o--" if "ours" in model else "o-", label=model)
        ax.set_xlabel("latent dimension")
        ax.set_title(f"{figure} analogue: " + ("training" if split == "train" else "held-out (25 %)"))
        ax.set_yscale("log")
    axes[0].set_ylabel("A-RMSE (normalised)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def epochs_of(result: dict, n_train: int) -> float | None:
    """Epochs the run trained (None for closed-form fits), from its steps and the training set size."""
    training = result.get("training", {})
    if training.get("status") == "fitted":
        return None
    return int(training.get("steps") or 0) / -(-n_train // 64)


def epochs_text(epochs: list[float | None]) -> str:
    """'closed form', one count, or the range over the runs of a model."""
    done = [e for e in epochs if e is not None]
    if not done:
        return "closed form"
    lo, hi = min(done), max(done)
    return f"{lo:,.0f}" if round(lo) == round(hi) else f"{lo:,.0f}-{hi:,.0f}"


#: a VAE whose training-split rate is below this learnt (almost) nothing from its latent
COLLAPSED_BITS = 1.0


def collapsed(result: dict) -> bool:
    rate = result["splits"]["train"].get("rate_bits")
    return rate is not None and rate < COLLAPSED_BITS


def table(results: dict, dims: list[int], models: list[str], n_train: int) -> str:
    header = "| model | " + " | ".join(f"d={d}" for d in dims) + " | epochs reached |"
    rows = [header, "| --- |" + " ---: |" * len(dims) + " --- |"]
    for m in models:
        done = [d for d in dims if (m, d) in results]
        epochs = epochs_text([epochs_of(results[(m, d)], n_train) for d in done])
        for split in ("train", "val"):
            cells = [f"{results[(m, d)]['splits'][split]['armse']:.3f}{'*' if collapsed(results[(m, d)]) else ''}"
                     if (m, d) in results else "—" for d in dims]
            rows.append(f"| {m} ({'train' if split == 'train' else 'held-out'}) | " + " | ".join(cells)
                        + f" | {epochs if split == 'train' else ''} |")
        if any("rate_bits" in results[(m, d)]["splits"]["train"] for d in done):
            cells = [f"{results[(m, d)]['splits']['train'].get('rate_bits', float('nan')):.1f}"
                     if (m, d) in results else "—" for d in dims]
            rows.append(f"| {m} (rate, bits) | " + " | ".join(cells) + " | |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dims", nargs="+", type=int, default=[1, 2, 3, 4, 6, 8])
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--epochs", type=int, default=1000, help="epochs per VAE (the dissertation: 20,000)")
    ap.add_argument("--minutes", type=float, default=4.0, help="wall-time cap per VAE (0: none)")
    ap.add_argument("--full-budget", action="store_true",
                    help=f"the dissertation's budget: {FULL_EPOCHS:,} epochs, no wall-time cap")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="run folders (default runs/lasa_latent_dims/<budget>)")
    ap.add_argument("--steps", type=int, default=0, help="budget in optimiser steps per run instead of epochs "
                    "and the wall-time cap")
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    ap.add_argument("--no-doc", action="store_true", help="do not write docs/BENCHMARKS.md")
    args = ap.parse_args()
    global DEVICE, STEPS
    DEVICE, STEPS = args.device, args.steps
    epochs, minutes = (FULL_EPOCHS, None) if args.full_budget else (args.epochs, args.minutes or None)
    budget = f"s{STEPS}" if STEPS else f"e{epochs}" + (f"_m{minutes:g}" if minutes else "")
    out = args.out or ROOT / "runs" / "lasa_latent_dims" / budget
    # slowest first, so the pool's tail is short
    order = sorted(args.models, key=lambda m: ("dtw" not in str(MODELS[m][0]), MODELS[m][1] is None))
    jobs = {(m, d): (out / f"{m.split(' (')[0].replace(' ', '_')}{'_ours' if 'ours' in m else ''}_d{d}",
                     config(m, d, epochs, minutes, args.seed))
            for m in order for d in sorted(args.dims, reverse=True)}
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.workers) as pool:
        futures = {k: pool.submit(run, *v) for k, v in jobs.items()}
        results = {}
        for k, f in futures.items():
            results[k] = f.result()
            print(f"  {k[0]} d={k[1]}: held-out A-RMSE {results[k]['splits']['val']['armse']:.3f} "
                  f"({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)
    n_train = int(next(iter(results.values()))["splits"]["train"]["n"])
    wall = (time.perf_counter() - t0) / 60
    budget_txt = (f"{STEPS:,} optimiser steps each" if STEPS else f"{epochs:,} epochs each"
                  + (f", capped at {minutes:g} min of wall time" if minutes else ""))
    sections = []
    for figure, names in FIGURES.items():
        models = [m for m in names if m in args.models]
        if not models:
            continue
        png = (out if args.no_doc else ROOT / "docs") / ("lasa_latent_dims.png" if figure == "Fig. 3.11"
                                                         else "lasa_ablations.png")
        plot(results, args.dims, figure, models, png)
        note = ("\n\n\\* rate below 1 bit: the VAE learnt (almost) nothing from its latent; not a result."
                if any(collapsed(results[(m, d)]) for m in models for d in args.dims if (m, d) in results) else "")
        sections.append(f"### {figure} analogue\n\n{table(results, args.dims, models, n_train)}{note}\n\n"
                        f"Plot: `docs/{png.name}`.")
    cmd = " ".join(["benchmarks/lasa_latent_dims.py", *sys.argv[1:]])
    text = f"""## A-RMSE against latent dimension on LASA (Fig. 3.11 and Fig. 3.12 analogues)

All 30 LASA shapes (210 demonstrations, 2-D, 200 steps), 75 / 25 split (seed 0; {n_train} training
demonstrations); VAEs as 3.5.5 trains them: Adam lr 1e-3, batch 64, β = 0.01 annealed over 500 steps,
timing noise η = 0.1 (0 for NoAugment), **{budget_txt}** (the dissertation: {FULL_EPOCHS:,} epochs; 1 torch
thread, {args.workers} runs in parallel). PCA and Parametric DMP are fitted in closed form; Parametric DMP is
the reference code's baseline (PCA on a velocity-level DMP's forcing-term samples, start and goal x 100), the
"ours" row the kernel-weight DMP of movement_primitives with PCA in the trajectory metric (a variant, not the
dissertation's baseline). A-RMSE in normalised units (E[x² + y²] = 2 on the training split); rate in bits
(KL / ln 2) on the training split. The dissertation's data is a Wii-remote letter-A set, not LASA, so only
orderings are comparable.

{chr(10).join(chr(10) + s_ + chr(10) for s_ in sections)}
- machine: {platform.machine()}, {os.cpu_count()} CPUs ({platform.system()} {platform.release()}), Python
  {platform.python_version()}; wall time of this invocation {wall:.1f} min (finished runs are reused); seed {args.seed}.
- command: `.venv/bin/python {cmd}`; date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_doc:
        write_section("lasa_latent_dims", text)


if __name__ == "__main__":
    main()

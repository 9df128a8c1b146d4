"""Fig. 4.6 on three-dots: JL1-VAE against the disentanglement_lib baselines, local MIG and
local modularity at rho = 0.1.

Methods (A.13's settings, `demospace.models.disentangle.PAPER_SETTINGS`): beta-VAE (beta = 4),
AnnealedVAE (c_max = 25, gamma = 1000), FactorVAE (gamma = 30), DIP-VAE-I (lambda_od = 5,
lambda_d = 50), DIP-VAE-II (lambda_od = 5, lambda_d = 5), beta-TCVAE (beta = 4) and JL1-VAE
(beta = 4, gamma = 0.1, the A.12 estimator: all columns by forward differences at z.detach()).
All use the image VAE (10 latents; log-variance bias -3 at initialisation, as the JL1-VAE
reference), batch 64, Adam lr 1e-4, batches drawn independently at random from the cache
(`train.sampling: independent`).

Budget: `--steps` batches per run, by default the JL1-VAE benchmark's (`threedots_local.py`'s
DEFAULT_STEPS, 1,500) instead of the dissertation's 300,000. Schedules shrink with it: the dissertation's 100,000-step ramps (a third of training)
become steps / 3 - AnnealedVAE's capacity C (disentanglement_lib's iteration threshold) and
JL1-VAE's beta and gamma. The other baselines are not annealed (disentanglement_lib does not;
Fig. 4.6's beta-VAE is disentanglement_lib's).

Each method is one sweep (`demospace.sweep`, local pool, resumable) in OUT/<method>/, seeds
varying; a rerun skips finished trials and continues stopped ones from their checkpoints.
Scores are cached beside each model (local_metrics_*.json), so rescoring is free.

    .venv/bin/python benchmarks/threedots_baselines.py --workers 2 --seeds 0 1 2 3 4
    .venv/bin/python benchmarks/threedots_baselines.py --methods beta-VAE FactorVAE --steps 2000 --n-points 1000
    .venv/bin/python benchmarks/threedots_baselines.py --plan     # validate configs, show what would run

Writes the `threedots_baselines` section (or `--section NAME`) of docs/BENCHMARKS.md and
docs/figures/NAME.png.

LEAD-ADAPT marks the places that code against the image-VAE / three-dots / local-metrics API
of issue 5 by name (written concurrently): `JL1_MODEL`, `run_config` and `score_model`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from _doc import machine, write_section  # noqa: E402

from demospace.models.disentangle import PAPER_SETTINGS

ROOT = Path(__file__).resolve().parents[1]
#: train.device of every run (--device)
DEVICE = "cpu"

from threedots_local import DEFAULT_N_IMAGES as JL1_N_IMAGES  # noqa: E402  (both benchmarks train alike)
from threedots_local import DEFAULT_STEPS as JL1_STEPS  # noqa: E402

SECTION = "threedots_baselines"
RHO = 0.1
LOCAL_SAMPLES = 20
BINS = 5  # A.13: 5-bin histograms for the local metrics
#: the dissertation's schedules: 100,000 of 300,000 batches
ANNEAL_FRACTION = 100_000 / 300_000

from threedots_local import JL1, VARIANTS  # noqa: E402  (the JL1-VAE estimators that benchmark trains)

#: JL1-VAE as the JL1-VAE benchmark trains it; beta and gamma anneal (A.13)
JL1_MODEL: dict[str, Any] = {"objective": "beta", "beta": 4.0, **JL1}
JL1_ANNEALED = ("beta", "jacobian_gamma")

#: name -> (image-VAE config values, names of the weights annealed over the first third)
METHODS: dict[str, tuple[dict[str, Any], tuple[str, ...]]] = {
    "beta-VAE": ({"objective": "beta", **PAPER_SETTINGS["beta"]}, ()),
    "AnnealedVAE": ({"objective": "annealed", **PAPER_SETTINGS["annealed"]}, ("capacity",)),
    "FactorVAE": ({"objective": "factor", **PAPER_SETTINGS["factor"]}, ()),
    "DIP-VAE-I": ({"objective": "dip_i", **PAPER_SETTINGS["dip_i"]}, ()),
    "DIP-VAE-II": ({"objective": "dip_ii", **PAPER_SETTINGS["dip_ii"]}, ()),
    "beta-TCVAE": ({"objective": "tcvae", **PAPER_SETTINGS["tcvae"]}, ()),
    "JL1-VAE": (JL1_MODEL, JL1_ANNEALED),
}
#: not in the default set: the cheaper estimators of the same penalty (one sampled column, x10), at
#: z.detach() like the reference or with the gradient into the encoder
EXTRA_METHODS: dict[str, tuple[dict[str, Any], tuple[str, ...]]] = {
    "JL1-VAE-sampled": ({**JL1_MODEL, **VARIANTS["sampled-detached"]}, JL1_ANNEALED),
    "JL1-VAE-sampled-shared": ({**JL1_MODEL, **VARIANTS["sampled-shared"]}, JL1_ANNEALED),
}
ALL_METHODS = {**METHODS, **EXTRA_METHODS}
REFERENCE = "JL1-VAE"


def slug(method: str) -> str:
    return method.lower().replace("-", "_")


def run_config(method: str, steps: int, n_images: int) -> dict[str, Any]:
    """The `demospace train` config of one method (the sweep fills in train.seed and out)."""
    model, annealed = ALL_METHODS[method]
    ramp = max(1, round(steps * ANNEAL_FRACTION))
    # LEAD-ADAPT: data source/options and train.sampling as the image pipeline (issue 5) names them
    return {"data": {"source": "images:three_dots", "options": {"n_images": n_images, "seed": 0},
                     "val_fraction": 0.0},
            "model": {"family": "image_vae", "latent_dim": 10, "dataset_size": n_images, **model},
            "train": {"steps": steps, "batch_size": 64, "lr": 1e-4, "sampling": "independent",
                      "anneal": {name: ramp for name in annealed}, "checkpoint_every": 1000,
                      "threads": 1, "progress": False, "tensorboard": False, "device": DEVICE}}


def sweep_spec(method: str, args: argparse.Namespace, workers: int | None = None) -> dict[str, Any]:
    return {"name": f"{SECTION}_{slug(method)}", "base": run_config(method, args.steps, args.n_images),
            "seeds": list(args.seeds), "out": str(args.out / slug(method)), "backend": "local",
            "workers": workers or args.workers}


def score_model(folder: str, rho: float, n_samples: int, n_points: int, seed: int) -> dict[str, float]:
    """Local MIG and local modularity of one trained model (cached in its folder)."""
    path = Path(folder)
    cache = path / f"local_metrics_rho{rho:g}_k{n_samples}_n{n_points}_bins{BINS}_s{seed}.json"
    if cache.exists():
        return json.loads(cache.read_text())
    import numpy as np
    import torch

    torch.set_num_threads(1)
    # LEAD-ADAPT: issue 5's names - load_image_model(folder) -> ImageVAE (not written yet when this
    # was); three_dots.render(factors (n, 6) ints in 0..63) -> images (n, 1, 64, 64) float32 and
    # local_metrics(represent, num_values, rho, ...) as they stood in the working tree then
    from demospace.images import load_image_model, three_dots
    from demospace.metrics.disentanglement import local_metrics

    model = load_image_model(path).eval()

    def represent(factors: np.ndarray) -> np.ndarray:
        """Encoder means of the images rendered from ground-truth factors, in chunks."""
        codes = []
        with torch.no_grad():
            for start in range(0, len(factors), 1000):
                images = torch.as_tensor(np.asarray(three_dots.render(factors[start:start + 1000])))
                codes.append(model.encode(images)[0].numpy())
        return np.concatenate(codes)

    result = local_metrics(represent, [three_dots.N_POSITIONS] * three_dots.N_FACTORS, rho,
                           n_points=n_points, n_samples=n_samples, bins=BINS, seed=seed)
    scores = {"local_mig": float(result["local_mig"]), "local_modularity": float(result["local_modularity"])}
    cache.write_text(json.dumps(scores))
    return scores


def train_all(methods: list[str], args: argparse.Namespace) -> dict[str, list[dict[str, Any]]]:
    """Run (or resume) each method's sweep; return its results rows with absolute folders.

    With several workers the sweeps run side by side, one trial at a time each (`args.workers`
    sweeps at once), so no worker idles while a method's odd last seed trains alone."""
    from concurrent.futures import ThreadPoolExecutor

    from demospace.sweep import run_sweep

    parallel = args.workers > 1 and len(methods) > 1

    def one(method: str) -> list[dict[str, Any]]:
        t0 = time.perf_counter()
        spec = sweep_spec(method, args, workers=1 if parallel else None)
        result = run_sweep(spec, progress=not (args.quiet or parallel))
        print(f"{method}: {result.counts} ({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)
        for row in result.rows:
            row["folder"] = str(result.folder / row["folder"])
        return result.rows

    with ThreadPoolExecutor(args.workers if parallel else 1) as pool:  # threads: each sweep spawns its trials
        return dict(zip(methods, pool.map(one, methods), strict=True))


def plan_all(methods: list[str], args: argparse.Namespace) -> None:
    """Validate every config (`demospace train`'s parser) and print what a run would do."""
    from demospace.errors import ConfigError
    from demospace.sweep import load_sweep, plan_sweep

    for method in methods:
        try:
            plan = plan_sweep(load_sweep(sweep_spec(method, args)))
        except ConfigError as exc:
            print(f"{method}: invalid config: {exc}")
            continue
        print(f"{method}  ({plan.spec.out})")
        for line in plan.describe():
            print(f"  {line}")


def box_plot(scores: dict[str, dict[str, list[float]]], path: Path, rho: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(scores)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    rng = np.random.default_rng(0)
    for ax, (metric, label) in zip(axes, [("local_mig", "local MIG"), ("local_modularity", "local modularity")],
                                   strict=True):
        data = [scores[m][metric] for m in names]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
        for i, values in enumerate(data, start=1):
            ax.scatter(i + rng.uniform(-0.12, 0.12, len(values)), values, s=10, color="k", alpha=0.6, zorder=3)
        ax.set_ylabel(f"{label} (ρ = {rho:g})")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Three-dots: local disentanglement by method (one point per seed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mean_sd(values: list[float], digits: int = 3) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def train_fit(folder: str) -> tuple[float, float]:
    """(Bernoulli NLL nats/image, KL nats) of a trained model on its training images (metrics.json):
    about 865 nats is the mean image, i.e. a model that has not yet learnt where the dots are."""
    split = json.loads((Path(folder) / "metrics.json").read_text())["splits"]["train"]
    return float(split["recon"]), float(split["kl_nats"])


def welch(a: list[float], b: list[float]) -> tuple[float, float]:
    """Welch's t statistic and two-sided p (nan when either side has < 2 values or no spread)."""
    from scipy.stats import ttest_ind

    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan
    res = ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def t_test_block(reference: str, methods: list[str], scores: dict[str, dict[str, list[float]]]) -> str:
    """Markdown table of Welch t-tests of `reference` against every other method."""
    ref, rows = scores[reference], []
    for m in methods:
        if m == reference:
            continue
        cells = []
        for metric in ("local_mig", "local_modularity"):
            t, p = welch(ref[metric], scores[m][metric])
            diff = (statistics.mean(ref[metric]) - statistics.mean(scores[m][metric])
                    if ref[metric] and scores[m][metric] else math.nan)
            cells.append(f"{diff:+.3f} | {t:.2f} | {p:.2g}")
        rows.append(f"| {m} | {' | '.join(cells)} |")
    return f"""
Welch t-tests of {reference} against each other method (two-sided; difference = {reference} mean − the other's
mean):

| method | Δ local MIG | t | p | Δ local modularity | t | p |
| --- | ---: | ---: | ---: | ---: | ---: | ---: |
{chr(10).join(rows)}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(ALL_METHODS),
                    help=f"default: all but {', '.join(EXTRA_METHODS)}")
    ap.add_argument("--reference", nargs="+", default=[REFERENCE], choices=list(ALL_METHODS),
                    help="the method(s) the t-tests compare every other one with (one table each)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--steps", type=int, default=JL1_STEPS, help=f"batches per run (default {JL1_STEPS:,})")
    ap.add_argument("--n-images", type=int, default=JL1_N_IMAGES, help="size of the training cache")
    ap.add_argument("--n-points", type=int, default=10_000, help="points per local sample (dissertation: 10,000)")
    ap.add_argument("--rho", type=float, default=RHO)
    ap.add_argument("--metric-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2,
                    help="trainings (and scorings) at once, 1 thread each; methods run side by side")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / SECTION)
    ap.add_argument("--section", default=SECTION, help="BENCHMARKS.md section and figure name")
    ap.add_argument("--plan", action="store_true", help="validate the configs and print the plan; train nothing")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/BENCHMARKS.md")
    ap.add_argument("--quiet", action="store_true", help="no sweep progress bars")
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    args = ap.parse_args()
    global DEVICE
    DEVICE = args.device
    if len(args.seeds) < 2:
        sys.exit("give at least 2 seeds (the t-tests need a spread); the benchmark is meant for >= 5")
    methods = list(dict.fromkeys(args.methods))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.plan:
        plan_all(methods, args)
        return

    t0 = time.perf_counter()
    rows = train_all(methods, args)
    t_train = time.perf_counter() - t0
    jobs = {(m, r["seed"]): r["folder"] for m, rs in rows.items() for r in rs if r["status"] == "finished"}
    missing = [f"{m} seed {r['seed']}: {r['status']} {r.get('error') or ''}".strip()
               for m, rs in rows.items() for r in rs if r["status"] != "finished"]
    for line in missing:
        print(f"not finished, left out: {line}", file=sys.stderr)
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        futures = {k: pool.submit(score_model, f, args.rho, LOCAL_SAMPLES, args.n_points, args.metric_seed)
                   for k, f in jobs.items()}
        results = {k: f.result() for k, f in futures.items()}
    wall = time.perf_counter() - t0

    scores = {m: {metric: [results[(m, s)][metric] for s in args.seeds if (m, s) in results]
                  for metric in ("local_mig", "local_modularity")} for m in methods}
    seconds = {m: [r["train_seconds"] for r in rs if r.get("train_seconds") is not None] for m, rs in rows.items()}
    fits = {m: [train_fit(jobs[(m, s)]) for s in args.seeds if (m, s) in jobs] for m in methods}
    png = ROOT / "docs" / "figures" / f"{args.section}.png"
    png.parent.mkdir(parents=True, exist_ok=True)
    box_plot(scores, png, args.rho)

    table = []
    for m in methods:
        ms = statistics.mean(seconds[m]) / args.steps * 1000 if seconds[m] else math.nan
        recon, kl = [f[0] for f in fits[m]], [f[1] for f in fits[m]]
        table.append(f"| {m} | {len(scores[m]['local_mig'])} | {mean_sd(scores[m]['local_mig'])} | "
                     f"{mean_sd(scores[m]['local_modularity'])} | {mean_sd(recon, 0)} | {mean_sd(kl, 1)} | "
                     f"{ms:.0f} ms |")
    blocks = [t_test_block(r, methods, scores) for r in args.reference if r in methods]
    ramp = max(1, round(args.steps * ANNEAL_FRACTION))
    seeds = " ".join(map(str, args.seeds))
    cmd = (f".venv/bin/python benchmarks/{SECTION}.py --methods {' '.join(methods)} --seeds {seeds} "
           f"--steps {args.steps} --n-images {args.n_images} --n-points {args.n_points} --rho {args.rho:g} "
           f"--workers {args.workers} --out {os.path.relpath(args.out, ROOT)}"
           + (f" --section {args.section}" if args.section != SECTION else "")
           + (f" --reference {' '.join(args.reference)}" if args.reference != [REFERENCE] else ""))
    trial_min = sum(sum(v) for v in seconds.values()) / 60
    t_section = "".join(blocks) + ("\nThe dissertation finds JL1-VAE significantly higher than every baseline (p < 0.001, "
                                   "10 seeds, 300,000 batches).\n" if blocks else "")
    text = f"""## Fig. 4.6 on three-dots: JL1-VAE against the disentanglement_lib baselines, {args.steps:,} batches

Image VAE with 10 latents, batch 64, Adam lr 1e-4, {args.steps:,} batches per run drawn independently at random
from a cache of {args.n_images:,} three-dots images (the dissertation: 300,000 batches, 500,000 images); schedules
scaled to the budget: AnnealedVAE's capacity and JL1-VAE's β and γ rise linearly over the first {ramp:,} batches
(the dissertation's 100,000 of 300,000). Settings from A.13: β-VAE β = 4; AnnealedVAE c_max = 25, γ = 1000;
FactorVAE γ = 30 (discriminator 6 × 1000 LeakyReLU, Adam lr 1e-4, betas 0.5/0.9); DIP-VAE-I λ_od = 5, λ_d = 50;
DIP-VAE-II λ_od = 5, λ_d = 5; β-TCVAE β = 4 (minibatch-weighted sampling); JL1-VAE β = 4, γ = 0.1 with the
A.12 estimator (forward differences along all 10 latents, penalty at z.detach() as the reference code){'; JL1-VAE-sampled: one sampled column (x10) at z.detach()' if 'JL1-VAE-sampled' in methods else ''}{'; JL1-VAE-sampled-shared: one sampled column, the gradient also reaching the encoder through z' if 'JL1-VAE-sampled-shared' in methods else ''}. All on the image VAE with the reference's log-variance bias -3 at initialisation.
{len(args.seeds)} seeds per method (model initialisation and batch order; one cache). Local MIG and local
modularity at ρ = {args.rho:g}: {LOCAL_SAMPLES} local samples of {args.n_points:,} points each, {BINS}-bin
histograms (mean ± sample SD across seeds).

| method | seeds | local MIG | local modularity | recon (nats/image) | KL (nats) | train time / batch |
| --- | ---: | --- | --- | --- | --- | ---: |
{chr(10).join(table)}
{t_section}
"recon" is the Bernoulli NLL of the encoder-mean reconstruction on the training images and "KL" the
mean KL per image (metrics.json): about 865 nats is the mean image, so a run near it has not yet learnt
where the dots are, and its local scores describe an encoder that carries little information.

Box plot (like Fig. 4.6): `docs/figures/{png.name}`.{' Left out (not finished): ' + '; '.join(missing) + '.' if missing else ''}

- machine: {machine()}; {args.workers} runs at once, 1 torch thread each; {trial_min:.0f} min of training
  in all (sum over runs; "train time / batch" includes the contention of the other run); this invocation's
  wall time {wall / 60:.1f} min ({t_train / 60:.1f} min training; cached runs and scores are reused).
- command: `{cmd}`; date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_write:
        write_section(args.section, text, script=SECTION)


if __name__ == "__main__":
    main()

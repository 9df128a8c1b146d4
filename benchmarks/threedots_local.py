"""Three-dots local disentanglement (dissertation Fig. 4.5 / 4.3 / A.13): beta-VAE (beta = 4)
against JL1-VAE (beta = 4, gamma = 0.1; the A.12 estimator: finite differences along all 10
latents, penalty at z.detach() as the reference code), both annealed from 0 over the first third
of training, 10 latents, batches of 64, Adam 1e-4, several seeds each; local MIG and local
modularity at several rho with t-tests, the line plot, the Jacobian-column figure, and the
per-batch cost of every Jacobian estimator (1 thread, ratio to beta-VAE in the same run).
`--variants` adds the cheap estimators as their own rows (own models, own scores).

A model whose held-out Bernoulli NLL is not clearly below the mean image's (the plateau every
three-dots VAE starts on) learnt nothing: it is reported as such and left out of the
comparison, never scored as a result.

    .venv/bin/python benchmarks/threedots_local.py --seeds 0 1 2 3 4 --steps 1500 --workers 2
    .venv/bin/python benchmarks/threedots_local.py --steps 300000 --device cuda --variants sampled-detached

Trainings and evaluations run in fresh processes (one torch thread each), `--workers` at a
time; a rerun skips finished models and evaluations (their folders / JSON in --out).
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
from _train import ENV, train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: train.device of every run (--device)
DEVICE = "cpu"
FIG = ROOT / "docs" / "figures"
RHOS = (0.1, 0.2, 0.3, 0.6, 1.0)
#: the reduced budget this benchmark was run at (docs/BENCHMARKS.md); threedots_baselines.py trains alike
DEFAULT_STEPS = 1_500
DEFAULT_N_IMAGES = 100_000
#: JL1-VAE as A.12 and the reference code train it: all columns by forward differences, at z.detach()
JL1 = {"jacobian_gamma": 0.1, "jacobian": "fd", "jacobian_detach": True}
MODELS = {"beta-VAE": {"jacobian_gamma": 0.0}, "JL1-VAE": JL1}
#: cheaper estimators of the same penalty, trained as separate rows (--variants)
VARIANTS = {
    "sampled-detached": {**JL1, "jacobian": "sampled", "jacobian_columns": 1},
    "sampled-shared": {**JL1, "jacobian": "sampled", "jacobian_columns": 1, "jacobian_detach": False},
}
VARIANT_LABELS = {
    "sampled-detached": "JL1-VAE, 1 sampled column (x10), at z.detach()",
    "sampled-shared": "JL1-VAE, 1 sampled column (x10), shared decoder call (gradient into the encoder)",
}
#: a model left the mean-image plateau when its held-out NLL is this fraction below the mean image's
PLATEAU_GAIN = 0.05
#: estimators timed: name -> ImageVAE options (gamma 0.1, beta 4 unless said)
ESTIMATORS = {
    "beta-VAE (no penalty)": {"jacobian_gamma": 0.0},
    "JL1 fd, all 10 columns, penalty at z.detach() (the reference, A.12)": {"jacobian": "fd"},
    "JL1 fd, all 10 columns, shared decoder call": {"jacobian": "fd", "jacobian_detach": False},
    "JL1 jvp, all 10 columns, at z.detach()": {"jacobian": "jvp"},
    "JL1 jvp, all 10 columns, shared primal": {"jacobian": "jvp", "jacobian_detach": False},
    "JL1 sampled k=1, at z.detach()": {"jacobian": "sampled", "jacobian_columns": 1},
    "JL1 sampled k=1, shared decoder call": {"jacobian": "sampled", "jacobian_columns": 1,
                                             "jacobian_detach": False},
    "JL1 sampled k=2, shared decoder call": {"jacobian": "sampled", "jacobian_columns": 2,
                                             "jacobian_detach": False},
}


#: optimiser and schedule of every run (--lr, --anneal); A.13: Adam 1e-4, annealing over a third
LR = 1e-4
ANNEAL: int | None = None


def run_config(options: dict, seed: int, steps: int, n_images: int, out: Path) -> dict:
    anneal = steps // 3 if ANNEAL is None else ANNEAL
    return {"data": {"source": "images:three_dots", "options": {"n_images": n_images, "seed": 0},
                     "val_fraction": 0.01},
            "model": {"family": "image_vae", "latent_dim": 10, "beta": 4.0, **options},
            "train": {"steps": steps, "batch_size": 64, "lr": LR, "seed": seed, "sampling": "independent",
                      "anneal": {"beta": anneal, **({"jacobian_gamma": anneal} if options.get("jacobian_gamma") else {})},
                      "checkpoint_every": 500, "log_every": 10, "progress": False, "tensorboard": False,
                      "threads": 1, "device": DEVICE},
            "out": str(out)}


def evaluate_one(folder: Path, args: argparse.Namespace) -> dict:
    out = folder.parent / f"{folder.name}.local.json"
    if out.exists():
        return json.loads(out.read_text())
    cmd = [sys.executable, __file__, "--eval-model", str(folder), "--n-points", str(args.n_points),
           "--n-samples", str(args.n_samples), "--rhos", *map(str, args.rhos)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV)
    if proc.returncode != 0:
        raise RuntimeError(f"{folder}: evaluation failed\n{proc.stderr[-2000:]}")
    return json.loads(out.read_text())


def eval_model_main(folder: Path, args: argparse.Namespace) -> None:
    """(in a fresh process) local metrics of one model; the same local samples for every model."""
    import torch

    torch.set_num_threads(1)
    from demospace.images import load_image_model, three_dots
    from demospace.images.evaluate import local_scores

    t0 = time.perf_counter()
    scores = local_scores(load_image_model(folder), three_dots.render, (64,) * 6, args.rhos,
                          n_points=args.n_points, n_samples=args.n_samples, bins=5, seed=12345)
    result = {"scores": scores, "seconds": time.perf_counter() - t0}
    (folder.parent / f"{folder.name}.local.json").write_text(json.dumps(result))


def measure_costs(repeats: int) -> dict[str, float]:
    """Median seconds per training batch (loss + backward + Adam step, 64 images, 1 thread), interleaved."""
    import numpy as np
    import torch

    from demospace.images import three_dots
    from demospace.models import build_model

    torch.set_num_threads(1)
    x = torch.from_numpy(three_dots.render(three_dots.sample_factors(64, seed=7)))
    steps = {}
    for name, opts in ESTIMATORS.items():
        torch.manual_seed(0)
        model = build_model("image_vae", {"latent_dim": 10, "beta": 4.0, "jacobian_gamma": 0.1, **opts})
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)

        def step(model=model, opt=opt) -> None:
            loss = model.loss({"x": x})["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        steps[name] = step
    times: dict[str, list[float]] = {k: [] for k in steps}
    for r in range(repeats + 2):
        for name, step in steps.items():
            t = time.perf_counter()
            step()
            if r >= 2:  # two warm-up rounds
                times[name].append(time.perf_counter() - t)
    return {k: float(np.median(v)) for k, v in times.items()}


def line_plot(results: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, label in ((axes[0], "local_mig", "local MIG"), (axes[1], "local_modularity", "local modularity")):
        for (name, runs), colour in zip(results.items(), ("tab:blue", "tab:red"), strict=False):
            vals = np.array([[s[key] for s in run["scores"]] for run in runs])
            rhos = [s["rho"] for s in runs[0]["scores"]]
            for v in vals:
                ax.plot(rhos, v, color=colour, alpha=0.25, lw=0.8)
            ax.errorbar(rhos, vals.mean(0), yerr=vals.std(0, ddof=1) if len(vals) > 1 else None, color=colour,
                        marker="o", lw=1.8, capsize=3, label=f"{name} (n={len(vals)})")
        ax.set_xlabel("locality ρ (fraction of each factor's range)")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    fig.suptitle("Three-dots local disentanglement (cf. dissertation Fig. 4.5), reduced CPU budget", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mean_image_nll(n: int = 20_000, n_eval: int = 2_000) -> float:
    """Held-out Bernoulli NLL (nats/image) of the mean three-dots image: the plateau a VAE that learnt
    nothing from its latent sits on."""
    import numpy as np

    from demospace.images import three_dots

    mean = three_dots.render(three_dots.sample_factors(n, seed=101)).mean(0)
    x = three_dots.render(three_dots.sample_factors(n_eval, seed=202))
    p = np.clip(mean, 1e-6, 1 - 1e-6)
    nll = -(x * np.log(p) + (1 - x) * np.log(1 - p))
    return float(nll.reshape(len(x), -1).sum(1).mean())


def main() -> None:
    global DEVICE, LR, ANNEAL
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training batches per model (dissertation: 300,000)")
    ap.add_argument("--n-images", type=int, default=DEFAULT_N_IMAGES, help="training cache size (dissertation: 500,000)")
    ap.add_argument("--n-points", type=int, default=2000, help="points per local sample (dissertation: 10,000)")
    ap.add_argument("--n-samples", type=int, default=10, help="local samples per rho (dissertation: 20)")
    ap.add_argument("--rhos", nargs="+", type=float, default=list(RHOS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", nargs="*", default=[], choices=list(VARIANTS),
                    help="cheaper JL1 estimators trained as their own rows")
    ap.add_argument("--variant-seeds", nargs="*", type=int, default=None, help="seeds of the variants (default --seeds)")
    ap.add_argument("--lr", type=float, default=LR, help="Adam learning rate (A.13: 1e-4)")
    ap.add_argument("--anneal", type=int, default=None, help="batches over which beta and gamma rise from 0 "
                    "(default a third of --steps, as A.13's 100,000 of 300,000)")
    ap.add_argument("--cost-repeats", type=int, default=12)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "threedots_local")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/BENCHMARKS.md")
    ap.add_argument("--eval-model", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    args = ap.parse_args()
    DEVICE, LR, ANNEAL = args.device, args.lr, args.anneal
    if args.eval_model is not None:
        eval_model_main(args.eval_model, args)
        return
    import numpy as np
    from scipy import stats

    t_start = time.time()
    load_before = os.getloadavg()[0]
    costs = measure_costs(args.cost_repeats) if args.cost_repeats > 0 else {}
    base = costs.get("beta-VAE (no penalty)", float("nan"))
    print({k: f"{1e3 * v:.0f} ms ({v / base:.2f}x)" for k, v in costs.items()}, flush=True)
    plateau = mean_image_nll()
    variant_seeds = args.seeds if args.variant_seeds is None else args.variant_seeds
    names = {**{n: (o, args.seeds) for n, o in MODELS.items()},
             **{VARIANT_LABELS[v]: (VARIANTS[v], variant_seeds) for v in args.variants}}
    folder_of = {**{n: n for n in MODELS}, **{VARIANT_LABELS[v]: f"JL1-VAE-{v}" for v in args.variants}}
    jobs = {(name, s): run_config(opts, s, args.steps, args.n_images, args.out / f"{folder_of[name]}_seed{s}")
            for name, (opts, seeds) in names.items() for s in seeds}

    def pipeline(key: tuple[str, int]) -> tuple[dict, dict]:
        metrics = train_config(jobs[key])
        return metrics, evaluate_one(Path(jobs[key]["out"]), args)

    with ThreadPoolExecutor(args.workers) as pool:
        done = dict(zip(jobs, pool.map(pipeline, jobs), strict=True))

    def learnt(key: tuple[str, int]) -> bool:
        return done[key][0]["splits"]["val"]["recon"] < (1 - PLATEAU_GAIN) * plateau

    kept = {name: [s for s in seeds if learnt((name, s))] for name, (_, seeds) in names.items()}
    results = {name: [done[(name, s)][1] for s in kept[name]] for name in names}
    fig_dir = args.out if args.no_write else FIG  # a trial run leaves docs/ alone
    fig_dir.mkdir(parents=True, exist_ok=True)
    line_plot({n: r for n, r in results.items() if n in MODELS and r}, fig_dir / "threedots_local.png")

    from demospace.images import load_image_model, three_dots
    from demospace.viz.jacobian import plot_jacobian_rows

    example = three_dots.render(np.array([[12, 16, 40, 22, 28, 48]]))[0]
    plot_jacobian_rows({name: load_image_model(jobs[(name, args.seeds[0])]["out"]) for name in MODELS}, example,
                       fig_dir / "threedots_jacobian.png", n_columns=6)

    def scores(name: str, rho_i: int, key: str) -> list[float]:
        return [r["scores"][rho_i][key] for r in results[name]]

    def cell(vals: list[float]) -> str:
        if not vals:
            return "—"
        return f"{statistics.mean(vals):.3f} ± {statistics.stdev(vals):.3f}" if len(vals) > 1 else f"{vals[0]:.3f}"

    def welch(a: list[float], b: list[float]) -> float:
        return float(stats.ttest_ind(a, b, equal_var=False).pvalue) if len(a) > 1 and len(b) > 1 else float("nan")

    rows_cost = "\n".join(f"| {k} | {1e3 * v:.0f} ms | {v / base:.2f}x |" for k, v in costs.items())
    table, pvals = [], {}
    for rho_i, rho in enumerate(args.rhos):
        cells = []
        for key in ("local_mig", "local_modularity"):
            b, j = scores("beta-VAE", rho_i, key), scores("JL1-VAE", rho_i, key)
            pvals[(rho, key)] = p = welch(j, b)
            cells.append(f"{cell(b)} | {cell(j)} | {p:.3g}")
        table.append(f"| {rho} | " + " | ".join(cells) + " |")

    def recon(name: str) -> str:
        seeds = names[name][1]
        vals = [done[(name, s)][0]["splits"]["val"]["recon"] for s in seeds]
        kls = [done[(name, s)][0]["splits"]["val"]["kl_nats"] for s in seeds]
        secs = [done[(name, s)][0]["training"]["seconds"] for s in seeds]
        stuck = [s for s in seeds if s not in kept[name]]
        stuck_txt = (f"; **seeds {', '.join(map(str, stuck))} stayed on the mean-image plateau** (left out)"
                     if stuck else "; every seed left the plateau")
        return (f"{name}: held-out Bernoulli NLL {statistics.mean(vals):.1f} nats/image (mean image "
                f"{plateau:.1f}), KL {statistics.mean(kls):.2f} nats, {statistics.mean(secs) / 60:.1f} min of "
                f"training per model{stuck_txt}")

    evals = [e["seconds"] for _, e in done.values()]
    eval_secs = statistics.mean(evals) if evals else float("nan")
    process_min = sum(m["training"]["seconds"] + e["seconds"] for m, e in done.values()) / 60

    def compare(rho_i: int, key: str, name: str = "JL1-VAE") -> str:
        b, j = scores("beta-VAE", rho_i, key), scores(name, rho_i, key)
        if len(b) < 2 or len(j) < 2:
            return "not compared (fewer than two models off the plateau)"
        p = welch(j, b)
        word = "higher" if statistics.mean(j) > statistics.mean(b) else "lower"
        sig = "significantly" if p < 0.05 else "not significantly"
        return f"{sig} {word} ({statistics.mean(j):.3f} vs {statistics.mean(b):.3f}, p = {p:.3g})"

    first, last = 0, len(args.rhos) - 1
    variant_lines = ""
    for v in args.variants:
        name = VARIANT_LABELS[v]
        per_rho = ", ".join(f"ρ = {rho}: {cell(scores(name, i, 'local_mig'))} / {cell(scores(name, i, 'local_modularity'))}"
                            for i, rho in enumerate(args.rhos))
        variant_lines += (f"- {recon(name)}. Local MIG / modularity {per_rho}. Against beta-VAE: local MIG at ρ = "
                          f"{args.rhos[first]} {compare(first, 'local_mig', name)}, at ρ = {args.rhos[last]} "
                          f"{compare(last, 'local_mig', name)}.\n")
    cmd = (f".venv/bin/python benchmarks/threedots_local.py --seeds {' '.join(map(str, args.seeds))} --steps "
           f"{args.steps} --n-images {args.n_images} --n-points {args.n_points} --n-samples {args.n_samples} "
           f"--workers {args.workers}" + (f" --variants {' '.join(args.variants)}" if args.variants else "")
           + (f" --variant-seeds {' '.join(map(str, variant_seeds))}" if args.variant_seeds is not None else "")
           + (f" --lr {args.lr:g}" if args.lr != 1e-4 else "") + (f" --anneal {args.anneal}" if ANNEAL else "")
           + (f" --device {args.device}" if args.device != "cpu" else ""))
    anneal = args.steps // 3 if ANNEAL is None else ANNEAL
    cost_txt = f"""
Per-batch cost of each Jacobian estimator (one training step: loss, backward, Adam; 64 images, 1 torch
thread, median of {args.cost_repeats} interleaved repeats after 2 warm-ups, measured in this run):

| estimator | per batch | vs beta-VAE |
| --- | ---: | ---: |
{rows_cost}

- "at z.detach()" is the reference's choice (the penalty trains the decoder only); the reconstruction's
  g(z) doubles as the penalty's base point, with the penalty's gradient kept out of the encoder, so the
  moved points z + ε e are the only extra decoder rows; "shared" differentiates eq. 4.2 literally (the
  penalty's gradient also reaches the encoder through z). Forward-mode JVP gives exact columns
  but costs as much as finite differences here (one tangent pass per column).
""" if costs else ""
    text = f"""## Three-dots local disentanglement: JL1-VAE vs beta-VAE (dissertation Fig. 4.5, 4.3)

beta-VAE (β = 4) and JL1-VAE (β = 4, γ = 0.1, the A.12 estimator: forward differences along all 10 latents,
penalty at z.detach() as the reference code) on three-dots, 10 latents, Table A.2 architecture (log-variance
bias -3 at initialisation, as the reference), batches of 64 drawn independently from a seeded cache of
{args.n_images:,} images, Adam {args.lr:g}, β and γ annealed linearly from 0 over the first {anneal:,} batches,
{len(args.seeds)} seeds each (seeds {', '.join(map(str, args.seeds))}) on `{args.device}`.
**Budget: {args.steps:,} batches per model** ({args.steps * 64:,} images presented; the dissertation trains
300,000 batches, 19.2 M images, annealing over 100,000). Local metrics as 4.5.3 with 5-bin histograms,
**{args.n_samples} local samples of {args.n_points:,} points** per ρ (dissertation: 20 of 10,000), the same samples
for every model; p: Welch's two-sided t-test, JL1-VAE vs beta-VAE. Only models that left the mean-image
plateau (held-out NLL at least {100 * PLATEAU_GAIN:.0f} % below the mean image's {plateau:.1f} nats) are scored.

| ρ | local MIG beta-VAE | local MIG JL1-VAE | p | local modularity beta-VAE | local modularity JL1-VAE | p |
| ---: | ---: | ---: | ---: | ---: | ---: | ---: |
{chr(10).join(table)}

- Local MIG of JL1-VAE against beta-VAE: at ρ = {args.rhos[first]} {compare(first, "local_mig")}, at ρ =
  {args.rhos[last]} {compare(last, "local_mig")}; local modularity at ρ = {args.rhos[first]}
  {compare(first, "local_modularity")}. The dissertation finds JL1-VAE significantly higher at ρ = 0.1
  (p < 0.001) and indistinguishable at ρ = 1, at 300,000 batches ({300_000 / args.steps:.0f}x this budget).
- {recon("beta-VAE")}.
- {recon("JL1-VAE")}. Local metrics: {eval_secs:.0f} s per model.
{variant_lines}- Line plot: `docs/figures/threedots_local.png` (means ± 1 sd, faint lines: single seeds). Jacobian columns
  (Fig. 4.3; seed {args.seeds[0]} of each, the six of largest L2 norm at one image):
  `docs/figures/threedots_jacobian.png`.
{cost_txt}
- machine: {machine()}; 1 torch thread per process, {args.workers} processes at a time; load average
  (1 min) {load_before:.2f} at the start, {os.getloadavg()[0]:.2f} at the end (other processes may share
  these CPUs); training + evaluation took {process_min:.0f} process-minutes in all; this invocation's wall
  time {(time.time() - t_start) / 60:.1f} min (a rerun reuses finished models and evaluations).
- command: `{cmd}`; date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_write:
        write_section("threedots_local", text)


if __name__ == "__main__":
    main()

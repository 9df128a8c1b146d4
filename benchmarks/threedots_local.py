"""Three-dots local disentanglement (dissertation Fig. 4.5 / 4.3 / A.13) on this CPU: beta-VAE
(beta = 4) against JL1-VAE (beta = 4, gamma = 0.1), both annealed from 0 over the first third of
training, 10 latents, batches of 64, Adam 1e-4, several seeds each, on a reduced budget; local
MIG and local modularity at several rho with t-tests, the line plot, the Jacobian-column figure,
and the per-batch cost of every Jacobian estimator (1 thread, ratio to beta-VAE in the same run).

    .venv/bin/python benchmarks/threedots_local.py --seeds 0 1 2 3 4 --steps 2000 --workers 2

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

ROOT = Path(__file__).resolve().parents[1]
#: train.device of every run (--device)
DEVICE = "cpu"
FIG = ROOT / "docs" / "figures"
RHOS = (0.1, 0.2, 0.3, 0.6, 1.0)
#: the reduced budget this benchmark was run at (docs/BENCHMARKS.md); threedots_baselines.py trains alike
DEFAULT_STEPS = 1_500
DEFAULT_N_IMAGES = 100_000
#: the trained JL1-VAE uses the cheapest estimator that met the 2x target (see the cost table)
JL1 = {"jacobian_gamma": 0.1, "jacobian": "sampled", "jacobian_columns": 1, "jacobian_detach": False}
MODELS = {"beta-VAE": {"jacobian_gamma": 0.0}, "JL1-VAE": JL1}
#: the same JL1-VAE with the penalty measured at z.detach() (the reference's gradient), for --detached-seeds
JL1_DETACHED = {**JL1, "jacobian_detach": True}
#: estimators timed: name -> ImageVAE options (gamma 0.1, beta 4 unless said)
ESTIMATORS = {
    "beta-VAE (no penalty)": {"jacobian_gamma": 0.0},
    "JL1 fd, all 10 columns, penalty at z.detach() (the reference, A.12)": {"jacobian": "fd"},
    "JL1 fd, all 10 columns, shared decoder call": {"jacobian": "fd", "jacobian_detach": False},
    "JL1 jvp, all 10 columns, at z.detach()": {"jacobian": "jvp"},
    "JL1 jvp, all 10 columns, shared primal": {"jacobian": "jvp", "jacobian_detach": False},
    "JL1 sampled k=1, at z.detach()": {"jacobian": "sampled", "jacobian_columns": 1},
    "JL1 sampled k=1, shared decoder call (trained below)": {"jacobian": "sampled", "jacobian_columns": 1,
                                                             "jacobian_detach": False},
    "JL1 sampled k=2, shared decoder call": {"jacobian": "sampled", "jacobian_columns": 2,
                                             "jacobian_detach": False},
}
ENV = {**os.environ, "DEMOSPACE_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run_config(options: dict, seed: int, steps: int, n_images: int, out: Path) -> dict:
    return {"data": {"source": "images:three_dots", "options": {"n_images": n_images, "seed": 0},
                     "val_fraction": 0.01},
            "model": {"family": "image_vae", "latent_dim": 10, "beta": 4.0, **options},
            "train": {"steps": steps, "batch_size": 64, "lr": 1e-4, "seed": seed, "sampling": "independent",
                      "anneal": {"beta": steps // 3, **({"jacobian_gamma": steps // 3} if options.get("jacobian_gamma") else {})},
                      "checkpoint_every": 500, "log_every": 10, "progress": False, "tensorboard": False,
                      "threads": 1, "device": DEVICE},
            "out": str(out)}


def train_one(cfg: dict) -> dict:
    out = Path(cfg["out"])
    if (out / "metrics.json").exists():
        return json.loads((out / "metrics.json").read_text())
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.parent / f"{out.name}.config.json"
    path.write_text(json.dumps(cfg))
    resume = ["--resume"] if out.exists() else []
    proc = subprocess.run([sys.executable, "-m", "demospace", "train", str(path), *resume], capture_output=True,
                          text=True, env=ENV)
    if proc.returncode != 0:
        raise RuntimeError(f"{out}: training failed\n{proc.stderr[-2000:]}")
    return json.loads((out / "metrics.json").read_text())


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training batches per model (dissertation: 300,000)")
    ap.add_argument("--n-images", type=int, default=DEFAULT_N_IMAGES, help="training cache size (dissertation: 500,000)")
    ap.add_argument("--n-points", type=int, default=2000, help="points per local sample (dissertation: 10,000)")
    ap.add_argument("--n-samples", type=int, default=10, help="local samples per rho (dissertation: 20)")
    ap.add_argument("--rhos", nargs="+", type=float, default=list(RHOS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--detached-seeds", nargs="*", type=int, default=[],
                    help="also train JL1-VAE with the penalty at z.detach() (2.2x cost) on these seeds")
    ap.add_argument("--cost-repeats", type=int, default=12)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "threedots_local")
    ap.add_argument("--no-write", action="store_true", help="do not touch docs/BENCHMARKS.md")
    ap.add_argument("--eval-model", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--device", default="cpu", help="train.device of every run: cpu, cuda, cuda:N, auto")
    args = ap.parse_args()
    global DEVICE
    DEVICE = args.device
    if args.eval_model is not None:
        eval_model_main(args.eval_model, args)
        return
    import numpy as np
    from scipy import stats

    t_start = time.time()
    load_before = os.getloadavg()[0]
    costs = measure_costs(args.cost_repeats)
    base = costs["beta-VAE (no penalty)"]
    print({k: f"{1e3 * v:.0f} ms ({v / base:.2f}x)" for k, v in costs.items()}, flush=True)
    jobs = {(name, s): run_config(opts, s, args.steps, args.n_images, args.out / f"{name}_seed{s}")
            for name, opts in MODELS.items() for s in args.seeds}
    jobs.update({("JL1-VAE detached", s): run_config(JL1_DETACHED, s, args.steps, args.n_images,
                                                     args.out / f"JL1-VAE-detached_seed{s}")
                 for s in args.detached_seeds})

    def pipeline(key: tuple[str, int]) -> tuple[dict, dict]:
        metrics = train_one(jobs[key])
        return metrics, evaluate_one(Path(jobs[key]["out"]), args)

    with ThreadPoolExecutor(args.workers) as pool:
        done = dict(zip(jobs, pool.map(pipeline, jobs), strict=True))
    results = {name: [done[(name, s)][1] for s in args.seeds] for name in MODELS}
    fig_dir = args.out if args.no_write else FIG  # a trial run leaves docs/ alone
    fig_dir.mkdir(parents=True, exist_ok=True)
    line_plot(results, fig_dir / "threedots_local.png")

    from demospace.images import load_image_model, three_dots
    from demospace.viz.jacobian import plot_jacobian_rows

    example = three_dots.render(np.array([[12, 16, 40, 22, 28, 48]]))[0]
    plot_jacobian_rows({name: load_image_model(jobs[(name, args.seeds[0])]["out"]) for name in MODELS}, example,
                       fig_dir / "threedots_jacobian.png", n_columns=6)

    rows_cost = "\n".join(f"| {k} | {1e3 * v:.0f} ms | {v / base:.2f}x |" for k, v in costs.items())
    table = []
    pvals = {}
    for rho_i, rho in enumerate(args.rhos):
        cells = []
        for key in ("local_mig", "local_modularity"):
            b = [r["scores"][rho_i][key] for r in results["beta-VAE"]]
            j = [r["scores"][rho_i][key] for r in results["JL1-VAE"]]
            p = float(stats.ttest_ind(j, b, equal_var=False).pvalue)
            pvals[(rho, key)] = p
            cells.append(f"{statistics.mean(b):.3f} ± {statistics.stdev(b):.3f} | "
                         f"{statistics.mean(j):.3f} ± {statistics.stdev(j):.3f} | {p:.3g}")
        table.append(f"| {rho} | " + " | ".join(cells) + " |")

    def recon(name: str) -> str:
        vals = [done[(name, s)][0]["splits"]["val"]["recon"] for s in args.seeds]
        kls = [done[(name, s)][0]["splits"]["val"]["kl_nats"] for s in args.seeds]
        secs = [done[(name, s)][0]["training"]["seconds"] for s in args.seeds]
        return (f"{name}: held-out Bernoulli NLL {statistics.mean(vals):.1f} nats/image, KL "
                f"{statistics.mean(kls):.2f} nats, {statistics.mean(secs) / 60:.1f} min of training per model")

    eval_secs = statistics.mean(r["seconds"] for runs in results.values() for r in runs)
    process_min = sum(m["training"]["seconds"] + e["seconds"] for m, e in done.values()) / 60

    def compare(rho_i: int, key: str) -> str:
        b = statistics.mean(r["scores"][rho_i][key] for r in results["beta-VAE"])
        j = statistics.mean(r["scores"][rho_i][key] for r in results["JL1-VAE"])
        p = pvals[(args.rhos[rho_i], key)]
        word = "higher" if j > b else "lower"
        sig = "significantly" if p < 0.05 else "not significantly"
        return f"{sig} {word} ({j:.3f} vs {b:.3f}, p = {p:.3g})"

    first, last = 0, len(args.rhos) - 1
    detached = ""
    if args.detached_seeds:
        det = [done[("JL1-VAE detached", s)] for s in args.detached_seeds]
        cells = ", ".join(f"ρ = {rho}: {statistics.mean(e['scores'][i]['local_mig'] for _, e in det):.3f} / "
                          f"{statistics.mean(e['scores'][i]['local_modularity'] for _, e in det):.3f}"
                          for i, rho in enumerate(args.rhos))
        detached = (f"- The same JL1-VAE with the penalty at z.detach() (the reference's gradient; seeds "
                    f"{', '.join(map(str, args.detached_seeds))}): local MIG / modularity {cells}; held-out NLL "
                    f"{statistics.mean(m['splits']['val']['recon'] for m, _ in det):.1f} nats, KL "
                    f"{statistics.mean(m['splits']['val']['kl_nats'] for m, _ in det):.2f} nats.\n")
    cmd = (f".venv/bin/python benchmarks/threedots_local.py --seeds {' '.join(map(str, args.seeds))} --steps "
           f"{args.steps} --n-images {args.n_images} --n-points {args.n_points} --n-samples {args.n_samples} "
           f"--workers {args.workers}" + (f" --detached-seeds {' '.join(map(str, args.detached_seeds))}"
                                     if args.detached_seeds else ""))
    text = f"""## Three-dots local disentanglement: JL1-VAE vs beta-VAE (dissertation Fig. 4.5, 4.3)

beta-VAE (β = 4) and JL1-VAE (β = 4, γ = 0.1, estimator `sampled`, k = 1 column per image, one decoder
call shared with the reconstruction) on three-dots, 10 latents, Table A.2 architecture, batches of 64 drawn
independently from a seeded cache of {args.n_images:,} images, Adam 1e-4, β and γ annealed linearly from 0
over the first {args.steps // 3:,} batches, {len(args.seeds)} seeds each (seeds {', '.join(map(str, args.seeds))}).
**Reduced budget: {args.steps:,} batches per model** ({args.steps * 64:,} images presented; the
dissertation trains 300,000 batches, 19.2 M images, annealing over 100,000). Local metrics as 4.5.3 with
5-bin histograms, **{args.n_samples} local samples of {args.n_points:,} points** per ρ (dissertation: 20 of
10,000), the same samples for every model; p: Welch's two-sided t-test, JL1-VAE vs beta-VAE.

| ρ | local MIG beta-VAE | local MIG JL1-VAE | p | local modularity beta-VAE | local modularity JL1-VAE | p |
| ---: | ---: | ---: | ---: | ---: | ---: | ---: |
{chr(10).join(table)}

- Local MIG of JL1-VAE against beta-VAE: at ρ = {args.rhos[first]} {compare(first, "local_mig")}, at ρ =
  {args.rhos[last]} {compare(last, "local_mig")}; local modularity at ρ = {args.rhos[first]}
  {compare(first, "local_modularity")}. The dissertation finds JL1-VAE significantly higher at ρ = 0.1
  (p < 0.001) and indistinguishable at ρ = 1, for models trained {300_000 / args.steps:.0f}x longer; this budget does not
  reproduce that, and says nothing about converged models.
- {recon("beta-VAE")}; {recon("JL1-VAE")}. Local metrics: {eval_secs:.0f} s per model.
{detached}- Line plot: `docs/figures/threedots_local.png` (means ± 1 sd, faint lines: single seeds). Jacobian columns
  (Fig. 4.3; seed {args.seeds[0]} of each, the six of largest L2 norm at one image):
  `docs/figures/threedots_jacobian.png`.

Per-batch cost of each Jacobian estimator (one training step: loss, backward, Adam; 64 images, 1 torch
thread, median of {args.cost_repeats} interleaved repeats after 2 warm-ups, measured in this run):

| estimator | per batch | vs beta-VAE |
| --- | ---: | ---: |
{rows_cost}

- "at z.detach()" is the reference's choice (the penalty trains the decoder only) and needs its own decoder
  call; "shared" differentiates eq. 4.2 literally (the penalty's gradient also reaches the encoder through
  z) and evaluates z and z + ε e in the reconstruction's decoder call. Forward-mode JVP gives exact columns
  but costs as much as finite differences here (one tangent pass per column). Only the sampled estimator
  meets the ≤ 2x target; it is unbiased (tests/test_jacobian.py) but noisier per step.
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

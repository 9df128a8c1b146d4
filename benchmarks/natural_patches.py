"""Fig. 4.1 / A.14 on natural-image patches: beta-VAE (beta = 0.01) and JL1-VAE (beta = 0.01,
gamma = 0.01) on 16 x 16 patches (Table A.3 architecture, 10 latents), batches of 128, Adam 1e-3,
beta and gamma annealed from 0 over the first half of training (A.14: 50,000 of 100,000 batches),
then the Fig. 4.1 panel: PCA and FastICA bases beside the models' Jacobian columns.

A model whose noiseless reconstruction removes less than 10 % of the NLL that can be removed
(from the mean patch's NLL down to the patches' own entropy) on held-out patches learnt
(almost) nothing from its latent: it is reported as collapsed and left out of the panel. (The
KL alone cannot tell: the initial log-variance bias of -3 already gives ~1 nat per latent.)

    .venv/bin/python benchmarks/natural_patches.py --steps 3000 --workers 2
    .venv/bin/python benchmarks/natural_patches.py --steps 100000 --device cuda      # A.14's budget

Runs are reused when finished (a rerun continues a stopped one from its checkpoint).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _doc import machine, write_section  # noqa: E402
from _train import ENV, train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: name -> image-VAE options (A.14)
MODELS = {
    "beta-VAE": {"beta": 0.01, "jacobian_gamma": 0.0},
    "JL1-VAE": {"beta": 0.01, "jacobian_gamma": 0.01, "jacobian": "fd", "jacobian_detach": True},
}
ESTIMATORS = {"fd": {"jacobian": "fd"}, "sampled": {"jacobian": "sampled", "jacobian_columns": 1}}
#: a model learnt when it removes this fraction of the removable held-out NLL (mean patch -> entropy)
MIN_GAIN = 0.10
#: the KL of a latent that carries information
ACTIVE_KL = 0.1


def run_config(options: dict, args: argparse.Namespace, out: Path) -> dict:
    anneal = max(1, args.steps // 2)
    return {"data": {"source": "images:patches", "options": {"n_patches": args.n_patches, "seed": 0},
                     "val_fraction": 0.02},
            "model": {"family": "image_vae", "image_size": 16, "latent_dim": 10, **options},
            "train": {"steps": args.steps, "batch_size": 128, "lr": 1e-3, "seed": args.seed,
                      "anneal": {"beta": anneal, **({"jacobian_gamma": anneal} if options["jacobian_gamma"] else {})},
                      "checkpoint_every": 1000, "log_every": 50, "progress": False, "tensorboard": False,
                      "threads": 1, "device": args.device},
            "out": str(out)}


def bernoulli_nll(x, p) -> float:  # noqa: ANN001 - numpy arrays (N, D)
    import numpy as np

    p = np.clip(p, 1e-6, 1 - 1e-6)
    return float(-(x * np.log(p) + (1 - x) * np.log(1 - p)).sum(1).mean())


def references(n: int = 4000) -> dict[str, float]:
    """Held-out NLL (nats/patch; seed-1 crops, not the training ones) of the mean patch, of the patches'
    own entropy (the floor) and of PCA with 3 and 10 components (clipped to [0, 1])."""
    import numpy as np
    from sklearn.decomposition import PCA

    from demospace.images.patches import natural_patches

    train = natural_patches(20_000, seed=0).reshape(20_000, -1).astype(np.float64)
    test = natural_patches(n, seed=1).reshape(n, -1).astype(np.float64)
    out = {"mean patch": bernoulli_nll(test, train.mean(0)), "entropy floor": bernoulli_nll(test, test)}
    for k in (3, 10):
        pca = PCA(k).fit(train)
        out[f"PCA-{k}"] = bernoulli_nll(test, np.clip(pca.inverse_transform(pca.transform(test)), 0, 1))
    return out


def model_scores(folder: Path, n: int = 4000) -> tuple[float, list[float]]:
    """Held-out NLL of the noiseless reconstruction (seed-1 crops) and the mean KL of each latent."""
    import numpy as np
    import torch

    from demospace.images.patches import natural_patches
    from demospace.images.training import load_image_model

    model = load_image_model(folder)
    x = torch.from_numpy(natural_patches(n, seed=1))
    with torch.no_grad():
        mu, logvar = model.encode(x)
        rec = model.decode(mu)
    kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar)
    nll = bernoulli_nll(x.reshape(n, -1).double().numpy(), rec.reshape(n, -1).double().numpy())
    return nll, [float(v) for v in kl.mean(0).numpy().astype(np.float64)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000, help="batches of 128 per model (A.14: 100,000)")
    ap.add_argument("--n-patches", type=int, default=100_000)
    ap.add_argument("--estimator", default="fd", choices=list(ESTIMATORS),
                    help="JL1 penalty estimator (fd: A.12, all columns; sampled: one column, x10)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "natural_patches")
    ap.add_argument("--no-doc", action="store_true", help="do not write docs/BENCHMARKS.md or docs/figures")
    args = ap.parse_args()
    t0 = time.perf_counter()
    models = {n: {**o, **(ESTIMATORS[args.estimator] if o["jacobian_gamma"] else {})} for n, o in MODELS.items()}
    tag = f"s{args.steps}" + ("" if args.estimator == "fd" else f"_{args.estimator}")
    jobs = {n: run_config(o, args, args.out / f"{n}_{tag}_seed{args.seed}") for n, o in models.items()}
    with ThreadPoolExecutor(args.workers) as pool:
        metrics = dict(zip(jobs, pool.map(train_config, jobs.values()), strict=True))
    refs = references()
    removable = refs["mean patch"] - refs["entropy floor"]
    rows, ok = [], {}
    for name, m in metrics.items():
        nll, kls = model_scores(Path(jobs[name]["out"]))
        gain = (refs["mean patch"] - nll) / removable
        collapsed = gain < MIN_GAIN
        if not collapsed:
            ok[name] = jobs[name]["out"]
        verdict = "**collapsed** (not in the panel)" if collapsed else "learnt"
        rows.append(f"| {name} | {nll:.2f} | {max(0.0, 100 * gain):.0f} % | {sum(kls):.2f} | "
                    f"{sum(k > ACTIVE_KL for k in kls)} / 10 | {m['training']['seconds'] / 60:.1f} min | {verdict} |")
    for ref, v in refs.items():
        rows.append(f"| {ref} | {v:.2f} | {100 * (refs['mean patch'] - v) / removable:.0f} % | — | — | — | reference |")
    fig_dir = args.out if args.no_doc else ROOT / "docs" / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    png = fig_dir / "natural_bases.png"
    cmd = [sys.executable, "-m", "demospace", "image-bases", "--out", str(png), "--n-patches", "20000",
           *[a for name, folder in ok.items() for a in ("--model", f"{name}={folder}")]]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV)
    if proc.returncode != 0:
        raise RuntimeError(f"image-bases failed\n{proc.stderr[-2000:]}")
    command = " ".join(["benchmarks/natural_patches.py", *sys.argv[1:]])
    text = f"""## Natural-image patches: beta-VAE and JL1-VAE (dissertation Fig. 4.1, A.14)

{args.n_patches:,} random 16 x 16 crops of scikit-image's ten bundled photographs, whitened (Olshausen & Field's
filter), clipped at the pooled 0.1 / 99.9 % quantiles and scaled to [0, 1] (pixel SD 0.09; the plain min-max gives
0.025, on which VAEs collapse), 2 % held out. Table A.3 architecture, 10 latents, Bernoulli loss, batches of 128,
Adam 1e-3, β = 0.01 (both) and γ = 0.01 (JL1-VAE, estimator `{args.estimator}`, penalty at z.detach()) annealed
over the first {max(1, args.steps // 2):,} batches. **Budget: {args.steps:,} batches** (A.14: 100,000, annealing over
50,000), seed {args.seed}, on `{args.device}`. Held-out: 4,000 crops of another seed. "Removed": the share of the
NLL between the mean patch and the patches' entropy that the noiseless reconstruction removes; below
{100 * MIN_GAIN:.0f} % the model collapsed and is not shown. Active latents: KL above {ACTIVE_KL:g} nat.

| model | held-out NLL (nats/patch) | removed | KL (nats) | active latents | training | verdict |
| --- | ---: | ---: | ---: | ---: | ---: | --- |
{chr(10).join(rows)}

Fig. 4.1 panel (PCA's 20 largest components, 20 of 100 FastICA components, and the Jacobian columns of the models
that did not collapse at one patch, largest L2 norm first): `docs/figures/natural_bases.png`. The dissertation's
reading: ICA and JL1-VAE give localised columns, PCA and beta-VAE global ones.

- machine: {machine()}; 1 torch thread per run, {args.workers} at a time; wall time {(time.perf_counter() - t0) / 60:.1f}
  min (finished runs are reused).
- command: `.venv/bin/python {command}`; date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    if not args.no_doc:
        write_section("natural_patches", text)


if __name__ == "__main__":
    main()

"""Fig. 2.2 analogue: beta-VAE vs CurvVAE vs PCA on 200 real fork poses.

The 48,000 7-D poses (x, y, z, rw, rx, ry, rz) of the 240 fork_yarn demonstrations
(../shared/data/fork_yarn/train.npz, in the file's normalised units), 200 random poses
(seeded) to train, the other 47,800 to test. Models, all with 3 latent dimensions:

- beta-VAE: the pose VAE of section 2.3.2 (`demospace.models.pose_vae.PoseVAE`, MLP
  1000/1000 ReLU) with 13 log-spaced betas from 1e-5 to 10, gamma = 0;
- CurvVAE: the same model with beta = 1e-5 and 16 log-spaced gammas;
- PCA with 0, 1, 2 and 3 components (0 = the training mean);

each VAE at every seed and learning rate, trained by `demospace.training.Trainer` (Adam, full
batch of the 200 poses). Writes a PNG of training RMSE against test RMSE for every model, a
CSV of all runs and its section of docs/BENCHMARKS.md (best test RMSE per family).

The headline run measures curvature as section 2.3.1 does and as the model does by default
(`CurvatureOptions`): at the noisy embeddings z = f(x) + eps, on a spherical shell of small
absolute radius (0.01). Other settings (`--curv-points gaussian --curv-radius 0.5 --curv-relative`,
the previous benchmark) are a labelled variant with its own section and files.

`--confirm-top K --confirm-seeds N` retrains the K best settings of each family (by the grid's
mean test RMSE) on N fresh seeds and reports the difference between the two families' grid winners
with a 95 % Welch confidence interval computed on the fresh seeds only (the seeds that chose
the winners are left out, so the interval is not biased by the selection).

    .venv/bin/python benchmarks/curvvae_small_data.py [--workers 2] [--seeds 2] [--confirm-top 3 --confirm-seeds 8]
    .venv/bin/python benchmarks/curvvae_small_data.py --quick
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import DOC, machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"
OUT = ROOT / "docs" / "figures"


@dataclass
class Job:
    family: str
    beta: float
    gamma: float
    lr: float
    seed: int
    steps: int
    curv: dict


@dataclass
class Row:
    family: str
    beta: float
    gamma: float
    lr: float
    seed: int
    train_rmse: float
    test_rmse: float
    seconds: float
    status: str
    #: "grid" (the sweep that chooses settings) or "confirm" (fresh seeds of the chosen ones)
    stage: str = "grid"


def fork_poses(train_size: int, split_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """All fork poses in the file's normalised units, split into (train, test) by a seeded permutation."""
    from demospace.data import load
    from demospace.data.normalizer import Normalizer

    traj = load(FORK)
    stats = traj.meta["file_normalization"]
    norm = Normalizer.from_stats(stats["mean"], stats["scale"], traj.channels)
    poses = norm.transform(traj.values).reshape(-1, traj.n_channels)
    perm = np.random.default_rng(split_seed).permutation(len(poses))
    return poses[perm[:train_size]], poses[perm[train_size:]]


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    """sqrt(mean over poses of the squared Euclidean error), normalised units."""
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


_DATA: dict[str, np.ndarray] = {}


def _init(train: np.ndarray, test: np.ndarray) -> None:
    import torch

    torch.set_num_threads(1)
    _DATA["train"], _DATA["test"] = train, test


def run_vae(job: Job) -> Row:
    """Train one pose VAE with the library trainer; RMSE of the noiseless reconstruction."""
    import torch

    from demospace.errors import TrainingError
    from demospace.models.pose_vae import PoseVAE, PoseVAEConfig, pose_trajectories
    from demospace.training.trainer import TrainConfig, Trainer

    train, test = _DATA["train"], _DATA["test"]
    torch.manual_seed(job.seed)
    model = PoseVAE(PoseVAEConfig(n_channels=train.shape[1], latent_dim=3, n_steps=2, beta=job.beta,
                                  gamma=job.gamma, **job.curv))
    x = torch.from_numpy(pose_trajectories(train).values)
    cfg = TrainConfig(steps=job.steps, batch_size=len(train), lr=job.lr, seed=job.seed, progress=False,
                      tensorboard=False, checkpoint_every=job.steps + 1, log_every=job.steps)
    t0 = time.perf_counter()
    status = "finished"
    with tempfile.TemporaryDirectory() as tmp:
        try:
            Trainer(model, x, cfg, Path(tmp)).fit()
        except TrainingError as exc:  # a diverged run is a result too (recorded, not plotted)
            status = f"diverged: {str(exc)[:80]}"
    seconds = time.perf_counter() - t0
    model.eval()
    with torch.no_grad():
        def rec(p: np.ndarray) -> np.ndarray:
            pt = torch.from_numpy(p)
            return model.decode_poses(model.encode_poses(pt)[0]).numpy()
        tr, te = rmse(train, rec(train)), rmse(test, rec(test))
    if not (np.isfinite(tr) and np.isfinite(te)):
        status = "diverged: non-finite"
    return Row(job.family, job.beta, job.gamma, job.lr, job.seed, tr, te, seconds, status)


def run_pca(train: np.ndarray, test: np.ndarray) -> list[Row]:
    from sklearn.decomposition import PCA

    rows = []
    for k in range(4):
        t0 = time.perf_counter()
        if k == 0:
            mean = train.mean(0)
            tr, te = rmse(train, mean), rmse(test, mean)
        else:
            p = PCA(n_components=k, svd_solver="full").fit(train)
            tr = rmse(train, p.inverse_transform(p.transform(train)))
            te = rmse(test, p.inverse_transform(p.transform(test)))
        rows.append(Row(f"PCA-{k}", float("nan"), float("nan"), float("nan"), 0, tr, te,
                        time.perf_counter() - t0, "fitted"))
    return rows


def plot(rows: list[Row], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.status in ("finished", "fitted")]
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    for fam, colour, marker in (("beta-VAE", "tab:blue", "o"), ("CurvVAE", "tab:red", "^")):
        rs = [r for r in ok if r.family == fam]
        if rs:
            ax.scatter([r.train_rmse for r in rs], [r.test_rmse for r in rs], s=14, alpha=0.6, c=colour,
                       marker=marker, label=f"{fam} ({len(rs)} models)")
    pca = [r for r in ok if r.family.startswith("PCA")]
    ax.scatter([r.train_rmse for r in pca], [r.test_rmse for r in pca], s=60, c="k", marker="s", label="PCA 0-3")
    for r in pca:
        ax.annotate(r.family[4:], (r.train_rmse, r.test_rmse), textcoords="offset points", xytext=(5, 3))
    lo = min(min(r.train_rmse for r in ok), min(r.test_rmse for r in ok)) * 0.8
    hi = max(max(r.train_rmse for r in ok), max(r.test_rmse for r in ok)) * 1.2
    ax.plot([lo, hi], [lo, hi], color="0.7", lw=0.8, ls="--", label="test = train")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training RMSE (200 poses, normalised units)")
    ax.set_ylabel("test RMSE (47,800 poses, normalised units)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def best_by_setting(rows: list[Row], family: str, stage: str = "grid") -> list[tuple[float, float, float, float, int]]:
    """(beta or gamma, lr, mean test, sd test, n) per setting of `family` in `stage`, sorted by mean test RMSE."""
    key = "gamma" if family == "CurvVAE" else "beta"
    groups: dict[tuple[float, float], list[float]] = {}
    for r in rows:
        if r.family == family and r.status == "finished" and r.stage == stage:
            groups.setdefault((getattr(r, key), r.lr), []).append(r.test_rmse)
    out = [(k[0], k[1], float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v))
           for k, v in groups.items()]
    return sorted(out, key=lambda t: t[2])


def fmt(v: float) -> str:
    return f"{v:.3g}"


def per_setting(rows: list[Row], family: str) -> str:
    """"value: mean test RMSE at the best lr" for every beta (gamma) of `family`, in order."""
    key = "gamma" if family == "CurvVAE" else "beta"
    best: dict[float, float] = {}
    for val, _lr, mean, _sd, _n in best_by_setting(rows, family):
        best.setdefault(val, mean)
    return ", ".join(f"{fmt(v)}: {best[v]:.3f}" for v in sorted(best)) + f" ({key})"


def write_rows(rows: list[Row], meta: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(asdict(rows[0])))
        w.writeheader()
        w.writerows(asdict(r) for r in rows)
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")


def read_rows(out: Path) -> tuple[list[Row], dict]:
    with out.with_suffix(".csv").open() as f:
        rows = [Row(r["family"], float(r["beta"]), float(r["gamma"]), float(r["lr"]), int(r["seed"]),
                    float(r["train_rmse"]), float(r["test_rmse"]), float(r["seconds"]), r["status"],
                    r.get("stage") or "grid")
                for r in csv.DictReader(f)]
    return rows, json.loads(out.with_suffix(".json").read_text())


#: relative difference below which two RMSEs are reported as a tie
TIE = 0.01


def is_text_version(meta: dict) -> bool:
    """Whether the run measured curvature as 2.3.1 does (the model's defaults)."""
    from demospace.models.curvature_options import CurvatureOptions

    d = CurvatureOptions()
    return (meta["curv_points"] == d.curv_points and meta["curv_radius"] == d.curv_radius
            and meta["curv_relative"] == d.curv_relative)


def welch(a: list[float], b: list[float]) -> tuple[float, float, float, float]:
    """mean(a) - mean(b), its 95 % Welch confidence interval (lo, hi) and the two-sided p-value."""
    from scipy import stats

    res = stats.ttest_ind(a, b, equal_var=False)
    ci = res.confidence_interval(0.95)
    return float(np.mean(a) - np.mean(b)), float(ci.low), float(ci.high), float(res.pvalue)


def confirm_text(rows: list[Row]) -> str:
    """The fresh-seed table and the CI of (best CurvVAE - best beta-VAE), or '' without a confirm stage."""
    if not any(r.stage == "confirm" for r in rows):
        return ""
    lines, winners = [], {}
    for fam in ("beta-VAE", "CurvVAE"):
        name = "gamma" if fam == "CurvVAE" else "beta"
        grid = best_by_setting(rows, fam, "grid")
        fresh = {(v, lr): (m, sd, n) for v, lr, m, sd, n in best_by_setting(rows, fam, "confirm")}
        for rank, (v, lr, gm, _gsd, gn) in enumerate(grid):
            if (v, lr) not in fresh:
                continue
            m, sd, n = fresh[(v, lr)]
            if not winners.get(fam):
                winners[fam] = (v, lr)
            lines.append(f"| {fam} | {name}={fmt(v)}, lr={fmt(lr)} | {rank + 1} | {gm:.4f} (n={gn}) | "
                         f"{m:.4f} ± {sd:.4f} (n={n}) |")

    def fresh_values(fam: str) -> list[float]:
        key = "gamma" if fam == "CurvVAE" else "beta"
        v, lr = winners[fam]
        return [r.test_rmse for r in rows if r.family == fam and r.stage == "confirm" and r.status == "finished"
                and getattr(r, key) == v and r.lr == lr]

    curv, beta = fresh_values("CurvVAE"), fresh_values("beta-VAE")
    d, lo, hi, p = welch(curv, beta)
    if hi < 0:
        reading = "CurvVAE significantly lower (the dissertation's ordering)"
    elif lo > 0:
        reading = "CurvVAE significantly higher (the opposite of the dissertation's ordering)"
    else:
        reading = "no significant difference at this number of seeds"
    return f"""
Fresh seeds of the grid's best settings (chosen by the grid's mean test RMSE; the fresh seeds did not take part
in the choice, so their means are unbiased estimates of those settings' test RMSE):

| family | setting | grid rank | grid mean test RMSE | fresh seeds: mean ± sd |
| --- | --- | ---: | ---: | ---: |
{chr(10).join(lines)}

Best CurvVAE minus best beta-VAE (the grid winners, fresh seeds only): **{d:+.4f}** (95 % Welch CI
[{lo:+.4f}, {hi:+.4f}], p = {p:.3g}, n = {len(curv)} and {len(beta)}): {reading}.
"""


def report(rows: list[Row], meta: dict, out: Path) -> str:
    """PNG and the Markdown section for finished `rows` of a run described by `meta`."""
    grid = [r for r in rows if r.stage == "grid"]
    betas = sorted({r.beta for r in grid if r.family == "beta-VAE"})
    gammas = sorted({r.gamma for r in grid if r.family == "CurvVAE"})
    n_vae = sum(r.family in ("beta-VAE", "CurvVAE") for r in rows)
    lrs, seeds, steps = meta["lrs"], meta["seeds"], meta["steps"]
    text_version = is_text_version(meta)
    label = "curvature as in 2.3.1" if text_version else "variant: curvature at Gaussian draws"
    title = (f"{meta['train_size']} fork poses ({label})\nbeta-VAE ({len(betas)} betas) vs CurvVAE "
             f"({len(gammas)} gammas, beta=1e-5) vs PCA\n{len(seeds)} seeds x lrs {lrs}, {steps} full-batch steps"
             + (f"\n+ {meta['confirm_seeds']} fresh seeds of the best settings" if meta.get("confirm_top") else ""))
    plot(rows, out, title)
    ok = [r for r in grid if r.status in ("finished", "fitted")]
    diverged = [r for r in rows if r.status not in ("finished", "fitted")]
    lines, best = [], {}
    for fam in ("beta-VAE", "CurvVAE"):
        rs = [r for r in ok if r.family == fam]
        b = min(rs, key=lambda r: r.test_rmse)
        best[fam] = b.test_rmse
        setting = f"gamma={fmt(b.gamma)}" if fam == "CurvVAE" else f"beta={fmt(b.beta)}"
        top = best_by_setting(rows, fam)[0]
        name = "gamma" if fam == "CurvVAE" else "beta"
        lines.append(f"| {fam} | {b.test_rmse:.4f} | {b.train_rmse:.4f} | {setting}, lr={fmt(b.lr)}, seed {b.seed} | "
                     f"{top[2]:.4f} ± {top[3]:.4f} ({name}={fmt(top[0])}, lr={fmt(top[1])}, n={top[4]}) |")
    bp = min((r for r in ok if r.family.startswith("PCA")), key=lambda r: r.test_rmse)
    best["PCA"] = bp.test_rmse
    lines.append(f"| PCA | {bp.test_rmse:.4f} | {bp.train_rmse:.4f} | {bp.family[4:]} components | — |")
    pca_rows = "\n".join(f"| {r.family} | {r.train_rmse:.4f} | {r.test_rmse:.4f} |" for r in rows
                         if r.family.startswith("PCA"))
    if meta["curv_points"] == "gaussian":
        where = f"{meta['curv_n_points']} points drawn from a Gaussian fitted to the batch embeddings"
    else:
        where = "the noisy embeddings z = f(x) + eps of the batch (2.3.1)"
    spread = " x the spread of the embeddings" if meta["curv_relative"] else ""
    curv_txt = f"curvature at {where}, shell radius {meta['curv_radius']}{spread}"
    gap = (best["beta-VAE"] - best["CurvVAE"]) / best["beta-VAE"]
    pair = f"({best['CurvVAE']:.4f} vs {best['beta-VAE']:.4f})"
    if abs(gap) < TIE:
        verdict = f"The best single CurvVAE and the best single beta-VAE are equal to within {100 * TIE:.0f} % {pair}"
    elif gap > 0:
        verdict = f"The best single CurvVAE is {100 * gap:.1f} % below the best single beta-VAE {pair}"
    else:
        verdict = f"The best single CurvVAE is {-100 * gap:.1f} % above the best single beta-VAE {pair}"
    verdict += (f", and both are {100 * (1 - max(best['beta-VAE'], best['CurvVAE']) / best['PCA']):.0f} % or more "
                f"below PCA-3." if max(best["beta-VAE"], best["CurvVAE"]) < best["PCA"] else ".")
    if gap >= TIE and best["CurvVAE"] < best["PCA"]:
        verdict += (" On single models this agrees with the dissertation (no beta reaches the best CurvVAE; CurvVAE "
                    "beats PCA).")
    else:
        verdict += (" So the dissertation's finding that no beta gives beta-VAE a test error as low as the best "
                    "CurvVAE is not reproduced on single models; both families beat PCA.")
    rel_png = os.path.relpath(out, DOC.parent)
    heading = ("## CurvVAE on a small pose set (Fig. 2.2 analogue)" if text_version else
               "## CurvVAE on a small pose set, variant: curvature at Gaussian draws (Fig. 2.2 analogue)")
    intro = ("" if text_version else "\nA labelled variant, not the method of 2.3.1: the headline run (curvature "
             "at the noisy embeddings, as the text and the model's defaults do) is the section above.\n")
    text = f"""{heading}
{intro}
{meta['train_size']} random poses of the 48,000 in `fork_yarn/train.npz` train (split seed {meta['split_seed']}), the
other {meta['n_test']:,} test; 3 latent dimensions. beta-VAE = the pose VAE of 2.3.2 (MLP, 1000 ReLU units in encoder
and decoder) with {len(betas)} betas in [1e-5, 10]; CurvVAE = the same with beta = 1e-5 and {len(gammas)} gammas in
[{fmt(min(gammas))}, {fmt(max(gammas))}] ({curv_txt}); {len(seeds)} seeds x learning rates {lrs}, {steps} full-batch
Adam steps each ({n_vae} VAEs in all; the dissertation: 10 seeds, 870 VAEs), trained by `demospace.training.Trainer`.
RMSE = sqrt(mean squared Euclidean error per pose) of the noiseless reconstruction, in the file's normalised units
(positions x 28.8 per metre, quaternions x 2.3: 0.1 is about 3.5 mm). "Best" is chosen on the test set itself, as
Fig. 2.2 shows it.

| family | best test RMSE (one model) | its train RMSE | setting | best setting, mean ± sd over seeds |
| --- | ---: | ---: | --- | --- |
{chr(10).join(lines)}

{verdict}
{confirm_text(rows)}
Mean test RMSE over the grid's seeds at the best learning rate, per setting:
- beta-VAE: {per_setting(grid, "beta-VAE")};
- CurvVAE (beta = 1e-5): {per_setting(grid, "CurvVAE")}.

| PCA | train RMSE | test RMSE |
| --- | ---: | ---: |
{pca_rows}

![train vs test RMSE]({rel_png})

- diverged or non-finite runs (left out of the plot): {len(diverged)}; all runs: `{os.path.relpath(out.with_suffix('.csv'), ROOT)}`.
- wall time {meta['wall_s'] / 60:.1f} min with {meta['workers']} worker process(es), 1 torch thread each
  ({sum(r.seconds for r in rows) / 60:.0f} model-minutes of training){meta.get('note', '')}.
- machine: {meta['machine']}.
- command: `.venv/bin/python {meta['command']}`; date: {meta['date']}.
"""
    return text


def main() -> None:
    from demospace.models.curvature_options import CurvatureOptions

    text = CurvatureOptions()  # 2.3.1's curvature points: the model's defaults
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2, help="seeds per setting in the grid")
    ap.add_argument("--lrs", default="1e-3,3e-4,1e-4", help="comma-separated Adam learning rates")
    ap.add_argument("--steps", type=int, default=2000, help="full-batch Adam steps per model")
    ap.add_argument("--train-size", type=int, default=200)
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--gamma-range", default="-5,0", help="log10 of the smallest and largest of the 16 gammas")
    ap.add_argument("--curv-radius", type=float, default=text.curv_radius)
    ap.add_argument("--curv-relative", action=argparse.BooleanOptionalAction, default=text.curv_relative)
    ap.add_argument("--curv-points", default=text.curv_points, choices=["embeddings", "gaussian"])
    ap.add_argument("--curv-n-points", type=int, default=256, help="Gaussian curvature points per step")
    ap.add_argument("--confirm-top", type=int, default=0, help="settings per family retrained on fresh seeds")
    ap.add_argument("--confirm-seeds", type=int, default=8, help="fresh seeds per confirmed setting")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="1 seed, 1 lr, 300 steps, 4+4 settings (smoke test)")
    ap.add_argument("--report-only", action="store_true",
                    help="no training: rebuild the PNG and the section from the CSV and JSON of an earlier run")
    ap.add_argument("--no-doc", action="store_true", help="do not write docs/BENCHMARKS.md")
    ap.add_argument("--out", type=Path, default=None,
                    help="PNG (CSV and JSON beside it); default docs/figures/curvvae_small_data[_gaussian].png")
    args = ap.parse_args()
    variant = {"curv_points": args.curv_points, "curv_radius": args.curv_radius, "curv_relative": args.curv_relative}
    section = "curvvae_small_data" if is_text_version(variant) else "curvvae_small_data_gaussian"
    out = args.out or OUT / f"{section}.png"

    if args.report_only:
        rows, meta = read_rows(out)
        section = "curvvae_small_data" if is_text_version(meta) else "curvvae_small_data_gaussian"
    else:
        rows, meta = run(args)
        write_rows(rows, meta, out)
    text_md = report(rows, meta, out)
    print(text_md)
    if not args.no_doc and not args.quick:
        write_section(section, text_md, script="curvvae_small_data")


def train_all(jobs: list[Job], workers: int, train: np.ndarray, test: np.ndarray, stage: str) -> list[Row]:
    """Every job in a process pool (progress every 10 models); rows tagged with `stage`."""
    rows: list[Row] = []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers, initializer=_init, initargs=(train, test)) as pool:
        for i, row in enumerate(pool.map(run_vae, jobs, chunksize=1)):
            row.stage = stage
            rows.append(row)
            if (i + 1) % 10 == 0 or i + 1 == len(jobs):
                print(f"  {stage}: {i + 1}/{len(jobs)} done, {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def run(args: argparse.Namespace) -> tuple[list[Row], dict]:
    """Train every model; the rows and a description of the run."""
    betas = np.logspace(-5, 1, 13)
    g_lo, g_hi = (float(v) for v in args.gamma_range.split(","))
    gammas = np.logspace(g_lo, g_hi, 16)
    lrs = [float(v) for v in args.lrs.split(",")]
    seeds = list(range(args.seeds))
    steps = args.steps
    confirm_top, confirm_seeds = args.confirm_top, args.confirm_seeds
    if args.quick:
        betas, gammas, lrs, seeds, steps = betas[::4], gammas[::5], lrs[:1], [0], 300
        confirm_top, confirm_seeds = min(confirm_top, 1), min(confirm_seeds, 2)
    curv = {"curv_radius": args.curv_radius, "curv_relative": args.curv_relative, "curv_points": args.curv_points,
            "curv_n_points": args.curv_n_points}
    train, test = fork_poses(args.train_size, args.split_seed)
    jobs = [Job("CurvVAE", 1e-5, float(g), lr, s, steps, curv) for g in gammas for lr in lrs for s in seeds]
    jobs += [Job("beta-VAE", float(b), 0.0, lr, s, steps, curv) for b in betas for lr in lrs for s in seeds]
    print(f"{len(jobs)} VAEs ({len(betas)} betas, {len(gammas)} gammas, lrs {lrs}, seeds {seeds}, {steps} steps); "
          f"{len(train)} train / {len(test)} test poses; {args.workers} workers", flush=True)
    t0 = time.perf_counter()
    rows: list[Row] = run_pca(train, test)
    rows += train_all(jobs, args.workers, train, test, "grid")
    if confirm_top > 0:
        fresh = list(range(len(seeds), len(seeds) + confirm_seeds))
        more = []
        for fam in ("CurvVAE", "beta-VAE"):
            for v, lr, *_ in best_by_setting(rows, fam, "grid")[:confirm_top]:
                beta, gamma = (1e-5, v) if fam == "CurvVAE" else (v, 0.0)
                more += [Job(fam, beta, gamma, lr, s, steps, curv) for s in fresh]
        print(f"confirming the {confirm_top} best settings per family on seeds {fresh}: {len(more)} VAEs", flush=True)
        rows += train_all(more, args.workers, train, test, "confirm")
    meta = {"train_size": args.train_size, "split_seed": args.split_seed, "n_test": len(test), "lrs": lrs,
            "seeds": seeds, "steps": steps, **curv, "confirm_top": confirm_top, "confirm_seeds": confirm_seeds,
            "workers": args.workers, "wall_s": time.perf_counter() - t0,
            "machine": machine(), "command": " ".join(["benchmarks/curvvae_small_data.py", *sys.argv[1:]]),
            "date": time.strftime("%Y-%m-%d")}
    return rows, meta


if __name__ == "__main__":
    main()

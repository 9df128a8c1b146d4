"""The yarn pick-up task in simulation (dissertation 3.7): random demonstration vs 1NN vs latent search.

For `--poses` fixed string poses spread over the plate (`spread_poses`), observe the scene
from the overhead camera, then score on `--trials` trials with fresh random resting angles
(the same seeds for every method): a random demonstration, the 1NN demonstration (label
features nearest to the observed ones) and the latent-search result seeded with the 1NN
embedding (CEM in the model's latent box; its own trials use other seeds). Also scored: the
1NN embedding decoded by the model (the search's starting point). Reports success rates with
Wilson 95 % intervals, rollouts, wall time and rollouts per second (one rollout alone, and the
pool), and a picture per pose; writes its section of docs/BENCHMARKS.md.

    .venv/bin/python benchmarks/yarn_task.py [--model pretrained/fork_timewarpvae_b0.01] \
        [--poses 9] [--trials 20] [--iterations 6] [--population 12] [--search-trials 4] [--workers 2]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section

ROOT = Path(__file__).resolve().parents[1]
FIG = ROOT / "docs" / "figures" / "yarn_task.png"
STRIP = ROOT / "docs" / "figures" / "yarn_scoop.png"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "pretrained" / "fork_timewarpvae_b0.01"))
    ap.add_argument("--poses", type=int, default=9)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--population", type=int, default=12)
    ap.add_argument("--search-trials", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-doc", action="store_true", help="Print only; leave docs/BENCHMARKS.md alone.")
    ap.add_argument("--labels", choices=["geometric", "simulated"], default="geometric",
                    help="1NN labels (YarnTask.labels): geometric (the default: the floor sweep's midpoint, across "
                         "its heading) or simulated (the pose each demonstration picks up most often)")
    args = ap.parse_args()

    from demospace.progress import progress_bar
    from demospace.tasks.pool import RolloutPool
    from demospace.tasks.search import SearchSettings
    from demospace.tasks.solve import Choice, load_task_model, solve, success_rate, trial_seeds
    from demospace.tasks.yarn.labels import LABEL_SEEDS, LabelCache
    from demospace.tasks.yarn.task import YarnTask, spread_poses

    task = YarnTask(labels=args.labels)
    tmodel = load_task_model(args.model)
    poses = spread_poses(args.poses)
    settings = SearchSettings(iterations=args.iterations, population=args.population, trials=args.search_trials,
                              seed=args.seed)
    per_pose = 4 * args.trials + settings.rollouts
    bar = progress_bar(per_pose * len(poses), desc="yarn benchmark", unit="rollout")
    rows, counts = [], {m: [0, 0] for m in ("random", "1nn", "1nn_decoded", "search")}
    t_single = []
    t0 = time.perf_counter()
    with RolloutPool(task, args.workers) as pool:
        demo_features, labels = task.demo_features(tmodel.demos, pool.run)
        for k, pose in enumerate(poses):
            seed = args.seed * 100 + k
            obs, _ = task.observe(pose, seed)
            choices = solve(pool, task, tmodel, pose, obs.features(), ("random", "1nn", "search"), args.trials,
                            SearchSettings(**{**settings.__dict__, "seed": seed}), seed, demo_features, bar.update)
            nn = choices["1nn"].demo
            assert nn is not None
            decoded = Choice("1nn_decoded", tmodel.decode(tmodel.latents[nn])[0], demo=nn, z=tmodel.latents[nn])
            decoded.success, decoded.results = success_rate(pool, decoded.path, pose, trial_seeds(args.trials, seed),
                                                            bar.update)
            choices["1nn_decoded"] = decoded
            s = time.perf_counter()
            task.rollout(choices["1nn"].path, pose, 999)
            t_single.append(time.perf_counter() - s)
            row = {"pose": pose, "obs": obs, "nn": nn, "label": labels[nn]}
            for m, c in choices.items():
                wins = int(round(c.success * args.trials))
                counts[m][0] += wins
                counts[m][1] += args.trials
                row[m] = c.success
            row["search_z"] = choices["search"].z
            row["paths"] = {m: c.path for m, c in choices.items()}
            row["wins"] = {m: [i for i, r in enumerate(c.results or []) if r.success] for m, c in choices.items()}
            row["seeds"] = trial_seeds(args.trials, seed)
            rows.append(row)
        rollouts = pool.rollouts + len(poses)
    bar.close()
    wall = time.perf_counter() - t0
    label_wins = np.array([f[1] for f in LabelCache().lookup(tmodel.demos, task.spec) if f is not None])
    label_lifts, label_rate = int(np.sum(label_wins > 0)), float(label_wins.mean() / len(LABEL_SEEDS))
    sim_s = task.duration + task.sim.settle + task.sim.hold
    single = float(np.median(t_single))

    lines = [f"- Command: `.venv/bin/python benchmarks/yarn_task.py --model {Path(args.model).name} --poses {args.poses} "
             f"--trials {args.trials} --iterations {args.iterations} --population {args.population} "
             f"--search-trials {args.search_trials} --workers {args.workers}"
             f"{' --labels simulated' if args.labels == 'simulated' else ''} --seed {args.seed}`",
             f"- Machine: {machine()}; {args.workers} worker processes, 1 thread each.",
             f"- Model: `{args.model}` ({tmodel.trained.family}, latent box: {tmodel.box_note}); "
             f"{len(tmodel.demos)} demonstrations, 1NN labels: "
             + ("geometric (`labels.demo_string_pose`: the floor sweep's midpoint, across its heading). For "
                "comparison, the simulated labels (the candidate pose each picks up most often)"
                if args.labels == "geometric" else
                "simulated (`tasks/yarn/labels.py`: the candidate pose each picks up most often)")
             + f": {label_lifts} demonstrations lift the yarn at their simulated label in at least one of "
             f"{len(LABEL_SEEDS)} label trials ({label_rate:.0%} of all label trials).",
             f"- Success: {task.success_rule()}; each method scored on the same {args.trials} trials per pose "
             "(fresh random resting angles); the search's own trials use other seeds.",
             f"- Search budget per pose: {settings.rollouts} rollouts ({args.iterations} iterations x "
             f"{args.population} candidates x {args.search_trials} trials + the final re-scoring).",
             f"- Rollouts: {rollouts} in {wall / 60:.1f} min ({rollouts / wall:.1f} rollouts/s with the pool); one rollout "
             f"alone {single:.2f} s wall for {sim_s:.1f} s simulated ({sim_s / single:.1f} simulated s per wall s; the "
             f"pool: {rollouts * sim_s / wall:.1f}).", "",
             "| method | success | 95 % CI (Wilson) | dissertation |", "| --- | --- | --- | --- |"]
    ref = {"random": "-", "1nn": "53 %", "1nn_decoded": "-", "search": "71 %"}
    names = {"random": "random demonstration (a fresh one per trial)", "1nn": "1NN (replayed demonstration)",
             "1nn_decoded": "1NN embedding, decoded (search start)", "search": "latent search from 1NN"}
    for m in ("random", "1nn", "1nn_decoded", "search"):
        k, n = counts[m]
        lo, hi = wilson(k, n)
        lines.append(f"| {names[m]} | {k}/{n} = {k / n:.0%} | {lo:.0%} - {hi:.0%} | {ref[m]} |")
    lines += ["", _reading(counts, labels)]
    lines += ["", "| pose (dx, dy m; theta rad) | observed centre (m) | 1NN demo | random | 1NN | decoded 1NN | search |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        p, o = r["pose"], r["obs"]
        lines.append(f"| {p.dx:+.3f}, {p.dy:+.3f}; {p.theta:+.2f} | {o.center[0]:+.3f}, {o.center[1]:+.3f} | "
                     f"{tmodel.names[r['nn']]} | {r['random']:.0%} | {r['1nn']:.0%} | {r['1nn_decoded']:.0%} | "
                     f"{r['search']:.0%} |")
    if not args.no_doc:  # the figures belong to the docs too
        _figure(rows, args.trials)
        lines += ["", f"![yarn task per pose](figures/{FIG.name})"]
        shown = _scoop_strip(task, rows, tmodel, args.trials)
        if shown:
            lines += ["", shown, "", f"![a simulated scoop](figures/{STRIP.name})"]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_section("yarn_task", "## Yarn pick-up in simulation (3.7)\n\n" + text)


def _reading(counts: dict[str, list[int]], labels: list) -> str:
    """One paragraph: is 1NN above random and search above 1NN (one-sided Fisher exact tests on the
    pooled trials), the dissertation's target met, and where the demonstrations' labels lie."""
    from scipy.stats import fisher_exact

    def above(a: str, b: str) -> float:
        (ka, na), (kb, nb) = counts[a], counts[b]
        return float(fisher_exact([[ka, na - ka], [kb, nb - kb]], alternative="greater")[1])

    rate = {m: k / n for m, (k, n) in counts.items()}
    p_nn, p_search = above("1nn", "random"), above("search", "1nn")
    dy = np.array([lab.dy for lab in labels])
    r = np.array([math.hypot(lab.dx, lab.dy) for lab in labels])
    def vs(m: str, target: float) -> str:
        return f"{rate[m]:.1%}, {'at or above' if rate[m] >= target else 'below'} its {target:.0%}"

    return (f"Reading: 1NN {rate['1nn']:.0%} vs random {rate['random']:.0%} (one-sided Fisher p = {p_nn:.2g}: "
            f"{'above' if p_nn < 0.05 else 'not clearly above'} random); search {rate['search']:.0%} vs 1NN "
            f"(p = {p_search:.2g}: {'above' if p_search < 0.05 else 'not clearly above'} 1NN). Against the "
            f"dissertation: search {vs('search', 0.71)}, 1NN {vs('1nn', 0.53)}. The 1NN embedding decoded by the "
            f"model (the search's start) scores {rate['1nn_decoded']:.0%}. "
            + ("The 1NN labels" if rate["1nn"] >= 0.53 else
               "Our 1NN labels are read off the motions (the fork data records no string positions; the "
               "dissertation photographed them) and")
            + f" lie at dy median {1e3 * np.median(dy):+.0f} mm (quartiles "
            f"{1e3 * np.quantile(dy, 0.25):+.0f} / {1e3 * np.quantile(dy, 0.75):+.0f} mm; {np.mean(r > 0.04):.0%} "
            "more than 40 mm from the centre): every demonstration sweeps towards the plate's +y wall, so a string "
            "on the near side of the plate is one that no demonstration, and so no 1NN choice, scoops; the search "
            "can move the motion there.")


def _scoop_strip(task: object, rows: list[dict], tmodel: object, trials: int) -> str:
    """Still frames (side camera) of one successful trial of a replayed demonstration (1NN, else
    any method), and of a failed one of the same motion: the picture that the scene lets a real
    demonstration scoop the yarn, and not always."""
    from PIL import Image, ImageDraw

    pick = None
    for m in ("1nn", "search", "1nn_decoded", "random"):
        for r in rows:
            if r["wins"].get(m) and len(r["wins"][m]) < trials:
                pick = (m, r)
                break
        if pick:
            break
    if pick is None:
        return ""
    m, r = pick
    win = r["wins"][m][0]
    lose = next(i for i in range(trials) if i not in r["wins"][m])
    strips = []
    for i in (win, lose):
        res, frames, times = task.record(r["paths"][m], r["pose"], r["seeds"][i])  # type: ignore[attr-defined]
        idx = np.linspace(int(0.3 * 25), len(frames) - 1, 7).round().astype(int)
        row = []
        for j in idx:
            im = Image.fromarray(frames[j])
            ImageDraw.Draw(im).text((4, 4), f"t={times[j] - 0.3:.1f}s", fill=(0, 0, 0))
            row.append(np.asarray(im))
        strips.append(np.concatenate(row, axis=1))
        label = "lifted" if res.success else "not lifted"
        strips[-1] = np.asarray(_caption(strips[-1], f"seed {r['seeds'][i]}: {label}, yarn at {1e3 * res.height:.0f} mm"))
    STRIP.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(strips, axis=0)).save(STRIP)
    p = r["pose"]
    return (f"Frames: the {m} motion at pose ({p.dx:+.3f}, {p.dy:+.3f}; {p.theta:+.2f}), side camera, one trial it "
            "succeeds in (top) and one it fails (bottom): the same motion, other resting angles of the yarn.")


def _caption(img: np.ndarray, text: str) -> object:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((4, img.shape[0] - 14), text, fill=(0, 0, 0))
    return im


def _figure(rows: list[dict], trials: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = ("random", "1nn", "1nn_decoded", "search")
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for j, m in enumerate(methods):
        ax.bar(x + (j - 1.5) * 0.2, [r[m] for r in rows], 0.2, label=m)
    ax.set_xticks(x, [f"{r['pose'].dx:+.2f},{r['pose'].dy:+.2f}\n{r['pose'].theta:+.1f}" for r in rows], fontsize=7)
    ax.set_ylabel(f"success ({trials} trials)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncols=4)
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=110)


if __name__ == "__main__":
    main()

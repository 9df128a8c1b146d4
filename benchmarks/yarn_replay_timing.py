"""Why the decoded 1NN embedding lifts the yarn more often than the replayed demonstration: the
timing or the shape?

For each pose of benchmarks/yarn_task.py (same poses, observations, 1NN choices and trial seeds as
its `--seed`), four paths are scored on the same trials:
- the replayed demonstration, at its own timing (the benchmark's "1NN");
- the same demonstration retimed to the model's canonical time (its learnt warp inverted);
- the model's reconstruction at the demonstration's own timing (`reconstruct_warped`);
- the reconstruction at canonical time (the benchmark's "decoded 1NN", the search's start).
Prints the table (it writes nothing to docs/BENCHMARKS.md; the reading there is hand-written).

    .venv/bin/python benchmarks/yarn_replay_timing.py [--model pretrained/fork_timewarpvae_b0.01] [--workers 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from _doc import machine  # noqa: E402

from demospace.nn.timewarp import invert_warp
from demospace.tasks.pool import RolloutPool
from demospace.tasks.solve import TaskModel, load_task_model, nearest, success_rate, trial_seeds
from demospace.tasks.yarn.task import YarnTask, spread_poses

ROOT = Path(__file__).resolve().parents[1]
PATHS = ("replay", "replay, canonical timing", "decoded, own timing", "decoded, canonical timing")


def retimed_to_canonical(tm: TaskModel, theta: torch.Tensor, i: int) -> np.ndarray:
    """Demonstration i resampled at the times its warp maps onto an even canonical grid; the
    orientation quaternion (channels 3-6) renormalised after the linear interpolation."""
    demo = tm.demos[i]
    n = demo.shape[0]
    s = torch.linspace(0.0, 1.0, n, dtype=theta.dtype)
    t = invert_warp(s, theta[i:i + 1])[0].numpy()
    grid = np.linspace(0.0, 1.0, n)
    out = np.stack([np.interp(t, grid, demo[:, c]) for c in range(demo.shape[1])], axis=1)
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(ROOT / "pretrained" / "fork_timewarpvae_b0.01"))
    ap.add_argument("--poses", type=int, default=9)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="the yarn benchmark's --seed")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    task = YarnTask(labels="geometric")
    tm = load_task_model(args.model)
    model = tm.trained.model
    if not getattr(model, "has_warper", False):
        raise SystemExit(f"{args.model}: the model has no learnt time warp (a TimewarpVAE is needed).")
    with torch.no_grad():
        x = tm.trained.normalize(tm.demos)
        theta = model.timing(x)
        warped = tm.trained.denormalize(model.reconstruct_warped(x))
    wins = dict.fromkeys(PATHS, 0)
    print("| pose | 1NN demo | " + " | ".join(PATHS) + " |")
    print("| --- | --- |" + " ---: |" * len(PATHS))
    with RolloutPool(task, args.workers) as pool:
        features, _ = task.demo_features(tm.demos, pool.run)
        for k, pose in enumerate(spread_poses(args.poses)):
            seed = args.seed * 100 + k  # as benchmarks/yarn_task.py
            obs, _ = task.observe(pose, seed)
            nn = nearest(obs.features(), features)
            paths = dict(zip(PATHS, (tm.demos[nn], retimed_to_canonical(tm, theta, nn), warped[nn],
                                     tm.decode(tm.latents[nn])[0]), strict=True))
            rates = {}
            for name, path in paths.items():
                rates[name], _ = success_rate(pool, np.asarray(path, dtype=np.float64), pose,
                                              trial_seeds(args.trials, seed))
                wins[name] += round(rates[name] * args.trials)
            print(f"| {k} | {tm.names[nn]} | " + " | ".join(f"{rates[n]:.0%}" for n in PATHS) + " |", flush=True)
    total = args.poses * args.trials
    print("| all | | " + " | ".join(f"{wins[n]}/{total}" for n in PATHS) + " |")
    print(f"\n{machine()}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

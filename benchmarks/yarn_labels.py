"""Simulated string labels of the fork training demonstrations for the yarn task's 1NN baseline.

Rolls every candidate pose of `tasks/yarn/labels.py` out for every demonstration of the
model's training data and writes the winners to the package's `fork_labels.json` (the
labels the yarn task uses for that data under the shipped scene; `tests/test_yarn_task.py`
checks the file's key is current, so rerun this after changing the scene or the rule).

    .venv/bin/python benchmarks/yarn_labels.py [--model pretrained/fork_timewarpvae_b0.01] [--workers 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "pretrained" / "fork_timewarpvae_b0.01"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    from demospace.progress import progress_bar
    from demospace.tasks.pool import RolloutPool
    from demospace.tasks.solve import load_task_model
    from demospace.tasks.yarn.labels import BACKS, LABEL_SEEDS, LATERALS, SHIPPED, LabelCache, simulated_labels
    from demospace.tasks.yarn.task import YarnTask

    tmodel = load_task_model(args.model)
    task = YarnTask()
    n = len(tmodel.demos) * len(BACKS) * len(LATERALS) * len(LABEL_SEEDS)
    t0 = time.perf_counter()
    bar = progress_bar(n, desc="label rollouts")
    with RolloutPool(task, workers=args.workers) as pool:
        labels, wins = simulated_labels(tmodel.demos, task.spec, lambda jobs: pool.run(jobs, bar.update))
    bar.close()
    wall = time.perf_counter() - t0
    LabelCache().store(tmodel.demos, task.spec, labels, wins, path=SHIPPED)
    counts = {int(k): int(np.sum(wins == k)) for k in range(len(LABEL_SEEDS) + 1)}
    print(f"{len(labels)} labels from {n} rollouts in {wall:.0f} s ({n / wall:.1f} rollouts/s, {args.workers} workers); "
          f"demonstrations by successes of {len(LABEL_SEEDS)} at their label: {counts}; wrote {SHIPPED}")


if __name__ == "__main__":
    main()

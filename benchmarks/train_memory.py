"""Peak memory (max RSS) of a training run, against the import-only baseline.

Runs, each in a fresh subprocess so `ru_maxrss` is its own:
  1. baseline: `import demospace, torch` and load the fork data (the reference);
  2. beta-VAE on the fork data (180/60 split), batch 64, N steps, with
     checkpoints, logs and the final evaluation, exactly as `demospace train`.
Writes its section of docs/BENCHMARKS.md.

    .venv/bin/python benchmarks/train_memory.py [--steps 400] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"

CHILD = """
import json, resource, sys, time
mode, data, out, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
t0 = time.perf_counter()
import torch, demospace
from demospace.data import load

traj = load(data)
if mode == "train":
    from demospace.api import train
    train({"data": {"source": data, "val_fraction": 0.25, "split_seed": 0},
           "model": {"family": "beta_vae", "latent_dim": 3, "beta": 0.01},
           "train": {"steps": steps, "batch_size": 64, "lr": 1e-4, "progress": False,
                     "tensorboard": False, "checkpoint_every": 100},
           "out": out})
print(json.dumps({"maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "seconds": time.perf_counter() - t0, "threads": torch.get_num_threads()}))
"""


def child(mode: str, steps: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-c", CHILD, mode, str(FORK), f"{tmp}/m", str(steps)],
                              capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    base = [child("baseline", 0) for _ in range(args.repeats)]
    runs = [child("train", args.steps) for _ in range(args.repeats)]
    b = statistics.median(r["maxrss_mb"] for r in base)
    t = statistics.median(r["maxrss_mb"] for r in runs)
    secs = statistics.median(r["seconds"] for r in runs)
    text = f"""## Peak memory of a training run

beta-VAE (Table A.1) on the 240 fork demonstrations (180 train / 60 validation), batch 64,
{args.steps} steps, checkpoint every 100 steps, final A-RMSE evaluation; each run in a fresh
process, max RSS from `getrusage`; medians of {args.repeats}.

| run | peak RSS | wall time |
| --- | ---: | ---: |
| baseline: import torch + demospace, load the data | {b:.0f} MB | — |
| training run ({args.steps} steps, {runs[0]['threads']} torch thread) | {t:.0f} MB | {secs:.1f} s |
| ratio training / baseline | {t / b:.2f}x | |

- machine: {machine()}.
- command: `.venv/bin/python benchmarks/train_memory.py --steps {args.steps} --repeats {args.repeats}`;
  date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    write_section("train_memory", text)


if __name__ == "__main__":
    main()

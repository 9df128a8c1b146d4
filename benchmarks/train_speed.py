"""Training-step time of each model family at 1 and 2 torch threads.

One step = batch of 64 fork-shaped trajectories (200 x 7), loss, backward, Adam
update, exactly as the trainer does it. Each (model, threads) pair runs in a
fresh subprocess (torch's thread pool is fixed once used); median over repeats
of the mean over 50 timed steps after 10 warm-up steps.

    .venv/bin/python benchmarks/train_speed.py [--families beta_vae] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, time, torch
spec, threads = sys.argv[1], int(sys.argv[2])
family, _, opts = spec.partition(":")  # e.g. timewarp_vae:g_grid=512
extra = {k: int(v) for k, v in (kv.split("=") for kv in opts.split(",") if kv)}
torch.set_num_threads(threads)
torch.manual_seed(0)
from demospace.models import build_model
from demospace.data import timing_noise

m = build_model(family, {"n_channels": 7, "latent_dim": 3, **extra})
opt = torch.optim.Adam(m.parameters(), lr=1e-4)
x = torch.randn(64, 200, 7)
def step():
    out = m.loss({"x": timing_noise(x, 0.1)})
    opt.zero_grad(); out["loss"].backward(); opt.step()
for _ in range(10):
    step()
t = time.perf_counter()
for _ in range(50):
    step()
print(json.dumps({"ms": (time.perf_counter() - t) / 50 * 1000}))
"""


def child(family: str, threads: int) -> float:
    out = subprocess.run([sys.executable, "-c", CHILD, family, str(threads)], capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["ms"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--families", nargs="+", default=["beta_vae"],
                    help="family names, optionally with integer options: timewarp_vae:g_grid=512")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = []
    for fam in args.families:
        one, two = [], []
        for _ in range(args.repeats):  # interleaved, so drift hits both settings alike
            one.append(child(fam, 1))
            two.append(child(fam, 2))
        m1, m2 = statistics.median(one), statistics.median(two)
        rows.append(f"| {fam} | {m1:.1f} ms | {m2:.1f} ms | {m2 / m1:.2f}x | "
                    f"{min(one):.1f}-{max(one):.1f} / {min(two):.1f}-{max(two):.1f} ms |")
    fams = " ".join(args.families)
    text = f"""## Training step time and torch threads

One training step (batch 64 of 200 x 7 trajectories, A.9 timing noise, loss, backward, Adam),
mean of 50 steps after 10 warm-up steps, each setting in a fresh process, medians of
{args.repeats} interleaved repeats, on an otherwise idle machine. Two threads help a single run here;
`train.threads` still defaults to 1 because runs rarely have the machine to themselves (sweep workers,
parallel benchmark runs, the test suite), and then two threads per run were much slower than one.

| model | 1 thread | 2 threads | 2-thread / 1-thread | range (1 / 2 threads) |
| --- | ---: | ---: | ---: | --- |
{chr(10).join(rows)}

- machine: {machine()}.
- command: `.venv/bin/python benchmarks/train_speed.py --families {fams} --repeats {args.repeats}`;
  date: {time.strftime('%Y-%m-%d')}.
"""
    print(text)
    write_section("train_speed", text)


if __name__ == "__main__":
    main()

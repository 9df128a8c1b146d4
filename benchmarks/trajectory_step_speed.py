"""Training step of the trajectory models on the CPU: their encoders' conv stacks as Conv1d runs
them (NCW) against today's channels-last 2-D convolutions (`demospace.nn.conv.TimeConvStack`).

Rows: the fork TimewarpVAE and beta-VAE of configs/fork_timewarpvae.yaml and configs/fork_betavae.yaml
(batch 64 of the real fork demonstrations, through `Trainer._step`: timing noise, loss, backward,
Adam), and a rate-invariant VAE on the same batches. The two versions of a row are interleaved in
one process of its own, 1 torch thread; median over rounds of the mean of `--steps` steps.

    .venv/bin/python benchmarks/trajectory_step_speed.py [--rounds 15] [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _doc import machine, write_section  # noqa: E402
from image_step_speed import interleaved_ms  # noqa: E402

import demospace.nn.conv as conv
from demospace.models import build_model
from demospace.training.adapter import adapter_class
from demospace.training.run_config import load_run_config
from demospace.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
#: row -> (run config, model family replacing the config's, if any)
ROWS = {
    "fork TimewarpVAE (g_grid 512)": ("fork_timewarpvae.yaml", None),
    "fork beta-VAE": ("fork_betavae.yaml", None),
    "rate-invariant VAE (fork batches)": ("fork_betavae.yaml", "rate_invariant_vae"),
}
VERSIONS = {"Conv1d (NCW)": True, "channels-last 2-D (now)": False}


def trainer_steps(row: str, folder: Path) -> dict[str, Callable[[], None]]:
    """One trainer per version, same seed and data; each call runs its next step in that version."""
    config, family = ROWS[row]
    run = load_run_config(ROOT / "configs" / config, ["train.steps=1000000", "train.eval_every=1000000",
                                                      "train.progress=false", "train.tensorboard=false",
                                                      "train.checkpoint_every=1000000"])
    adapter = adapter_class(run.data.source)(run)
    train, _ = adapter.load()
    options = {k: v for k, v in run.model.items() if k != "family"}
    if family:
        options = {"latent_dim": options["latent_dim"]}
    steps: dict[str, Callable[[], None]] = {}
    for label, native in VERSIONS.items():
        torch.manual_seed(0)
        model = build_model(family or run.model["family"], adapter.model_params(options))
        trainer = Trainer(model, train, run.train, folder / label.split()[0], evaluate=None)
        counter = iter(range(10**9))

        def step(t: Trainer = trainer, c=counter, native: bool = native) -> None:
            conv.NATIVE_CONV1D = native
            try:
                t._step(next(c))
            finally:
                conv.NATIVE_CONV1D = False

        steps[label] = step
    return steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--steps", type=int, default=10, help="timed steps per version per round")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one row, print JSON
    args = ap.parse_args()
    if args.one is not None:
        torch.set_num_threads(1)
        with tempfile.TemporaryDirectory() as tmp:
            print(json.dumps(interleaved_ms(trainer_steps(args.one, Path(tmp)), args.rounds, args.steps)))
        return
    t0 = time.perf_counter()
    ms: dict[str, dict[str, float]] = {}
    for row in ROWS:
        cmd = [sys.executable, __file__, "--one", row, "--rounds", str(args.rounds), "--steps", str(args.steps)]
        out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
        ms[row] = json.loads(out.splitlines()[-1])
        print(f"{row}: done", file=sys.stderr)
    lines = [
        "## Trajectory encoders: Conv1d against channels-last 2-D convolutions",
        "",
        f"One training step (`Trainer._step`: timing noise, loss, backward, fused Adam), batch 64 of the fork "
        f"demonstrations (200 x 7), 1 torch thread; median over {args.rounds} interleaved rounds of "
        f"{args.steps} steps after 2 warm-up steps, each row in a process of its own. \"Conv1d (NCW)\" runs the "
        "encoders' unpadded conv stacks as `nn.Conv1d` does (`demospace.nn.conv.NATIVE_CONV1D = True`, the code "
        "before); \"now\" runs the same weights as 2-D convolutions over (B, D, 1, T) views, which are "
        "channels-last in memory as the time-major trajectories are, so oneDNN takes its NHWC kernels.",
        "",
        "| step | " + " | ".join(VERSIONS) + " | speed-up |",
        "| --- | " + "---: | " * len(VERSIONS) + "---: |",
    ]
    for row, times in ms.items():
        a, b = (times[label] for label in VERSIONS)
        lines.append(f"| {row} | {a:.1f} ms | {b:.1f} ms | **{a / b:.2f}x** |")
    lines += [
        "",
        f"- Machine: {machine()}; absolute times are noisy on these shared cores; the ratios come from "
        f"interleaved rounds. Run time {(time.perf_counter() - t0) / 60:.1f} min.",
        f"- Command: `.venv/bin/python benchmarks/trajectory_step_speed.py --rounds {args.rounds} "
        f"--steps {args.steps}`; date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("trajectory_step_speed", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

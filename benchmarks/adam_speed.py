"""Training step with the trainer's fused Adam against torch's multi-tensor Adam (what the trainer
used before), interleaved in one process, 1 torch thread.

Rows: the fork TimewarpVAE of configs/fork_timewarpvae.yaml (batch 64 of the real fork
demonstrations, timing noise, g_grid 512) through `Trainer._step`, and the Table A.2 image VAE
(batch of 64 binary 64 x 64 images, benchmarks/image_step_speed.py's step). Median over rounds of
the mean of `--steps` steps.

    .venv/bin/python benchmarks/adam_speed.py [--rounds 9] [--steps 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _doc import machine, write_section  # noqa: E402
from image_step_speed import interleaved_ms, make_step  # noqa: E402

from demospace.models import build_model
from demospace.training.adapter import adapter_class
from demospace.training.run_config import load_run_config
from demospace.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "fork_timewarpvae.yaml"


def fork_steps(folder: Path) -> dict[str, Callable[[], None]]:
    """One fork TimewarpVAE trainer per optimiser, same seed; each call runs the next step."""
    run = load_run_config(CONFIG, ["train.steps=1000000", "train.eval_every=1000000", "train.progress=false",
                                   "train.tensorboard=false", "train.checkpoint_every=1000000"])
    adapter = adapter_class(run.data.source)(run)
    train, _ = adapter.load()
    steps: dict[str, Callable[[], None]] = {}
    for kind in ("multi-tensor", "fused"):
        torch.manual_seed(0)
        model = build_model(run.model["family"],
                            adapter.model_params({k: v for k, v in run.model.items() if k != "family"}))
        trainer = Trainer(model, train, run.train, folder / kind, evaluate=None)
        if kind == "multi-tensor":
            trainer.opt = torch.optim.Adam(trainer.main_params, lr=run.train.lr)
        counter = iter(range(10**9))
        steps[kind] = lambda t=trainer, c=counter: t._step(next(c))
    return steps


def image_steps() -> dict[str, Callable[[], None]]:
    gen = torch.Generator().manual_seed(0)
    x = (torch.rand(64, 1, 64, 64, generator=gen) > 0.9).float()
    return {kind: make_step({}, torch.channels_last, x, fused_adam=kind == "fused")
            for kind in ("multi-tensor", "fused")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=20, help="timed steps per optimiser per round")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rows = {"fork TimewarpVAE (g_grid 512)": interleaved_ms(fork_steps(Path(tmp)), args.rounds, args.steps),
                "Table A.2 image VAE (beta-VAE)": interleaved_ms(image_steps(), args.rounds, max(1, args.steps // 5))}
    lines = [
        "## Training step: fused Adam against multi-tensor Adam",
        "",
        f"One training step, 1 torch thread; median over {args.rounds} interleaved rounds (fork: "
        f"{args.steps} steps a round, image: {max(1, args.steps // 5)}), both optimisers in this one process. "
        "\"fused\" is the trainer's `demospace.training.trainer.adam` (torch's fused kernel); \"multi-tensor\" "
        "is `torch.optim.Adam`'s default, which the trainer used before.",
        "",
        "| step | multi-tensor Adam | fused Adam | speed-up |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, ms in rows.items():
        lines.append(f"| {name} | {ms['multi-tensor']:.1f} ms | {ms['fused']:.1f} ms | "
                     f"**{ms['multi-tensor'] / ms['fused']:.2f}x** |")
    lines += [
        "",
        f"- Machine: {machine()}; run time {(time.perf_counter() - t0) / 60:.1f} min.",
        f"- Command: `.venv/bin/python benchmarks/adam_speed.py --rounds {args.rounds} --steps {args.steps}`; "
        f"date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("adam_speed", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""`train.precision: bf16` against fp32 on this machine: one training step (loss under autocast,
backward, Adam) of the fork TimewarpVAE (batch 64, 200 x 7, g_grid 512) and of the Table A.2 image VAE
(batch 64, 64 x 64), 1 torch thread, interleaved rounds, medians. Prints only (a probe: the result is
quoted in docs/BENCHMARKS.md's notes under "Image-VAE step").

    .venv/bin/python benchmarks/precision_speed.py [--rounds 5] [--steps 3]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
from image_step_speed import interleaved_ms, training_step  # noqa: E402

from demospace.models import build_model


def make(family: str, options: dict, x: torch.Tensor, bf16: bool) -> Callable[[], None]:
    torch.manual_seed(0)
    return training_step(build_model(family, options), x, bf16=bf16)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    traj = torch.randn(64, 200, 7, generator=gen)
    images = (torch.rand(64, 1, 64, 64, generator=gen) > 0.9).float()
    tw = {"n_channels": 7, "latent_dim": 3, "g_grid": 512}
    variants = {f"{name} {p}": make(fam, opts, x, p == "bf16")
                for name, fam, opts, x in (("TimewarpVAE", "timewarp_vae", tw, traj),
                                           ("image VAE", "image_vae", {"latent_dim": 10}, images))
                for p in ("fp32", "bf16")}
    for name, ms in interleaved_ms(variants, args.rounds, args.steps).items():
        print(f"{name}: {ms:.1f} ms")


if __name__ == "__main__":
    main()

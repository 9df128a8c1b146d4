"""`train.precision: bf16` against fp32 on this machine: one training step (loss under autocast,
backward, Adam) of the fork TimewarpVAE (batch 64, 200 x 7, g_grid 512) and of the Table A.2 image VAE
(batch 64, 64 x 64), 1 torch thread, interleaved rounds, medians. Prints only (a probe: the result is
quoted in docs/BENCHMARKS.md's notes under "Image-VAE step").

    .venv/bin/python benchmarks/precision_speed.py [--rounds 5] [--steps 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from demospace.models import build_model


def make(family: str, options: dict, x: torch.Tensor, bf16: bool) -> Callable[[], None]:
    torch.manual_seed(0)
    model = build_model(family, options)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model.loss({"x": x})
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    return step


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
    for step in variants.values():
        for _ in range(2):
            step()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, step in variants.items():
            t = time.perf_counter()
            for _ in range(args.steps):
                step()
            times[name].append((time.perf_counter() - t) / args.steps * 1000)
    for name, v in times.items():
        print(f"{name}: {statistics.median(v):.1f} ms")


if __name__ == "__main__":
    main()

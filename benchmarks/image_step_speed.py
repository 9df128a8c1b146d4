"""Table A.2 image-VAE training step on the CPU: the NCHW layout (the code before channels-last)
against the channels-last default, and the JL1 penalty's cost over a beta-VAE batch.

One step = 64 three-dots-like binary images, loss, backward, Adam, 1 torch thread, exactly as the
trainer does it. Every variant is built once and timed in interleaved rounds (median of the
rounds' means after warm-up), so all ratios come from the same minutes of the same machine.

    .venv/bin/python benchmarks/image_step_speed.py [--rounds 7] [--steps 5] [--compile]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from _doc import machine, write_section  # noqa: E402

from demospace.models import build_model
from demospace.nn.image import set_memory_format

#: (name, image-VAE options) of the JL1 rows
PENALTIES = [
    ("beta-VAE (no penalty)", {}),
    ("JL1 sampled, 1 column, penalty at z.detach()", {"jacobian_gamma": 0.1, "jacobian": "sampled",
                                                      "jacobian_columns": 1}),
    ("JL1 sampled, 1 column, shared decoder call", {"jacobian_gamma": 0.1, "jacobian": "sampled",
                                                    "jacobian_columns": 1, "jacobian_detach": False}),
    ("JL1 fd, all 10 columns, penalty at z.detach() (A.12)", {"jacobian_gamma": 0.1, "jacobian": "fd"}),
    ("JL1 fd, all 10 columns, shared decoder call", {"jacobian_gamma": 0.1, "jacobian": "fd",
                                                     "jacobian_detach": False}),
]


def training_step(model: torch.nn.Module, x: torch.Tensor, compile_: bool = False,
                  bf16: bool = False) -> Callable[[], None]:
    """One trainer-like step of `model` on batch `x` (Adam 1e-4), optionally compiled or under bf16
    autocast; shared with benchmarks/precision_speed.py."""
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    loss = torch.compile(model.loss) if compile_ else model.loss

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = loss({"x": x})
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    return step


def interleaved_ms(variants: dict[str, Callable[[], None]], rounds: int, steps: int) -> dict[str, float]:
    """Median ms per step of each variant over `rounds` interleaved rounds of `steps` steps, after 2
    warm-up steps each (shared with benchmarks/precision_speed.py)."""
    for step in variants.values():
        for _ in range(2):
            step()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for name, step in variants.items():
            t = time.perf_counter()
            for _ in range(steps):
                step()
            times[name].append((time.perf_counter() - t) / steps * 1000)
    return {k: statistics.median(v) for k, v in times.items()}


def make_step(options: dict, layout: torch.memory_format, x: torch.Tensor, compile_: bool = False) -> Callable:
    torch.manual_seed(0)
    model = set_memory_format(build_model("image_vae", {"latent_dim": 10, **options}), layout)
    return training_step(model, x, compile_)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant per round")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the loss")
    args = ap.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    x = (torch.rand(64, 1, 64, 64, generator=gen) > 0.9).float()
    variants: dict[str, Callable] = {}
    for name, opts in PENALTIES:
        variants[f"{name} | NCHW"] = make_step(opts, torch.contiguous_format, x)
        variants[f"{name} | channels-last"] = make_step(opts, torch.channels_last, x)
    if args.compile:
        variants["beta-VAE (no penalty) | channels-last + torch.compile"] = make_step({}, torch.channels_last, x, True)
    t0 = time.perf_counter()
    ms = interleaved_ms(variants, args.rounds, args.steps)
    base_nchw, base_cl = ms["beta-VAE (no penalty) | NCHW"], ms["beta-VAE (no penalty) | channels-last"]
    lines = [
        "## Image-VAE step on the CPU: channels-last, and the JL1 penalty's cost",
        "",
        "Table A.2 architecture, 10 latents, batch of 64 binary 64 x 64 images, one training step (loss, "
        f"backward, Adam), 1 torch thread; median over {args.rounds} interleaved rounds of {args.steps} steps "
        "after 2 warm-up steps, all variants in this one run. NCHW is the layout the code used before "
        "channels-last became the default (`demospace.nn.image.MEMORY_FORMAT`).",
        "",
        "| step | NCHW | channels-last | speed-up | vs beta-VAE (NCHW) | vs beta-VAE (channels-last) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, _ in PENALTIES:
        a, b = ms[f"{name} | NCHW"], ms[f"{name} | channels-last"]
        lines.append(f"| {name} | {a:.0f} ms | {b:.0f} ms | {a / b:.2f}x | {a / base_nchw:.2f}x | "
                     f"{b / base_cl:.2f}x |")
    if args.compile:
        c = ms["beta-VAE (no penalty) | channels-last + torch.compile"]
        lines += ["", f"- torch.compile of the loss on top of channels-last: {c:.0f} ms "
                      f"({base_nchw / c:.2f}x the NCHW eager step)."]
    lines += [
        "",
        f"- Machine: {machine()}; the other core was busy with other work during the run, so absolute "
        "times are noisy; the ratios come from interleaved rounds. "
        f"Run time {(time.perf_counter() - t0) / 60:.1f} min.",
        f"- Command: `.venv/bin/python benchmarks/image_step_speed.py --rounds {args.rounds} --steps {args.steps}"
        f"{' --compile' if args.compile else ''}`; date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("image_step_speed", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

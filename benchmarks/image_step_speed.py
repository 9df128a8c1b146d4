"""Table A.2 image-VAE training step on the CPU: the code before (NCHW layout, ReLUs out of place,
multi-tensor Adam, the detached JL1 penalty's base point in a decoder call of its own, glibc returning
freed memory to the OS) against today's defaults (channels-last, ReLUs in place, fused Adam, one decoder
call for the output and the base point, the image layer's GEMM kernel, freed memory kept in the process
while training, the other transposed convs' backward as the adjoint conv2d), and the JL1 penalty's cost over a beta-VAE batch.

One step = 64 three-dots-like binary images, loss, backward, Adam, 1 torch thread, exactly as the
trainer does it. Every variant runs in a worker process of its own (the allocator setting is
process-wide), built once; the workers are timed in interleaved rounds (one worker runs while the others
wait; median of the rounds' means after warm-up), so all ratios come from the same minutes of the same
machine.

    .venv/bin/python benchmarks/image_step_speed.py [--rounds 7] [--steps 5] [--compile]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import NamedTuple

import torch
from _doc import machine, write_section  # noqa: E402

from demospace import regularizers
from demospace.models import build_model
from demospace.nn import image
from demospace.nn.image import set_memory_format
from demospace.training.cpu_memory import keep_freed_memory
from demospace.training.trainer import adam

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
                  bf16: bool = False, fused_adam: bool = True) -> Callable[[], None]:
    """One trainer-like step of `model` on batch `x` (Adam 1e-4: the trainer's fused one, or with
    `fused_adam=False` torch's multi-tensor default, which the trainer used before), optionally
    compiled or under bf16 autocast; shared with benchmarks/precision_speed.py."""
    params = list(model.parameters())
    opt = adam(params, lr=1e-4) if fused_adam else torch.optim.Adam(params, lr=1e-4)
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


class Version(NamedTuple):
    """One version of the code: which of the changes since "before" it has."""

    layout: torch.memory_format = torch.channels_last
    relu_in_place: bool = True
    fused_adam: bool = True
    #: the detached penalty's base point shares the output's decoder call
    share_base: bool = True
    #: the image layer's GEMM kernel
    gemm_image_layer: bool = True
    #: freed memory kept in the process (`keep_freed_memory`)
    keep_memory: bool = True
    #: the decoder's other transposed convs compute their backward as the adjoint conv2d (`nn.image.UpLayer`)
    split_up_backward: bool = True


_OFF = dict.fromkeys(Version._fields[1:], False)
#: the code before, the changes added one group at a time, today's defaults
VERSIONS: dict[str, Version] = {
    "before": Version(torch.contiguous_format, **_OFF),
    "channels-last only": Version(**_OFF),
    "+ in-place ReLUs, fused Adam": Version(**{**_OFF, "relu_in_place": True, "fused_adam": True}),
    "+ shared decoder call": Version(share_base=True, gemm_image_layer=False, keep_memory=False,
                                     split_up_backward=False),
    "+ GEMM image layer": Version(keep_memory=False, split_up_backward=False),
    "+ kept memory": Version(split_up_backward=False),
    "now": Version(),
}
#: the worker of a penalty row's reference: a beta-VAE step in today's version, timed in the row's rounds
REFERENCE = "beta-VAE now"


def make_step(options: dict, layout: torch.memory_format, x: torch.Tensor, compile_: bool = False,
              relu_in_place: bool = True, fused_adam: bool = True, share_base: bool = True,
              gemm_image_layer: bool = True, split_up_backward: bool = True) -> Callable:
    """A training step of a fresh seeded image VAE with `options`, in one version of the code."""
    torch.manual_seed(0)
    model = set_memory_format(build_model("image_vae", {"latent_dim": 10, **options}), layout)
    for module in model.modules():
        if isinstance(module, torch.nn.ReLU):
            module.inplace = relu_in_place
    step = training_step(model, x, compile_, fused_adam=fused_adam)

    def in_version() -> None:
        regularizers.SHARE_BASE_CALL, image.GEMM_IMAGE_LAYER = share_base, gemm_image_layer
        image.SPLIT_UP_BACKWARD = split_up_backward
        try:
            step()
        finally:
            regularizers.SHARE_BASE_CALL = image.GEMM_IMAGE_LAYER = image.SPLIT_UP_BACKWARD = True

    return in_version


def worker(penalty: int, version: str, compile_: bool) -> None:
    """Serve one variant: build its step, warm up, print "ready", then for every line N on stdin run
    N steps and print their mean ms (the coordinator, `measure`, interleaves the workers)."""
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    x = (torch.rand(64, 1, 64, 64, generator=gen) > 0.9).float()
    if version == REFERENCE:
        penalty, version = 0, "now"
    v = VERSIONS[version]
    with keep_freed_memory(v.keep_memory):  # as the trainer does around its loop
        step = make_step(PENALTIES[penalty][1], v.layout, x, compile_, relu_in_place=v.relu_in_place,
                         fused_adam=v.fused_adam, share_base=v.share_base, gemm_image_layer=v.gemm_image_layer,
                         split_up_backward=v.split_up_backward)
        for _ in range(2):
            step()
        print("ready", flush=True)
        for line in sys.stdin:
            t = time.perf_counter()
            for _ in range(int(line)):
                step()
            print((time.perf_counter() - t) / int(line) * 1000, flush=True)


def measure(penalty: int, rounds: int, steps: int, compile_: bool) -> dict[str, float]:
    """ms per step of PENALTIES[penalty] in every version of VERSIONS (and, for a penalty row, of a
    beta-VAE step now): one worker process each, timed in `rounds` interleaved rounds of `steps` steps."""
    labels = [*VERSIONS, *([REFERENCE] if penalty else [])]
    if compile_:
        labels.append("now + torch.compile")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    workers = {label: subprocess.Popen(
        [sys.executable, __file__, "--worker", str(penalty), label.removesuffix(" + torch.compile"),
         *(["--compile"] if label.endswith("torch.compile") else [])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env) for label in labels}
    times: dict[str, list[float]] = {label: [] for label in labels}
    try:
        for label, w in workers.items():
            assert w.stdout is not None
            if w.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the worker of {label!r} failed (its error is above)")
        for _ in range(rounds):
            for label, w in workers.items():
                assert w.stdin is not None and w.stdout is not None
                w.stdin.write(f"{steps}\n")
                w.stdin.flush()
                times[label].append(float(w.stdout.readline()))
    finally:
        for w in workers.values():
            if w.stdin is not None:
                w.stdin.close()
        for w in workers.values():
            w.wait()
    return {label: statistics.median(v) for label, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant per round")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the beta-VAE loss")
    ap.add_argument("--worker", nargs=2, metavar=("PENALTY", "VERSION"), help=argparse.SUPPRESS)  # internal
    args = ap.parse_args()
    if args.worker is not None:
        worker(int(args.worker[0]), args.worker[1], args.compile)
        return
    t0 = time.perf_counter()
    # fresh worker processes per row, as a training run is one: the large decoder batches of the fd rows
    # change the allocator's state, which would otherwise leak into the small rows' timings
    ms: dict[str, float] = {}
    for i, (name, _) in enumerate(PENALTIES):
        row = measure(i, args.rounds, args.steps, args.compile and i == 0)
        ms.update({f"{name} | {label}": v for label, v in row.items()})
        print(f"{name}: done", file=sys.stderr)
    base_before, base_now = ms["beta-VAE (no penalty) | before"], ms["beta-VAE (no penalty) | now"]
    lines = [
        "## Image-VAE step on the CPU: channels-last, in-place ReLUs, kept memory, and the JL1 penalty's cost",
        "",
        "Table A.2 architecture, 10 latents, batch of 64 binary 64 x 64 images, one training step (loss, "
        f"backward, Adam), 1 torch thread; median over {args.rounds} interleaved rounds of {args.steps} steps "
        "after 2 warm-up steps; each column of a row runs in a worker process of its own, and a row's workers "
        "are timed in interleaved rounds (one runs while the others wait). "
        "\"before\" is the code before these changes "
        "(NCHW layout, ReLUs out of place, torch's multi-tensor Adam, the detached penalty's base point "
        "g(z.detach()) in a decoder call of its own, oneDNN's kernel for every conv, glibc's default "
        "malloc, which returns freed blocks to the OS); \"now\" is today's default "
        "(channels-last weights and activations, `demospace.nn.image.MEMORY_FORMAT`, ReLUs in place, "
        "the trainer's fused Adam, `demospace.training.trainer.adam`, and one decoder call for the "
        "reconstruction and the penalty's base point, `demospace.regularizers.SHARE_BASE_CALL`, and torch's "
        "im2col + GEMM kernel for the decoder's image layer, `demospace.nn.image.GEMM_IMAGE_LAYER`, and freed "
        "memory kept in the process, as the trainer does, `demospace.training.cpu_memory`, and the decoder's "
        "other transposed convs computing their backward pass as the adjoint conv2d, `demospace.nn.image.UpLayer`); "
        "the middle "
        "columns add the changes one group at a time. \"vs beta-VAE (now)\" divides by the beta-VAE row, "
        "timed in other rounds; the last column by a beta-VAE step (today's version) timed in the row's own rounds.",
        "",
        "| step | " + " | ".join(VERSIONS) + " | speed-up (before / now) | vs beta-VAE (before) "
        "| vs beta-VAE (now) | vs beta-VAE (now, same rounds) |",
        "| --- | " + "---: | " * len(VERSIONS) + "---: | ---: | ---: | ---: |",
    ]
    for i, (name, _) in enumerate(PENALTIES):
        row = [ms[f"{name} | {label}"] for label in VERSIONS]
        a, b = row[0], row[-1]
        same = f"{b / ms[f'{name} | {REFERENCE}']:.2f}x" if i else "1.00x"
        lines.append(f"| {name} | " + " | ".join(f"{v:.0f} ms" for v in row) + f" | **{a / b:.2f}x** | "
                     f"{a / base_before:.2f}x | {b / base_now:.2f}x | {same} |")
    if args.compile:
        c = ms["beta-VAE (no penalty) | now + torch.compile"]
        lines += ["", f"- torch.compile of the loss on top of today's defaults: {c:.0f} ms "
                      f"({base_before / c:.2f}x the step before)."]
    lines += [
        "",
        f"- Machine: {machine()}; absolute times are noisy on these shared cores; the ratios come from "
        f"interleaved rounds. Run time {(time.perf_counter() - t0) / 60:.1f} min.",
        f"- Command: `.venv/bin/python benchmarks/image_step_speed.py --rounds {args.rounds} --steps {args.steps}"
        f"{' --compile' if args.compile else ''}`; date: {time.strftime('%Y-%m-%d')}.",
    ]
    write_section("image_step_speed", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

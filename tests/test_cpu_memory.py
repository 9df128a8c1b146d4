"""train.keep_cpu_memory: freed memory stays in the process while training (glibc), and only then."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
import torch
from safetensors.torch import load_file
from test_trainer import _config

from demospace.api import train
from demospace.training import cpu_memory
from demospace.training.cpu_memory import keep_freed_memory

needs_glibc = pytest.mark.skipif(cpu_memory.glibc() is None, reason="mallopt is glibc's")

#: page faults of re-allocating and touching a 64 MB block (more than glibc's largest dynamic mmap
#: threshold, 32 MB), outside, inside, nested inside and after the context, and the resident memory
#: released when it ends; in a fresh process, whose allocator state no other test has changed. Inside,
#: the first calls may still fault: the block freed by one call can be a little too small for the next
#: aligned request (depending on where the heap starts), and the heap grows once more
PROBE = textwrap.dedent("""
    import json, os, resource
    import torch
    from demospace.training.cpu_memory import keep_freed_memory

    def faults():
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        block = torch.empty(16 * 2**20)
        block.fill_(1.0)
        del block
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

    def resident_mb():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    out = {"outside": [faults() for _ in range(3)]}
    with keep_freed_memory() as on:
        out["on"] = on
        out["inside"] = [faults() for _ in range(5)]
        with keep_freed_memory():
            pass
        out["after_inner"] = faults()
        out["resident_inside"] = resident_mb()
    out["resident_after"] = resident_mb()
    out["after"] = faults()
    print(json.dumps(out))
""")

PAGES_64MB = 16 * 2**20 * 4 // 4096


@needs_glibc
def test_inside_the_context_a_freed_block_is_reused_and_it_is_returned_at_the_end() -> None:
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
    out = json.loads(done.stdout.splitlines()[-1])
    assert out["on"] is True
    assert min(out["outside"]) > 0.9 * PAGES_64MB  # a fresh mmap each time: every page faulted in
    # the heap's blocks are reused: at most once more (an aligned request may not fit the block freed
    # before it) does it grow after the first call, and never by the fourth
    faulting = [n > 0.9 * PAGES_64MB for n in out["inside"]]
    assert faulting[0] and sum(faulting) <= 2 and max(out["inside"][3:]) < 0.1 * PAGES_64MB, out["inside"]
    assert out["after_inner"] < 0.1 * PAGES_64MB  # a nested context's end leaves the outer one's setting
    assert out["after"] > 0.9 * PAGES_64MB  # glibc's limits are back
    assert out["resident_inside"] - out["resident_after"] > 48  # the kept blocks went back to the OS


def test_disabled_or_off_glibc_it_does_nothing(monkeypatch) -> None:
    with keep_freed_memory(False) as on:
        assert on is False
    monkeypatch.setattr(cpu_memory, "glibc", lambda: None)
    with keep_freed_memory() as on:
        assert on is False
    assert cpu_memory._depth == 0


@needs_glibc
def test_an_exception_inside_restores_the_allocator() -> None:
    with pytest.raises(RuntimeError, match="boom"), keep_freed_memory():
        assert cpu_memory._depth == 1
        raise RuntimeError("boom")
    assert cpu_memory._depth == 0


def test_keeping_memory_changes_no_number_of_a_training_run(tmp_path, wavy_npz) -> None:
    weights = []
    for keep in (False, True):
        folder = train(_config(wavy_npz, tmp_path / f"keep_{keep}", keep_cpu_memory=keep))
        weights.append(load_file(folder / "weights.safetensors"))
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


@pytest.mark.parametrize("keep", [True, False])
def test_the_trainer_keeps_memory_on_the_cpu_only_when_asked(tmp_path, wavy_npz, monkeypatch, keep: bool) -> None:
    import demospace.training.trainer as trainer

    asked: list[bool] = []

    def recording(enabled: bool = True):
        asked.append(enabled)
        return keep_freed_memory(enabled)

    monkeypatch.setattr(trainer, "keep_freed_memory", recording)
    train(_config(wavy_npz, tmp_path / "m", keep_cpu_memory=keep, steps=5))
    assert asked == [keep]

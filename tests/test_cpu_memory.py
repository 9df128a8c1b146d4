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

#: what glibc's allocator does with blocks of 64, 128 and 256 MB (more than its largest dynamic mmap
#: threshold, 32 MB) outside, inside, nested inside and after the context, read from mallinfo2 in a fresh
#: process whose allocator state no other test has changed. Only what the context's settings decide is
#: asserted: served by mmap or by the heap, kept in the process or unmapped when freed (after the context
#: a 256 MB block cannot fit the 128 MB the heap kept, so the restored limits decide). Where in the heap a
#: block lands, how many page faults re-touching it costs, and whether malloc_trim can return the kept
#: memory depend on the address-space layout (a heap that cannot grow with brk continues in mmapped
#: pieces, which glibc neither reuses as eagerly nor trims); the step speed is benchmarks/image_step_speed.py
PROBE = textwrap.dedent("""
    import ctypes, json
    import torch
    from demospace.training.cpu_memory import keep_freed_memory

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
            "keepcost")]

    libc = ctypes.CDLL(None)
    libc.mallinfo2.restype = MallInfo2

    def block_life(mb=64):
        before = libc.mallinfo2()
        block = torch.empty(mb * 2**18)
        block.fill_(1.0)
        alive = libc.mallinfo2()
        del block
        freed = libc.mallinfo2()
        return {"mmapped": alive.hblkhd - before.hblkhd, "kept_free": freed.fordblks - alive.fordblks,
                "unmapped": alive.hblkhd - freed.hblkhd}

    out = {"outside": [block_life() for _ in range(2)]}
    with keep_freed_memory() as on:
        out["on"] = on
        out["inside"] = [block_life() for _ in range(3)]
        with keep_freed_memory():
            pass
        out["after_inner"] = block_life(128)
    out["after"] = block_life(256)
    print(json.dumps(out))
""")

BLOCK, LARGER, LARGEST = 64 * 2**20, 128 * 2**20, 256 * 2**20


@needs_glibc
@pytest.mark.skipif(not hasattr(cpu_memory.glibc(), "mallinfo2"), reason="mallinfo2 is glibc >= 2.33's")
def test_inside_the_context_a_freed_block_stays_in_the_heap_and_the_limits_return_at_the_end() -> None:
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
    out = json.loads(done.stdout.splitlines()[-1])
    assert out["on"] is True
    for life in out["outside"]:  # glibc's defaults: a block this large is its own mmap, unmapped when freed
        assert life["mmapped"] >= BLOCK and life["unmapped"] >= BLOCK, out["outside"]
    for life in out["inside"]:  # from the heap, and kept there, free for the next step, when freed
        assert life["mmapped"] == 0 and life["kept_free"] >= BLOCK, out["inside"]
    # a nested context's end leaves the outer one's setting; the outer one's end restores glibc's
    assert out["after_inner"]["mmapped"] == 0 and out["after_inner"]["kept_free"] >= LARGER, out["after_inner"]
    assert out["after"]["mmapped"] >= LARGEST and out["after"]["unmapped"] >= LARGEST, out["after"]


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

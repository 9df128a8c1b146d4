"""Keep freed CPU memory inside the process while training (`train.keep_cpu_memory`).

glibc's malloc serves large blocks with fresh `mmap`s and gives them back to the OS when freed, and
it trims the heap's free top; a training step that frees and re-allocates the same activations and
gradients every step then faults every page of them in again (the Table A.2 image VAE: ~6,000 page
faults, about 24 MB zeroed by the kernel, per step). Inside `keep_freed_memory` large blocks come from
the heap, which is never trimmed, so each step reuses the last step's pages (docs/BENCHMARKS.md,
"Image-VAE step"). The peak memory is the same; the memory stays the process's until the context
ends, when glibc's default limits are restored and the heap is trimmed. The trim is glibc's: it returns
the free top of a heap that grew with brk, but a heap that could not (another mapping above it) goes on
in mmapped pieces that it keeps, so after training the process may hold its training peak. How many
page faults a step still costs also depends on where the heap's blocks land (the address-space layout).
One lasting change: glibc stops adapting its mmap threshold to the program once any limit has been set.

On anything but glibc (macOS, Windows, musl) the context does nothing. The allocator's state is
process-wide: nested or concurrent contexts set it once, and the outermost one restores it.
"""

from __future__ import annotations

import ctypes
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache

#: mallopt parameters (malloc.h) and glibc's defaults for the two this module changes
M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4
DEFAULT_TRIM_THRESHOLD, DEFAULT_MMAP_MAX = 128 * 1024, 65536
#: the largest trim threshold mallopt takes (a C int): the free heap top is kept up to 2 GiB
KEEP_TRIM_THRESHOLD = 2**31 - 1

_lock = threading.Lock()
_depth = 0


@cache
def glibc() -> ctypes.CDLL | None:
    """The process's C library when it is glibc (the only one whose mallopt this module knows), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 - musl has mallopt but not glibc's semantics
        libc.mallopt, libc.malloc_trim  # noqa: B018
    except (OSError, AttributeError):
        return None
    return libc


def _set(libc: ctypes.CDLL, trim: int, mmap_max: int) -> bool:
    trim_set = libc.mallopt(M_TRIM_THRESHOLD, trim)
    mmap_set = libc.mallopt(M_MMAP_MAX, mmap_max)
    return bool(trim_set and mmap_set)


@contextmanager
def keep_freed_memory(enabled: bool = True) -> Iterator[bool]:
    """Inside: large blocks come from the heap and freed memory is not returned to the OS (see the
    module's docstring). Yields whether that is in effect: False when `enabled` is False or the C
    library is not glibc."""
    global _depth
    libc = glibc() if enabled else None
    with _lock:
        if libc is not None and _depth == 0 and not _set(libc, KEEP_TRIM_THRESHOLD, 0):
            _set(libc, DEFAULT_TRIM_THRESHOLD, DEFAULT_MMAP_MAX)  # half set: undo
            libc = None
        if libc is not None:
            _depth += 1
    if libc is None:
        yield False
        return
    try:
        yield True
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _set(libc, DEFAULT_TRIM_THRESHOLD, DEFAULT_MMAP_MAX)
                libc.malloc_trim(0)

"""Progress for long work: a tqdm bar on a terminal, one plain line per 10 % anywhere else
(a log file, CI), so logs are not flooded with bar redraws."""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Protocol, TextIO

from tqdm.auto import tqdm


class Progress(Protocol):
    """What the trainer and the sweep use of a progress bar (tqdm, or `LineProgress` in a log)."""

    def update(self, n: int = 1) -> Any: ...

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> Any: ...

    def write(self, s: str) -> Any: ...

    def close(self) -> Any: ...


class LineProgress:
    """Progress for a log file: one plain line each time another `every` percent is done (and at
    the end), instead of a bar redrawn many times a second."""

    EVERY = 10.0

    def __init__(self, total: int, initial: int = 0, desc: str = "", unit: str = "it",
                 every: float = EVERY, file: TextIO | None = None) -> None:
        self.total, self.n, self.desc, self.unit = max(0, total), initial, desc, unit
        self.stride = max(1, math.ceil(self.total * every / 100))
        self.file, self.postfix, self.t0 = file, "", time.perf_counter()
        self.shown = initial

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.n // self.stride > self.shown // self.stride or self.n >= self.total > self.shown:
            self._line()

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = s

    def write(self, s: str) -> None:
        print(s, file=self.file or sys.stderr, flush=True)

    def _line(self) -> None:
        self.shown = self.n
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        self.write(f"{self.desc}: {self.n}/{self.total} {self.unit}{pct}, {time.perf_counter() - self.t0:.0f} s"
                   + (f", {self.postfix}" if self.postfix else ""))

    def close(self) -> None:
        if self.n != self.shown:
            self._line()


def progress_bar(total: int, initial: int = 0, desc: str = "", unit: str = "it", enabled: bool = True,
                 **tqdm_options: Any) -> Progress:
    """A tqdm bar on stderr when it is a terminal, else a `LineProgress` (one line per 10 %)."""
    if enabled and not (getattr(sys.stderr, "isatty", None) and sys.stderr.isatty()):
        return LineProgress(total, initial=initial, desc=desc, unit=unit)
    bar: Progress = tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not enabled,
                         dynamic_ncols=True, **tqdm_options)
    return bar

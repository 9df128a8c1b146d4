"""A live count of finished / running / failed trials with an ETA (tqdm, one line; in a log
that is not a terminal, one plain line per 10 % of the trials, `demospace.progress.progress_bar`)."""

from __future__ import annotations

from typing import Any

from demospace.progress import progress_bar


class SweepProgress:
    """Progress of a sweep: the bar counts ended trials (finished + failed + stopped);
    the ETA is the mean rate of trials ended in this session, so it accounts for parallel workers."""

    def __init__(self, total: int, finished: int = 0, failed: int = 0, enabled: bool = True,
                 desc: str = "sweep") -> None:
        self.total, self.finished, self.failed, self.stopped, self.running = total, finished, failed, 0, 0
        self.bar = progress_bar(total, initial=finished + failed, unit="trial", desc=desc, enabled=enabled,
                                smoothing=0, mininterval=0.2)
        self.enabled = enabled
        self._postfix(refresh=False)

    def _postfix(self, refresh: bool = True) -> None:
        self.bar.set_postfix_str(f"finished={self.finished} running={self.running} failed={self.failed}"
                                 + (f" stopped={self.stopped}" if self.stopped else ""), refresh=refresh)

    def set_running(self, running: int) -> None:
        """How many trials are in flight now."""
        if running != self.running:
            self.running = running
            self._postfix()

    def ended(self, outcome: dict[str, Any]) -> None:
        """Count one ended trial and print a line about it (above the bar)."""
        status = outcome.get("status")
        if status == "finished":
            self.finished += 1
        elif status == "failed":
            self.failed += 1
        else:
            self.stopped += 1
        if self.enabled and status != "finished":
            self.bar.write(f"{status}: {outcome.get('id')}: {outcome.get('error')}")
        self._postfix(refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()

    def summary(self) -> str:
        """One line: counts of finished, failed, stopped and pending trials."""
        pending = self.total - self.finished - self.failed - self.stopped
        return (f"{self.finished} finished, {self.failed} failed, {self.stopped} stopped, "
                f"{pending} not run, of {self.total} trials")

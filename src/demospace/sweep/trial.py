"""One trial on disk and its execution: the code a worker (process or Ray task) runs.

A trial's folder is a normal model folder plus `trial.json`, the sweep's record of it:
its values, seed, run config, status (pending, running, finished, stopped, failed),
error, and one entry per attempt (start, end, seconds, step it resumed from, host, pid).

A worker holds an exclusive lock on the trial folder (`LOCK`, with its pid in it) while it
runs the trial, so a re-run sweep never trains a trial that a worker of a killed sweep
(an orphan, stopping at its next step) still writes: it waits up to `LOCK_WAIT` seconds
for it, then reports the trial stopped without touching it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from demospace.errors import DemospaceError
from demospace.io_atomic import atomic_write_json
from demospace.training import checkpoint as ckpt

STATE = "trial.json"
ERROR_LOG = "error.txt"
#: training statuses (metrics.json training.status) that mean "done"
DONE = ("finished", "fitted")
LOCK = ".trial.lock"
#: seconds a worker waits for another process that still runs the trial (see the module doc)
LOCK_WAIT = 60.0


class TrialBusy(DemospaceError):
    """Another process (pid in the message) is running the trial."""


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")


def read_state(folder: Path) -> dict[str, Any] | None:
    """The folder's trial.json, or None when there is none (or it is unreadable)."""
    path = Path(folder) / STATE
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


def write_state(folder: Path, state: Mapping[str, Any]) -> None:
    """Write trial.json atomically (a kill leaves the old or the new file)."""
    atomic_write_json(Path(folder) / STATE, dict(state))


def read_metrics(folder: Path) -> dict[str, Any] | None:
    """metrics.json of the trial's model folder, or None when absent or unreadable."""
    try:
        obj = json.loads((Path(folder) / ckpt.METRICS).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


def is_finished(folder: Path) -> bool:
    """A trial is finished when its metrics.json says training finished (or the model was fitted)."""
    metrics = read_metrics(folder)
    if not metrics:
        return False
    return metrics.get("training", {}).get("status") in DONE


def checkpoint_step(folder: Path) -> int:
    """The step of the folder's last checkpoint (0 when there is none)."""
    found = ckpt.find_checkpoint(Path(folder))
    if found is None:
        return 0
    try:
        return int(json.loads((found / "state.json").read_text()).get("step", 0))
    except (OSError, ValueError, json.JSONDecodeError):
        return 0


def new_state(task: Mapping[str, Any]) -> dict[str, Any]:
    """A fresh trial.json for `task` (id, params, seed, config)."""
    return {"id": task["id"], "params": task["params"], "seed": task["seed"], "config": task["config"],
            "status": "pending", "error": None, "attempts": [], "wall_seconds": 0.0}


def describe(exc: BaseException) -> str:
    """One line for an error: user errors by their message, others with their type."""
    text = str(exc).strip() or repr(exc)
    return text if isinstance(exc, DemospaceError) else f"{type(exc).__name__}: {text}"


def execute_trial(task: Mapping[str, Any]) -> dict[str, Any]:
    """Train (or resume) one trial into task["folder"]; never raises for a failing trial.

    Returns the trial's final state (as written to trial.json) with the metrics added, so
    a backend whose workers do not share the sweep folder can still stream results back."""
    folder = Path(task["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    try:
        with trial_lock(folder, float(task.get("lock_wait", LOCK_WAIT))):
            return _execute(task, folder)
    except TrialBusy as busy:  # nothing of the trial is touched: the other process owns it
        return {**(read_state(folder) or new_state(task)), "status": "stopped", "error": str(busy),
                "busy": True, "metrics": read_metrics(folder)}


def trial_lock(folder: Path, wait: float = LOCK_WAIT) -> contextlib.AbstractContextManager[None]:
    """Hold the trial folder's lock; `TrialBusy` when another process still holds it after `wait` s."""
    def busy(pid: str) -> TrialBusy:
        return TrialBusy(f"trial {Path(folder).name} is still being run by process {pid} (a worker of an "
                         "earlier, killed sweep?); re-run the sweep once it has stopped.")
    return pid_lock(Path(folder) / LOCK, wait, busy)


@contextlib.contextmanager
def pid_lock(path: Path, wait: float, busy: Callable[[str], BaseException]) -> Iterator[None]:
    """Hold an exclusive lock on the file `path`, with this process's pid written in it (the
    OS releases it even on SIGKILL); when another process still holds it after `wait` seconds,
    raise ``busy(its pid)``. No lock where there is no fcntl (Windows)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no lock
        yield
        return
    with Path(path).open("a+") as f:
        deadline = time.monotonic() + wait
        while not _try_lock(f, fcntl):
            if time.monotonic() >= deadline:
                f.seek(0)
                raise busy(f.read().strip() or "?")
            time.sleep(0.1)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _try_lock(f: IO[str], fcntl: Any) -> bool:
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


def _execute(task: Mapping[str, Any], folder: Path) -> dict[str, Any]:
    """`execute_trial` with the trial's lock held."""
    from demospace.training.run import train_run
    from demospace.training.run_config import parse_run_config

    state = read_state(folder) or new_state(task)
    state.update(config=task["config"], status="running", error=None)
    attempt = {"started": _now(), "resumed_from": checkpoint_step(folder),
               "host": socket.gethostname(), "pid": os.getpid()}
    state["attempts"] = [*state.get("attempts", []), attempt]
    write_state(folder, state)
    t0, since = time.perf_counter(), time.time()
    interrupted = False
    if task.get("pool_worker"):  # Ctrl-C stops (and checkpoints) a running trial only
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        run = parse_run_config(task["config"], where=f"trial {task['id']}")
        train_run(run, resume=True, out=folder)
        metrics = read_metrics(folder) or {}
        status = metrics.get("training", {}).get("status", "unknown")
        state["status"] = "finished" if status in DONE else "stopped"
        if state["status"] == "stopped":
            state["error"] = f"training {status}; re-run the sweep to continue from the checkpoint."
    except KeyboardInterrupt:
        state.update(status="stopped", error="interrupted; re-run the sweep to continue.")
        interrupted = True
    except Exception as exc:  # a failing trial must not stop the sweep
        if _was_interrupted(folder, since):
            state.update(status="stopped", error="interrupted; re-run the sweep to continue.")
            interrupted = True
        else:
            state.update(status="failed", error=describe(exc))
            (folder / ERROR_LOG).write_text(traceback.format_exc())
    if task.get("pool_worker"):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    attempt.update(ended=_now(), seconds=time.perf_counter() - t0, status=state["status"])
    state["wall_seconds"] = float(sum(a.get("seconds", 0.0) for a in state["attempts"]))
    write_state(folder, state)
    if interrupted and task.get("reraise_interrupt"):
        raise KeyboardInterrupt
    return {**state, "metrics": read_metrics(folder)}


def _was_interrupted(folder: Path, since: float) -> bool:
    """Whether the trainer stopped on Ctrl-C in this attempt (it checkpoints with status "interrupted")."""
    found = ckpt.find_checkpoint(folder)
    if found is None:
        return False
    try:
        path = found / "state.json"
        return path.stat().st_mtime >= since - 1 and json.loads(path.read_text()).get("status") == "interrupted"
    except (OSError, json.JSONDecodeError):
        return False


def record_failure(task: Mapping[str, Any], error: str) -> dict[str, Any]:
    """Mark a trial failed without running it (bad config, or its worker died); return its state."""
    folder = Path(task["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    state = read_state(folder) or new_state(task)
    state.update(config=task["config"], status="failed", error=error)
    write_state(folder, state)
    return {**state, "metrics": read_metrics(folder)}

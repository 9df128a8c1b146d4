"""Where trials run, behind one interface: this process, a local process pool, or Ray.

A backend gets a list of tasks (plain dicts: id, params, seed, config, folder) and yields
`(task, outcome)` as each trial ends, in completion order. The outcome is what
`demospace.sweep.trial.execute_trial` returns; a worker that dies becomes a failed outcome.

Local pool workers stop with their sweep: each watches its parent process, and when the
sweep is killed (even by SIGKILL) it sends itself SIGTERM (the trainer checkpoints at the
next step boundary and the trial is recorded as stopped) and exits after at most `GRACE` s.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from demospace.errors import ConfigError, DemospaceError
from demospace.sweep.trial import describe, execute_trial, record_failure

Task = dict[str, Any]
Outcome = dict[str, Any]

_DIED = ("its worker process died ({}) while running it (killed, or out of memory?); "
         "re-run the sweep with --retry-failed to try it again.")


#: seconds a stopped worker (Ctrl-C, or its sweep was killed) gets to checkpoint its trial
GRACE = 30.0
#: how often (seconds) a pool worker checks that its sweep process is still alive
PARENT_POLL = 0.5
#: set while a pool worker runs a trial
_BUSY = threading.Event()


class Backend:
    """Runs trials; `slots` is how many run at once."""

    name = "base"
    slots = 1

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Task, Outcome]]:  # pragma: no cover
        """Run every task, yielding `(task, outcome)` as each one ends."""
        raise NotImplementedError

    def close(self) -> None:
        """Release workers / the cluster connection."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def visible_gpus() -> list[str]:
    """The CUDA devices this process may use, as CUDA_VISIBLE_DEVICES entries (indices or UUIDs):
    that variable's list when it is set, else every device torch counts (none without CUDA)."""
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    if listed is not None:
        return [d.strip() for d in listed.split(",") if d.strip() and d.strip() != "-1"]
    import torch

    return [str(i) for i in range(torch.cuda.device_count())] if torch.cuda.is_available() else []


def workers_per_gpu(gpus: float) -> int:
    """Trials that share one GPU when each asks for `gpus` of it (0.25 -> 4; 1 or more -> 1)."""
    return max(1, int(1.0 / gpus + 1e-9)) if 0 < gpus < 1 else 1


class LocalBackend(Backend):
    """`workers` processes on this machine (spawned, so each trial has a clean torch);
    `workers=0` runs trials one after another in this process (handy for debugging).

    With `gpus` > 0 (a trial's share of a GPU) each worker sees one GPU through
    CUDA_VISIBLE_DEVICES (worker i the i-th visible GPU, round robin), and `workers` defaults to
    `workers_per_gpu(gpus)` per visible GPU; asking for GPUs where none is visible is an error.

    At most `workers` trials are handed out at a time, so on Ctrl-C no queued trial starts:
    the running ones checkpoint (the trainer stops on SIGINT) and the sweep ends."""

    name = "local"
    #: seconds to wait for interrupted workers to checkpoint before stopping them
    GRACE = GRACE

    def __init__(self, workers: int | None = None, gpus: float = 0.0, gpu_ids: Sequence[str] | None = None) -> None:
        if workers is not None and workers < 0:
            raise ConfigError(f"workers: must be >= 0 (0 = in this process), got {workers}.")
        self.gpu_ids = (list(visible_gpus()) if gpu_ids is None else list(gpu_ids)) if gpus > 0 else []
        if gpus > 0 and not self.gpu_ids:
            raise ConfigError(f"resources.gpus: {gpus} per trial asked for, but no CUDA GPU is visible here "
                              "(CUDA_VISIBLE_DEVICES / torch.cuda); set resources.gpus: 0 to train on the CPU.")
        if workers is None:
            workers = len(self.gpu_ids) * workers_per_gpu(gpus) if self.gpu_ids else (os.cpu_count() or 1)
        self.workers = workers
        self.slots = max(1, self.workers)

    def _pool(self, n: int) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("spawn")
        counter = ctx.Value("i", 0)  # each new worker takes the next index: its GPU, round robin
        return ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_init_worker,
                                   initargs=(os.getpid(), self.gpu_ids, counter))

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Task, Outcome]]:
        if not tasks:
            return
        if self.workers == 0:
            for task in tasks:
                yield task, execute_trial({**task, "reraise_interrupt": True})
            return
        n = min(self.workers, len(tasks))
        queue = list(tasks)[::-1]
        running: dict[Future, Task] = {}
        pool = self._pool(n)
        try:
            while queue or running:
                while queue and len(running) < n:
                    try:
                        running[pool.submit(_pool_trial, {**queue[-1], "pool_worker": True})] = queue[-1]
                        queue.pop()
                    except BrokenProcessPool:  # a worker died: the pool cannot take work, make a new one
                        pool.shutdown(wait=False)
                        pool = self._pool(n)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = running.pop(fut)
                    try:
                        outcome = fut.result()
                    except Exception as exc:  # BrokenProcessPool: a worker was killed (and the pool with it)
                        outcome = record_failure(task, _DIED.format(describe(exc)))
                    yield task, outcome
        except BaseException:  # Ctrl-C, or the consumer stopped
            self._stop(pool, running)
            raise
        pool.shutdown(wait=True)

    def _stop(self, pool: ProcessPoolExecutor, running: dict[Future, Task]) -> None:
        """Let running trials checkpoint (SIGINT), then stop what is left of the pool."""
        procs = list((getattr(pool, "_processes", None) or {}).values())  # private, used best-effort
        try:
            _, late = wait(running, timeout=2.0)  # a terminal's Ctrl-C reached the workers too
            if late:
                for proc in procs:
                    if proc.is_alive():
                        os.kill(proc.pid, signal.SIGINT)
                wait(late, timeout=self.GRACE)
        finally:
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()  # a second signal: the trainer stops at once, keeping its last checkpoint
            for proc in procs:
                proc.join(timeout=5.0)
                if proc.is_alive():
                    proc.kill()
            pool.shutdown(wait=False, cancel_futures=True)


def _init_worker(parent: int, gpu_ids: Sequence[str] = (), counter: Any = None) -> None:
    """Pool-worker initialiser: Ctrl-C is ignored while idle (execute_trial enables it per
    trial), a thread stops the worker when its sweep process `parent` goes away, and with
    `gpu_ids` the worker sees only its own GPU (before anything in it touches CUDA)."""
    if gpu_ids and counter is not None:
        with counter.get_lock():
            index = counter.value
            counter.value += 1
        os.environ["CUDA_VISIBLE_DEVICES"] = gpu_ids[index % len(gpu_ids)]
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), name="demospace-parent-watch", daemon=True).start()


def _watch_parent(parent: int, poll: float = PARENT_POLL, grace: float = GRACE) -> None:
    """Wait until the process `parent` is gone (this worker is re-parented), then stop: SIGTERM
    lets a running trial checkpoint at its next step and record itself stopped; exit after
    the trial ends or `grace` seconds, whichever is first."""
    while os.getppid() == parent:
        time.sleep(poll)
    os.kill(os.getpid(), signal.SIGTERM)  # idle (default handler): ends the worker here
    deadline = time.monotonic() + grace
    while _BUSY.is_set() and time.monotonic() < deadline:
        time.sleep(poll)
    os._exit(1)


def _pool_trial(task: Task) -> Outcome:
    """`execute_trial` in a pool worker, marked busy for `_watch_parent`."""
    _BUSY.set()
    try:
        return execute_trial(task)
    finally:
        _BUSY.clear()


class RayBackend(Backend):
    """Trials as Ray tasks with `cpus`/`gpus` each, on the cluster at `address`
    (`auto`, `ray://host:port`), on an already initialised Ray, or on a local Ray started
    for the sweep (`address=None`, `workers` CPUs). On a multi-machine cluster the sweep
    folder must be on storage every node sees, and demospace installed on every node."""

    name = "ray"

    def __init__(self, address: str | None = None, cpus: float = 1.0, gpus: float = 0.0,
                 workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise DemospaceError("--backend ray needs Ray: pip install 'demospace[ray]' "
                                 "(or use the default --backend local).") from None
        self.ray, self.cpus, self.gpus, self._started = ray, cpus, gpus, False
        if not ray.is_initialized():
            try:
                if address:
                    ray.init(address=address, include_dashboard=False)
                else:
                    # a Ray we start ourselves listens on loopback only (its services are unauthenticated)
                    ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                             _node_ip_address="127.0.0.1")
            except Exception as exc:
                where = f"the Ray cluster at {address}" if address else "a local Ray instance"
                raise DemospaceError(f"could not start or reach {where} ({describe(exc)}); check "
                                     "--address (auto, ray://host:10001) and that `ray status` works.") from None
            self._started = True
        total = ray.cluster_resources().get("CPU", 1.0)
        self.slots = max(1, int(total // cpus)) if cpus > 0 else 1
        if gpus > 0:
            self.slots = min(self.slots, max(1, int(ray.cluster_resources().get("GPU", 0) // gpus)))

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Task, Outcome]]:
        ray = self.ray
        remote = ray.remote(execute_trial).options(num_cpus=self.cpus, num_gpus=self.gpus, max_retries=0)
        refs = {remote.remote(task): task for task in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except Exception as exc:  # the worker died, or the node went away
                        outcome = record_failure(task, _DIED.format(describe(exc)))
                    yield task, outcome
        finally:
            for ref in refs:
                ray.cancel(ref)

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()
            self._started = False


BACKENDS = ("local", "ray")


def make_backend(name: str, workers: int | None = None, address: str | None = None,
                 cpus: float = 1.0, gpus: float = 0.0) -> Backend:
    """The backend called `name` (local or ray)."""
    if name == "local":
        if address:
            raise ConfigError(f"--address {address}: only the ray backend connects to a cluster; "
                              "add --backend ray.")
        return LocalBackend(workers, gpus)
    if name == "ray":
        return RayBackend(address, cpus, gpus, workers)
    raise ConfigError(f"backend {name!r}: use one of {', '.join(BACKENDS)}.")

"""Parallel simulated rollouts: one simulator per worker process, jobs shipped as arrays.

`RolloutPool(task, workers)` runs `task.rollout(path, situation, seed)` for many jobs; with
one worker it runs in this process. Workers are started with the "spawn" method (they import
only numpy and MuJoCo, never torch), each builds the task's simulator once. With
backend="ray" the jobs go to a Ray cluster (`ray.init()` of the caller, or a local one).
Results come back in job order, so a seeded run is reproducible whatever the worker count.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Literal, Protocol

from demospace.tasks.errors import TaskError

Backend = Literal["process", "ray"]


class Simulated(Protocol):
    """What the pool needs of a task: a picklable object that can roll a path out."""

    def rollout(self, path: Any, situation: Any, seed: int) -> Any: ...


Job = tuple[Any, Any, int]  # (path (T, 7), situation, seed)

_TASK: Simulated | None = None


def _init(task: Simulated) -> None:
    global _TASK
    _TASK = task


def _run(job: Job) -> Any:
    assert _TASK is not None
    return _TASK.rollout(*job)


def _run_ray(task: Simulated, job: Job) -> Any:
    return task.rollout(*job)


class RolloutPool:
    """Runs rollouts of one task on `workers` processes (see the module docstring)."""

    def __init__(self, task: Simulated, workers: int = 1, backend: Backend = "process") -> None:
        if not (isinstance(workers, int) and workers >= 1):
            raise TaskError(f"workers must be a positive integer; got {workers!r}.")
        if backend not in ("process", "ray"):
            raise TaskError(f"backend must be process or ray; got {backend!r}.")
        self.task, self.workers, self.backend = task, workers, backend
        self._pool: ProcessPoolExecutor | None = None
        self._ray_fn: Any = None
        self.rollouts = 0

    def __enter__(self) -> RolloutPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def run(self, jobs: Sequence[Job], done: Callable[[int], None] | None = None) -> list[Any]:
        """Results of the jobs, in order; `done(n)` is called as each batch of n finishes."""
        jobs = list(jobs)
        self.rollouts += len(jobs)
        if self.backend == "ray":
            return self._run_on_ray(jobs, done)
        if self.workers == 1 or len(jobs) == 1:
            out = []
            for job in jobs:
                out.append(self.task.rollout(*job))
                if done:
                    done(1)
            return out
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_init, initargs=(self.task,))
        futures = [self._pool.submit(_run, job) for job in jobs]
        out = []
        for f in futures:
            out.append(f.result())
            if done:
                done(1)
        return out

    def _run_on_ray(self, jobs: list[Job], done: Callable[[int], None] | None) -> list[Any]:
        try:
            import ray
        except ImportError:
            raise TaskError("backend ray needs the Python package `ray`: pip install 'demospace[ray]'.") from None
        if not ray.is_initialized():
            ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
        if self._ray_fn is None:
            self._ray_fn = ray.remote(_run_ray)
        task_ref = ray.put(self.task)
        refs = [self._ray_fn.remote(task_ref, job) for job in jobs]
        out = ray.get(refs)
        if done:
            done(len(jobs))
        return out

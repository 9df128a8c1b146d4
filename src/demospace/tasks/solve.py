"""Choosing a motion for a task situation: a random demonstration, 1NN, or a latent search.

* random: replay a demonstration drawn at random, a fresh one for every trial (the floor any
  method must beat; `Choice.demo` is the first trial's);
* 1nn: replay the demonstration whose label features are nearest to the observed ones (3.7);
* search: decode latents of the model's latent box, starting from the 1NN demonstration's
  embedding (encoder mean), and keep the one that succeeds most often in simulated trials
  (`search.cem_search`). Only latents inside the box are ever decoded.

Every method's choice is then scored on the same `trials` fresh trials (seeds disjoint from
those the search used). Demonstrations replay with their own recorded timing; decoded motions
with the model's canonical timing (uniform in its time axis), both over the task's duration.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demospace.latent_box import read_latent_stats
from demospace.tasks.errors import TaskError
from demospace.tasks.pool import RolloutPool
from demospace.tasks.search import SearchResult, SearchSettings, cem_search

METHODS = ("random", "1nn", "search")


@dataclass
class TaskModel:
    """A model with the latent box that applies to it and the demonstrations it was trained on."""

    trained: Any  # TrainedModel
    box: Any  # LatentBox
    box_note: str
    model_id: str
    demos: np.ndarray  # (N, T, 7) physical units
    names: list[str]
    latents: np.ndarray  # (N, d) encoder means of the demonstrations
    limits: Any = None  # SafetyLimits of a validated library entry, else None

    def limit_check(self, path: Any, duration: float) -> dict[str, Any]:
        """A chosen motion (T, 7) played over `duration` s against the entry's trajectory limits (those its
        validation checked decoded latents against): {"checked": bool, "failures": [reasons]}."""
        from demospace.library.errors import SafetyError
        from demospace.library.safety import trajectory_failures

        if self.limits is None:
            return {"checked": False, "failures": [], "why": "not a validated library entry: no limits to check"}
        failures: list[str] = []
        try:
            self.limits.check_playback(duration, "the task's duration")
        except SafetyError as exc:
            failures.append(str(exc))
        roles = list(getattr(self.trained.normalizer, "roles_", []))
        failures += trajectory_failures(np.asarray(path, dtype=np.float64), self.trained.channels, roles, self.limits)
        return {"checked": True, "failures": failures, "limits": self.limits.describe()}

    def decode(self, zs: Any) -> np.ndarray:
        """Pose paths (B, T, 7), physical units, for latents inside the box (a TaskError otherwise)."""
        zs = np.atleast_2d(np.asarray(zs, dtype=np.float64))
        inside = self.box.contains(zs)
        if not np.all(inside):
            raise TaskError(f"latent {zs[~inside][0].tolist()} is outside the model's latent box "
                            f"({self.box.describe()}).")
        return np.asarray(self.trained.decode(zs), dtype=np.float64)


def load_task_model(source: str | Path, demos: str | Path | None = None, library: str | Path | None = None,
                    key: str | None = None) -> TaskModel:
    """Open a model (folder, library entry folder or entry name), its box and its demonstrations
    (`demos`: a data file in the model's channels; default: the data it was trained on)."""
    from demospace.data.channels import POSE_CHANNELS
    from demospace.data.training_demos import load_training_demos, source_problem
    from demospace.library.source import load_source

    src, tm = load_source(source, library)
    if tuple(tm.channels) != POSE_CHANNELS:
        raise TaskError(f"model {src.model_folder} has channels {tm.channels}; the yarn task needs fork poses "
                        f"{list(POSE_CHANNELS)} (a model trained on the fork data).")
    if not src.validated and read_latent_stats(src.model_folder) is None:
        raise TaskError(f"model {src.model_folder} has no latent box: it is not a validated library entry and its "
                        "metrics.json has no latent statistics. Validate it (`demospace library add ... "
                        "--validate`) or retrain it with `demospace train`.")
    if demos is None:
        found = load_training_demos(tm)
        if found is None:
            raise TaskError(f"the 1NN baseline needs the model's demonstrations: "
                            f"{source_problem(dict(tm.config.get('data') or {}))}; pass --demos FILE.")
        values, names = found
    else:
        from demospace.data import load

        data = load(str(demos), n_steps=tm.n_steps, **({"key": key} if key else {}))
        values = np.asarray(data.values, dtype=np.float64)
        names = list(data.labels) if data.labels else [f"demo {i}" for i in range(len(values))]
    latents, _ = tm.encode(values)
    return TaskModel(tm, src.box, src.box_note, src.model_id, np.asarray(values, dtype=np.float64), names,
                     np.asarray(latents, dtype=np.float64), src.limits)


def nearest(features: Any, demo_features: np.ndarray) -> int:
    """Index of the demonstration whose features are nearest (Euclidean) to `features`."""
    f = np.asarray(features, dtype=np.float64).ravel()
    if demo_features.ndim != 2 or demo_features.shape[1] != f.size or len(demo_features) == 0:
        raise TaskError(f"nearest neighbour: {f.size} observed features against demonstration features of shape "
                        f"{demo_features.shape}.")
    return int(np.argmin(np.linalg.norm(demo_features - f[None, :], axis=1)))


def trial_seeds(trials: int, base: int) -> list[int]:
    """Seeds of the scoring trials (below 1e6; the search draws its own above)."""
    if not (isinstance(trials, int) and 1 <= trials <= 1000):
        raise TaskError(f"trials must be an integer from 1 to 1000; got {trials!r}.")
    if not 0 <= int(base) < 1000:
        raise TaskError(f"the trials' seed must be from 0 to 999 (trial seeds stay below the search's and the "
                        f"labels'); got {base}.")
    return [int(base) * 1000 + k for k in range(trials)]


def success_rate(pool: RolloutPool, path: np.ndarray, situation: Any, seeds: Sequence[int],
                 done: Callable[[int], None] | None = None) -> tuple[float, list[Any]]:
    """Fraction of successful trials of one path, and the trial results."""
    results = pool.run([(path, situation, s) for s in seeds], done)
    return float(np.mean([r.success for r in results])), results


def search_motion(pool: RolloutPool, tmodel: TaskModel, situation: Any, seed_z: np.ndarray,
                  settings: SearchSettings, done: Callable[[int], None] | None = None) -> SearchResult:
    """`cem_search` over the model's box, each candidate scored by simulated trials."""

    def evaluate(zs: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        paths = tmodel.decode(zs)
        jobs = [(paths[i], situation, int(s)) for i in range(len(zs)) for s in seeds]
        res = pool.run(jobs)
        return np.array([r.score() for r in res]).reshape(len(zs), len(seeds))

    return cem_search(evaluate, tmodel.box, seed_z, settings, done)


@dataclass
class Choice:
    """One method's motion for a situation, and how often it succeeded."""

    method: str
    path: np.ndarray  # (T, 7) physical units
    demo: int | None = None  # the replayed / seeding demonstration
    z: np.ndarray | None = None
    success: float = float("nan")
    results: list[Any] | None = None
    search: SearchResult | None = None

    def to_dict(self, names: Sequence[str]) -> dict[str, Any]:
        out: dict[str, Any] = {"success_rate": self.success}
        if self.demo is not None:
            out["demonstration"] = {"index": self.demo, "name": names[self.demo]}
        if self.z is not None:
            out["z"] = [float(v) for v in self.z]
        if self.results is not None:
            out["trial_heights_mm"] = [round(1e3 * r.height, 2) for r in self.results]
        if self.search is not None:
            out["search"] = self.search.to_dict()
        return out


def solve(pool: RolloutPool, task: Any, tmodel: TaskModel, situation: Any, features: np.ndarray,
          methods: Sequence[str] = METHODS, trials: int = 20, settings: SearchSettings | None = None,
          seed: int = 0, demo_features: np.ndarray | None = None,
          done: Callable[[int], None] | None = None) -> dict[str, Choice]:
    """Each method's choice for one situation, scored on the same `trials` trials (module docstring)."""
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise TaskError(f"method must be one of {', '.join(METHODS)}; got {', '.join(bad) or 'none'}.")
    st = settings or SearchSettings(seed=seed)
    if demo_features is None:
        demo_features, _ = task.demo_features(tmodel.demos, pool.run)
    nn = nearest(features, demo_features)
    seeds = trial_seeds(trials, seed)
    out: dict[str, Choice] = {}
    for method in methods:
        if method == "random":  # a fresh random demonstration for every trial
            ks = np.random.default_rng(seed).integers(len(tmodel.demos), size=len(seeds))
            choice = Choice("random", tmodel.demos[int(ks[0])], demo=int(ks[0]))
            choice.results = pool.run([(tmodel.demos[int(k)], situation, s) for k, s in zip(ks, seeds, strict=True)],
                                      done)
            choice.success = float(np.mean([r.success for r in choice.results]))
            out[method] = choice
            continue
        elif method == "1nn":
            choice = Choice("1nn", tmodel.demos[nn], demo=nn)
        else:
            res = search_motion(pool, tmodel, situation, tmodel.latents[nn], st, done)
            choice = Choice("search", tmodel.decode(res.z)[0], demo=nn, z=res.z, search=res)
        choice.success, choice.results = success_rate(pool, choice.path, situation, seeds, done)
        out[method] = choice
    return out


def budget(methods: Sequence[str], trials: int, settings: SearchSettings) -> int:
    """Rollouts `solve` costs."""
    return len(methods) * trials + (settings.rollouts if "search" in methods else 0)

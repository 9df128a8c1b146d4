"""Derivative-free search of a latent box for the motion that succeeds most often (3.7).

Cross-entropy method: a Gaussian over the latent box, started at a seed latent (e.g. the
embedding of the 1NN demonstration) with a standard deviation of `init_std` box widths; each
iteration draws `population` candidates (redrawn until inside the box, so the search never
leaves it), scores each on the same `trials` simulated trials (common random numbers: all
candidates of an iteration meet the same yarn shapes), and refits the Gaussian to the best
`elite` fraction, never narrower than `min_std` box widths. The score of a trial is its
success (1) or a smooth surrogate in [0, 1) (e.g. the yarn's final height), so failures are
ranked too. The seed latent is scored as a candidate of the first iteration. At the end the
best few candidates and the final mean are scored again on `final_trials` fresh trials and
the best of those is returned, so the choice is not the luck of one small batch.

The search knows nothing of models or simulators: `evaluate(zs, seeds)` returns a score per
latent and per trial.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from demospace.latent_box import LatentBox
from demospace.tasks.errors import TaskError

#: evaluate(zs (P, d), seeds (K,)) -> scores (P, K) in [0, 1], 1 meaning success
Evaluate = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SearchSettings:
    """Budget and shape of the cross-entropy search (see the module docstring)."""

    iterations: int = 4
    population: int = 8
    trials: int = 4
    elite: float = 0.25
    init_std: float = 0.15
    min_std: float = 0.03
    finalists: int = 3
    final_trials: int = 8
    seed: int = 0

    def check(self) -> SearchSettings:
        for name in ("iterations", "population", "trials", "finalists", "final_trials"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise TaskError(f"search {name} must be a positive integer; got {v!r}.")
        if not (0 < self.elite <= 1):
            raise TaskError(f"search elite fraction must be in (0, 1]; got {self.elite}.")
        if not (self.init_std > 0 and self.min_std > 0):
            raise TaskError("search init_std and min_std must be positive fractions of the box widths.")
        return self

    @property
    def rollouts(self) -> int:
        """Simulated trials the search costs."""
        finalists = min(self.finalists, self.iterations * self.population) + 1
        return self.iterations * self.population * self.trials + finalists * self.final_trials


@dataclass
class SearchResult:
    """The chosen latent, its final score and success rate, and the history of the search."""

    z: np.ndarray
    score: float
    success: float
    seed_z: np.ndarray
    seed_success: float  # the seed latent's success rate in the first iteration
    history: list[dict[str, Any]] = field(default_factory=list)
    rollouts: int = 0
    settings: SearchSettings = field(default_factory=SearchSettings)

    def to_dict(self) -> dict[str, Any]:
        return {"z": self.z.tolist(), "score": self.score, "success_rate": self.success,
                "seed_z": self.seed_z.tolist(), "seed_success_rate": self.seed_success,
                "rollouts": self.rollouts, "settings": asdict(self.settings), "history": self.history}


def _draw(rng: np.random.Generator, mean: np.ndarray, std: np.ndarray, box: LatentBox, n: int) -> np.ndarray:
    """n draws of N(mean, std^2) inside the box (redrawn; after 50 rounds the rest are clipped)."""
    out = np.empty((0, len(mean)))
    for _ in range(50):
        z = rng.normal(mean, std, size=(n, len(mean)))
        out = np.concatenate([out, z[np.all((z >= box.lo) & (z <= box.hi), axis=1)]])
        if len(out) >= n:
            return out[:n]
    z = np.clip(rng.normal(mean, std, size=(n - len(out), len(mean))), box.lo, box.hi)
    return np.concatenate([out, z])


def cem_search(evaluate: Evaluate, box: LatentBox, seed_z: Any, settings: SearchSettings | None = None,
               progress: Callable[[int], None] | None = None) -> SearchResult:
    """The latent of `box` that scores best under `evaluate`, searched from `seed_z` (module docstring)."""
    st = (settings or SearchSettings()).check()
    z0 = np.clip(np.asarray(seed_z, dtype=np.float64).ravel(), box.lo, box.hi)
    if z0.shape != (box.dim,):
        raise TaskError(f"seed latent has {z0.size} values; the box has {box.dim} dimensions.")
    rng = np.random.default_rng(st.seed)
    widths = np.maximum(box.widths, 1e-9)
    mean, std = z0.copy(), st.init_std * widths
    n_elite = max(1, int(round(st.elite * st.population)))
    history: list[dict[str, Any]] = []
    pool_z: list[np.ndarray] = []
    pool_s: list[float] = []
    seed_success = float("nan")
    rollouts = 0
    for it in range(st.iterations):
        zs = _draw(rng, mean, std, box, st.population)
        if it == 0:
            zs[0] = z0
        seeds = rng.integers(1_000_000, 2**31 - 1, size=st.trials)
        scores = np.asarray(evaluate(zs, seeds), dtype=np.float64).reshape(len(zs), st.trials)
        rollouts += scores.size
        if progress:
            progress(scores.size)
        mean_s = scores.mean(1)
        if it == 0:
            seed_success = float((scores[0] >= 1.0).mean())
        order = np.argsort(-mean_s, kind="stable")
        elite = zs[order[:n_elite]]
        mean = elite.mean(0)
        spread = elite.std(0) if n_elite > 1 else 0.7 * std
        std = np.maximum(spread, st.min_std * widths)
        pool_z.extend(zs)
        pool_s.extend(mean_s)
        history.append({"iteration": it, "best_score": float(mean_s.max()), "mean_score": float(mean_s.mean()),
                        "best_success_rate": float((scores[order[0]] >= 1.0).mean()),
                        "mean": mean.tolist(), "std_box_widths": (std / widths).tolist()})
    best = np.argsort(-np.asarray(pool_s), kind="stable")[:st.finalists]
    finalists = np.stack([pool_z[i] for i in best] + [np.clip(mean, box.lo, box.hi)])
    seeds = rng.integers(1_000_000, 2**31 - 1, size=st.final_trials)
    final = np.asarray(evaluate(finalists, seeds), dtype=np.float64).reshape(len(finalists), st.final_trials)
    rollouts += final.size
    if progress:
        progress(final.size)
    k = int(np.argmax(final.mean(1)))
    return SearchResult(finalists[k].copy(), float(final[k].mean()), float((final[k] >= 1.0).mean()), z0,
                        seed_success, history, rollouts, st)

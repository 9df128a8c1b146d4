"""Safety validation of a latent box (dissertation section 5.4).

Sample at least `n_samples` latents in the candidate box (a grid plus uniform
random points, and the centre), decode them, check every limit; where some fail,
shrink the box so that no failing sample is inside it, then sample the smaller
box afresh, and repeat until one whole round of samples inside the box passes.

Shrinking keeps the centre: first the largest scaled copy of the box around its
centre that holds no failing sample, then each face is pushed back out as far
as it goes without taking a failing sample in (round robin until no face moves),
so a limit that only fails on one side of one latent costs only that side.

Fails closed: a decoded trajectory holding NaN or inf fails (`evaluate_limits`); when
the centre of the box fails (e.g. every sample, for a model decoding NaN) no validated
box is produced and the `SafetyError` reports the failure fractions. What is validated
is the path, at the limits' nominal timing; the executed timing is the planner's
(`SafetyLimits.timing`, written into the report).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.latent_box import LatentBox
from demospace.library.errors import SafetyError
from demospace.library.safety import SafetyLimits, evaluate_limits

if TYPE_CHECKING:
    from demospace.trained import TrainedModel

Decoder = Callable[[np.ndarray], np.ndarray]


@dataclass
class ValidationResult:
    """What `validate_decoder` found; `to_dict` is the JSON report."""

    candidate: LatentBox
    validated: LatentBox
    limits: SafetyLimits
    n_samples: int
    seed: int
    #: fraction of the candidate box's samples failing each limit (and "any")
    failure_fraction: dict[str, float]
    #: per round: box, samples, failures per limit
    rounds: list[dict[str, Any]]
    #: round-1 samples and their failure ratios, for the picture
    samples: np.ndarray = field(repr=False)
    ratios: dict[str, np.ndarray] = field(repr=False)
    seconds: float = 0.0

    @property
    def shrunk(self) -> bool:
        return self.validated != self.candidate

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "demospace-validation", "version": 1,
                "candidate_box": self.candidate.to_dict(), "validated_box": self.validated.to_dict(),
                "volume_fraction": self.validated.volume_fraction(self.candidate),
                "shrunk": self.shrunk, "limits": self.limits.to_dict(),
                "active_limits": self.limits.active, "timing": self.limits.timing(),
                "n_samples_per_round": self.n_samples,
                "seed": self.seed, "failure_fraction": self.failure_fraction, "rounds": self.rounds,
                "passed_final_round": self.rounds[-1]["failures"]["any"] == 0,
                "seconds": round(self.seconds, 3)}


def sample_box(box: LatentBox, n: int, rng: np.random.Generator) -> np.ndarray:
    """(>= n, d) latents: the centre, a full grid of k^d points (k >= 2, about half of n)
    when 2^d <= n/2, else per-axis sweeps through the centre, and uniform random points."""
    d = box.dim
    parts = [box.centre[None]]
    if 2 ** d <= n // 2:
        k = max(2, int(math.floor((n / 2) ** (1 / d) + 1e-9)))
        axes = [np.linspace(lo, hi, k) for lo, hi in zip(box.lower, box.upper, strict=True)]
        parts.append(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d))
    else:
        k = max(3, (n // 2) // d)
        for j in range(d):
            pts = np.repeat(box.centre[None], k, axis=0)
            pts[:, j] = np.linspace(box.lower[j], box.upper[j], k)
            parts.append(pts)
    have = sum(len(p) for p in parts)
    parts.append(rng.uniform(box.lo, box.hi, size=(max(n - have, 0), d)))
    return np.concatenate(parts)


def shrink_box(box: LatentBox, failing: np.ndarray, centre: np.ndarray | None = None,
               margin: float = 0.01) -> LatentBox:
    """A box inside `box`, around `centre`, holding none of the `failing` latents (N, d);
    each moved face stops `margin` x the dimension's width short of the failing sample
    that stopped it (so the boundary is not approached from the failing side forever).

    Raises `SafetyError` when the centre itself fails (no box around it is safe)."""
    c = box.centre if centre is None else np.asarray(centre, dtype=float)
    lo, hi = box.lo.copy(), box.hi.copy()
    f = np.asarray(failing, dtype=float).reshape(-1, box.dim)
    f = f[((f >= lo) & (f <= hi)).all(axis=1)]
    if len(f) == 0:
        return box
    # 1. largest scaled copy around the centre (Chebyshev distance relative to each side)
    side = np.where(f >= c, hi - c, c - lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(side > 0, np.abs(f - c) / np.where(side > 0, side, 1), np.inf)
    r = rel.max(axis=1)
    s = float(r.min()) * (1 - margin)
    if s <= 1e-9:
        raise SafetyError("the centre of the latent box fails the safety limits, so no box around it "
                          "is safe: check the limits, or validate a box around another centre.")
    lo, hi = c - s * (c - lo), c + s * (hi - c)
    # 2. push each face back out as far as no failing sample enters (round robin)
    outer_lo, outer_hi = box.lo, box.hi
    for _ in range(4 * box.dim):
        moved = False
        for j in range(box.dim):
            others = np.ones(len(f), dtype=bool)
            for k in range(box.dim):
                if k != j:
                    others &= (f[:, k] >= lo[k]) & (f[:, k] <= hi[k])
            col = f[others, j]
            gap = margin * (outer_hi[j] - outer_lo[j])
            up = col[col > c[j]]
            new_hi = outer_hi[j] if len(up) == 0 else min(outer_hi[j], max(c[j], up.min() - gap))
            down = col[col < c[j]]
            new_lo = outer_lo[j] if len(down) == 0 else max(outer_lo[j], min(c[j], down.max() + gap))
            if new_hi > hi[j] + 1e-12 or new_lo < lo[j] - 1e-12:
                moved = True
            hi[j], lo[j] = max(hi[j], new_hi), min(lo[j], new_lo)
        if not moved:
            break
    return LatentBox(tuple(lo), tuple(hi))


def _check(decode: Decoder, z: np.ndarray, channels: Sequence[str], roles: Sequence[str],
           limits: SafetyLimits, batch: int) -> dict[str, np.ndarray]:
    parts: list[dict[str, np.ndarray]] = []
    for i in range(0, len(z), batch):
        parts.append(evaluate_limits(decode(z[i:i + batch]), channels, roles, limits))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}


def failure_fractions(ratios: dict[str, np.ndarray]) -> dict[str, float]:
    """Fraction of the samples failing each check (ratio > 1), and "any"."""
    fails = {k: np.asarray(v) > 1 for k, v in ratios.items()}
    n = max(len(next(iter(fails.values()))), 1) if fails else 1
    out = {k: float(v.sum() / n) for k, v in fails.items()}
    out["any"] = float(np.logical_or.reduce(list(fails.values())).sum() / n) if fails else 0.0
    return out


def _describe_failures(frac: dict[str, float]) -> str:
    return ", ".join(f"{k} {100 * v:.2f} %" for k, v in frac.items())


def validate_decoder(decode: Decoder, channels: Sequence[str], roles: Sequence[str], limits: SafetyLimits,
                     box: LatentBox, n_samples: int = 10_000, seed: int = 0, max_rounds: int = 12,
                     batch: int = 1000, margin: float = 0.01) -> ValidationResult:
    """Validate `box` for `decode` (latents (N, d) -> physical trajectories (N, T, D)).

    Returns the validated box (the candidate when everything passes) and the
    failure statistics; raises `SafetyError` when no safe box can be found."""
    if n_samples < 1:
        raise SafetyError(f"n_samples={n_samples}: need at least one sample (10,000 recommended).")
    limits.check_channels(channels, roles)
    if not limits.active:
        raise SafetyError("no safety limits given: set at least one of workspace, max_speed, max_accel "
                          "or an orientation cone.")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    current, rounds = box, []
    first_z: np.ndarray | None = None
    first_ratios: dict[str, np.ndarray] = {}
    for round_no in range(1, max_rounds + 1):
        z = sample_box(current, n_samples, rng)
        ratios = _check(decode, z, channels, roles, limits, batch)
        fails = {k: v > 1 for k, v in ratios.items()}
        any_fail = np.logical_or.reduce(list(fails.values()))
        rounds.append({"round": round_no, "box": current.to_dict(), "samples": len(z),
                       "failures": {**{k: int(v.sum()) for k, v in fails.items()}, "any": int(any_fail.sum())}})
        if first_z is None:
            first_z, first_ratios = z, ratios
        if not any_fail.any():
            break
        try:
            current = shrink_box(current, z[any_fail], centre=box.centre,
                                 margin=min(0.25, margin * 2 ** (round_no - 1)))
        except SafetyError as exc:
            raise SafetyError(f"validation failed, no validated box: in round {round_no}, "
                              f"{_describe_failures(failure_fractions(ratios))} of {len(z)} samples fail "
                              f"(any = at least one check); {exc}") from None
    else:
        raise SafetyError(f"no safe latent box found in {max_rounds} rounds of {n_samples} samples (last box "
                          f"{current.describe()}); the limits may be too tight for this model.")
    assert first_z is not None
    frac = failure_fractions(first_ratios)
    return ValidationResult(candidate=box, validated=current, limits=limits, n_samples=n_samples, seed=seed,
                            failure_fraction=frac, rounds=rounds, samples=first_z, ratios=first_ratios,
                            seconds=time.perf_counter() - t0)


def validate_model(trained: TrainedModel, limits: SafetyLimits, box: LatentBox, n_samples: int = 10_000,
                   seed: int = 0, max_rounds: int = 12, batch: int = 1000) -> ValidationResult:
    """`validate_decoder` for a `TrainedModel` (decoding in physical units on its grid)."""
    if box.dim != trained.latent_dim:
        raise SafetyError(f"latent box has {box.dim} dimensions, the model {trained.latent_dim}.")
    roles = list(getattr(trained.normalizer, "roles_", []))
    return validate_decoder(trained.decode, trained.channels, roles, limits, box, n_samples, seed,
                            max_rounds, batch)

"""Per-module learning-rate multipliers (`train.lr_scale`) as Adam's parameter groups.

The fork TimewarpVAE's latent-to-matrix network T(z) learns slowest under one shared rate: with
`decoder.T` at 10x the rate, the 4,000-step fast schedule ended 0.0006-0.004 lower in validation
A-RMSE than at one rate, on three seeds (docs/BENCHMARKS.md, "Time to accuracy").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

#: the keys a parameter group carries besides Adam's own (checked against a checkpoint's on resume)
GROUP_KEYS = ("lr_scale", "modules")


def lr_scaled_groups(model: torch.nn.Module, params: Sequence[torch.nn.Parameter],
                     scales: Mapping[str, float]) -> list[dict[str, Any]]:
    """`params` (in the model's order) split into one group per multiplier, each with its `lr_scale`
    and the `modules` (keys of `scales`) it came from.

    A key of `scales` is a dotted module path of `model` (`decoder.T`) or a parameter's name; its
    parameters and those of its submodules get that multiplier (the longest path that matches wins),
    every other parameter 1. A key that matches none of `params` raises ValueError naming the
    model's modules. With no keys, one group: the optimiser of a run without `lr_scale`."""
    wanted = {id(p) for p in params}
    names = [(name, p) for name, p in model.named_parameters() if id(p) in wanted]
    matched: set[str] = set()
    groups: dict[tuple[float, tuple[str, ...]], list[torch.nn.Parameter]] = {}
    for name, p in names:
        keys = [k for k in scales if _under(name, k)]
        matched.update(keys)
        key = max(keys, key=len) if keys else None
        scale = float(scales[key]) if key is not None else 1.0
        groups.setdefault((scale, (key,) if key is not None else ()), []).append(p)
    unmatched = [k for k in scales if k not in matched]
    if unmatched:
        other = [k for k in unmatched if any(_under(n, k) for n, _ in model.named_parameters())]
        why = (f"; {', '.join(map(repr, other))} is trained by the family's own second optimiser, whose rate "
               "is its own" if other else "")
        raise ValueError(f"{', '.join(map(repr, unmatched))} names no module of this model that train.lr "
                         f"trains{why}. Its modules: {', '.join(module_paths(n for n, _ in names))}.")
    return [{"params": ps, "lr_scale": scale, "modules": list(keys)} for (scale, keys), ps in groups.items()]


def _under(name: str, path: str) -> bool:
    """Whether parameter `name` is `path` itself or lies in the module at `path`."""
    return name == path or name.startswith(path + ".")


def module_paths(names: Iterable[str], depth: int = 2) -> list[str]:
    """The dotted module paths, `depth` levels deep at most, of the parameter names `names`."""
    paths = {".".join(name.split(".")[:k]) for name in names for k in range(1, min(depth, name.count(".")) + 1)}
    return sorted(paths)


def check_groups(current: Sequence[Mapping[str, Any]], saved: Sequence[Mapping[str, Any]]) -> str | None:
    """Why a checkpoint's parameter groups (`saved`, from its state dict) were made with another
    `train.lr_scale` than the optimiser's groups `current`, or None when they were made with the same
    (a model that differs otherwise is left to the optimiser's own check). A group saved without the
    keys (before `lr_scale` existed) is the single unscaled group."""
    def described(groups: Sequence[Mapping[str, Any]]) -> list[tuple[float, tuple[str, ...]]]:
        return [(float(g.get("lr_scale", 1.0)), tuple(g.get("modules", ()))) for g in groups]

    have, had = described(current), described(saved)
    if have == had:
        return None

    def scales(groups: list[tuple[float, tuple[str, ...]]]) -> dict[str, float]:
        return {m: s for s, mods in groups for m in mods}

    return (f"the checkpoint was trained with train.lr_scale {scales(had) or '{}'}, this run asks for "
            f"{scales(have) or '{}'}; Adam's moments are stored per parameter group. Resume with the "
            "checkpoint's train.lr_scale, or train from scratch with --new-run.")

"""Named training recipes (`train.recipe`): presets of the optimisation schedule.

"dissertation" (the default) is A.10.1's: Adam at a constant train.lr for the configured budget;
reproductions use it. "fast" is a schedule for a laptop CPU, found on the fork TimewarpVAE's
validation split (docs/BENCHMARKS.md, "Time to accuracy"): a higher peak rate with warm-up and a
cosine decay, a shorter budget, early stopping on the validation score, and a moving average of the
weights (`train.ema_decay`) as the model that is validated and saved; for TimewarpVAE also a higher
rate for the decoder's T(z) network (`train.lr_scale`, `FAMILY_KEYS`). The model is unchanged.

A recipe other than "dissertation" *replaces* the keys it lists in the config file or mapping
(so ``--set train.recipe=fast`` works on a config written for the dissertation's schedule, whose
lr 1e-4 it replaces). Command-line flags and ``--set`` overrides come after the recipe and win:
``--set train.recipe=fast --steps 8000`` is the fast schedule over 8,000 steps.
``demospace train --print-config`` shows the result.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

RECIPES: dict[str, dict[str, Any]] = {
    "dissertation": {},
    "fast": {"lr": 1e-3, "lr_schedule": "onecycle", "warmup_steps": 300, "min_lr_ratio": 0.01,
             "steps": 5000, "eval_every": 250, "early_stopping": 6, "ema_decay": 0.99},
}
#: (recipe, model family) -> the keys the recipe adds for that family: TimewarpVAE's T(z) network at
#: FAST_T_SCALE times the rate (`train.lr_scale`, measured on the fork data only; 10x diverged on one
#: seed of seven, 15x and 20x on three of three, docs/BENCHMARKS.md "Time to accuracy")
FAST_T_SCALE = 5.0
FAMILY_KEYS: dict[tuple[str, str], dict[str, Any]] = {
    ("fast", "timewarp_vae"): {"lr_scale": {"decoder.T": FAST_T_SCALE}},
}


def recipe_keys(name: object, family: object = None) -> dict[str, Any]:
    """The train keys recipe `name` sets for a model of `family` (empty for "dissertation" and for a
    name that is no recipe, which `TrainConfig` refuses by name)."""
    if not (isinstance(name, str) and name in RECIPES):
        return {}
    return {**RECIPES[name], **(FAMILY_KEYS.get((name, family), {}) if isinstance(family, str) else {})}


def train_keys_set(key: str, value: object) -> set[str]:
    """The train keys an assignment of `value` to dotted `key` sets: `train.lr` sets lr, a whole
    `train` mapping the keys it lists, any other key none."""
    section, _, name = key.partition(".")
    if section != "train":
        return set()
    if name:
        return {name.split(".")[0]}
    return {str(k) for k in value} if isinstance(value, Mapping) else set()

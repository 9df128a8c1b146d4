"""The shipped model folders: each loads, and scores the fork data as its metrics.json says."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demospace.api import evaluate

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"
FOLDERS = sorted(p for p in PRETRAINED.iterdir() if (p / "config.json").exists())


def test_the_table_3_1_models_are_shipped() -> None:
    """TimewarpVAE and the three baselines of Table 3.1 (pretrained/README.md)."""
    families = {json.loads((p / "config.json").read_text())["family"] for p in FOLDERS}
    assert {"timewarp_vae", "beta_vae", "rate_invariant_vae"} <= families
    assert len(FOLDERS) >= 4


@pytest.mark.parametrize("folder", FOLDERS, ids=[p.name for p in FOLDERS])
def test_a_pretrained_folder_reproduces_its_training_scores(folder: Path, fork_path: Path) -> None:
    """Weights, normaliser and config together give back the recorded training A-RMSE and rate."""
    recorded = json.loads((folder / "metrics.json").read_text())["splits"]["train"]
    got = evaluate(folder, fork_path)["splits"]["data"]
    assert got["n"] == recorded["n"] == 240
    for key in ("armse", "rate_bits"):
        assert got[key] == pytest.approx(recorded[key], rel=1e-3, abs=1e-4), key
    assert recorded["rate_bits"] > 1.0  # a model that learnt something (not a collapsed posterior)

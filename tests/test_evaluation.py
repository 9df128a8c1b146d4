"""What `demospace evaluate` scores: unit guessing and the training split of the training file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from demospace.data import Trajectories, load
from demospace.data.training_demos import training_split
from demospace.errors import DemospaceError
from demospace.evaluation import evaluation_data, guess_units, is_training_data


class _Halving:
    """A stand-in normaliser: x -> x / 2."""

    def transform(self, values: np.ndarray) -> np.ndarray:
        return np.asarray(values) / 2


@dataclass
class _Trained:
    """What `evaluation_data` reads of a `TrainedModel`."""

    config: dict[str, Any]
    n_steps: int = 200
    normalizer: _Halving = field(default_factory=_Halving)

    def _values(self, data: Trajectories) -> np.ndarray:
        return data.values  # TrainedModel checks the channels and timesteps here


def test_guess_units() -> None:
    assert guess_units("auto", file_has_stats=False, trained_on_normalized_file=True) == "normalized"
    assert guess_units("auto", file_has_stats=True, trained_on_normalized_file=True) == "physical"
    assert guess_units("auto", file_has_stats=False, trained_on_normalized_file=False) == "physical"
    assert guess_units("normalized", file_has_stats=True, trained_on_normalized_file=False) == "normalized"
    assert guess_units("physical", file_has_stats=False, trained_on_normalized_file=True) == "physical"
    with pytest.raises(DemospaceError, match="--units 'metres': use auto, physical or normalized"):
        guess_units("metres", False, False)


def test_is_training_data(tmp_path: Path, wavy_npz: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    section = {"source": str(wavy_npz)}
    assert is_training_data(wavy_npz, None, section) and is_training_data(str(wavy_npz), "train", section)
    assert not is_training_data(wavy_npz, "test", section)
    assert is_training_data(wavy_npz, "test", {**section, "options": {"key": "test"}})
    assert not is_training_data(wavy_npz, None, {**section, "options": {"key": "test"}})
    assert not is_training_data(tmp_path / "other.npz", None, section)
    monkeypatch.chdir(wavy_npz.parent)  # a relative path to the same file is the same file
    assert is_training_data("wavy.npz", None, section)
    assert is_training_data("LASA:Angle", None, {"source": "lasa:angle"})
    assert not is_training_data("lasa:Angle", None, {"source": "lasa:Sine"})
    assert not is_training_data(wavy_npz, None, {"source": "lasa:Angle"})


def test_the_training_file_is_split_as_training_split_it(wavy_npz: Path) -> None:
    trained = _Trained({"data": {"source": str(wavy_npz), "val_fraction": 0.25, "split_seed": 3}})
    chosen = evaluation_data(trained, str(wavy_npz))  # type: ignore[arg-type]
    want_train, want_val = training_split(load(str(wavy_npz)), 0.25, 3)
    assert set(chosen.splits) == {"train", "val"} and chosen.note is None
    for name, want in (("train", want_train), ("val", want_val)):
        got = chosen.splits[name]
        assert isinstance(got, Trajectories) and want is not None
        np.testing.assert_array_equal(got.values, want.values)
    other = evaluation_data(trained, str(wavy_npz), key="test")  # type: ignore[arg-type]
    assert list(other.splits) == ["data"] and other.splits["data"].n == 8  # type: ignore[union-attr]
    nothing_held_out = _Trained({"data": {"source": str(wavy_npz), "val_fraction": 0}})
    assert list(evaluation_data(nothing_held_out, str(wavy_npz)).splits) == ["data"]  # type: ignore[arg-type]


def test_a_file_without_stats_is_taken_as_normalised_when_training_was(wavy_npz: Path) -> None:
    section = {"source": str(wavy_npz), "val_fraction": 0.25, "file_normalization": {"mean": [0, 0]}}
    trained = _Trained({"data": section})
    chosen = evaluation_data(trained, str(wavy_npz))  # type: ignore[arg-type]
    x = chosen.splits["data"]
    assert list(chosen.splits) == ["data"] and torch.is_tensor(x) and x.dtype == torch.float32
    np.testing.assert_allclose(x.numpy(), load(str(wavy_npz)).values, rtol=1e-6)  # not transformed: no stats
    assert chosen.note is not None and "--units physical" in chosen.note
    physical = evaluation_data(trained, str(wavy_npz), units="physical")  # type: ignore[arg-type]
    assert set(physical.splits) == {"train", "val"} and physical.note is None
    told = evaluation_data(trained, str(wavy_npz), units="normalized")  # type: ignore[arg-type]
    assert torch.is_tensor(told.splits["data"]) and told.note is None  # asked for: no note


def test_a_file_with_stats_is_physical_unless_told(tmp_path: Path, wavy_npz: Path) -> None:
    stored = tmp_path / "stats.npz"
    with np.load(wavy_npz) as f:
        np.savez(stored, train=f["train"], pose_mean=np.zeros((1, 2)), pose_scaling=np.ones((1, 2)))
    trained = _Trained({"data": {"source": str(wavy_npz), "file_normalization": {"mean": [0, 0]}}})
    auto = evaluation_data(trained, str(stored))  # type: ignore[arg-type]
    assert isinstance(auto.splits["data"], Trajectories) and auto.note is None
    told = evaluation_data(trained, str(stored), units="normalized")  # type: ignore[arg-type]
    x = told.splits["data"]
    assert torch.is_tensor(x)  # the model's normaliser maps the file's physical values
    np.testing.assert_allclose(x.numpy(), load(str(stored)).values / 2, rtol=1e-6)

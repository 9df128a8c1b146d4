"""The seams split out of the library registry: crash-safe folder swap (validation), atomic
normaliser files, model sources, and the training demonstrations reloaded by the data layer."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import wavy

from demospace import io_atomic
from demospace.data import Normalizer, load
from demospace.data.training_demos import load_training_demos, training_split
from demospace.library import Library, SafetyLimits, open_source


def _crash_on_rename_of(monkeypatch: pytest.MonkeyPatch, suffix: str) -> None:
    """Make `os.replace` raise when it renames a path ending in `suffix` (a crash there)."""
    real = os.replace

    def replace(src: os.PathLike[str] | str, dst: os.PathLike[str] | str) -> None:
        if str(src).endswith(suffix):
            raise RuntimeError("crash between the renames")
        real(src, dst)

    monkeypatch.setattr(io_atomic.os, "replace", replace)


# --- the folder swap --------------------------------------------------------------------------
def test_a_crash_between_the_renames_leaves_the_old_folder_findable(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "unit"
    with io_atomic.replace_folder(target) as tmp:
        (tmp / "marker").write_text("old")
    with monkeypatch.context() as m:
        _crash_on_rename_of(m, ".unit.tmp")
        with pytest.raises(RuntimeError, match="crash"), io_atomic.replace_folder(target) as tmp:
            (tmp / "marker").write_text("new")
    assert not target.exists()  # the crash came after the old one was moved aside
    found = io_atomic.find_intact(target, "marker")
    assert found == io_atomic.previous_folder(target) and (found / "marker").read_text() == "old"
    with io_atomic.replace_folder(target) as tmp:  # the next swap promotes the old copy first
        (tmp / "marker").write_text("newer")
    assert (target / "marker").read_text() == "newer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["unit"]


def test_a_failure_while_building_keeps_the_folder(tmp_path: Path) -> None:
    target = tmp_path / "unit"
    with io_atomic.replace_folder(target) as tmp:
        (tmp / "marker").write_text("old")
    with pytest.raises(ValueError), io_atomic.replace_folder(target) as tmp:
        (tmp / "marker").write_text("half")
        raise ValueError("failed while writing")
    assert (target / "marker").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["unit"]


# --- validation uses it -----------------------------------------------------------------------
def test_a_crash_mid_validation_keeps_the_previous_report(pca_wavy: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    lib = Library(tmp_path / "lib")
    lib.add(pca_wavy, task="draw a wave", name="wave")
    limits = SafetyLimits(workspace={"x": (-10.0, 10.0)})
    lib.validate("wave", limits, n_samples=64, seed=1)
    with monkeypatch.context() as m:
        _crash_on_rename_of(m, ".validation.tmp")
        with pytest.raises(RuntimeError, match="crash"):
            lib.validate("wave", limits, n_samples=64, seed=2)
    entry = lib.get("wave")
    assert not (entry.path / "validation").exists()
    assert entry.validated and entry.report()["seed"] == 1  # the old report, found beside it
    assert open_source("wave", lib).validated
    entry, _ = lib.validate("wave", limits, n_samples=64, seed=3)
    assert entry.report()["seed"] == 3 and entry.report_path == entry.path / "validation" / "report.json"
    assert not any(p.name.startswith(".validation") for p in entry.path.iterdir())


def test_normaliser_save_leaves_no_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    x = np.random.default_rng(0).random((4, 10, 2))
    path = tmp_path / "normalizer.json"
    Normalizer().fit(x, ["x", "y"]).save(path)
    before = path.read_bytes()

    def fail(fd: int) -> None:
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(io_atomic.os, "fsync", fail)  # the new bytes are written, then the write fails
        with pytest.raises(OSError, match="disk full"):
            Normalizer().fit(x * 2, ["x", "y"]).save(path)
        with pytest.raises(OSError, match="disk full"):
            Normalizer().fit(x, ["x", "y"]).save(tmp_path / "fresh.json")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["normalizer.json"]
    assert np.allclose(Normalizer.load(path).transform(x), Normalizer().fit(x, ["x", "y"]).transform(x))


# --- training demonstrations, read through what a trained model exposes ------------------------
def test_training_demos_need_only_config_grid_and_channels(tmp_path: Path) -> None:
    np.savez(tmp_path / "wavy.npz", train=wavy(steps=50).values)
    data = {"source": str(tmp_path / "wavy.npz"), "format": "npz", "options": {"key": "train"},
            "n_steps": 50, "val_fraction": 0.25, "split_seed": 3}
    everything = load(data["source"], n_steps=50)
    model = SimpleNamespace(config={"data": data}, n_steps=50, channels=list(everything.channels))
    loaded = load_training_demos(model)
    assert loaded is not None
    values, labels = loaded
    expected, _ = training_split(everything, 0.25, 3)
    assert values.shape == (18, 50, 2) and np.array_equal(values, expected.values)
    assert len(labels) == 18
    assert training_split(everything, 0, 3) == (everything, None)
    assert load_training_demos(SimpleNamespace(config={"data": data}, n_steps=40,
                                               channels=model.channels)) is None  # another grid
    assert load_training_demos(SimpleNamespace(config={"data": {**data, "source": str(tmp_path / "gone.npz")}},
                                               n_steps=50, channels=model.channels)) is None
    assert load_training_demos(SimpleNamespace(config={}, n_steps=50, channels=model.channels)) is None

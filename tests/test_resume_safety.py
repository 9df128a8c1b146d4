"""Nothing lost on resume: a finished run is left as it is, weights without a checkpoint and a
changed config are refused, an incomplete checkpoint is named; model-folder files get the
user's umask; progress in a log is a few lines, not a redrawn bar."""

from __future__ import annotations

import io
import json
import os
import shutil
import stat
from pathlib import Path

import pytest

from demospace.errors import CheckpointError, ConfigError
from demospace.io_atomic import atomic_write_bytes, current_umask
from demospace.progress import LineProgress
from demospace.training import checkpoint as ckpt
from demospace.training.run import train_run
from demospace.training.run_config import parse_run_config


def _run(data: Path, out: Path, model: dict | None = None, **train_kw):
    return parse_run_config({
        "data": {"source": str(data), "val_fraction": 0.25},
        "model": {"family": "beta_vae", "latent_dim": 2, "beta": 0.01, **(model or {})},
        "train": {"steps": 6, "batch_size": 8, "lr": 1e-3, "checkpoint_every": 3, "progress": False,
                  "tensorboard": False, **train_kw},
        "out": str(out)})


def _stamp(folder: Path) -> tuple[bytes, bytes, bytes]:
    return tuple((folder / n).read_bytes() for n in (ckpt.WEIGHTS, ckpt.CONFIG, ckpt.METRICS))


def test_resuming_a_finished_run_is_a_no_op_with_a_message(tmp_path, wavy_npz, capsys) -> None:
    folder = train_run(_run(wavy_npz, tmp_path / "m"))
    before = _stamp(folder)
    capsys.readouterr()
    assert train_run(_run(wavy_npz, tmp_path / "m"), resume=True) == folder
    assert "already finished (6 steps)" in capsys.readouterr().err
    assert _stamp(folder) == before
    # a larger budget continues from the checkpoint
    train_run(_run(wavy_npz, tmp_path / "m", steps=9), resume=True)
    assert json.loads((folder / ckpt.METRICS).read_text())["training"]["steps"] == 9


def test_weights_without_a_checkpoint_are_not_retrained_unless_asked(tmp_path, wavy_npz, capsys) -> None:
    folder = train_run(_run(wavy_npz, tmp_path / "m"))
    import shutil

    shutil.rmtree(folder / ckpt.CHECKPOINT)  # e.g. a library model shipped without its checkpoint
    before = _stamp(folder)
    train_run(_run(wavy_npz, tmp_path / "m"), resume=True)  # finished, same budget: nothing to do
    assert "already finished" in capsys.readouterr().err and _stamp(folder) == before
    with pytest.raises(ConfigError, match=r"no checkpoint/ to resume from.*to 30 steps.*--new-run"):
        train_run(_run(wavy_npz, tmp_path / "m", steps=30), resume=True)
    assert _stamp(folder) == before
    (folder / ckpt.METRICS).unlink()  # weights, no checkpoint, no record of a finished run
    with pytest.raises(ConfigError, match="--new-run"):
        train_run(_run(wavy_npz, tmp_path / "m"), resume=True)
    assert (folder / ckpt.WEIGHTS).read_bytes() == before[0]
    with pytest.raises(ConfigError, match="--new-run"):  # without --resume too
        train_run(_run(wavy_npz, tmp_path / "m"))
    train_run(_run(wavy_npz, tmp_path / "m", steps=4), fresh=True)  # asked for explicitly
    assert json.loads((folder / ckpt.METRICS).read_text())["training"]["steps"] == 4


def test_resume_with_a_changed_config_is_refused_naming_the_keys(tmp_path, wavy_npz) -> None:
    folder = train_run(_run(wavy_npz, tmp_path / "m", steps=30, max_minutes=1e-9))  # stopped by its budget
    assert json.loads((folder / ckpt.METRICS).read_text())["training"]["status"] == "stopped: time budget"
    config = (folder / ckpt.CONFIG).read_bytes()
    with pytest.raises(ConfigError, match=r"model\.beta, train\.lr differ") as err:
        train_run(_run(wavy_npz, tmp_path / "m", model={"beta": 0.5}, steps=30, lr=1e-2), resume=True)
    assert "only the budget" in str(err.value).lower()
    other = tmp_path / "other.npz"
    other.write_bytes(wavy_npz.read_bytes())
    with pytest.raises(ConfigError, match=r"data\.source differ"):
        train_run(_run(other, tmp_path / "m", steps=30), resume=True)
    with pytest.raises(ConfigError, match=r"model\.latent_dim differ"):
        train_run(_run(wavy_npz, tmp_path / "m", model={"latent_dim": 3}, steps=30), resume=True)
    assert (folder / ckpt.CONFIG).read_bytes() == config
    train_run(_run(wavy_npz, tmp_path / "m", steps=40, max_minutes=None), resume=True)  # a budget may grow
    assert json.loads((folder / ckpt.METRICS).read_text())["training"]["steps"] == 40


def test_a_checkpoint_folder_without_its_state_is_refused(tmp_path, wavy_npz) -> None:
    folder = train_run(_run(wavy_npz, tmp_path / "m", steps=30, max_minutes=1e-9))
    (folder / ckpt.CHECKPOINT / "state.json").unlink()
    with pytest.raises(CheckpointError, match=r"checkpoint/state\.json: missing"):
        train_run(_run(wavy_npz, tmp_path / "m", steps=30), resume=True)


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_atomic_writes_get_the_users_umask(tmp_path, mask) -> None:
    old = os.umask(mask)
    try:
        assert current_umask() == mask
        atomic_write_bytes(tmp_path / "f.json", b"{}")
        assert stat.S_IMODE((tmp_path / "f.json").stat().st_mode) == 0o666 & ~mask
    finally:
        os.umask(old)


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
def test_model_folder_files_are_not_private(tmp_path, wavy_npz) -> None:
    old = os.umask(0o022)
    try:
        folder = train_run(_run(wavy_npz, tmp_path / "m"))
    finally:
        os.umask(old)
    for p in folder.rglob("*"):
        if p.is_file():
            assert stat.S_IMODE(p.stat().st_mode) == 0o644, p


def test_progress_in_a_log_is_one_line_per_ten_percent() -> None:
    out = io.StringIO()
    bar = LineProgress(1000, desc="train beta_vae", unit="step", file=out)
    for _ in range(1000):
        bar.update(1)
        bar.set_postfix_str("loss=0.1")
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in out.getvalue()
    assert lines[0].startswith("train beta_vae: 100/1000 step (10%)") and lines[-1].startswith(
        "train beta_vae: 1000/1000 step (100%)") and lines[-1].endswith("loss=0.1")
    resumed = io.StringIO()
    bar = LineProgress(10, initial=7, file=resumed)
    bar.update(3)
    bar.close()
    assert resumed.getvalue().count("\n") == 1


def test_a_run_that_fails_before_training_leaves_no_folder(tmp_path, wavy_npz) -> None:
    """An independent review (2026-12-24): a data error left an empty output folder. A folder with a
    config.json is still never taken over without --new-run: its run may be going, before its first
    checkpoint (a second review)."""
    from demospace.errors import DataError

    with pytest.raises(DataError):
        train_run(_run(tmp_path / "missing.npz", tmp_path / "m"))
    assert not (tmp_path / "m").exists()
    with pytest.raises(ConfigError, match="model.latent_dim"):  # a model that cannot be built: no folder either
        train_run(_run(wavy_npz, tmp_path / "m", model={"latent_dim": 0}))
    assert not (tmp_path / "m").exists()
    folder = train_run(_run(wavy_npz, tmp_path / "left"))  # what a run before its first checkpoint has:
    for name in (ckpt.WEIGHTS, ckpt.METRICS):
        (folder / name).unlink()
    shutil.rmtree(folder / ckpt.CHECKPOINT)
    with pytest.raises(ConfigError, match="already holds a model"):
        train_run(_run(wavy_npz, folder))
    assert train_run(_run(wavy_npz, folder), fresh=True) == folder and (folder / ckpt.WEIGHTS).exists()

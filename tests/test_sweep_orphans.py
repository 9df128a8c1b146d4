"""A killed sweep leaves nothing running: its pool workers stop with it (checkpointing their
trial), and a re-run never trains a trial that another process still holds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from test_sweep import KILLABLE  # the same killable sweep process as the SIGKILL test

from demospace.sweep import load_sweep, run_sweep
from demospace.sweep import trial as trial_mod
from demospace.sweep.trial import execute_trial, trial_lock

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX signals and locks")


def _sweep(data: Path, out: Path, steps: int, **extra) -> dict:
    return {"base": {"data": {"source": str(data), "val_fraction": 0.25},
                     "model": {"family": "beta_vae", "latent_dim": 2},
                     "train": {"steps": steps, "batch_size": 8, "lr": 1.0e-3, "checkpoint_every": 10,
                               "tensorboard": False}},
            "grid": {"model.beta": [0.01]}, "seeds": 1, "out": str(out), **extra}


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has stopped
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.slow
def test_workers_stop_when_the_sweep_process_is_killed(tmp_path, wavy_npz) -> None:
    path = tmp_path / "orphan.yaml"
    raw = _sweep(wavy_npz, tmp_path / "orphan", steps=1_000_000, workers=1)
    path.write_text(yaml.safe_dump(raw))
    folder = tmp_path / "orphan" / "trials" / load_sweep(path).trials()[0].id
    proc = subprocess.Popen([sys.executable, "-c", KILLABLE, str(path)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    worker = None
    try:
        deadline = time.monotonic() + 90
        while not (folder / "checkpoint" / "state.json").exists():
            assert proc.poll() is None, f"the sweep ended early: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "no checkpoint within 90 s"
            time.sleep(0.05)
        worker = json.loads((folder / "trial.json").read_text())["attempts"][-1]["pid"]
        assert worker != proc.pid and _alive(worker)
        proc.kill()  # SIGKILL to the sweep alone: nothing forwards it to the worker
        proc.wait()
        deadline = time.monotonic() + 30
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the worker kept training after its sweep was killed"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # clean up whatever is left of the group
        except ProcessLookupError:
            pass
    state = json.loads((folder / "trial.json").read_text())
    assert state["status"] == "stopped" and "interrupted" in state["error"]
    assert json.loads((folder / "checkpoint" / "state.json").read_text())["status"] == "interrupted"


def test_a_trial_held_by_another_process_is_not_touched(tmp_path, wavy_npz, monkeypatch) -> None:
    raw = _sweep(wavy_npz, tmp_path / "s", steps=3, workers=0)
    folder = tmp_path / "s" / "trials" / load_sweep(raw).trials()[0].id
    folder.mkdir(parents=True)
    monkeypatch.setattr(trial_mod, "LOCK_WAIT", 0.3)
    with trial_lock(folder):  # an orphan of a killed sweep, still writing the trial
        result = run_sweep(raw, progress=False)
        task = {"id": "x", "params": {}, "seed": 0, "config": {}, "folder": str(folder), "lock_wait": 0.2}
        outcome = execute_trial(task)
    assert result.counts == {"stopped": 1}
    assert f"still being run by process {os.getpid()}" in result.rows[0]["error"]
    assert outcome["status"] == "stopped" and outcome["busy"]
    assert not (folder / "trial.json").exists() and not (folder / "config.json").exists()
    assert run_sweep(raw, progress=False).counts == {"finished": 1}  # once it has let go

"""Experiment tracking (issue 19): TensorBoard hyperparameters, the optional MLflow and W&B sinks,
off by default and offline-safe."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demospace.training.sinks import MlflowLog, Sinks, TensorBoardLog, final_metrics, flat_hparams, open_sinks

CONFIG = {"data": {"source": "lasa:Angle", "options": {}, "roles": None}, "model": {"family": "beta_vae",
          "latent_dim": 2, "beta": 0.01}, "train": {"steps": 3, "anneal": {"beta": 10}}, "out": "runs/x"}
METRICS = {"splits": {"train": {"n": 5, "armse": 0.2, "kl_nats": 3.0},
                      "val": {"n": 2, "armse": 0.3, "rate_bits": float("nan")}},
           "training": {"steps": 3, "seconds": 1.5}}


def test_flat_hparams_and_final_metrics() -> None:
    hp = flat_hparams(CONFIG)
    assert hp["model.beta"] == 0.01 and hp["train.anneal.beta"] == 10 and hp["data.roles"] == "none"
    assert hp["data.source"] == "lasa:Angle" and all(isinstance(v, bool | int | float | str) for v in hp.values())
    fm = final_metrics(METRICS)
    assert fm == {"final/train_armse": 0.2, "final/train_kl_nats": 3.0, "final/val_armse": 0.3,
                  "final/training_seconds": 1.5}  # NaN and counts are left out


def test_trackers_are_off_by_default_and_not_imported(tmp_path: Path) -> None:
    sinks = open_sinks(tmp_path, tensorboard=False, env={})
    assert [type(s) for s in sinks.sinks] == [TensorBoardLog]
    code = ("import sys; import demospace.training.sinks as s; s.open_sinks(__import__('pathlib').Path("
            f"{str(tmp_path)!r}), tensorboard=False, env={{}}); "
            "print(any(m in sys.modules for m in ('mlflow', 'wandb')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_tensorboard_logs_hyperparameters(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sinks = open_sinks(tmp_path, env={})
    sinks.write({"step": 1, "loss": 2.0, "val_armse": 0.4})
    sinks.log_summary(flat_hparams(CONFIG), final_metrics(METRICS))
    sinks.close()
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert {"loss", "val_armse", "final/val_armse"} <= set(acc.Tags()["scalars"])
    assert "hparams" in acc.PluginTagToContent("hparams") or acc.PluginTagToContent("hparams")


def test_mlflow_sink_against_a_local_file_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mlflow = pytest.importorskip("mlflow")
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow 3 keeps ./mlruns stores behind this switch
    uri = (tmp_path / "mlruns").as_uri()
    sinks = open_sinks(tmp_path / "model", tensorboard=False, env={"DEMOSPACE_MLFLOW_TRACKING_URI": uri,
                                                                   "DEMOSPACE_MLFLOW_EXPERIMENT": "issue19"})
    assert any(isinstance(s, MlflowLog) for s in sinks.sinks)
    for step in (1, 2, 3):
        sinks.write({"step": step, "loss": 1.0 / step, "time": 0.1 * step})
    sinks.log_summary(flat_hparams(CONFIG), final_metrics(METRICS))
    sinks.close()
    client = mlflow.tracking.MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("issue19")
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.run_name == "model" and run.info.status == "FINISHED"
    assert run.data.params["model.beta"] == "0.01" and run.data.metrics["final_val_armse"] == 0.3
    assert [m.value for m in client.get_metric_history(run.info.run_id, "loss")] == [1.0, 0.5, 1.0 / 3]


def test_a_configured_tracker_that_is_not_installed_says_how_to_install(monkeypatch: pytest.MonkeyPatch,
                                                                       tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb raises ImportError
    with pytest.raises(ImportError, match=r"demospace\[wandb\]"):
        open_sinks(tmp_path, tensorboard=False, env={"DEMOSPACE_WANDB_PROJECT": "p"})
    assert isinstance(Sinks([]), Sinks)


def test_training_logs_to_mlflow_when_configured(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`demospace.train` itself reaches the tracker: per-step metrics, hyperparameters, final scores."""
    mlflow = pytest.importorskip("mlflow")
    from conftest import wavy

    from demospace.api import train

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    uri = (tmp_path / "mlruns").as_uri()
    monkeypatch.setenv("DEMOSPACE_MLFLOW_TRACKING_URI", uri)
    monkeypatch.setenv("DEMOSPACE_MLFLOW_EXPERIMENT", "e2e")
    np.savez(tmp_path / "wavy.npz", train=wavy(12).values)
    train({"data": {"source": str(tmp_path / "wavy.npz"), "val_fraction": 0.25},
           "model": {"family": "beta_vae", "latent_dim": 2},
           "train": {"steps": 4, "batch_size": 4, "log_every": 1, "progress": False, "tensorboard": False},
           "out": str(tmp_path / "bv")})
    client = mlflow.tracking.MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name("e2e").experiment_id])
    assert run.data.params["model.family"] == "beta_vae" and "final_train_armse" in run.data.metrics
    assert len(client.get_metric_history(run.info.run_id, "loss")) == 4

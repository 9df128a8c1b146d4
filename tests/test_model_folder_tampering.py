"""A model folder whose files were edited or damaged is refused with one CheckpointError naming the file
and key; a resume never writes over good weights (a wrong-shaped Adam moment, non-finite weights)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import wavy
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from demospace.errors import CheckpointError, TrainingError
from demospace.trained import load_model
from demospace.training import checkpoint as ckpt
from demospace.training.model_folder import read_model
from demospace.training.run import train_run
from demospace.training.run_config import parse_run_config


def _run(data: Path, out: Path, steps: int = 4) -> Any:
    return parse_run_config({
        "data": {"source": str(data), "n_steps": 48, "val_fraction": 0.25},
        "model": {"family": "beta_vae", "latent_dim": 2, "beta": 0.01, "dec_fc": 192},
        "train": {"steps": steps, "batch_size": 8, "checkpoint_every": 2, "progress": False, "tensorboard": False},
        "out": str(out)})


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(data file, a beta-VAE folder trained 4 steps with its checkpoint and metrics.json)."""
    root = tmp_path_factory.mktemp("tamper")
    np.savez(root / "wavy.npz", train=wavy(n=16, steps=48).values)
    return root / "wavy.npz", train_run(_run(root / "wavy.npz", root / "m"))


@pytest.fixture
def folder(trained: tuple[Path, Path], tmp_path: Path) -> Path:
    """A fresh copy of the trained folder, to tamper with."""
    return Path(shutil.copytree(trained[1], tmp_path / "m"))


def _edit_json(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    obj = json.loads(path.read_text())
    edit(obj)
    path.write_text(json.dumps(obj))


def _edit_tensors(path: Path, edit: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]) -> None:
    save_file(edit(load_file(str(path))), str(path))


def test_a_wrong_shaped_adam_moment_is_refused_and_the_good_weights_are_kept(trained, folder) -> None:
    opt_file = folder / ckpt.CHECKPOINT / "optimizer.safetensors"
    _edit_tensors(opt_file, lambda t: {**t, "state.0.exp_avg": torch.zeros(7)})
    files = (folder / ckpt.WEIGHTS, folder / ckpt.CHECKPOINT / ckpt.WEIGHTS)
    before = [p.read_bytes() for p in files]
    with pytest.raises(CheckpointError, match=r"'state\.0\.exp_avg' is \(7,\) float32, its parameter is"):
        train_run(_run(trained[0], folder, steps=8), resume=True)
    assert [p.read_bytes() for p in files] == before
    # and a run that diverged is never saved over the last good files
    model, _ = read_model(folder)
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    with pytest.raises(TrainingError, match=r"training diverged: tensor .* holds .* NaN or inf.*nothing was written"):
        ckpt.save_checkpoint(folder, model, None, {"step": 6})
    assert [p.read_bytes() for p in files] == before


@pytest.mark.parametrize(("case", "phrase"), [
    ("step_missing", "'step' must be a non-negative integer, it is missing"),
    ("step_negative", "'step' must be a non-negative integer, got -1"),
    ("step_str", "'step' must be a non-negative integer, got \"abc\""),
    ("elapsed_str", "'elapsed' must be a number or null"),
    ("optimizer_str", "'optimizer' must be a JSON object"),
    ("rng_float", "'rng.torch' is not a random generator's state"),
    ("key_bad", "'state.abc.exp_avg' is not \"state.<parameter number>.<name>\""),
    ("pid_unknown", "'state.99.exp_avg' is not"),
])
def test_a_tampered_checkpoint_state_is_a_checkpoint_error(trained, folder, case, phrase) -> None:
    state, opt = folder / ckpt.CHECKPOINT / "state.json", folder / ckpt.CHECKPOINT / "optimizer.safetensors"
    edits: dict[str, Callable[[], None]] = {
        "step_missing": lambda: _edit_json(state, lambda s: s.pop("step")),
        "step_negative": lambda: _edit_json(state, lambda s: s.update(step=-1)),
        "step_str": lambda: _edit_json(state, lambda s: s.update(step="abc")),
        "elapsed_str": lambda: _edit_json(state, lambda s: s.update(elapsed="x")),
        "optimizer_str": lambda: _edit_json(state, lambda s: s.update(optimizer="x")),
        "rng_float": lambda: _edit_tensors(opt, lambda t: {**t, "rng.torch": torch.zeros(3)}),
        "key_bad": lambda: _edit_tensors(opt, lambda t: {**t, "state.abc.exp_avg": torch.zeros(1)}),
        "pid_unknown": lambda: _edit_tensors(opt, lambda t: {**t, "state.99.exp_avg": torch.zeros(1)}),
    }
    edits[case]()
    before = (folder / ckpt.WEIGHTS).read_bytes()
    with pytest.raises(CheckpointError, match=phrase.replace(".", r"\.").replace("(", r"\(")):
        train_run(_run(trained[0], folder, steps=8), resume=True)
    assert (folder / ckpt.WEIGHTS).read_bytes() == before


@pytest.mark.parametrize(("key", "value", "phrase"), [
    ("model", None, '"model" is null, not a JSON object'),
    ("model", "abc", '"model" is "abc", not a JSON object'),
    ("family", ["beta_vae"], "not a model family name"),
    ("data", "abc", '"data" is "abc", not a JSON object'),
    ("train", [1], '"train" is \\[1\\], not a JSON object'),
])
def test_config_sections_of_the_wrong_type_are_a_checkpoint_error(folder, key, value, phrase) -> None:
    _edit_json(folder / ckpt.CONFIG, lambda c: c.update({key: value}))
    with pytest.raises(CheckpointError, match=phrase):
        load_model(folder)


@pytest.mark.parametrize(("key", "value", "phrase"), [
    ("splits", {"train": {"n": "x", "armse": "y"}}, '"splits" must be'),
    ("splits", [1], '"splits" must be'),
    ("training", "abc", '"training" must be a JSON object'),
    ("training", {"seconds": "x"}, "training.seconds must be a number"),
    ("latent", {"mean": [0, 0], "std": ["a", "b"]}, "latent.mean / std / min / max must be lists of numbers"),
    ("latent", {"mean": [0.0], "std": [1.0, 1.0]}, "lists of one length"),
    ("latent", "abc", '"latent" must be'),
    (None, b"\xff\xfe", "metrics.json is not valid JSON"),
])
def test_a_malformed_metrics_json_is_a_checkpoint_error(folder, key, value, phrase) -> None:
    path = folder / ckpt.METRICS
    if key is None:
        path.write_bytes(value)
    else:
        _edit_json(path, lambda m: m.update({key: value}))
    with pytest.raises(CheckpointError, match=phrase):
        ckpt.read_metrics(folder)
    with pytest.raises(CheckpointError, match=phrase):
        load_model(folder).default_box()


def test_null_parts_of_metrics_json_count_as_absent(folder) -> None:
    from demospace.cli import app

    _edit_json(folder / ckpt.METRICS, lambda m: m.update(splits=None, latent=None))
    box, note = load_model(folder).default_box(3.0)
    assert "prior" in note and box.upper == (3.0, 3.0)
    result = CliRunner().invoke(app, ["info", str(folder)])
    assert result.exit_code == 0 and result.exception is None, result.output


@pytest.mark.parametrize(("case", "phrase"), [
    ("binary", "normalizer.json: not valid JSON"),
    ("quat_groups", "quat_groups: \\[\\[0, 1, 2, 3\\]\\] are not the quaternion channels"),
    ("quat_reference", "quat_reference: need 0 axes"),
    ("channels3", "3 channels .* but the model in config.json has 2"),
    ("scale_tiny", "scale must be finite with a finite inverse"),
    ("channels_int", "channels: must be a list of channel names"),
])
def test_a_bad_normalizer_json_is_a_checkpoint_error(folder, case, phrase) -> None:
    path = folder / ckpt.NORMALIZER
    edits: dict[str, Callable[[dict[str, Any]], None]] = {
        "quat_groups": lambda n: n.update(quat_groups=[[0, 1, 2, 3]]),
        "quat_reference": lambda n: n.update(quat_reference=[[1.0, 0.0, 0.0, 0.0]]),
        "channels3": lambda n: n.update(channels=["x", "y", "z"], mean=[0, 0, 0], scale=[1, 1, 1], roles=None),
        "scale_tiny": lambda n: n.update(scale=[1e-320, 1e-320]),
        "channels_int": lambda n: n.update(channels=[1, 2]),
    }
    if case == "binary":
        path.write_bytes(b"\xff\xfe")
    else:
        _edit_json(path, edits[case])
    with pytest.raises(CheckpointError, match=phrase):
        load_model(folder)


@pytest.mark.parametrize(("case", "phrase"), [
    ("bool", r"'encoder\.convs\.0\.weight' is \(\d+, 2, 3\) bool, the model in config.json has \(\d+, 2, 3\) float32"),
    ("float64", r"is \(.*\) float64, the model in config\.json has \(.*\) float32"),
    ("shape", r"'encoder\.mu\.bias' is \(5,\) float32, the model in config\.json has \(2,\) float32"),
    ("missing", r"'encoder\.mu\.bias' of the model in config\.json is missing"),
    ("extra", r"'extra\.thing' is not part of the model in config\.json"),
])
def test_weights_of_another_dtype_shape_or_name_are_refused_naming_the_tensor(folder, case, phrase) -> None:
    edits: dict[str, Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]] = {
        "bool": lambda t: {k: v > 0 for k, v in t.items()},
        "float64": lambda t: {k: v.double() for k, v in t.items()},
        "shape": lambda t: {**t, "encoder.mu.bias": torch.zeros(5)},
        "missing": lambda t: {k: v for k, v in t.items() if k != "encoder.mu.bias"},
        "extra": lambda t: {**t, "extra.thing": torch.zeros(3)},
    }
    _edit_tensors(folder / ckpt.WEIGHTS, edits[case])
    with pytest.raises(CheckpointError, match=phrase):
        load_model(folder)

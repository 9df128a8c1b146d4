"""train.ema_decay: the exponential moving average of the weights, in the trainer and its checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file
from test_trainer import _config, _run

from demospace.api import train
from demospace.errors import CheckpointError
from demospace.training import checkpoint as ckpt
from demospace.training.averaging import WeightAverage


class _Counting(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(3, 2)
        self.register_buffer("seen", torch.zeros((), dtype=torch.long))
        self.register_buffer("scale", torch.ones(2))


@settings(max_examples=25, deadline=None)
@given(decay=st.floats(0.5, 0.999), n=st.integers(1, 30), seed=st.integers(0, 2**31 - 1))
def test_the_average_is_the_warmed_up_ema_computed_by_hand(decay: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = _Counting()
    avg = WeightAverage(model, decay)
    expected = {k: v.detach().double().numpy().copy() for k, v in model.state_dict().items()}
    for i in range(n):
        with torch.no_grad():
            for t in [*model.parameters(), model.scale]:
                t.copy_(torch.from_numpy(rng.normal(size=tuple(t.shape))).float())
            model.seen += 1
        avg.update(model)
        d = min(decay, (1 + i) / (10 + i))
        for k, v in model.state_dict().items():
            now = v.detach().double().numpy()
            expected[k] = now if k == "seen" else d * expected[k] + (1 - d) * now
    got = avg.state_dict()
    assert int(got["seen"]) == n  # a counter is copied, not averaged
    for k in ("lin.weight", "lin.bias", "scale"):
        np.testing.assert_allclose(got[k].double().numpy(), expected[k], rtol=1e-5, atol=1e-6)
    assert avg.updates == n and not any(p.requires_grad for p in avg.module.parameters())


def test_a_decay_outside_0_1_is_refused() -> None:
    with pytest.raises(ValueError, match="decay must be in"):
        WeightAverage(torch.nn.Linear(1, 1), 1.0)


def test_an_ema_run_validates_and_saves_the_average(tmp_path, wavy_npz) -> None:
    folder = train(_config(wavy_npz, tmp_path / "m", ema_decay=0.9, eval_every=10))
    exported = load_file(folder / ckpt.WEIGHTS)
    average = load_file(folder / ckpt.CHECKPOINT / ckpt.AVERAGE)
    raw = load_file(folder / ckpt.CHECKPOINT / ckpt.WEIGHTS)
    assert all(torch.equal(exported[k], average[k]) for k in exported)
    assert not all(torch.equal(exported[k], raw[k]) for k in exported)  # the raw weights are kept for resuming
    state = json.loads((folder / ckpt.CHECKPOINT / "state.json").read_text())
    assert state["ema_updates"] == 30
    # the last logged validation score is the saved model's: metrics.json scores the same weights
    last = [json.loads(line) for line in (folder / ckpt.LOG).read_text().splitlines()][-1]
    metrics = json.loads((folder / ckpt.METRICS).read_text())
    assert last["val_armse"] == pytest.approx(metrics["splits"]["val"]["armse"], rel=1e-5)


@pytest.mark.slow
def test_sigkill_and_resume_with_an_ema_is_exact(tmp_path, wavy_npz) -> None:
    extra = {"ema_decay": 0.95, "eval_every": 5}
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert _run(_config(wavy_npz, full, **extra)) == 0
    assert _run(_config(wavy_npz, killed, **extra), kill_at=25) == -9
    assert _run(_config(wavy_npz, killed, **extra), resume=True) == 0
    for name in (ckpt.WEIGHTS, f"{ckpt.CHECKPOINT}/{ckpt.AVERAGE}", f"{ckpt.CHECKPOINT}/{ckpt.WEIGHTS}"):
        a, b = load_file(full / name), load_file(killed / name)
        assert all(torch.equal(a[k], b[k]) for k in a), name


def test_resuming_with_an_ema_from_a_checkpoint_without_one_is_refused(tmp_path, wavy_npz) -> None:
    folder = train(_config(wavy_npz, tmp_path / "m", steps=4, checkpoint_every=2))
    model = torch.nn.Linear(1, 1)
    ckpt.save_checkpoint(folder, model, None, {"step": 2})
    with pytest.raises(CheckpointError, match=r"train.ema_decay is on but the checkpoint has no weight average"):
        ckpt.load_checkpoint(ckpt.find_checkpoint(folder), model, None, average=WeightAverage(model, 0.9))


@pytest.mark.parametrize("value", [1.0, -0.1, float("nan")])
def test_an_ema_decay_outside_0_1_is_a_config_error_naming_the_key(value: float) -> None:
    from demospace.errors import ConfigError
    from demospace.training.run_config import parse_run_config

    with pytest.raises(ConfigError, match=r"train.ema_decay: must be in \[0, 1\) \(0 = off\)"):
        parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "beta_vae"},
                          "train": {"ema_decay": value}})


# --- early stopping keeps the best evaluation's weights --------------------------------------------

@pytest.mark.parametrize("ema_decay", [0.0, 0.9])
def test_with_early_stopping_the_folder_holds_the_best_evaluations_weights(tmp_path, ema_decay: float) -> None:
    from demospace.models import build_model
    from demospace.training.trainer import TrainConfig, Trainer

    torch.manual_seed(0)
    model = build_model("beta_vae", {"latent_dim": 2, "n_steps": 200, "n_channels": 2})
    x = torch.randn(16, 200, 2, generator=torch.Generator().manual_seed(1))
    scripted, seen = iter([3.0, 1.0, 2.0, 2.0]), []  # evaluations at steps 5, 10, 15, 20: the best is step 10

    def evaluate(m) -> dict[str, float]:
        seen.append({k: v.detach().clone() for k, v in m.state_dict().items()})
        return {"val": next(scripted)}

    cfg = TrainConfig(steps=20, batch_size=8, lr=1e-2, eval_every=5, early_stopping=3, ema_decay=ema_decay,
                      checkpoint_every=100, progress=False, tensorboard=False)
    summary = Trainer(model, x, cfg, tmp_path, evaluate=evaluate).fit()
    assert summary["status"] == "finished" and summary["saved_weights"] == "best validation, step 10"
    saved = load_file(tmp_path / ckpt.WEIGHTS)
    assert all(torch.equal(saved[k], seen[1][k]) for k in saved)  # the weights that scored 1.0
    assert not all(torch.equal(seen[1][k], seen[3][k]) for k in saved)  # and they differ from the last ones
    assert all(torch.equal(model.state_dict()[k], seen[1][k]) for k in saved)  # the model in memory too
    assert json.loads((tmp_path / ckpt.CHECKPOINT / "state.json").read_text())["best_step"] == 10


def test_the_report_says_which_evaluations_weights_the_folder_holds(tmp_path, wavy_npz) -> None:
    from demospace.model_report import write_reports

    folder = train(_config(wavy_npz, tmp_path / "m", eval_every=5, early_stopping=50))
    training = json.loads((folder / ckpt.METRICS).read_text())["training"]
    assert training["saved_weights"].startswith("best validation, step ")
    page = write_reports([folder], tmp_path / "report").read_text()  # one model: its page
    assert "saved weights" in page and training["saved_weights"] in page


def test_a_nan_validation_score_is_never_the_best(tmp_path) -> None:
    from demospace.models import build_model
    from demospace.training.trainer import TrainConfig, Trainer

    torch.manual_seed(0)
    model = build_model("beta_vae", {"latent_dim": 2, "n_steps": 200, "n_channels": 2})
    x = torch.randn(16, 200, 2, generator=torch.Generator().manual_seed(1))
    scripted, seen = iter([float("nan"), 2.0, float("nan"), 3.0]), []

    def evaluate(m) -> dict[str, float]:
        seen.append({k: v.detach().clone() for k, v in m.state_dict().items()})
        return {"val": next(scripted)}

    cfg = TrainConfig(steps=20, batch_size=8, lr=1e-2, eval_every=5, early_stopping=3, checkpoint_every=100,
                      progress=False, tensorboard=False)
    summary = Trainer(model, x, cfg, tmp_path, evaluate=evaluate).fit()
    assert summary["saved_weights"] == "best validation, step 10"  # the first finite score, not the NaN before it
    saved = load_file(tmp_path / ckpt.WEIGHTS)
    assert all(torch.equal(saved[k], seen[1][k]) for k in saved)
    assert json.loads((tmp_path / ckpt.CHECKPOINT / "state.json").read_text())["best_val"] == 2.0

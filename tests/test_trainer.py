"""Trainer: determinism, exact resume after SIGKILL / SIGINT / SIGTERM, NaN handling, annealing,
model folders."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from demospace.api import train
from demospace.errors import CheckpointError, TrainingError
from demospace.models import build_model
from demospace.trained import load_model
from demospace.training import checkpoint as ckpt
from demospace.training.run_config import parse_run_config
from demospace.training.trainer import TrainConfig, Trainer, batch_indices


def _config(data: Path, out: Path, **train_kw) -> dict:
    return {"data": {"source": str(data), "val_fraction": 0.25},
            "model": {"family": "beta_vae", "latent_dim": 2, "beta": 0.01},
            "train": {"steps": 30, "batch_size": 8, "lr": 1e-3, "checkpoint_every": 10,
                      "anneal": {"beta": 20}, "timing_noise": 0.1, "progress": False,
                      "tensorboard": False, **train_kw},
            "out": str(out)}


RUNNER = textwrap.dedent("""
    import json, os, signal, sys
    from demospace.training.trainer import Trainer
    cfg, kill_at, resume = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
    if kill_at > 0:
        original = Trainer._step
        def step(self, i):
            if i == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return original(self, i)
        Trainer._step = step
    from demospace.api import train
    train(cfg, resume=resume)
""")


def _run(cfg: dict, kill_at: int = 0, resume: bool = False) -> int:
    return subprocess.run([sys.executable, "-c", RUNNER, json.dumps(cfg), str(kill_at),
                           "1" if resume else "0"], capture_output=True, text=True).returncode


@pytest.mark.slow
def test_sigkill_and_resume_gives_identical_weights(tmp_path, wavy_npz) -> None:
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert _run(_config(wavy_npz, full)) == 0
    rc = _run(_config(wavy_npz, killed), kill_at=25)
    assert rc == -9  # really killed
    assert json.loads((killed / "checkpoint" / "state.json").read_text())["step"] == 20
    assert _run(_config(wavy_npz, killed), resume=True) == 0
    a, b = load_file(full / "weights.safetensors"), load_file(killed / "weights.safetensors")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(line)["step"] for line in (killed / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 31))


SIGNALLED = textwrap.dedent("""
    import json, os, signal, sys
    from demospace.training.trainer import Trainer
    cfg, at, name = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    # as in a terminal: a shell starts background jobs with SIGINT ignored, which the trainer respects
    signal.signal(signal.SIGINT, signal.default_int_handler)
    original = Trainer._step
    def step(self, i):
        out = original(self, i)
        if i == at:  # after the optimiser step, before the loop counts it: the old Ctrl-C hazard
            os.kill(os.getpid(), getattr(signal, name))
        return out
    Trainer._step = step
    from demospace.api import train
    train(cfg)
""")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_checkpoint_at_a_step_boundary_and_resume_exactly(tmp_path, wavy_npz, name) -> None:
    full, stopped = tmp_path / "full", tmp_path / "stopped"
    assert _run(_config(wavy_npz, full)) == 0
    proc = subprocess.run([sys.executable, "-c", SIGNALLED, json.dumps(_config(wavy_npz, stopped)), "24", name],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and f"stopped by {name} at step 25/30" in proc.stderr, proc.stderr[-2000:]
    state = json.loads((stopped / "checkpoint" / "state.json").read_text())
    assert (state["step"], state["status"]) == (25, "interrupted")  # not the 20 of the last periodic one
    assert _run(_config(wavy_npz, stopped), resume=True) == 0
    a, b = load_file(full / "weights.safetensors"), load_file(stopped / "weights.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(line)["step"] for line in (stopped / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 31))


def test_training_is_deterministic_and_lowers_the_loss(tmp_path, wavy_npz) -> None:
    f1 = train(_config(wavy_npz, tmp_path / "a", steps=60))
    f2 = train(_config(wavy_npz, tmp_path / "b", steps=60))
    a, b = load_file(f1 / "weights.safetensors"), load_file(f2 / "weights.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    log = [json.loads(x) for x in (f1 / "log.jsonl").read_text().splitlines()]
    assert {"loss", "recon", "kl", "grad_norm", "w_beta"} <= set(log[0])
    assert log[0]["w_beta"] == 0.0 and log[-1]["w_beta"] == pytest.approx(0.01)
    assert sum(r["recon"] for r in log[-10:]) < 0.75 * sum(r["recon"] for r in log[:10])
    metrics = json.loads((f1 / "metrics.json").read_text())
    assert set(metrics["splits"]) == {"train", "val"}
    assert metrics["splits"]["train"]["n"] == 18 and metrics["splits"]["val"]["n"] == 6
    assert len(metrics["latent"]["mean"]) == 2


def test_existing_model_folder_is_not_overwritten(tmp_path, wavy_npz) -> None:
    cfg = _config(wavy_npz, tmp_path / "m", steps=2)
    train(cfg)
    from demospace.errors import ConfigError

    with pytest.raises(ConfigError, match="--resume"):
        train(cfg)


def test_nan_loss_stops_with_term_and_step_and_keeps_checkpoint(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    original = model.loss
    calls = {"n": 0}

    def loss(batch, weights=None):
        out = original(batch, weights)
        calls["n"] += 1
        if calls["n"] == 8:
            out["kl"] = out["kl"] * float("nan")
        return out

    model.loss = loss
    cfg = TrainConfig(steps=20, batch_size=4, checkpoint_every=5, progress=False, tensorboard=False)
    trainer = Trainer(model, torch.randn(12, 200, 2), cfg, tmp_path)
    with pytest.raises(TrainingError, match=r"'kl' is nan at step 8.*checkpoint"):
        trainer.fit()
    state = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert state["step"] == 5
    weights = load_file(tmp_path / "weights.safetensors")
    assert all(torch.isfinite(v).all() for v in weights.values())


def test_anneal_of_unknown_weight_is_rejected(tmp_path) -> None:
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    with pytest.raises(TrainingError, match="anneal.gamma"):
        Trainer(model, torch.randn(4, 200, 2), TrainConfig(anneal={"gamma": 5}), tmp_path)


def test_batches_cover_each_epoch_once() -> None:
    idx = torch.cat([batch_indices(s, 10, 4, seed=3) for s in range(3)])
    assert sorted(idx.tolist()) == list(range(10))
    assert torch.equal(batch_indices(4, 10, 4, 3), batch_indices(4, 10, 4, 3))


def test_model_folder_round_trip_and_corruption(tmp_path, wavy_npz) -> None:
    folder = train(_config(wavy_npz, tmp_path / "m", steps=5))
    m1, m2 = load_model(folder), load_model(folder)
    z = torch.randn(3, 2).numpy()
    assert (m1.decode(z) == m2.decode(z)).all()
    # no pickle anywhere in the folder
    for p in folder.rglob("*"):
        assert p.suffix in {".json", ".jsonl", ".safetensors", ""}, p
    # truncated weights
    w = folder / "weights.safetensors"
    w.write_bytes(w.read_bytes()[: len(w.read_bytes()) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_model(folder)
    # a file that is not ours
    (folder / "config.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(CheckpointError, match="not a demospace"):
        load_model(folder)
    with pytest.raises(CheckpointError, match="no such model folder"):
        load_model(tmp_path / "nothing")


def test_pca_trains_through_the_same_pipeline(tmp_path, wavy_npz) -> None:
    cfg = _config(wavy_npz, tmp_path / "pca")
    cfg["model"] = {"family": "pca", "latent_dim": 3}
    cfg["train"] = {"progress": False}
    folder = train(parse_run_config(cfg))
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["training"]["status"] == "fitted"
    assert "rate_bits" not in metrics["splits"]["train"]
    assert metrics["splits"]["train"]["armse"] <= metrics["splits"]["train"]["rmse"] + 1e-9


def test_tensorboard_sink_writes_events(tmp_path) -> None:
    pytest.importorskip("tensorboard")
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    Trainer(model, torch.randn(8, 200, 2), TrainConfig(steps=3, progress=False), tmp_path).fit()
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))


def test_checkpoint_swap_survives_a_crash_between_renames(tmp_path) -> None:
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    ckpt.save_checkpoint(tmp_path, model, None, {"step": 3})
    (tmp_path / "checkpoint").rename(tmp_path / ".checkpoint.old")  # crash mid-swap
    found = ckpt.find_checkpoint(tmp_path)
    assert found is not None and ckpt.load_checkpoint(found, model, None)["step"] == 3
    # the next save first promotes the surviving copy, then swaps: one intact checkpoint remains
    ckpt.save_checkpoint(tmp_path, model, None, {"step": 4})
    assert not (tmp_path / ".checkpoint.old").exists()
    assert ckpt.load_checkpoint(ckpt.find_checkpoint(tmp_path), model, None)["step"] == 4


@pytest.mark.parametrize(("family", "given", "expected"), [
    ("timewarp_vae", None, 0.1),  # the method (A.9's eta), not its NoAugment ablation
    ("timewarp_vae", 0.0, 0.0),  # NoAugment: one explicit switch
    ("timewarp_vae", 0.05, 0.05),
    ("beta_vae", None, 0.0),
    ("pca", None, 0.0),
])
def test_timing_noise_defaults_to_the_familys_own(family: str, given: float | None, expected: float) -> None:
    from demospace.training.run_config import parse_run_config

    train = {"steps": 1} if given is None else {"steps": 1, "timing_noise": given}
    run = parse_run_config({"data": {"source": "x.npz"}, "model": {"family": family}, "train": train})
    assert run.train.timing_noise == expected
    # what a model folder records is the resolved value, so reading it back changes nothing
    again = parse_run_config({"data": {"source": "x.npz"}, "model": {"family": family},
                              "train": {"steps": 1, "timing_noise": run.train.timing_noise}})
    assert again.train.timing_noise == expected


# --- learning-rate schedule, early stopping, recipes ---------------------------------------------

def test_onecycle_warms_up_then_decays_to_its_floor() -> None:
    from demospace.training.schedules import lr_factor

    f = [lr_factor(s, 100, "onecycle", warmup=10, floor=0.01) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == 1.0 and f[10] == 1.0
    assert all(a >= b for a, b in zip(f[10:], f[11:], strict=False))  # monotone decay after the warm-up
    assert f[-1] == pytest.approx(0.01)
    assert lr_factor(57, 100, "constant", warmup=10) == 1.0


def test_the_schedule_sets_the_optimisers_rate_and_logs_it(tmp_path, wavy_npz) -> None:
    folder = train(_config(wavy_npz, tmp_path / "m", lr_schedule="onecycle", warmup_steps=5, min_lr_ratio=0.1))
    rows = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    assert rows[0]["lr"] == pytest.approx(2e-4) and rows[4]["lr"] == pytest.approx(1e-3)
    assert rows[-1]["lr"] == pytest.approx(1e-4)


def test_early_stopping_ends_a_run_whose_validation_stops_improving(tmp_path, wavy_npz) -> None:
    # Adam moves each weight by ~lr = 1e-12, below float32's resolution: the validation score cannot improve
    cfg = _config(wavy_npz, tmp_path / "m", steps=60, eval_every=5, early_stopping=2, lr_schedule="onecycle",
                  warmup_steps=0, min_lr_ratio=0.0, lr=1e-12)
    folder = train(cfg)
    training = json.loads((folder / "metrics.json").read_text())["training"]
    assert training["status"] == "stopped: early stopping" and training["steps"] < 60
    evals = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    scores = [r["val_armse"] for r in evals if "val_armse" in r]
    assert len(scores) == 3 and len(set(scores)) == 1  # the first sets the best, two more without improvement
    # resuming a run that early stopping ended changes nothing and says why
    res = subprocess.run([sys.executable, "-c", RUNNER, json.dumps(cfg), "0", "1"], capture_output=True, text=True)
    assert res.returncode == 0 and "stopped early" in res.stderr
    assert json.loads((folder / "metrics.json").read_text())["training"]["steps"] == training["steps"]


def test_early_stopping_needs_validation_scores() -> None:
    from demospace.errors import ConfigError

    with pytest.raises(ConfigError, match=r"train.early_stopping: needs validation scores: set train.eval_every"):
        parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "beta_vae"},
                          "train": {"early_stopping": 3}})


def test_recipe_fast_replaces_the_schedule_and_dissertation_keeps_it() -> None:
    from demospace.training.recipes import RECIPES

    base = {"data": {"source": "x.npz"}, "model": {"family": "timewarp_vae"},
            "train": {"epochs": 5000, "lr": 1e-4, "eval_every": 300}}
    kept = parse_run_config(base).train
    assert (kept.recipe, kept.lr, kept.lr_schedule, kept.steps, kept.early_stopping) == (
        "dissertation", 1e-4, "constant", None, 0)
    fast = parse_run_config({**base, "train": {**base["train"], "recipe": "fast"}}).train
    for key, value in RECIPES["fast"].items():
        assert getattr(fast, key) == value
    assert fast.timing_noise == 0.1 and fast.batch_size == 64  # the model and its data pipeline are unchanged


def test_overrides_come_after_the_recipe(tmp_path) -> None:
    """A flag or --set names what the user wants: it beats the recipe's key, and the recipe still
    beats the config file's (the file's lr 1e-4 is the dissertation's)."""
    from demospace.training.recipes import RECIPES
    from demospace.training.run_config import load_run_config

    cfg = tmp_path / "run.yaml"
    cfg.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\ntrain: {epochs: 5000, lr: 1.0e-4}\n")
    fast = RECIPES["fast"]
    run = load_run_config(cfg, ["train.recipe=fast", "train.steps=8000"]).train
    assert (run.recipe, run.steps, run.lr, run.ema_decay) == ("fast", 8000, fast["lr"], fast["ema_decay"])
    run = load_run_config(cfg, ["train.lr=2e-3", "train.recipe=fast"]).train  # the order of the flags is free
    assert (run.lr, run.steps) == (2e-3, fast["steps"])
    in_file = tmp_path / "fast.yaml"
    in_file.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\n"
                       "train: {recipe: fast, steps: 8000}\n")
    assert load_run_config(in_file).train.steps == fast["steps"]  # a recipe replaces what the file says
    assert load_run_config(in_file, ["train.steps=6000"]).train.steps == 6000
    run = parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "timewarp_vae"}},
                           overrides=["train.recipe=fast", "train.warmup_steps=100"]).train
    assert (run.warmup_steps, run.lr) == (100, fast["lr"])
    run = load_run_config(cfg, ["train.recipe=dissertation", "train.steps=10"]).train
    assert (run.lr, run.steps, run.lr_schedule) == (1e-4, 10, "constant")
    run = load_run_config(cfg, ["train={recipe: fast, warmup_steps: 50}"]).train  # a whole section
    assert (run.recipe, run.lr, run.warmup_steps, run.steps) == ("fast", fast["lr"], 50, fast["steps"])
    run = load_run_config(cfg, ["train.recipe=fast", "train.epochs=50"]).train  # --epochs beats the recipe's steps
    assert (run.epochs, run.steps, run.lr) == (50, None, fast["lr"])


def test_a_bad_recipe_is_refused_by_name(tmp_path) -> None:
    from demospace.errors import ConfigError
    from demospace.training.run_config import load_run_config

    cfg = tmp_path / "run.yaml"
    cfg.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\n")
    with pytest.raises(ConfigError, match="train.recipe"):
        load_run_config(cfg, ["train.recipe=fastest"])
    cfg.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\ntrain: [1, 2]\n")
    with pytest.raises(ConfigError, match="train.recipe: 'train' is a value, not a section"):
        load_run_config(cfg, ["train.recipe=fast"])


@pytest.mark.slow
def test_sigkill_and_resume_with_a_schedule_and_early_stopping_is_exact(tmp_path, wavy_npz) -> None:
    extra = {"lr_schedule": "onecycle", "warmup_steps": 6, "min_lr_ratio": 0.05, "eval_every": 5,
             "early_stopping": 50}
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert _run(_config(wavy_npz, full, **extra)) == 0
    assert _run(_config(wavy_npz, killed, **extra), kill_at=25) == -9
    assert _run(_config(wavy_npz, killed, **extra), resume=True) == 0
    a, b = load_file(full / "weights.safetensors"), load_file(killed / "weights.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    state = json.loads((killed / "checkpoint" / "state.json").read_text())
    assert state["best_val"] == json.loads((full / "checkpoint" / "state.json").read_text())["best_val"]


def test_resume_of_a_run_trained_without_timing_noise_names_the_key_to_set(tmp_path, wavy_npz) -> None:
    """A TimewarpVAE folder trained when train.timing_noise defaulted to 0 cannot be resumed from a
    config that leaves the key out (it now means 0.1): the error says which value to set."""
    from demospace.errors import ConfigError

    cfg = _config(wavy_npz, tmp_path / "m", steps=4, checkpoint_every=2)
    cfg["model"] = {"family": "timewarp_vae", "latent_dim": 2, "g_grid": 64}
    cfg["train"]["timing_noise"] = 0.0
    train(cfg)
    del cfg["train"]["timing_noise"]
    cfg["train"]["steps"] = 6
    with pytest.raises(ConfigError, match=r"train.timing_noise differ.*set train.timing_noise: 0.0 to continue"):
        train(cfg, resume=True)


# --- the optimiser: torch's fused Adam where the device has one -----------------------------------

def test_the_trainer_uses_fused_adam_on_the_cpu_and_multi_tensor_adam_elsewhere() -> None:
    from demospace.training.trainer import adam

    cpu = [torch.nn.Parameter(torch.randn(4, 3))]
    assert adam(cpu, lr=1e-3).defaults["fused"] is True
    meta = [torch.nn.Parameter(torch.empty(4, 3, device="meta"))]
    opt = adam(meta, lr=1e-3)  # the device tests' meta tensors have no fused kernel
    assert not opt.defaults["fused"]
    meta[0].grad = torch.zeros_like(meta[0])
    opt.step()


def test_fused_adam_follows_the_multi_tensor_update_to_float_rounding() -> None:
    from demospace.training.trainer import adam

    gen = torch.Generator().manual_seed(0)
    start = [torch.randn(30, 20, generator=gen), torch.randn(20, generator=gen)]
    fused = [torch.nn.Parameter(t.clone()) for t in start]
    plain = [torch.nn.Parameter(t.clone()) for t in start]
    a, b = adam(fused, lr=1e-2), torch.optim.Adam(plain, lr=1e-2)
    for _ in range(50):
        for p, q in zip(fused, plain, strict=True):
            g = torch.randn(p.shape, generator=gen)
            p.grad, q.grad = g.clone(), g.clone()
        a.step()
        b.step()
    for p, q in zip(fused, plain, strict=True):
        assert not torch.equal(p, start[0] if p.dim() == 2 else start[1])  # it moved
        torch.testing.assert_close(p, q, rtol=0, atol=1e-5)


def test_a_checkpoint_of_the_multi_tensor_adam_resumes_into_the_trainer_s_optimiser() -> None:
    """Checkpoints written before the trainer used the fused Adam still load (their param groups
    say fused=None, so the resumed run keeps the update it started with)."""
    from demospace.training.trainer import adam

    params = [torch.nn.Parameter(torch.randn(5, 2))]
    old = torch.optim.Adam(params, lr=1e-3)
    params[0].grad = torch.ones_like(params[0])
    old.step()
    tensors, rest = ckpt.optimizer_to_tensors(old)
    rest = json.loads(json.dumps(rest))  # through JSON, as state.json stores it
    new = adam(params, lr=1e-3)
    ckpt.optimizer_from_tensors(new, tensors, rest)
    assert not new.param_groups[0]["fused"]
    assert int(new.state[params[0]]["step"]) == 1
    new.step()
    assert int(new.state[params[0]]["step"]) == 2


def test_in_process_scores_are_those_of_the_saved_weights(tmp_path, wavy_npz) -> None:
    """The validation log and metrics.json of a TimewarpVAE run (one rate, no average: the dissertation's
    schedule) score the weights as they are, not g(s) as cached at the first evaluation: torch's fused
    Adam does not bump the weights' versions, which once kept that cache alive (metrics.json said 1.26
    for a fork model whose saved weights score 0.253)."""
    from demospace.training.adapter import adapter_class

    cfg = _config(wavy_npz, tmp_path / "m", steps=8, eval_every=2, checkpoint_every=4, lr=3e-3)
    cfg["model"] = {"family": "timewarp_vae", "latent_dim": 2, "g_grid": 64}
    folder = train(cfg)
    run = parse_run_config(cfg)
    adapter = adapter_class(run.data.source)(run)
    adapter.load()
    validation = adapter.validation()
    assert validation is not None
    fresh = validation(load_model(folder).model)["val_armse"]
    logged = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    scores = [r["val_armse"] for r in logged if "val_armse" in r]
    assert len(set(scores)) == len(scores)  # the weights moved between evaluations, and so did the score
    assert scores[-1] == pytest.approx(fresh, rel=1e-5)
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["splits"]["val"]["armse"] == pytest.approx(fresh, rel=1e-5)


def test_the_fused_optimiser_marks_the_weights_changed() -> None:
    """As any in-place update does (the multi-tensor Adam's too): a graph that saved a weight before the
    step refuses to backpropagate through the new value."""
    from demospace.training.trainer import adam

    w = torch.nn.Parameter(torch.randn(3))
    opt = adam([w], lr=0.1)
    assert opt.defaults["fused"]
    loss = (w * w).sum()  # saves w
    w.grad = torch.ones(3)
    before = w._version
    opt.step()
    assert w._version > before
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        loss.backward()


class _ShockedBatches:
    """Training trajectories that turn 1,000x larger from the `at`-th batch on: a real run whose loss
    jumps as a diverging run's does."""

    def __init__(self, x: torch.Tensor, at: int) -> None:
        self.x, self.at, self.calls = x, at, 0

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, index: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return self.x[index] * (1000.0 if self.calls > self.at else 1.0)


def test_a_diverging_run_is_recorded_warned_about_and_survives_a_resume(tmp_path: Path) -> None:
    from demospace.model_report import divergence_warnings

    torch.manual_seed(0)
    x = torch.randn(16, 200, 2)  # the default model takes 200 timesteps
    for name in ("calm", "run"):
        (tmp_path / name).mkdir()
    calm = Trainer(build_model("beta_vae", {"n_channels": 2, "latent_dim": 2}), _ShockedBatches(x, 10_000),
                   TrainConfig(steps=80, progress=False, tensorboard=False, lr=1e-3), tmp_path / "calm").fit()
    assert "diverged" not in calm  # a falling loss, with its noise, is not a divergence
    cfg = TrainConfig(steps=60, progress=False, tensorboard=False, lr=1e-3)
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    summary = Trainer(model, _ShockedBatches(x, 50), cfg, tmp_path / "run").fit()
    div = summary["diverged"]
    assert div["step"] == 51 and div["loss"] > 100 * div["median_before"]  # the first shocked step
    lines = divergence_warnings({"training": summary})
    assert len(lines) == 1 and "training diverged at step 51" in lines[0] and "weights of: last step, 60" in lines[0]
    assert divergence_warnings({"training": calm}) == []
    # the record is checkpointed: the resumed run still says where it diverged
    longer = TrainConfig(steps=80, progress=False, tensorboard=False, lr=1e-3)
    resumed = Trainer(build_model("beta_vae", {"n_channels": 2, "latent_dim": 2}), _ShockedBatches(x, 10_000), longer,
                      tmp_path / "run").fit(resume=True)
    assert resumed["steps"] == 80 and resumed["diverged"] == div


def test_adam_beta2_reaches_the_optimiser_and_is_checked(tmp_path: Path) -> None:
    model = build_model("beta_vae", {"n_channels": 2, "latent_dim": 2})
    trainer = Trainer(model, torch.randn(8, 200, 2), TrainConfig(steps=2, progress=False, adam_beta2=0.99), tmp_path)
    assert all(g["betas"] == (0.9, 0.99) for g in trainer.opt.param_groups)
    default = Trainer(model, torch.randn(8, 200, 2), TrainConfig(steps=2, progress=False), tmp_path)
    assert all(g["betas"] == (0.9, 0.999) for g in default.opt.param_groups)  # torch's default, as before
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(Exception, match="adam_beta2"):
            TrainConfig(adam_beta2=bad).check()

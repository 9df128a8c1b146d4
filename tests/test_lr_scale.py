"""train.lr_scale: per-module multipliers of the learning rate, as Adam's parameter groups."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from demospace.api import train
from demospace.errors import CheckpointError, ConfigError, TrainingError
from demospace.models import build_model
from demospace.training import checkpoint as ckpt
from demospace.training.param_groups import lr_scaled_groups, module_paths
from demospace.training.recipes import FAST_T_SCALE
from demospace.training.run_config import load_run_config, parse_run_config
from demospace.training.trainer import TrainConfig, Trainer


def _timewarp(tmp_path, data, **train_kw) -> dict:
    return {"data": {"source": str(data), "val_fraction": 0.25},
            "model": {"family": "timewarp_vae", "latent_dim": 2, "g_grid": 64},
            "train": {"steps": 6, "batch_size": 8, "lr": 1e-3, "checkpoint_every": 3, "progress": False,
                      "tensorboard": False, **train_kw},
            "out": str(tmp_path / "m")}


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model("timewarp_vae", {"latent_dim": 2, "n_steps": 200, "n_channels": 2, "g_grid": 16})


def test_groups_split_the_parameters_by_the_longest_matching_module_path() -> None:
    model = _model()
    params = list(model.parameters())
    groups = lr_scaled_groups(model, params, {"decoder": 2.0, "decoder.T": 10.0, "encoder.mu.bias": 0.5})
    names = {id(p): n for n, p in model.named_parameters()}
    seen = [id(p) for g in groups for p in g["params"]]
    assert sorted(seen) == sorted(id(p) for p in params)  # a partition: every parameter once
    for g in groups:
        for p in g["params"]:
            name = names[id(p)]
            want = (10.0 if name.startswith("decoder.T.") else 2.0 if name.startswith("decoder.") else
                    0.5 if name == "encoder.mu.bias" else 1.0)
            assert g["lr_scale"] == want, name
    one = lr_scaled_groups(model, params, {})
    assert len(one) == 1 and one[0]["lr_scale"] == 1.0 and one[0]["params"] == params


def test_a_parameter_name_is_a_path_too_and_a_prefix_is_not() -> None:
    model = _model()
    name = next(n for n, _ in model.named_parameters() if n.startswith("decoder.T."))
    groups = lr_scaled_groups(model, list(model.parameters()), {name: 4.0})
    assert [len(g["params"]) for g in groups if g["lr_scale"] == 4.0] == [1]
    with pytest.raises(ValueError, match=r"'decoder\.T\.0\.w' names no module.*decoder\.T"):
        lr_scaled_groups(model, list(model.parameters()), {"decoder.T.0.w": 4.0})  # "...0.weight" is no match


def test_module_paths_lists_modules_two_levels_deep() -> None:
    paths = module_paths(n for n, _ in _model().named_parameters())
    assert {"decoder", "decoder.T", "decoder.g", "encoder"} <= set(paths)
    assert all(p.count(".") <= 1 for p in paths)


def test_a_scaled_module_takes_scaled_steps_and_the_others_are_unchanged(tmp_path) -> None:
    """Adam's first step is lr * g / (|g| + eps) per element: with decoder.T at 10x, its parameters move
    10x as far and every other parameter exactly as far as without the multiplier."""
    x = torch.randn(16, 200, 2)
    moved = {}
    for label, scales in (("plain", {}), ("scaled", {"decoder.T": 10.0})):
        model = _model()
        start = {k: v.clone() for k, v in model.state_dict().items()}
        cfg = TrainConfig(steps=1, batch_size=16, lr=1e-3, lr_scale=scales, progress=False, tensorboard=False)
        trainer = Trainer(model, x, cfg, tmp_path / label)
        torch.manual_seed(0)
        trainer._step(0)
        moved[label] = {k: v - start[k] for k, v in model.state_dict().items()}
    for k, plain in moved["plain"].items():
        scaled = moved["scaled"][k]
        if k.startswith("decoder.T."):
            assert plain.abs().max() > 0
            torch.testing.assert_close(scaled, 10 * plain, rtol=1e-4, atol=1e-9)
        else:
            assert torch.equal(scaled, plain), k


def test_an_unknown_module_is_a_one_line_error_naming_the_key(tmp_path) -> None:
    cfg = TrainConfig(steps=1, lr_scale={"decoder.X": 3.0}, progress=False, tensorboard=False)
    with pytest.raises(TrainingError, match=r"^train.lr_scale: 'decoder.X' names no module.*Its modules: .*decoder.T"):
        Trainer(_model(), torch.randn(8, 200, 2), cfg, tmp_path / "m")
    with pytest.raises(ConfigError, match=r"train.lr_scale.decoder.T: must be a module path with a multiplier > 0"):
        parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "timewarp_vae"},
                          "train": {"lr_scale": {"decoder.T": 0}}})


def test_set_with_a_dotted_module_path_means_that_module(tmp_path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\ntrain: {steps: 10}\n")
    assert load_run_config(cfg, ["train.lr_scale.decoder.T=5"]).train.lr_scale == {"decoder.T": 5.0}
    assert load_run_config(cfg, ["train.lr_scale={decoder.T: 5, encoder: 2}"]).train.lr_scale == {
        "decoder.T": 5.0, "encoder": 2.0}


def test_the_fast_recipe_scales_timewarpvae_s_t_network_only(tmp_path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("data: {source: x.npz}\nmodel: {family: timewarp_vae}\ntrain: {epochs: 5000}\n")
    assert load_run_config(cfg, ["train.recipe=fast"]).train.lr_scale == {"decoder.T": FAST_T_SCALE}
    assert load_run_config(cfg).train.lr_scale == {}  # the dissertation's schedule: one rate
    assert load_run_config(cfg, ["train.recipe=fast", "train.lr_scale={}"]).train.lr_scale == {}
    beta = tmp_path / "beta.yaml"
    beta.write_text("data: {source: x.npz}\nmodel: {family: beta_vae}\ntrain: {epochs: 5000}\n")
    assert load_run_config(beta, ["train.recipe=fast"]).train.lr_scale == {}


def test_resume_with_lr_scale_is_exact_and_a_changed_one_is_refused(tmp_path, wavy_npz) -> None:
    full = _timewarp(tmp_path / "a", wavy_npz, lr_scale={"decoder.T": 3.0})
    train(full)
    part = _timewarp(tmp_path / "b", wavy_npz, lr_scale={"decoder.T": 3.0}, steps=3)
    train(part)
    part["train"]["steps"] = 6
    train(part, resume=True)
    a = load_file(tmp_path / "a" / "m" / "weights.safetensors")
    b = load_file(tmp_path / "b" / "m" / "weights.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    changed = dict(part, train={**part["train"], "steps": 9, "lr_scale": {"decoder.T": 5.0}})
    with pytest.raises(ConfigError, match=r"train.lr_scale differ"):
        train(changed, resume=True)


def test_the_checkpoint_s_groups_are_checked_against_the_run_s(tmp_path, wavy_npz) -> None:
    """The trainer itself (without the folder's config check) refuses moments stored for other groups,
    and a checkpoint written before lr_scale existed (groups without its keys) resumes as one group."""
    run = _timewarp(tmp_path, wavy_npz, steps=3)
    train(run)
    found = ckpt.find_checkpoint(tmp_path / "m")
    assert found is not None
    model = build_model("timewarp_vae", {"latent_dim": 2, "g_grid": 64, "n_steps": 200, "n_channels": 2})
    x = torch.randn(8, 200, 2)
    scaled = Trainer(model, x, TrainConfig(steps=4, lr_scale={"decoder.T": 3.0}), tmp_path / "other")
    asks = r"trained with train.lr_scale \{\}, this run asks for \{'decoder.T': 3.0\}"
    with pytest.raises(CheckpointError, match=asks):
        ckpt.load_checkpoint(found, scaled.model, scaled.opt)
    state_file = found / "state.json"
    state = json.loads(state_file.read_text())
    for group in state["optimizer"]["param_groups"]:  # as written before lr_scale existed
        group.pop("lr_scale")
        group.pop("modules")
    state_file.write_text(json.dumps(state))
    plain = Trainer(model, x, TrainConfig(steps=4), tmp_path / "other")
    ckpt.load_checkpoint(found, plain.model, plain.opt)
    assert plain.opt.param_groups[0]["lr_scale"] == 1.0 and plain.opt.param_groups[0]["modules"] == []


@pytest.mark.parametrize("options", [{"warper": "identity"}, {"warper": "dtw"}, {"t_hidden": []}],
                         ids=["NoTimewarp", "TimewarpVAE-DTW", "NoNonlinearity"])
def test_the_fast_recipe_s_multiplier_fits_every_timewarpvae_variant(tmp_path, options) -> None:
    """The recipe's `decoder.T` names a module of each ablation too (NoNonlinearity's T is one linear layer)."""
    run = parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "timewarp_vae"},
                            "train": {"recipe": "fast"}})
    torch.manual_seed(0)
    model = build_model("timewarp_vae", {"latent_dim": 2, "n_steps": 200, "n_channels": 2, "g_grid": 16, **options})
    trainer = Trainer(model, torch.randn(8, 200, 2), run.train, tmp_path / "m")
    scaled = [g for g in trainer.opt.param_groups if g["lr_scale"] == FAST_T_SCALE]
    assert len(scaled) == 1 and scaled[0]["params"] == list(model.decoder.T.parameters())


def test_a_key_shadowed_by_longer_ones_still_names_a_module() -> None:
    model = _model()
    groups = lr_scaled_groups(model, list(model.parameters()),
                              {"decoder.T": 2.0, "decoder.T.0": 3.0, "decoder.T.2": 4.0})
    assert sorted(g["lr_scale"] for g in groups) == [1.0, 3.0, 4.0]


def test_factorvae_s_discriminator_has_its_own_optimiser_and_rate(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_model("image_vae", {"latent_dim": 3, "objective": "factor"})
    x = (torch.rand(8, 1, 64, 64) > 0.5).float()
    with pytest.raises(TrainingError, match=r"'discriminator' is trained by the family's own second optimiser"):
        Trainer(model, x, TrainConfig(lr_scale={"discriminator": 2.0}), tmp_path / "m")
    trainer = Trainer(model, x, TrainConfig(lr_scale={"decoder": 2.0}), tmp_path / "m")
    assert {g["lr_scale"] for g in trainer.opt.param_groups} == {1.0, 2.0}
    assert trainer.aux_opt is not None and len(trainer.aux_opt.param_groups) == 1


def test_resuming_a_fast_run_from_before_lr_scale_says_how_to_continue_it(tmp_path, wavy_npz) -> None:
    """A folder trained with recipe fast before it set lr_scale (its config.json has no such key, its
    optimiser one group) is refused with the keys that continue it; with them it resumes."""
    run = _timewarp(tmp_path, wavy_npz, recipe="fast")
    short = ("train.steps=4", "train.eval_every=2", "train.checkpoint_every=2")  # as flags: after the recipe
    train(run, overrides=(*short, "train.lr_scale={}"))
    folder = tmp_path / "m"
    written = json.loads((folder / "config.json").read_text())
    del written["train"]["lr_scale"]
    (folder / "config.json").write_text(json.dumps(written))
    longer = ("train.steps=6", "train.eval_every=2", "train.checkpoint_every=2")
    with pytest.raises(ConfigError, match=r"train.lr_scale differ.*add --set 'train.lr_scale=\{\}' and --steps 4"):
        train(run, resume=True, overrides=longer)
    train(run, resume=True, overrides=(*longer, "train.lr_scale={}"))
    assert json.loads((folder / "metrics.json").read_text())["training"]["steps"] == 6

"""Config validation: unknown keys and bad values are errors naming the key."""

from __future__ import annotations

import pytest

from demospace.errors import ConfigError
from demospace.training.run_config import load_run_config, parse_run_config

BASE = {"data": {"source": "x.npz"}, "model": {"family": "beta_vae"}, "train": {"steps": 3}}


def test_valid_config_parses_with_defaults() -> None:
    run = parse_run_config(BASE)
    assert run.train.batch_size == 64 and run.train.lr == 1e-4 and run.data.n_steps == 200
    assert run.model == {"family": "beta_vae"}


@pytest.mark.parametrize(
    ("patch", "fragment"),
    [
        ({"train": {"stepz": 3}}, "train.stepz.*Did you mean 'steps'"),
        ({"train": {"lr": -1.0}}, "train.lr"),
        ({"train": {"batch_size": "big"}}, "train.batch_size"),
        ({"model": {"family": "beta_vae", "betaa": 1}}, "model.betaa"),
        ({"model": {"family": "beta_vae", "beta": -0.1}}, "model.beta"),
        ({"model": {"family": "zzz"}}, "unknown model family"),
        ({"model": {}}, "model.family is required"),
        ({"data": {"source": "x", "normalizer": "maybe"}}, "data.normalizer"),
        ({"data": {"source": "x", "val_fraction": 1.5}}, "data.val_fraction"),
        ({"extra": 1}, "unknown section"),
        # bounds an independent review found missing (each reached torch as an overflow or an allocation)
        ({"train": {"threads": 10**12}}, "train.threads"),
        ({"train": {"batch_size": 10**12}}, "train.batch_size"),
        ({"train": {"timing_noise": float("inf")}}, "train.timing_noise"),
    ],
)
def test_bad_config_names_the_key(patch, fragment) -> None:
    raw = {**BASE, **patch}
    with pytest.raises(ConfigError, match=fragment):
        parse_run_config(raw)


def test_overrides(tmp_path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("data: {source: a.npz}\nmodel: {family: beta_vae}\ntrain: {steps: 5}\n")
    run = load_run_config(p, ["model.beta=0.1", "train.anneal={beta: 10}", "out=somewhere"])
    assert run.model["beta"] == 0.1 and run.train.anneal == {"beta": 10} and run.out == "somewhere"
    with pytest.raises(ConfigError, match="key.path=value"):
        load_run_config(p, ["model.beta"])
    with pytest.raises(ConfigError, match="not found"):
        load_run_config(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("data: [unclosed")
    with pytest.raises(ConfigError, match="YAML"):
        load_run_config(tmp_path / "bad.yaml")


def test_package_level_train_stays_the_function_after_importing_the_training_package() -> None:
    import demospace
    import demospace.training  # noqa: F401 - the import that used to shadow demospace.train

    assert callable(demospace.train) and demospace.train.__module__ == "demospace.api"
    assert callable(demospace.evaluate) and demospace.evaluate.__module__ == "demospace.api"


@pytest.mark.parametrize(("params", "fragment"), [
    ({"latent_dim": 10**12}, "model.latent_dim"),
    ({"enc_strides": [0, 0, 0, 0]}, "every stride must be >= 1"),
])
def test_model_sizes_that_cannot_be_built_are_config_errors(params: dict, fragment: str) -> None:
    from demospace.models import build_model

    with pytest.raises(ConfigError, match=fragment):
        build_model("beta_vae", {"n_steps": 200, "n_channels": 2, **params})

"""Issue 19: one meaning per flag (--json prints, --out FILE.json writes, --timesteps / --iterations),
--version, train --print-config / --minutes, find-latent, predictable output places, honest warnings
(posterior collapse, progress of long commands, a sweep time estimate) and the report page."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from demospace.cli import app, working
from demospace.model_report import COLLAPSE_NATS_PER_LATENT, collapse_warnings

runner = CliRunner()


def run(*args: str, code: int = 0):  # noqa: ANN201 - a click Result
    res = runner.invoke(app, list(args))
    assert res.exit_code == code, f"demospace {' '.join(args)} -> {res.exit_code}:\n{res.output}"
    return res


def test_version_and_help_without_bool_placeholders() -> None:
    from demospace import __version__

    assert run("--version").stdout.strip() == f"demospace {__version__}"
    for cmd in (["--help"], ["train", "--help"], ["sweep", "--help"], ["info", "--help"]):
        assert "<bool>" not in run(*cmd).stdout, cmd
    top = run("--help").stdout
    assert "find-latent" in top and "\n│ search " not in top  # the old name is a hidden alias


def test_print_config_is_the_resolved_config(tmp_path: Path, wavy_npz: Path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"data: {{source: {wavy_npz}}}\nmodel: {{family: beta_vae, latent_dim: 2}}\n"
                   f"out: {tmp_path / 'never'}\n")
    out = run("train", str(cfg), "--print-config", "--minutes", "2.5", "--steps", "7", "--set", "model.beta=0.3")
    resolved = yaml.safe_load(out.stdout)
    assert resolved["train"]["max_minutes"] == 2.5 and resolved["train"]["steps"] == 7
    assert resolved["model"]["beta"] == 0.3 and "sigma2" in resolved["model"]  # defaults are filled in
    assert "n_channels" not in resolved["model"]  # fixed by the data, not known before loading it
    assert resolved["data"]["val_fraction"] == 0.25 and not (tmp_path / "never").exists()


def test_print_config_with_a_recipe_says_how_to_reuse_it(tmp_path: Path, wavy_npz: Path) -> None:
    """The flags beat the recipe; the printed config, with train.recipe set to dissertation as its last
    line advises, trains exactly that schedule again."""
    from demospace.training.run_config import load_run_config

    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"data: {{source: {wavy_npz}}}\nmodel: {{family: beta_vae, latent_dim: 2}}\n"
                   "train: {lr: 1.0e-4}\n")
    out = run("train", str(cfg), "--print-config", "--set", "train.recipe=fast", "--steps", "8000").stdout
    assert "set train.recipe: dissertation" in out.splitlines()[-1]
    printed = yaml.safe_load(out)
    assert printed["train"]["steps"] == 8000 and printed["train"]["lr"] == 1e-3
    printed["train"]["recipe"] = "dissertation"
    again = tmp_path / "again.yaml"
    again.write_text(yaml.safe_dump(printed))
    a = load_run_config(cfg, ["train.recipe=fast", "train.steps=8000"]).train
    b = load_run_config(again).train
    assert {k: v for k, v in vars(a).items() if k != "recipe"} == {k: v for k, v in vars(b).items() if k != "recipe"}


def test_json_prints_and_out_writes(pca_wavy: Path, tmp_path: Path) -> None:
    data = json.loads((pca_wavy / "config.json").read_text())["data"]["source"]
    printed = json.loads(run("evaluate", str(pca_wavy), data, "--json").stdout)  # JSON only on stdout
    assert set(printed["splits"]) == {"train", "val"}
    table = run("evaluate", str(pca_wavy), data, "--out", str(tmp_path / "ev.json")).stdout
    assert "A-RMSE" in table and json.loads((tmp_path / "ev.json").read_text())["splits"] == printed["splits"]
    assert "give a .json file" in run("evaluate", str(pca_wavy), data, "--out", str(tmp_path / "e.csv"),
                                      code=2).output
    old = run("evaluate", str(pca_wavy), data, "--json", str(tmp_path / "old.json"))  # deprecated form
    assert "deprecated" in old.stderr and (tmp_path / "old.json").exists() and "A-RMSE" in old.stdout
    assert json.loads(run("info", str(pca_wavy), "--json").stdout)["warnings"] == []


def test_sample_timesteps_and_the_deprecated_steps(pca_wavy: Path, tmp_path: Path) -> None:
    run("sample", str(pca_wavy), "--random", "2", "--timesteps", "30", "--out", str(tmp_path / "a.npz"))
    with np.load(tmp_path / "a.npz") as f:
        assert f["trajectories"].shape == (2, 30, 2)
    old = run("sample", str(pca_wavy), "--random", "1", "--steps", "20", "--out", str(tmp_path / "b.npz"))
    assert "--steps is deprecated here; use --timesteps" in old.stderr
    assert "give only --timesteps" in run("sample", str(pca_wavy), "--steps", "20", "--timesteps", "20",
                                          code=2).output
    # bounded before anything is decoded or allocated (an independent review: 1e12 timesteps asked for 7 TiB)
    huge = run("sample", str(pca_wavy), "--timesteps", "1000000000000", "--out", str(tmp_path / "h.csv"), code=2)
    assert "a sample file may hold" in huge.output and not (tmp_path / "h.csv").exists()
    (tmp_path / "kept.csv").write_text("old\n")  # a sample that fails leaves the file it would replace alone
    run("sample", str(pca_wavy), "--z", "nan,0", "--out", str(tmp_path / "kept.csv"), code=2)
    assert (tmp_path / "kept.csv").read_text() == "old\n"


def test_data_timesteps_zero_is_refused_not_the_default(wavy_npz: Path) -> None:
    assert "at least 2 timesteps" in run("data", str(wavy_npz), "--timesteps", "0", code=2).output


def test_report_goes_to_the_model_folder_and_its_page(tmp_path: Path, wavy_npz: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from demospace.api import train

    model = train({"data": {"source": str(wavy_npz), "n_steps": 40, "val_fraction": 0.0},
                   "model": {"family": "pca", "latent_dim": 2}, "train": {"progress": False},
                   "out": str(tmp_path / "m")})
    monkeypatch.chdir(tmp_path)
    out = run("report", str(model))
    page = (model / "report" / "index.html").read_text()
    assert "report" in out.stdout and not (tmp_path / "report").exists()
    assert "Validation" not in page and "No validation split" in page and "Reconstructions (training" in page
    assert "<pre>" not in page and page.rstrip().endswith("</body></html>")
    assert "-σ blue to +σ red" in page and "data's own units" in page  # no metres claimed for wavy x, y
    shutil.copytree(model, tmp_path / "n")
    run("report", str(model), str(tmp_path / "n"))
    assert (tmp_path / "report_m_vs_n" / "index.html").exists()


def test_collapse_warnings() -> None:
    ok = {"splits": {"train": {"kl_nats": 6.0}}, "latent": {"std": [0.9, 0.8, 0.7]}}
    assert collapse_warnings(ok) == []
    dead = {"splits": {"train": {"kl_nats": 3 * COLLAPSE_NATS_PER_LATENT / 2}}, "latent": {"std": [0.01] * 3}}
    (line,) = collapse_warnings(dead)
    assert line.startswith("posterior collapse") and "nats per latent" in line
    partial = {"splits": {"train": {"kl_nats": 4.0}}, "latent": {"std": [0.9, 0.001]}}
    assert collapse_warnings(partial) == [collapse_warnings(partial)[0]] and "z2" in collapse_warnings(partial)[0]
    assert collapse_warnings({"splits": {"train": {"armse": 0.1}}, "latent": {"std": [0.0]}}) == []  # PCA


def test_working_prints_one_line_at_a_time(capsys: pytest.CaptureFixture[str]) -> None:
    with working("crunching", every=0.02):
        time.sleep(0.1)
    err = capsys.readouterr().err
    assert err.startswith("crunching ...") and "still crunching" in err and "crunching: done in" in err
    assert "\r" not in err


def test_sweep_dry_run_prints_a_time_estimate(tmp_path: Path, wavy_npz: Path) -> None:
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "base": {"data": {"source": str(wavy_npz), "n_steps": 32},
                 "model": {"family": "beta_vae", "latent_dim": 2, "dec_fc": 128},
                 "train": {"steps": 30, "batch_size": 8, "progress": False}},
        "grid": {"model.beta": [0.01, 0.1]}, "seeds": 2, "out": str(tmp_path / "sw"), "workers": 2}))
    out = run("sweep", str(sweep), "--dry-run").stdout
    assert "estimate: about" in out and "120 steps" in out and "2 at a time" in out
    assert not any((tmp_path / "sw").glob("*/weights.safetensors"))  # the probe trains elsewhere

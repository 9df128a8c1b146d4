"""Sweeps on the local backend: spec validation, a 2 x 2 grid x 2 seeds, failures, SIGKILL + resume,
the report and the CLI. Real trainings (a few steps on tiny data), real worker processes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
import yaml
from safetensors.torch import load_file
from typer.testing import CliRunner

from demospace.errors import ConfigError
from demospace.sweep import aggregate, load_sweep, plan_sweep, read_results, run_sweep, write_sweep_report
from demospace.sweep.commands import parse_seeds, register
from demospace.sweep.spaces import random_points
from demospace.sweep.spec import trial_id
from demospace.training.run import train_run
from demospace.training.run_config import parse_run_config

KEYS = ["model.beta", "model.latent_dim"]
METRICS = ["train_armse", "val_armse", "train_rate_bits", "val_rate_bits"]


def tiny_npz(path: Path, n: int = 24, steps: int = 200) -> Path:
    """2-D paths with two latent factors (amplitude, phase) and random timing."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, steps)
    out = []
    for _ in range(n):
        a, p, s = rng.uniform(0.5, 1.5), rng.uniform(0, 1), t ** rng.uniform(0.7, 1.4)
        out.append(np.stack([s, a * np.sin(2 * np.pi * (s + p))], axis=1))
    np.savez(path, train=np.asarray(out))
    return path


def sweep_dict(data: Path, out: Path, steps: int = 10, **extra) -> dict:
    return {"base": {"data": {"source": str(data), "val_fraction": 0.25},
                     "model": {"family": "beta_vae", "latent_dim": 2},
                     "train": {"steps": steps, "batch_size": 8, "lr": 1.0e-3, "checkpoint_every": 10,
                               "tensorboard": False}},
            "grid": {"model.beta": [0.001, 0.01], "model.latent_dim": [2, 3]},
            "seeds": 2, "out": str(out), **extra}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return tiny_npz(tmp_path_factory.mktemp("data") / "tiny.npz")


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory, data):
    """The 2 x 2 x 2 sweep on a pool of 2 worker processes, run once for the module."""
    out = tmp_path_factory.mktemp("sweeps") / "grid"
    path = out.parent / "grid.yaml"
    path.write_text(yaml.safe_dump(sweep_dict(data, out, workers=2)))
    return path, run_sweep(path, progress=False)


# ---- spec -------------------------------------------------------------------------------------

def test_spec_expands_grid_random_and_seeds(tmp_path, data) -> None:
    raw = sweep_dict(data, tmp_path / "s", random={"samples": 3, "seed": 4,
                                                   "params": {"train.lr": {"loguniform": [1e-4, 1e-2]},
                                                              "model.sigma2": [0.01, 0.1]}})
    spec = load_sweep(raw)
    trials = spec.trials()
    assert len(trials) == 4 * 3 * 2 and spec.keys == [*KEYS, "train.lr", "model.sigma2"]
    assert len({t.id for t in trials}) == len(trials)
    assert [t.id for t in trials] == [t.id for t in load_sweep(raw).trials()]  # same seed, same draws
    t = trials[1]
    assert t.config["train"]["seed"] == t.seed == 1 and t.config["model"]["beta"] == t.params["model.beta"]
    assert 1e-4 <= t.params["train.lr"] <= 1e-2 and t.config["train"]["lr"] == t.params["train.lr"]
    assert t.config["out"] == str(tmp_path / "s" / "trials" / t.id)
    assert random_points({"a.b": {"randint": [2, 3]}}, 50, 0) != random_points({"a.b": {"randint": [2, 3]}}, 50, 1)
    assert {p["a.b"] for p in random_points({"a.b": {"randint": [2, 3]}}, 50, 0)} == {2, 3}


def test_spec_from_file_with_base_path_and_overrides(tmp_path, data) -> None:
    base = tmp_path / "run.yaml"
    base.write_text(yaml.safe_dump(sweep_dict(data, tmp_path)["base"] | {"out": "ignored"}))
    sweep = tmp_path / "s.yaml"
    sweep.write_text(yaml.safe_dump({"base": str(base), "set": {"train.steps": 7},
                                     "grid": {"model.beta": [0.1]}, "seeds": [3, 5]}))
    spec = load_sweep(sweep, overrides=["train.lr=0.01"], out=tmp_path / "o")
    assert spec.name == "s" and spec.out == tmp_path / "o" and spec.seeds == [3, 5]
    assert [t.id for t in spec.trials()] == ["beta=0.1_seed=3", "beta=0.1_seed=5"]
    cfg = spec.trials()[0].config
    assert cfg["train"]["steps"] == 7 and cfg["train"]["lr"] == 0.01 and cfg["train"]["seed"] == 3


@pytest.mark.parametrize(("change", "message"), [
    ({"gird": {}}, r"unknown config key 'gird'.*Did you mean 'grid'"),
    ({"grid": {"beta": [1]}}, r"grid\.beta: swept keys are dotted paths"),
    ({"grid": {"out.x": [1]}}, r"the sweep sets `out` itself"),
    ({"grid": {"model.beta": 0.1}}, r"grid\.model\.beta: expected a list"),
    ({"grid": {"model.beta": []}}, r"grid\.model\.beta: the list of values is empty"),
    ({"grid": {"train.seed": [1, 2]}}, r"train\.seed is set by `seeds`"),
    ({"seeds": 0}, r"seeds: must be >= 1"),
    ({"backend": "slurm"}, r"backend: 'slurm' is not one of"),
    ({"random": {"samples": 2, "params": {"train.lr": {"logunif": [1, 2]}}}}, r"unknown distribution 'logunif'"),
    ({"random": {"samples": 2, "params": {"train.lr": {"loguniform": [0, 2]}}}}, r"both bounds must be > 0"),
    ({"grid": {"model.bta": [0.1, 0.2]}}, r"no trial has a valid config.*model\.bta.*Did you mean 'beta'"),
])
def test_bad_sweep_files_name_the_key(tmp_path, data, change, message) -> None:
    with pytest.raises(ConfigError, match=message):
        plan_sweep(load_sweep({**sweep_dict(data, tmp_path / "s"), **change}))


def test_a_key_the_recipe_replaces_is_refused_not_dropped(tmp_path, data) -> None:
    """A trial's config is parsed as one mapping, where train.recipe replaces its schedule keys: a
    swept or `set` lr would be trained at the recipe's lr without a word, so it is refused."""
    raw = sweep_dict(data, tmp_path / "s")
    raw["base"]["train"]["recipe"] = "fast"
    with pytest.raises(ConfigError, match=r"train\.lr is swept, but train\.recipe 'fast' replaces it"):
        load_sweep({**raw, "grid": {"train.lr": [1e-3, 2e-3]}}).trials()
    with pytest.raises(ConfigError, match=r"trial .*: train\.steps is set, but train\.recipe 'fast' replaces it"):
        load_sweep({**raw, "set": {"train.steps": 10}}).trials()
    with pytest.raises(ConfigError, match=r"train\.lr is swept, but train\.recipe 'fast'"):  # a whole section
        load_sweep({**raw, "grid": {"train": [{"recipe": "fast", "lr": 1e-3}]}}).trials()
    swept_recipe = sweep_dict(data, tmp_path / "r") | {"grid": {"train.recipe": ["dissertation", "fast"]}}
    assert len(load_sweep(swept_recipe).trials()) == 2 * swept_recipe["seeds"]  # recipes may be swept
    with pytest.raises(ConfigError, match=r"recipe=fast.*train\.lr is set, but train\.recipe 'fast'"):
        load_sweep(swept_recipe | {"set": {"train.lr": 3e-4}}).trials()  # the fast trials would drop it
    ok = load_sweep({**raw, "grid": {"model.beta": [0.1]}}).trials()  # keys the recipe leaves alone
    assert ok[0].config["train"]["recipe"] == "fast"


def test_example_sweeps_parse(monkeypatch) -> None:
    repo = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(repo)  # their paths are relative to the repository root, as in the README
    files = sorted((repo / "configs" / "sweeps").glob("*.yaml"))
    assert files
    for f in files:
        spec = load_sweep(f)
        assert spec.trials() and not plan_sweep(spec).invalid, f


def test_a_whole_section_can_be_swept_to_compare_families(tmp_path, data) -> None:
    raw = sweep_dict(data, tmp_path / "fam", steps=3)
    raw.update(grid={"model": [{"family": "beta_vae", "beta": 0.1}, {"family": "pca"}], "model.latent_dim": [2]},
               seeds=1, workers=0)
    result = run_sweep(raw, progress=False)
    assert result.counts == {"finished": 2}
    rows = read_results(result.folder)
    assert [json.loads(r["model"])["family"] for r in rows] == ["beta_vae", "pca"]
    assert rows[1]["val_rate_bits"] is None and rows[0]["val_rate_bits"] is not None  # PCA has no rate
    cfg = json.loads((result.folder / rows[1]["folder"] / "config.json").read_text())
    assert cfg["family"] == "pca" and cfg["model"]["latent_dim"] == 2
    with pytest.raises(ConfigError, match="a whole section is swept with a list of mappings"):
        load_sweep({**raw, "grid": {"model": [1, 2]}})


def test_trial_ids_are_readable_and_safe() -> None:
    assert trial_id({"model.beta": 0.01, "model.latent_dim": 2}, 0) == "beta=0.01_latent_dim=2_seed=0"
    odd = trial_id({"data.source": "a/b c.npz"}, 1)
    assert "/" not in odd and " " not in odd and odd != trial_id({"data.source": "a_b c.npz"}, 1)
    assert trial_id({"model.beta": 1, "train.beta": 1}, 0).startswith("model.beta=1_train.beta=1_seed=0_")
    assert parse_seeds("5") == 5 and parse_seeds("0,3,7") == [0, 3, 7] and parse_seeds("4,") == [4]
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds("a,b")


# ---- local backend ----------------------------------------------------------------------------

def test_grid_x_seeds_gives_one_row_per_trial(grid_sweep) -> None:
    _, result = grid_sweep
    rows = read_results(result.folder)
    assert result.ok and result.counts == {"finished": 8} and len(rows) == 8
    assert list(rows[0])[:5] == ["trial", "status", *KEYS, "seed"]
    assert {"train_armse", "val_armse", "train_rate_bits", "val_rate_bits", "val_kl_nats", "steps",
            "train_seconds", "wall_seconds", "error", "folder"} <= set(rows[0])
    assert sorted((r["model.beta"], r["model.latent_dim"], r["seed"]) for r in rows) == sorted(
        (b, d, s) for b in (0.001, 0.01) for d in (2, 3) for s in (0, 1))
    for r in rows:
        assert r["status"] == "finished" and r["steps"] == 10 and r["train_n"] == 18 and r["val_n"] == 6
        assert math.isfinite(r["val_armse"]) and r["wall_seconds"] > 0 and r["error"] is None
        folder = result.folder / r["folder"]
        assert json.loads((folder / "config.json").read_text())["model"]["beta"] == r["model.beta"]
    # the seed reaches the trainer: different seeds, different models
    by_seed = {r["seed"]: r["train_armse"] for r in rows if r["model.beta"] == 0.01 and r["model.latent_dim"] == 2}
    assert by_seed[0] != by_seed[1]
    try:
        import pyarrow.parquet as pq
    except ImportError:  # parquet is written only with pyarrow (demospace[formats])
        return
    assert pq.read_table(result.folder / "results.parquet").num_rows == 8


def test_rerun_skips_finished_trials(grid_sweep) -> None:
    path, result = grid_sweep
    stamps = {p: p.stat().st_mtime_ns for p in result.folder.glob("trials/*/weights.safetensors")}
    again = run_sweep(path, progress=False)
    assert again.counts == {"finished": 8}
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert all(r["attempts"] == 1 for r in read_results(result.folder))


def test_a_finished_trial_that_resolves_to_another_train_config_is_refused(tmp_path, data) -> None:
    """The same trial mapping can resolve to other train keys once a recipe changes (the fast recipe's
    lr_scale): the trial folder's config.json is compared too, so the old model is not counted as finished."""
    raw = sweep_dict(data, tmp_path / "s", steps=2)
    raw.update(grid={"model.beta": [0.01]}, seeds=1, workers=0)
    path = tmp_path / "one.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = run_sweep(path, progress=False)
    assert result.counts == {"finished": 1}
    (config,) = result.folder.glob("trials/*/config.json")
    written = json.loads(config.read_text())
    written["train"]["lr_scale"] = {"decoder": 3.0}  # as another version's recipe resolved it
    config.write_text(json.dumps(written))
    with pytest.raises(ConfigError, match=r"was trained with a different config \(train.lr_scale changed\)"):
        plan_sweep(load_sweep(path))
    del written["train"]["lr_scale"]  # a folder from before the key existed: one rate, as now
    config.write_text(json.dumps(written))
    assert plan_sweep(load_sweep(path)).finished


def test_failing_trials_are_recorded_and_the_sweep_finishes(tmp_path, data) -> None:
    raw = sweep_dict(data, tmp_path / "s")
    raw.update(grid={"train.lr": [1.0e-3, 1.0e12, -1.0]}, seeds=1, workers=0)
    result = run_sweep(raw, progress=False)
    rows = {r["train.lr"]: r for r in read_results(result.folder)}
    assert result.counts == {"finished": 1, "failed": 2} and not result.ok
    assert rows[1e-3]["status"] == "finished"
    assert rows[1e12]["status"] == "failed" and "is nan" in rows[1e12]["error"] and "train.lr" in rows[1e12]["error"]
    assert rows[-1.0]["status"] == "failed" and "train.lr: must be > 0" in rows[-1.0]["error"]
    assert (result.folder / rows[1e12]["folder"] / "error.txt").read_text().startswith("Traceback")
    # a re-run keeps them failed without training again, unless asked to retry
    plan = plan_sweep(load_sweep(raw))
    assert len(plan.finished) == 1 and len(plan.failed) == 2 and not plan.run
    assert len(plan_sweep(load_sweep(raw), retry_failed=True).run) == 1  # the invalid one cannot run


KILLABLE = textwrap.dedent("""
    import sys
    from demospace.sweep import run_sweep
    run_sweep(sys.argv[1], progress=False)
""")


@pytest.mark.slow
def test_sigkilled_sweep_resumes_without_retraining_finished_trials(tmp_path, data) -> None:
    path = tmp_path / "kill.yaml"
    raw = sweep_dict(data, tmp_path / "kill", steps=60, workers=1)
    path.write_text(yaml.safe_dump(raw))
    trials = load_sweep(path).trials()
    folders = [tmp_path / "kill" / "trials" / t.id for t in trials]

    def finished(f: Path) -> bool:
        m = f / "metrics.json"
        return m.exists() and json.loads(m.read_text())["training"]["status"] == "finished"

    proc = subprocess.Popen([sys.executable, "-c", KILLABLE, str(path)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline:
            done = [f for f in folders if finished(f)]
            mid = [f for f in folders if not finished(f) and (f / "checkpoint" / "state.json").exists()]
            if len(done) >= 2 and mid:
                break
            assert proc.poll() is None, f"sweep ended before it could be killed: {proc.stderr.read()}"
            time.sleep(0.01)
        else:
            pytest.fail("the sweep did not reach 2 finished trials and a checkpointed one in 90 s")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker process
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = [f for f in folders if finished(f)]
    assert 2 <= len(done) < len(folders)
    stamps = {f: ((f / "metrics.json").stat().st_mtime_ns, (f / "weights.safetensors").stat().st_mtime_ns)
              for f in done}
    mid = [f for f in folders if f not in done and (f / "checkpoint" / "state.json").exists()]
    assert mid, "no trial was killed after its first checkpoint"

    result = run_sweep(path, progress=False)
    assert result.counts == {"finished": 8}
    for f, (m, w) in stamps.items():  # finished trials were not re-trained
        assert ((f / "metrics.json").stat().st_mtime_ns, (f / "weights.safetensors").stat().st_mtime_ns) == (m, w)
        assert len(json.loads((f / "trial.json").read_text())["attempts"]) == 1
    state = json.loads((mid[0] / "trial.json").read_text())
    assert len(state["attempts"]) == 2 and state["attempts"][1]["resumed_from"] >= 10
    # resumed from its checkpoint, it ends exactly where an uninterrupted training would
    trial = next(t for t in trials if t.id == mid[0].name)
    cfg = {**trial.config, "train": {**trial.config["train"], "progress": False}}
    ref = train_run(parse_run_config(cfg), out=tmp_path / "reference")
    a, b = load_file(ref / "weights.safetensors"), load_file(mid[0] / "weights.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(x)["step"] for x in (mid[0] / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 61))


# ---- report and CLI ---------------------------------------------------------------------------

def test_aggregate_statistics() -> None:
    rows = [{"status": "finished", "k": 1, "m": v} for v in (1.0, 2.0, 4.0)]
    rows += [{"status": "finished", "k": 2, "m": 5.0}, {"status": "failed", "k": 2, "m": None}]
    g1, g2 = aggregate(rows, ["k"], "m")
    std = float(np.std([1.0, 2.0, 4.0], ddof=1))
    assert g1["count"] == 3 and g1["mean"] == pytest.approx(7 / 3) and g1["std"] == pytest.approx(std)
    assert g1["sem"] == pytest.approx(std / math.sqrt(3)) and g1["pm3"] == pytest.approx(3 * std / math.sqrt(3))
    assert g2["count"] == 1 and g2["failed"] == 1 and math.isnan(g2["std"])


def test_report_tables_and_plots(grid_sweep, tmp_path) -> None:
    _, result = grid_sweep
    page = write_sweep_report(result.folder, out=tmp_path / "rep")
    text = page.read_text()
    for m in METRICS:
        assert f"## {m}" in text
    assert "| model.beta | model.latent_dim | count | mean | std | SE | mean ± 3 SE |" in text
    assert text.count("| 0.01 | 3 | 2 |") == 4  # one row per group in each metric's table
    pngs = {p.name for p in (tmp_path / "rep").glob("*.png")}
    assert pngs == {"vs_model.beta.png", "vs_model.latent_dim.png", "train_vs_val_armse.png",
                    "train_vs_val_rate_bits.png"}
    assert all((tmp_path / "rep" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    one = write_sweep_report(result.folder, by=["model.latent_dim"], metrics=["val_armse"],
                             out=tmp_path / "rep2", plots=False).read_text()
    assert "| 2 | 4 |" in one and "| 3 | 4 |" in one and "train_armse" not in one


def test_cli_sweep_and_report(grid_sweep, tmp_path, data) -> None:
    app = typer.Typer()
    register(app)
    runner = CliRunner()
    path, result = grid_sweep
    out = runner.invoke(app, ["sweep", str(path), "--dry-run"])
    assert out.exit_code == 0, out.output
    assert "8 trials (4 settings x 2 seeds)" in out.output and "8 finished" in out.output
    assert "beta=0.01_latent_dim=3_seed=1: skip (finished)" in out.output
    bad = runner.invoke(app, ["sweep", str(path), "--set", "train.steps=11", "--dry-run"])
    assert bad.exit_code == 2 and "train.steps changed" in bad.output and "--out" in bad.output
    small = tmp_path / "one"
    ran = runner.invoke(app, ["sweep", str(path), "--out", str(small), "--seeds", "5,6", "--workers", "0",
                              "--set", "train.steps=3", "--no-progress"])
    assert ran.exit_code == 0, ran.output
    assert "8 finished" in ran.output and len(read_results(small)) == 8
    assert {r["seed"] for r in read_results(small)} == {5, 6}
    rep = runner.invoke(app, ["sweep-report", str(result.folder), "--by", "model.beta", "--metric", "val_armse",
                              "--out", str(tmp_path / "r")])
    assert rep.exit_code == 0 and "| model.beta | count |" in rep.output and (tmp_path / "r" / "report.md").exists()
    missing = runner.invoke(app, ["sweep-report", str(result.folder), "--by", "model.bta"])
    assert missing.exit_code == 2 and "swept keys: model.beta, model.latent_dim" in missing.output
    nothing = runner.invoke(app, ["sweep-report", str(tmp_path / "nowhere")])
    assert nothing.exit_code == 2 and "no results.csv" in nothing.output
    absent = runner.invoke(app, ["sweep", str(tmp_path / "absent.yaml")])
    assert absent.exit_code == 2 and "sweep file not found" in absent.output

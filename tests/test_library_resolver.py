"""One way to name a model (issue 18): every command that takes a model accepts a model folder, a
library entry folder or an entry name; the box belongs to the model wherever it is reached from;
model folders are portable; an explorer export reads back as (model, latent)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import wavy
from typer.testing import CliRunner

from demospace.api import train
from demospace.cli import app
from demospace.library import Library, LibraryError, SafetyError, SafetyLimits, check_latent, open_source
from demospace.library.source import load_source
from demospace.trained import load_model

runner = CliRunner()


def cli(*args: str, code: int = 0) -> str:
    res = runner.invoke(app, [*args], catch_exceptions=False)
    assert res.exit_code == code, res.output
    return res.output


def _pca(root: Path, data: str, out: str = "pca") -> Path:
    return train({"data": {"source": data, "n_steps": 50, "val_fraction": 0.25},
                  "model": {"family": "pca", "latent_dim": 2}, "train": {"progress": False}, "out": out})


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A PCA model trained with a *relative* data path from its own directory, and a library
    holding it as a validated entry 'wave' (workspace limit cutting part of the box)."""
    root = tmp_path_factory.mktemp("resolver")
    np.savez(root / "wavy.npz", train=wavy(steps=50).values)
    with pytest.MonkeyPatch.context() as m:
        m.chdir(root)
        folder = root / _pca(root, "wavy.npz", "runs/pca")
    lib = Library(root / "lib")
    lib.add(folder, task="draw a wave", name="wave")
    trained = load_model(folder)
    cand = lib.get("wave").box()
    z = np.random.default_rng(1).uniform(cand.lo, cand.hi, size=(2000, 2))
    y_hi = float(np.quantile(trained.decode(z)[:, :, 1].max(axis=1), 0.7))
    limits = SafetyLimits(workspace={"y": (-100.0, y_hi)}, max_speed=1000.0, duration=4.0)
    entry, _ = lib.validate("wave", limits, n_samples=2000)
    box = entry.box()
    outside = z[~box.contains(z)][0]
    return {"root": root, "folder": folder, "lib": lib, "box": box, "outside": outside, "limits": limits}


# --- one resolver ------------------------------------------------------------------------------
def test_every_model_command_takes_an_entry_name(setup: dict, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    lib = str(setup["lib"].root)
    facts = json.loads(cli("info", "wave", "--library", lib, "--json"))
    assert facts["family"] == "pca" and facts["model_id"] == "library:wave"
    assert facts["library_entry"]["validated"] and facts["library_entry"]["box"] == setup["box"].to_dict()
    assert "library entry 'wave'" in cli("info", "wave", "--library", lib)
    monkeypatch.setenv("DEMOSPACE_LIBRARY", lib)  # the default library
    assert json.loads(cli("info", "wave", "--json"))["model_id"] == "library:wave"
    entry_folder = str(setup["lib"].root / "wave")
    assert json.loads(cli("info", entry_folder, "--json"))["model_id"] == "library:wave"
    out = cli("evaluate", "wave", str(setup["root"] / "wavy.npz"), "--json", str(tmp_path / "ev.json"))
    assert "A-RMSE" in out and json.loads((tmp_path / "ev.json").read_text())["model"] == "library:wave"
    cli("sweep-latent", "wave", "--out", str(tmp_path / "sweep.png"))
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    cli("report", "wave", entry_folder, "--out", str(tmp_path / "rep"))
    assert (tmp_path / "rep" / "wave" / "index.html").exists() and (tmp_path / "rep" / "wave_1").exists()
    cli("sample", "wave", "--z", ",".join(map(str, setup["box"].centre)), "--out", str(tmp_path / "s.csv"))
    assert (tmp_path / "s.csv").read_text().startswith("sample,time_s(duration=4s),x,y")  # the entry's duration
    monkeypatch.chdir(tmp_path)
    assert "no such model folder" in cli("info", "nowhere", code=2)
    assert "Did you mean 'wave'" in cli("info", "wav", code=2)


def test_a_folder_without_config_is_named_as_such(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match="config.json"):
        open_source(tmp_path / "empty", tmp_path / "lib")


# --- the box belongs to the model --------------------------------------------------------------
def test_the_inner_model_folder_of_an_entry_opens_as_the_entry(setup: dict, tmp_path: Path) -> None:
    lib = setup["lib"]
    inner = lib.root / "wave" / "model"
    src = open_source(inner)  # no library given: found from the folder itself
    assert src.validated and src.entry is not None and src.entry.name == "wave"
    assert src.box == setup["box"] and src.limits == setup["limits"]
    with pytest.raises(SafetyError, match="outside the validated box of 'wave'"):
        check_latent(inner, setup["outside"])
    z = ",".join(f"{v:.6f}" for v in setup["outside"])
    by_name = cli("sample", "wave", "--library", str(lib.root), "--z", z, "--out", str(tmp_path / "a.csv"), code=2)
    by_folder = cli("sample", str(inner), "--z", z, "--out", str(tmp_path / "b.csv"), code=2)
    assert "outside the validated box" in by_name and "outside the validated box" in by_folder
    assert not (tmp_path / "a.csv").exists() and not (tmp_path / "b.csv").exists()
    # a copy of the model folder elsewhere is a plain folder again (no entry encloses it)
    copy = tmp_path / "model"
    shutil.copytree(inner, copy)
    assert not open_source(copy).validated


def test_search_stays_inside_a_validated_box() -> None:
    from demospace.latent_box import LatentBox
    from demospace.search.commands import _inside

    cut = _inside(LatentBox((-5.0, -5.0), (5.0, 0.5)), LatentBox((-1.0, -1.0), (1.0, 1.0)))
    assert cut == LatentBox((-1.0, -1.0), (1.0, 0.5))
    with pytest.raises(Exception, match="does not overlap"):
        _inside(LatentBox((2.0, 2.0), (3.0, 3.0)), LatentBox((-1.0, -1.0), (1.0, 1.0)))


# --- portable model folders --------------------------------------------------------------------
def test_a_relative_data_source_is_stored_absolute(setup: dict) -> None:
    raw = json.loads((setup["folder"] / "config.json").read_text())
    assert raw["data"]["source"] == str((setup["root"] / "wavy.npz").resolve())
    entry_cfg = json.loads((setup["lib"].root / "wave" / "model" / "config.json").read_text())
    assert entry_cfg["data"]["source"] == raw["data"]["source"]
    assert (setup["lib"].root / "wave" / "demos.npz").exists()


def test_old_folders_with_relative_sources_work_from_any_directory(setup: dict, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    old = tmp_path / "proj" / "runs" / "old"
    shutil.copytree(setup["folder"], old)
    shutil.copy(setup["root"] / "wavy.npz", tmp_path / "proj" / "wavy.npz")
    cfg = json.loads((old / "config.json").read_text())
    cfg["data"]["source"] = "wavy.npz"  # relative to where training ran (tmp_path/proj), as old folders hold it
    (old / "config.json").write_text(json.dumps(cfg))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    trained = load_model(old)
    assert trained.config["data"]["source"] == str((tmp_path / "proj" / "wavy.npz").resolve())
    cli("report", str(old), "--out", str(tmp_path / "rep"))
    assert (tmp_path / "rep" / "reconstructions.png").exists()
    entry = Library(tmp_path / "lib").add(old, task="old folder", name="old")
    assert (entry.path / "demos.npz").exists()
    assert json.loads((entry.model_folder / "config.json").read_text())["data"]["source"] == str(
        (tmp_path / "proj" / "wavy.npz").resolve())


def test_a_missing_data_source_is_a_warning_naming_the_path(setup: dict, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    from demospace.explore import Explorer

    moved = tmp_path / "moved"
    shutil.copytree(setup["folder"], moved)
    gone = tmp_path / "gone" / "wavy.npz"
    cfg = json.loads((moved / "config.json").read_text())
    cfg["data"]["source"] = str(gone)
    (moved / "config.json").write_text(json.dumps(cfg))
    monkeypatch.chdir(tmp_path)
    out = cli("report", str(moved), "--out", str(tmp_path / "rep"))
    assert "warning:" in out and str(gone) in out and "does not exist" in out
    assert (tmp_path / "rep" / "index.html").exists() and not (tmp_path / "rep" / "reconstructions.png").exists()
    assert "does not exist" in (tmp_path / "rep" / "index.html").read_text()
    out = cli("library", "add", str(moved), "--task", "moved", "--name", "moved", "--library", str(tmp_path / "lib"))
    assert "added 'moved'" in out and "warning:" in out and str(gone) in out
    assert len([line for line in out.splitlines() if line.startswith("warning:")]) == 1
    ex = Explorer(moved, export_dir=tmp_path / "ex")
    assert ex.demo_values is None and len(ex.warnings) == 1 and str(gone) in ex.warnings[0]
    with pytest.warns(UserWarning, match="does not exist"):
        Library(tmp_path / "lib2").add(moved, task="moved", name="moved")


# --- explorer exports read back ----------------------------------------------------------------
def test_an_explorer_export_reads_back_as_model_and_latent(setup: dict, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    from demospace.explore import Explorer, is_export, read_export

    lib = setup["lib"]
    z = setup["box"].centre
    ex = Explorer("wave", library=lib, export_dir=tmp_path / "exports")
    files = ex.export(z)["files"]
    plain = Explorer(setup["folder"], export_dir=tmp_path / "exports").export(z)["files"]
    monkeypatch.chdir(tmp_path)  # another directory, no --library: the JSON names its library
    for path in (files["json"], files["csv"]):
        assert is_export(path)
        src, zz = read_export(path, library=lib if path.endswith(".csv") else None)
        assert src.validated and src.entry is not None and src.entry.name == "wave"
        np.testing.assert_allclose(zz, z, atol=1e-9)
    src, zz = read_export(plain["json"])
    assert not src.validated and src.model_folder.resolve() == setup["folder"].resolve()
    src, zz = read_export(plain["csv"])
    np.testing.assert_allclose(zz, z, atol=1e-9)
    # a different trajectory than the model decodes: another model under that name
    doc = json.loads(Path(files["json"]).read_text())
    doc["trajectory"][10][0] += 0.5
    (tmp_path / "tampered.json").write_text(json.dumps(doc))
    with pytest.raises(SafetyError, match="no longer decodes"):
        read_export(tmp_path / "tampered.json")
    (tmp_path / "other.json").write_text(json.dumps({"kind": "something"}))
    with pytest.raises(Exception, match="not an explorer export"):
        read_export(tmp_path / "other.json")
    with pytest.raises(LibraryError, match="no such model folder"):
        open_source("gone", lib)


def test_load_source_gives_the_model_too(setup: dict) -> None:
    src, trained = load_source("wave", setup["lib"])
    assert src.validated and trained.latent_dim == 2 and trained.family == "pca"


# --- the validated box holds on every path (an independent review, 2026-12-24) -------------------------------
def _copy_library(setup: dict, tmp_path: Path) -> Library:
    dst = tmp_path / "lib"
    shutil.copytree(setup["lib"].root, dst)
    return Library(dst)


def test_a_lost_validation_report_is_an_error_not_an_unvalidated_entry(setup: dict, tmp_path: Path) -> None:
    lib = _copy_library(setup, tmp_path)
    shutil.rmtree(lib.root / "wave" / "validation")
    with pytest.raises(LibraryError, match="validation report of 'wave' is missing"):
        open_source("wave", lib)
    with pytest.raises(LibraryError, match="library validate wave"):
        check_latent("wave", setup["outside"], lib)
    assert "report lost" in cli("library", "list", "--library", str(lib.root))
    assert "is missing" in cli("sample", "wave", "--library", str(lib.root), "--out", str(tmp_path / "s.csv"), code=2)
    assert not (tmp_path / "s.csv").exists()


def test_an_export_of_an_entry_never_opens_a_folder_of_the_same_name(setup: dict, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from demospace.explore import ExplorerError, read_export

    lib = _copy_library(setup, tmp_path)
    files = __import__("demospace.explore", fromlist=["Explorer"]).Explorer(
        "wave", library=lib, export_dir=tmp_path / "exports").export(setup["box"].centre)["files"]
    shutil.copytree(setup["folder"], tmp_path / "wave")  # the unvalidated training run, under the entry's name
    monkeypatch.chdir(tmp_path)
    src, _ = read_export(files["json"])
    assert src.validated and src.entry is not None and src.entry.path.resolve() == (lib.root / "wave").resolve()
    lib.remove("wave")  # the entry is gone: refused, not replaced by the folder
    with pytest.raises(ExplorerError, match="does not hold"):
        read_export(files["json"])


def test_allow_outside_box_still_checks_the_trajectory_limits(setup: dict) -> None:
    trained = load_model(setup["folder"])
    roles = list(trained.normalizer.roles_)
    from demospace.latent_box import default_box
    from demospace.library.safety import trajectory_failures

    cand = default_box(setup["folder"], 2)[0]  # the candidate box the validation shrank
    zs = np.random.default_rng(2).uniform(cand.lo, cand.hi, size=(2000, 2))
    zs = zs[~setup["box"].contains(zs)]
    traj = trained.decode(zs)
    failing = [bool(trajectory_failures(tr, trained.channels, roles, setup["limits"])) for tr in traj]
    fails = [z for z, f in zip(zs, failing, strict=True) if f]
    passes = [z for z, f in zip(zs, failing, strict=True) if not f]
    assert fails and passes
    with pytest.raises(SafetyError, match="outside the validated box"):
        check_latent("wave", passes[0], setup["lib"])
    outside = check_latent("wave", passes[0], setup["lib"], allow_outside_box=True)
    assert outside and all("<" in v or ">" in v for v in outside)  # returned for the caller to record
    with pytest.raises(SafetyError, match="the trajectory"):
        check_latent("wave", fails[0], setup["lib"], allow_outside_box=True)
    assert check_latent("wave", setup["box"].centre, setup["lib"]) == []


def test_playing_a_validated_motion_faster_than_validated_is_refused(setup: dict, tmp_path: Path) -> None:
    from demospace.explore import Explorer

    with pytest.raises(SafetyError, match="shorter than the 4 s"):
        Explorer("wave", library=setup["lib"], duration=1.0, demos=False)
    assert Explorer("wave", library=setup["lib"], duration=8.0, demos=False).duration == 8.0  # slower is safe
    lib = str(setup["lib"].root)
    out = cli("sample", "wave", "--library", lib, "--duration", "2", "--out", str(tmp_path / "fast.csv"), code=2)
    assert "shorter than the 4 s" in out and not (tmp_path / "fast.csv").exists()
    cli("sample", "wave", "--library", lib, "--duration", "6", "--out", str(tmp_path / "slow.csv"))


@pytest.mark.parametrize(("key", "value"), [("channels", 5), ("library", 7), ("trajectory", "x"), ("time", {})])
def test_a_malformed_export_file_is_one_clear_error(setup: dict, tmp_path: Path, key: str, value: object) -> None:
    from demospace.explore import Explorer, ExplorerError, read_export

    files = Explorer("wave", library=setup["lib"], export_dir=tmp_path / "ex", demos=False).export(
        setup["box"].centre, ["json"])["files"]
    doc = json.loads(Path(files["json"]).read_text())
    doc[key] = value
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ExplorerError, match=f"{key} must be"):
        read_export(tmp_path / "bad.json")

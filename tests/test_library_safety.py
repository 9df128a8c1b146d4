"""Safety checks fail closed (issue 18): NaN compares false with every limit, so a non-finite
trajectory must fail every check; a model with non-finite weights is refused by loading, `library
add`, `library validate`, `sample`, the explorer and `export-onnx`; validation says it checks the
path and that the planner owns timing; what people read is in physical units."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from demospace.cli import app
from demospace.errors import CheckpointError
from demospace.latent_box import LatentBox
from demospace.library import (
    Library,
    SafetyError,
    SafetyLimits,
    evaluate_limits,
    trajectory_failures,
    validate_decoder,
    validate_model,
)
from demospace.trained import load_model

runner = CliRunner()
ROLES = ["position", "position"]
T = np.linspace(0, 1, 20)


def cli(*args: str, code: int = 0) -> str:
    res = runner.invoke(app, [*args], catch_exceptions=False)
    assert res.exit_code == code, res.output
    return res.output


@pytest.fixture
def model(pca_wavy: Path) -> Path:
    return pca_wavy


def _poison(folder: Path) -> str:
    """Write NaN into the first floating tensor of folder/weights.safetensors; returns its name."""
    path = folder / "weights.safetensors"
    tensors = load_file(str(path))
    name = sorted(k for k, v in tensors.items() if v.is_floating_point())[0]
    tensors[name] = torch.full_like(tensors[name], float("nan"))
    save_file(tensors, str(path))
    return name


# --- the checks ---------------------------------------------------------------------------------
def test_a_non_finite_trajectory_fails_every_limit() -> None:
    traj = np.stack([np.stack([T, T], axis=1)] * 3)
    traj[1, 5, 0] = np.nan  # one NaN in x
    traj[2, 3, 1] = np.inf
    lim = SafetyLimits(workspace={"x": (-1.0, 2.0)}, max_speed=100.0, max_accel=1e6, duration=1.0)
    ratios = evaluate_limits(traj, ["x", "y"], ROLES, lim)
    assert set(ratios) == {"workspace", "speed", "acceleration", "finite"}
    for k, r in ratios.items():
        assert r[0] <= 1, k
        assert r[1] == np.inf and r[2] == np.inf, k
    # a NaN in a channel no limit looks at still fails (finite)
    only_y = np.stack([T, T], axis=1)[None].copy()
    only_y[0, 4, 1] = np.nan
    ratios = evaluate_limits(only_y, ["x", "y"], ROLES, SafetyLimits(workspace={"x": (-1.0, 2.0)}))
    assert ratios["workspace"][0] > 1 and ratios["finite"][0] > 1
    assert trajectory_failures(only_y[0], ["x", "y"], ROLES, lim) == ["holds NaN or inf values"]


def test_limits_that_cannot_be_checked_are_refused_not_passed() -> None:
    from demospace.library.errors import LimitsError

    fast = np.stack([T, T], axis=1) * 100.0  # 141 m/s over 1 s
    speed = SafetyLimits(max_speed=0.01, duration=1.0)
    assert trajectory_failures(fast, ["x", "y"], ROLES, speed)  # caught with position channels ...
    with pytest.raises(LimitsError, match="need position channels"):  # ... refused without, never 0 m/s
        evaluate_limits(fast, ["x", "y"], ["other", "other"], speed)
    with pytest.raises(LimitsError, match="1 timestep"):
        evaluate_limits(fast[:1], ["x", "y"], ROLES, speed)
    with pytest.raises(LimitsError, match="acceleration limit needs at least 3"):
        evaluate_limits(fast[:2], ["x", "y"], ROLES, SafetyLimits(max_accel=1.0, duration=1.0))
    with pytest.raises(LimitsError, match="2 channels"):
        evaluate_limits(fast[:, :1], ["x", "y"], ROLES, speed)


def test_validating_a_decoder_of_nan_reports_100_percent_and_no_box() -> None:
    def nan_decoder(z: np.ndarray) -> np.ndarray:
        return np.full((len(z), len(T), 2), np.nan)

    with pytest.raises(SafetyError, match=r"no validated box.*finite 100\.00 %.*any 100\.00 %"):
        validate_decoder(nan_decoder, ["x", "y"], ROLES, SafetyLimits(workspace={"x": (-1.0, 2.0)}),
                         LatentBox((-1.0, -1.0), (1.0, 1.0)), n_samples=200)


def test_validate_model_with_nan_weights_in_memory_fails(model: Path) -> None:
    trained = load_model(model)
    with torch.no_grad():
        next(iter(trained.model.buffers())).fill_(float("nan"))
    with pytest.raises(SafetyError, match=r"workspace 100\.00 %"):
        validate_model(trained, SafetyLimits(workspace={"x": (-100.0, 100.0)}), trained.default_box()[0],
                       n_samples=200)


# --- a NaN-weight model is refused everywhere ----------------------------------------------------
def test_a_nan_weight_model_is_refused_everywhere(model: Path, tmp_path: Path) -> None:
    from demospace.explore import Explorer

    bad = tmp_path / "bad"
    shutil.copytree(model, bad)
    tensor = _poison(bad)
    with pytest.raises(CheckpointError, match=rf"weights\.safetensors: tensor '{tensor}' holds"):
        load_model(bad)
    lib = str(tmp_path / "lib")
    out = cli("library", "add", str(bad), "--task", "bad", "--library", lib, code=2)
    assert "weights.safetensors" in out and tensor in out
    # an entry whose weights went bad after it was added
    cli("library", "add", str(model), "--task", "good", "--name", "wave", "--library", lib)
    _poison(Path(lib) / "wave" / "model")
    out = cli("library", "validate", "wave", "--workspace", "x=-100:100", "--samples", "200", "--library", lib,
              code=2)
    assert tensor in out and "validated box" not in out
    assert not Library(lib).get("wave").validated
    for args in (["sample", "wave", "--library", lib, "--out", str(tmp_path / "s.csv")],
                 ["sample", str(bad), "--out", str(tmp_path / "s.csv")],
                 ["export-onnx", "wave", "--library", lib, "--out", str(tmp_path / "w.onnx")],
                 ["explore", str(bad), "--port", "0"]):
        out = cli(*args, code=2)
        assert tensor in out and "Traceback" not in out, args
    assert not (tmp_path / "s.csv").exists() and not (tmp_path / "w.onnx").exists()
    with pytest.raises(CheckpointError, match=tensor):
        Explorer(bad)


def test_the_explorer_refuses_to_show_a_nan_motion(model: Path, tmp_path: Path) -> None:
    from demospace.explore import Explorer, RequestError

    ex = Explorer(model, export_dir=tmp_path / "ex")
    z = ex.box.centre
    assert ex.decode(z)["trajectory"]
    with torch.no_grad():
        next(iter(ex.trained.model.buffers())).fill_(float("nan"))
    for call in (ex.decode, ex.export):
        with pytest.raises(RequestError, match="NaN or inf") as err:
            call(z)
        assert err.value.status == 422
    assert not (tmp_path / "ex").exists()


# --- validation says what it checks --------------------------------------------------------------
def test_validation_checks_the_path_and_leaves_timing_to_the_planner(model: Path, tmp_path: Path) -> None:
    lib = str(tmp_path / "lib")
    cli("library", "add", str(model), "--task", "wave", "--name", "wave", "--library", lib)
    out = cli("library", "validate", "wave", "--workspace", "x=-100:100", "--max-speed", "1000", "--duration", "4",
              "--samples", "500", "--library", lib)
    assert "max speed 1000 m/s" in out and "units/s" not in out
    assert "timing: checked on the decoded path" in out and "robot plan" in out and "nominal uniform 4 s" in out
    report = json.loads((Path(lib) / "wave" / "validation" / "report.json").read_text())
    t = report["timing"]
    assert t["mode"] == "path" and t["path_checks"] == ["finite", "workspace"]
    assert t["nominal_timing_checks"] == ["speed"] and t["nominal_duration_s"] == 4.0
    assert "robot plan" in t["execution_timing"]
    assert "finite" in report["failure_fraction"]
    shown = cli("library", "show", "wave", "--library", lib)
    assert "timing: checked on the decoded path" in shown and "m/s" in shown
    help_text = cli("library", "validate", "--help")
    assert "m/s" in help_text and "units/s" not in help_text


# --- physical units ------------------------------------------------------------------------------
def test_a_rmse_in_millimetres_where_the_normaliser_knows_the_scale() -> None:
    from demospace.data import Normalizer
    from demospace.evaluation import mm_per_unit, with_millimetres

    rng = np.random.default_rng(0)
    quat = rng.normal(size=(6, 10, 4))
    pose = np.concatenate([rng.normal(size=(6, 10, 3)) * 0.05, quat / np.linalg.norm(quat, axis=-1, keepdims=True)], -1)
    norm = Normalizer().fit(pose, ["x", "y", "z", "rw", "rx", "ry", "rz"])  # poses: metres by convention
    assert mm_per_unit(norm) == pytest.approx(1000 / norm.factor_)
    scores = with_millimetres({"splits": {"val": {"n": 2, "armse": 0.1, "rmse": 0.2}}}, norm)
    assert scores["splits"]["val"]["armse_mm"] == pytest.approx(100 / norm.factor_)
    x = pose[..., :2]
    assert mm_per_unit(Normalizer().fit(x, ["x", "y"])) is None  # positions alone: no stated unit (LASA)
    assert mm_per_unit(Normalizer().fit(x, ["x", "gripper"])) is None  # an "other" channel: no one scale


def test_evaluate_claims_no_mm_for_unknown_units_and_sample_writes_seconds(model: Path, tmp_path: Path) -> None:
    out = cli("evaluate", str(model), str(json.loads((model / "config.json").read_text())["data"]["source"]))
    assert "A-RMSE" in out and "A-RMSE mm" not in out  # 2-D paths of unknown unit: no millimetres claimed
    cli("sample", str(model), "--z", "0,0", "--z", "0.1,0", "--duration", "2.5", "--out", str(tmp_path / "s.csv"))
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert rows[0] == "sample,time_s(duration=2.5s),x,y,z1,z2" and len(rows) == 1 + 2 * 50
    assert float(rows[50].split(",")[1]) == pytest.approx(2.5) and float(rows[1].split(",")[1]) == 0.0
    cli("sample", str(model), "--out", str(tmp_path / "s.npz"))
    with np.load(tmp_path / "s.npz") as f:
        assert float(f["duration_s"]) == 1.0 and f["times"][-1] == pytest.approx(1.0)
    assert "--duration" in cli("sample", str(model), "--duration", "-1", "--out", str(tmp_path / "x.csv"), code=2)

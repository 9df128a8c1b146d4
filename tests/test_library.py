"""Model library: latent boxes, safety limits, box shrinking, the registry, check_latent, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from conftest import wavy
from typer.testing import CliRunner

from demospace.api import train
from demospace.library import (
    LatentBox,
    Library,
    LibraryError,
    LimitsError,
    SafetyError,
    SafetyLimits,
    check_latent,
    default_box,
    evaluate_limits,
    open_source,
    validate_decoder,
)
from demospace.library.validate import sample_box, shrink_box
from demospace.trained import load_model

SMALL = {"g_hidden": [32, 32], "t_hidden": [16], "m": 8, "k": 10, "enc_channels": [8, 8, 8, 8],
         "temporal_channels": [8, 8, 8, 8, 8, 8]}


def tiny_model(folder: Path, data: Path, steps: int = 10) -> Path:
    return train({"data": {"source": str(data), "val_fraction": 0.25},
                  "model": {"family": "timewarp_vae", "latent_dim": 2, **SMALL},
                  "train": {"steps": steps, "batch_size": 8, "lr": 1e-3, "progress": False, "tensorboard": False},
                  "out": str(folder)})


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lib_model")
    np.savez(root / "wavy.npz", train=wavy().values)
    return tiny_model(root / "tw", root / "wavy.npz")


# --- an analytic decoder: x(t) = z1 t, y(t) = z2 sin(pi t) + z3 t --------------------------------
T = np.linspace(0, 1, 50)
ROLES = ["position", "position"]


def analytic(z: np.ndarray) -> np.ndarray:
    return np.stack([z[:, :1] * T, z[:, 1:2] * np.sin(np.pi * T) + z[:, 2:3] * T], axis=-1)


def test_sampling_covers_the_box_with_grid_random_and_centre() -> None:
    box = LatentBox((-1.0, 0.0, 2.0), (1.0, 1.0, 4.0))
    z = sample_box(box, 10_000, np.random.default_rng(0))
    assert len(z) >= 10_000 and box.contains(z).all()
    assert np.allclose(z[0], box.centre)
    for j in range(3):  # the grid reaches both faces
        assert np.isclose(z[:, j].min(), box.lower[j]) and np.isclose(z[:, j].max(), box.upper[j])
    high = LatentBox((-1.0,) * 16, (1.0,) * 16)  # 2^16 > n/2: axis sweeps instead of a full grid
    assert len(sample_box(high, 10_000, np.random.default_rng(0))) >= 10_000


def test_one_sided_failure_costs_only_that_face() -> None:
    limits = SafetyLimits(workspace={"x": (-10.0, 1.0)})  # fails exactly where z1 > 1
    box = LatentBox((-3.0,) * 3, (3.0,) * 3)
    res = validate_decoder(analytic, ["x", "y"], ROLES, limits, box, n_samples=10_000, seed=0)
    assert res.failure_fraction["workspace"] == pytest.approx(2 / 6, abs=0.03)
    lo, hi = res.validated.lo, res.validated.hi
    assert 0.9 < hi[0] <= 1.0  # the true boundary, less the 1 % margin at most
    assert np.allclose(lo, -3.0) and np.allclose(hi[1:], 3.0)
    assert res.rounds[-1]["failures"]["any"] == 0 and res.rounds[-1]["samples"] >= 10_000
    fresh = np.random.default_rng(5).uniform(lo, hi, size=(20_000, 3))
    assert (evaluate_limits(analytic(fresh), ["x", "y"], ROLES, limits)["workspace"] <= 1).all()
    d = res.to_dict()
    assert d["shrunk"] and d["passed_final_round"] and 0.6 < d["volume_fraction"] < 0.7
    json.dumps(d)


def test_speed_and_acceleration_limits_use_the_duration() -> None:
    z = np.array([[2.0, 0.0, 0.0]])  # x goes 0 -> 2 at constant speed
    lim = SafetyLimits(max_speed=1.0, max_accel=1.0, duration=1.0)
    r = evaluate_limits(analytic(z), ["x", "y"], ROLES, lim)
    assert r["speed"][0] == pytest.approx(2.0) and r["acceleration"][0] == pytest.approx(0.0, abs=1e-9)
    assert evaluate_limits(analytic(z), ["x", "y"], ROLES, SafetyLimits(max_speed=1.0, duration=4.0))[
        "speed"][0] == pytest.approx(0.5)


def test_orientation_cone() -> None:
    roles = ["position"] * 3 + ["quaternion"] * 4
    chans = ["x", "y", "z", "rw", "rx", "ry", "rz"]
    traj = np.zeros((2, 5, 7))
    traj[0, :, 3] = 1.0  # identity: tool z stays up
    half = np.radians(60) / 2  # 60 deg about x
    traj[1, :, 3], traj[1, :, 4] = np.cos(half), np.sin(half)
    lim = SafetyLimits(cone_axis=(0, 0, 1), cone_angle=45)
    ratio = evaluate_limits(traj, chans, roles, lim)["orientation"]
    assert ratio[0] == pytest.approx(0.0, abs=1e-6) and ratio[1] == pytest.approx(60 / 45)


def test_shrinking_around_a_failing_centre_is_an_error() -> None:
    box = LatentBox((-1.0, -1.0), (1.0, 1.0))
    with pytest.raises(SafetyError, match="centre"):
        shrink_box(box, np.array([[0.0, 0.0]]))


@pytest.mark.parametrize(("raw", "match"), [
    ({"max_speed": 1.0}, "duration"),
    ({"workspace": {"x": [1, 0]}}, "min < max"),
    ({"cone_axis": [0, 0, 1]}, "both"),
    ({"cone_axis": [0, 0, 0], "cone_angle": 10}, "non-zero"),
    ({"max_sped": 1.0}, "unknown"),
    ({"max_speed": -1, "duration": 1}, "positive"),
])
def test_bad_limits_are_refused_with_the_key(raw: dict, match: str) -> None:
    with pytest.raises(LimitsError, match=match):
        SafetyLimits.from_dict(raw)


def test_limits_must_fit_the_model_channels() -> None:
    with pytest.raises(LimitsError, match="no channel 'z'"):
        SafetyLimits(workspace={"z": (0, 1)}).check_channels(["x", "y"], ROLES)
    with pytest.raises(LimitsError, match="quaternion"):
        SafetyLimits(cone_axis=(0, 0, 1), cone_angle=30).check_channels(["x", "y"], ROLES)


def test_default_box_is_three_sigma_of_the_training_latents(model: Path) -> None:
    stats = json.loads((model / "metrics.json").read_text())["latent"]
    box, note = default_box(model, 2)
    assert np.allclose(box.lo, np.asarray(stats["mean"]) - 3 * np.asarray(stats["std"]))
    assert np.allclose(box.hi, np.asarray(stats["mean"]) + 3 * np.asarray(stats["std"]))
    assert "training embeddings" in note


def _workspace_cutting(trained, box: LatentBox, quantile: float = 0.6) -> SafetyLimits:
    """An x limit that the decoder leaves for part of the box (at the given quantile of max x)."""
    z = np.random.default_rng(1).uniform(box.lo, box.hi, size=(2000, box.dim))
    xmax = trained.decode(z)[:, :, 0].max(axis=1)
    lo = float(trained.decode(z)[:, :, 0].min()) - 1.0
    return SafetyLimits(workspace={"x": (lo, float(np.quantile(xmax, quantile)))})


def test_library_validation_shrinks_the_box_and_refuses_outside(model: Path, tmp_path: Path) -> None:
    lib = Library(tmp_path / "lib")
    entry = lib.add(model, task="Draw a wave", tags=["toy", "2d"], name="wave")
    assert (entry.path / "demos.npz").exists() and not entry.validated
    trained = load_model(entry.model_folder)
    candidate = entry.box()
    limits = _workspace_cutting(trained, candidate)
    entry, result = lib.validate("wave", limits, n_samples=10_000)
    assert result.failure_fraction["workspace"] > 0.1
    box = entry.box()
    assert box != candidate and box.volume_fraction(candidate) < 0.95
    assert (candidate.lo <= box.lo + 1e-12).all() and (box.hi <= candidate.hi + 1e-12).all()
    # every fresh sample inside the validated box meets the limit
    fresh = np.random.default_rng(7).uniform(box.lo, box.hi, size=(3000, 2))
    roles = trained.normalizer.roles_
    assert (evaluate_limits(trained.decode(fresh), trained.channels, roles, limits)["workspace"] <= 1).all()
    report = json.loads(entry.report_path.read_text())
    assert report["validated_box"] == box.to_dict() and report["failure_fraction"]["workspace"] > 0.1
    assert (entry.report_path.parent / "regions.png").stat().st_size > 5000
    # outside: refused, naming the bound; inside: fine
    check_latent("wave", box.centre, library=lib)
    removed = np.random.default_rng(3).uniform(candidate.lo, candidate.hi, size=(4000, 2))
    outside = removed[~box.contains(removed)]
    with pytest.raises(SafetyError, match="outside the validated box of 'wave'"):
        check_latent(entry.path, outside[0], library=lib)
    with pytest.raises(SafetyError, match="latent dimensions"):
        check_latent("wave", [0.0, 0.0, 0.0], library=lib)
    with pytest.raises(SafetyError, match="NaN"):
        check_latent("wave", [float("nan"), 0.0], library=lib)
    # a plain model folder has no validated box: nothing to refuse
    check_latent(model, outside[0])
    src = open_source("wave", lib)
    assert src.validated and src.limits == limits and src.model_id == "library:wave"
    # `demospace sample` honours the box: refused outside, --random draws inside it
    from typer.testing import CliRunner

    from demospace.cli import app

    runner = CliRunner()
    z_out = ",".join(f"{v:.6f}" for v in outside[0])
    res = runner.invoke(app, ["sample", str(entry.path), "--z", z_out, "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 2 and "outside the validated box" in res.output
    res = runner.invoke(app, ["sample", str(entry.path), "--random", "20", "--out", str(tmp_path / "in.npz")])
    assert res.exit_code == 0, res.output
    with np.load(tmp_path / "in.npz") as f:
        assert box.contains(f["z"]).all()


def test_registry_add_list_search_show_remove(model: Path, tmp_path: Path) -> None:
    lib = Library(tmp_path / "lib")
    lib.add(model, task="pick up banana slice", tags=["food", "fork"], name="banana")
    lib.add(model, task="scrape a bowl", tags=["food"], name="bowl")
    assert lib.names() == ["banana", "bowl"]
    assert [e.name for e in lib.search("BANANA")] == ["banana"]
    assert [e.name for e in lib.search(tags=["food"])] == ["banana", "bowl"]
    assert [e.name for e in lib.search("slice", tags=["fork"])] == ["banana"]
    assert lib.search("wavy.npz")  # the dataset is searchable too
    assert lib.search("nothing like this") == []
    with pytest.raises(LibraryError, match="already exists"):
        lib.add(model, task="again", name="banana")
    with pytest.raises(LibraryError, match="entry name"):
        lib.add(model, task="bad", name="Bad Name!")
    with pytest.raises(LibraryError, match="--task"):
        lib.add(model, task="  ", name="x")
    with pytest.raises(LibraryError, match="Did you mean 'banana'"):
        lib.get("banan")
    lib.remove("bowl")
    assert lib.names() == ["banana"] and not any(p.name.startswith(".") for p in lib.root.iterdir())
    e = lib.get("banana")
    assert e.family == "timewarp_vae" and e.latent_dim == 2 and e.tags == ["food", "fork"]
    assert sorted(p.name for p in e.model_folder.iterdir()) == ["config.json", "log.jsonl", "metrics.json",
                                                                "normalizer.json", "weights.safetensors"]


def test_cli_commands(model: Path, tmp_path: Path) -> None:
    from demospace.library.commands import register

    app = typer.Typer()
    register(app)
    runner = CliRunner()
    lib = str(tmp_path / "lib")

    def run(*args: str, code: int = 0) -> str:
        res = runner.invoke(app, [*args], catch_exceptions=False)
        assert res.exit_code == code, res.output
        return res.output

    assert "added 'wave'" in run("library", "add", str(model), "--task", "draw a wave", "--tag", "toy,2d",
                                 "--name", "wave", "--library", lib)
    assert "wave" in run("library", "list", "--library", lib)
    assert "wave" in run("library", "search", "draw", "--tag", "toy", "--library", lib)
    assert "no matching" in run("library", "search", "--tag", "robot", "--library", lib)
    limits = tmp_path / "limits.yaml"
    limits.write_text("workspace: {x: [-100, 100]}\nmax_speed: 1000\nduration: 5\n")
    out = run("library", "validate", "wave", "--limits", str(limits), "--samples", "2000", "--library", lib)
    assert "validated box" in out and "100.0 % of the volume" in out
    shown = json.loads(run("library", "show", "wave", "--json", "--library", lib))
    assert shown["report"]["limits"]["max_speed"] == 1000 and shown["validation"]
    assert "error:" in run("library", "validate", "wave", "--max-speed", "1", "--library", lib, code=2)
    assert "Did you mean" in run("library", "show", "wav", "--library", lib, code=2)
    assert "removed" in run("library", "remove", "wave", "--library", lib)


def test_quaternion_order_follows_the_channel_names() -> None:
    from demospace.data.channels import quaternion_order

    roles = ["position"] * 3 + ["quaternion"] * 4
    assert quaternion_order(["x", "y", "z", "rw", "rx", "ry", "rz"], roles) == [3, 4, 5, 6]
    assert quaternion_order(["x", "y", "z", "qx", "qy", "qz", "qw"], roles) == [6, 3, 4, 5]
    assert quaternion_order(["x", "y", "z", "quat[0]", "quat[1]", "quat[2]", "quat[3]"], roles) == [3, 4, 5, 6]
    assert quaternion_order(["x", "y"], ["position"] * 2) is None
    # the cone check gives the same answer in both layouts
    half = np.radians(60) / 2
    wxyz = np.zeros((1, 3, 7))
    wxyz[0, :, 3], wxyz[0, :, 4] = np.cos(half), np.sin(half)
    xyzw = wxyz[..., [0, 1, 2, 4, 5, 6, 3]]
    lim = SafetyLimits(cone_axis=(0, 0, 1), cone_angle=45)
    a = evaluate_limits(wxyz, ["x", "y", "z", "rw", "rx", "ry", "rz"], roles, lim)["orientation"]
    b = evaluate_limits(xyzw, ["x", "y", "z", "rx", "ry", "rz", "rw"], roles, lim)["orientation"]
    assert a == pytest.approx(b) and a[0] == pytest.approx(60 / 45)

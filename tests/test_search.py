"""Latent search (demospace.search): known optima, box handling, physical units, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from demospace.api import train as api_train
from demospace.latent_box import LatentBox, LatentBoxError
from demospace.search import SearchError, objectives, search_latent
from demospace.search.commands import register
from demospace.trained import load_model

CHANNELS = ["x", "y", "z", "rw", "rx", "ry", "rz"]
#: the long axis of the toy forks below (ToyDecoder, LeaningFork): body y, not the fork_yarn reading's body -z
BODY_Y = (0.0, 1.0, 0.0)


class ToyDecoder:
    """z (B, 2) -> (B, 10, 7): start position A z + b moving 0.1 m in x; the fork (body y)
    rotated about world x by phi = 20 + 15 z0 degrees, so its tilt off vertical is 90 - phi."""

    latent_dim = 2

    def __call__(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        t = torch.linspace(0, 1, 10) if t is None else t
        a = torch.tensor([[0.1, 0.02], [0.0, 0.05], [0.03, -0.01]])
        start = z @ a.T + torch.tensor([0.4, 0.6, 0.1])
        pos = start[:, None, :] + 0.1 * t[None, :, None] * torch.tensor([1.0, 0.0, 0.0])
        phi = torch.deg2rad(20 + 15 * z[:, 0])
        quat = torch.stack([torch.cos(phi / 2), torch.sin(phi / 2), 0 * phi, 0 * phi], -1)
        return torch.cat([pos, quat[:, None, :].expand(-1, len(t), -1)], dim=-1)


def test_tilt_of_known_rotations() -> None:
    for deg in (0.0, 30.0, 45.0, 60.0, 90.0):
        h = math.radians(deg) / 2
        q = torch.tensor([[math.cos(h), math.sin(h), 0.0, 0.0]], dtype=torch.float64)  # about world x
        assert float(objectives.tilt_degrees(q, axis=(0, 0, 1))) == pytest.approx(deg, abs=1e-6)
        assert float(objectives.tilt_degrees(q, axis=(0, 1, 0))) == pytest.approx(90 - deg, abs=1e-6)
    flipped = torch.tensor([[0.0, 1.0, 0.0, 0.0]])  # 180 deg: pointing down is 0 deg off vertical as a line
    assert float(objectives.tilt_degrees(flipped, axis=(0, 0, 1))) == pytest.approx(0, abs=1e-4)
    assert float(objectives.tilt_degrees(flipped, axis=(0, 0, 1), line=False)) == pytest.approx(180, abs=1e-3)


def test_search_finds_a_known_start_position() -> None:
    dec = ToyDecoder()
    z_true = torch.tensor([[0.7, -1.2]])
    target = dec(z_true)[0, 0, :3].tolist()
    res = search_latent(dec, objectives.start_position(target, CHANNELS), LatentBox([-2, -2], [2, 2]),
                        restarts=4, steps=400, seed=0)
    assert np.allclose(res.z, z_true.numpy()[0], atol=2e-3)
    assert res.value < 1e-7 and res.trajectory.shape == (10, 7)


@pytest.mark.parametrize("tilt", [30.0, 45.0, 60.0])
def test_search_finds_a_start_tilt(tilt: float) -> None:
    res = search_latent(ToyDecoder(), objectives.start_tilt(tilt, CHANNELS, BODY_Y), LatentBox([-3, -1], [3, 1]),
                        restarts=8, steps=300, seed=1)
    assert res.z[0] == pytest.approx((90 - tilt - 20) / 15, abs=1e-3)
    q = torch.as_tensor(res.trajectory[None, 0, 3:])
    assert float(objectives.tilt_degrees(q, BODY_Y)) == pytest.approx(tilt, abs=0.02)


def test_optimum_outside_the_box_stops_at_its_boundary_and_runs_are_seeded() -> None:
    dec = ToyDecoder()
    goal = objectives.start_tilt(5.0, CHANNELS, BODY_Y)  # needs z0 = 4.33, the box allows 2
    box = LatentBox([-2, -2], [2, 2])
    a = search_latent(dec, goal, box, restarts=5, steps=200, seed=3)
    b = search_latent(dec, goal, box, restarts=5, steps=200, seed=3)
    assert a.z[0] == pytest.approx(2.0, abs=1e-6)
    assert np.array_equal(a.restart_z, b.restart_z) and a.value == b.value
    assert a.restart_z.shape == (5, 2) and (a.restart_z >= -2).all() and (a.restart_z <= 2).all()
    combined = objectives.combine((1.0, goal), (1e4, objectives.end_position([0.6, 0.6, 0.1], CHANNELS)))
    assert search_latent(dec, combined, box, restarts=2, steps=5).restart_values.shape == (2,)


def test_bad_boxes_and_objectives_are_clear_errors() -> None:
    with pytest.raises(LatentBoxError, match="lower <= upper"):
        LatentBox([0, 1], [1, 0])
    with pytest.raises(LatentBoxError, match="--box"):
        LatentBox.parse("1,2,3", 2)
    assert LatentBox.parse("-1,1", 3).hi.tolist() == [1, 1, 1]
    assert LatentBox.parse("-1,1,-2,2", 2).lo.tolist() == [-1, -2]
    with pytest.raises(SearchError, match="one value per trajectory"):
        search_latent(ToyDecoder(), lambda x: x.sum(), LatentBox([-1, -1], [1, 1]), restarts=3, steps=1)
    with pytest.raises(SearchError, match="3 dimensions"):
        search_latent(ToyDecoder(), objectives.start_tilt(45, CHANNELS, BODY_Y), LatentBox([-1] * 3, [1] * 3))
    with pytest.raises(objectives.ObjectiveError, match="quaternion"):
        objectives.start_tilt(45, ["x", "y"])


def fork_like(n: int = 30, steps: int = 20, seed: int = 0) -> np.ndarray:
    """Fork-like 7-D trajectories: start tilt 20-70 deg off vertical (body y), moving in x."""
    rng = np.random.default_rng(seed)
    out = []
    t = np.linspace(0, 1, steps)
    for _ in range(n):
        phi = np.radians(rng.uniform(20, 70)) * (1 - 0.3 * t)
        pos = np.stack([0.4 + 0.1 * t, 0.6 + rng.normal(0, 0.02) + 0 * t, 0.1 - 0.05 * t], -1)
        quat = np.stack([np.cos(phi / 2), np.sin(phi / 2), 0 * t, 0 * t], -1)
        out.append(np.concatenate([pos, quat], -1))
    return np.asarray(out)


@pytest.fixture(scope="module")
def pca_fork(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("search")
    np.savez(tmp / "fork.npz", train=fork_like())
    return api_train({"data": {"source": str(tmp / "fork.npz"), "n_steps": 20, "val_fraction": 0.2},
                      "model": {"family": "pca", "latent_dim": 2}, "train": {"progress": False},
                      "out": str(tmp / "pca")})


def test_physical_decoder_matches_trained_decode(pca_fork: Path) -> None:
    trained = load_model(pca_fork)
    z = np.random.default_rng(0).normal(size=(4, 2))
    dec = trained.physical_decoder()
    zt = torch.tensor(z, dtype=torch.float32, requires_grad=True)
    x = dec(zt)
    assert np.allclose(x.detach().numpy(), trained.decode(z), atol=1e-5)
    x.sum().backward()
    assert zt.grad is not None and torch.isfinite(zt.grad).all()
    box = trained.default_box(2.0)[0]
    assert box.dim == 2 and (box.hi > box.lo).all()


def _app() -> typer.Typer:
    """The find-latent commands alone (a second command keeps them subcommands)."""
    app = typer.Typer()
    register(app)
    app.command("noop")(lambda: None)
    return app


def test_cli_search_start_tilt(pca_fork: Path, tmp_path: Path) -> None:
    app = _app()
    out, js = tmp_path / "found.csv", tmp_path / "found.json"
    res = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "45", "--restarts", "4",
                                   "--out", str(out), "--out", str(js)])
    assert res.exit_code == 0, res.output
    facts = json.loads(js.read_text())
    assert facts["start_tilt_deg"] == pytest.approx(45, abs=0.5)
    assert facts["targets"]["start_tilt_deg"]["met"] and "missed" not in res.output
    assert out.read_text().splitlines()[0] == "time_s(duration=1s),x,y,z,rw,rx,ry,rz"
    printed = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "45", "--restarts", "2",
                                       "--iterations", "50", "--json"])
    assert printed.exit_code == 0 and json.loads(printed.stdout)["model"] == facts["model"]
    bad = CliRunner().invoke(app, ["find-latent", str(pca_fork)])
    assert bad.exit_code == 2 and "at least one target" in bad.output
    bad = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-pos", "1,2"])
    assert bad.exit_code == 2 and "3 comma-separated" in bad.output


def test_cli_old_names_still_work_with_a_warning(pca_fork: Path, tmp_path: Path) -> None:
    """`search`, `--steps` and `--json FILE` are deprecated aliases of find-latent, --iterations, --out."""
    app = _app()
    js = tmp_path / "old.json"
    res = CliRunner().invoke(app, ["search", str(pca_fork), "--start-tilt", "45", "--restarts", "2",
                                   "--steps", "50", "--json", str(js)])
    assert res.exit_code == 0, res.output
    assert "find-latent" in res.stderr and "--iterations" in res.stderr and "--out FILE.json" in res.stderr
    assert json.loads(js.read_text())["start_tilt_deg"] > 0


def test_cli_warns_when_the_target_is_missed(pca_fork: Path) -> None:
    """A box too small for the target: the miss is reported and the result says so (issue 19)."""
    app = _app()
    res = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "89", "--restarts", "2",
                                   "--iterations", "30", "--n-sigma", "0.1", "--json"])
    assert res.exit_code == 0, res.output
    assert "missed a target: start_tilt_deg" in res.stderr
    assert json.loads(res.stdout)["targets"]["start_tilt_deg"]["met"] is False


def test_target_report() -> None:
    from demospace.search import missed_targets, target_report

    rep = target_report({"start_tilt_deg": 45.0, "end_position": [0.0, 0.0, 0.0], "start_position": None},
                        {"start_tilt_deg": 19.5, "end_position": [0.0, 0.005, 0.0]})
    assert set(rep) == {"start_tilt_deg", "end_position"}
    assert not rep["start_tilt_deg"]["met"] and rep["start_tilt_deg"]["error"] == pytest.approx(25.5)
    assert rep["end_position"]["met"]
    assert missed_targets(rep) == ["start_tilt_deg: reached 19.5 for a target of 45 (off by 25.5 > 1)"]


def test_start_pose_picture(pca_fork: Path, tmp_path: Path) -> None:
    from demospace.data.channels import quat_rotate
    from demospace.viz.poses import plot_latent_poses

    h = math.radians(90) / 2
    assert np.allclose(quat_rotate(np.array([math.cos(h), math.sin(h), 0, 0]), [0, 1, 0]), [0, 0, 1], atol=1e-12)
    trained = load_model(pca_fork)
    png = plot_latent_poses(trained, tmp_path / "poses.png", n_values=4, times=(0.0, 1.0))
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_quaternion_channel_order_is_read_from_names() -> None:
    assert objectives.quaternion_channels(CHANNELS) == [3, 4, 5, 6]
    assert objectives.quaternion_channels(["x", "y", "z", "qx", "qy", "qz", "qw"]) == [6, 3, 4, 5]
    assert objectives.position_channels(["t", "x", "y", "z"]) == [1, 2, 3]


class LeaningFork:
    """z (B, 3) -> (B, 10, 7) with the 2.5.3 quantities known in closed form: the fork (body y)
    leans off vertical towards -y by phi = 15 z0 degrees (rotation about world x by 90 + phi), is
    turned about its own axis by psi = 20 z1 + 0.5 phi degrees first (the prongs' across axis,
    body x, leaves the horizontal by asin(|sin psi sin phi|)), and comes down along the compass
    heading 90 + 40 z2 + phi degrees (lowest at the end). Tilt alone leaves roll, heading and the
    lean's side (phi's sign) to chance; the constraints fix them."""

    latent_dim = 3

    def __call__(self, z: torch.Tensor, t: torch.Tensor | None = None) -> torch.Tensor:
        t = torch.linspace(0, 1, 10) if t is None else t
        phi = 15 * z[:, 0]
        psi = torch.deg2rad(20 * z[:, 1] + 0.5 * phi)
        heading = torch.deg2rad(90 + 40 * z[:, 2] + phi)
        a = torch.deg2rad(90 + phi)
        rx = torch.stack([torch.cos(a / 2), torch.sin(a / 2), 0 * a, 0 * a], -1)
        rz = torch.stack([torch.cos(psi / 2), 0 * psi, torch.sin(psi / 2), 0 * psi], -1)
        w1, v1 = rx[:, :1], rx[:, 1:]
        w2, v2 = rz[:, :1], rz[:, 1:]
        quat = torch.cat([w1 * w2 - (v1 * v2).sum(-1, keepdim=True),
                          w1 * v2 + w2 * v1 + torch.linalg.cross(v1, v2, dim=-1)], -1)
        d = torch.stack([torch.cos(heading), torch.sin(heading), 0 * heading], -1)
        pos = (torch.tensor([0.4, 0.6, 0.1]) + 0.1 * t[None, :, None] * d[:, None, :]
               - 0.1 * t[None, :, None] * torch.tensor([0.0, 0.0, 1.0]))
        return torch.cat([pos, quat[:, None, :].expand(-1, len(t), -1)], dim=-1)


LEAN_BOX = LatentBox([-5, -3, -2], [5, 3, 2])


def test_constraint_measures_match_the_closed_form() -> None:
    z = torch.tensor([[2.0, 0.5, -0.25], [-3.0, -1.0, 0.5]])
    x = LeaningFork()(z)
    phi = 15 * z[:, 0]
    roll = torch.rad2deg(torch.asin((torch.sin(torch.deg2rad(20 * z[:, 1] + 0.5 * phi)) * torch.sin(
        torch.deg2rad(phi))).abs()))
    qi = objectives.quaternion_channels(CHANNELS)
    np.testing.assert_allclose(objectives.tilt_degrees(x[:, 0, qi], BODY_Y), phi.abs(), atol=1e-3)
    np.testing.assert_allclose(objectives.prong_roll_degrees(x[:, 0, qi]), roll, atol=1e-3)
    np.testing.assert_allclose(objectives.approach_heading_degrees(x, CHANNELS), 90 + 40 * z[:, 2] + phi, atol=1e-3)
    # the handle's top leans towards -y rotated with the heading: away from the food when phi > 0
    lean = objectives.lean_degrees(x, CHANNELS, BODY_Y)
    assert lean[0] > 90 > lean[1]
    ok = objectives.constraint_report(x[0], CHANNELS, heading=90.0, axis=BODY_Y)
    assert ok["lean_from_approach_deg"]["met"] and not ok["approach_heading_deg"]["met"]  # 90 - 10 + 30 = 110
    assert objectives.approach_heading(110.0, CHANNELS, 1.0)(x[:1]).item() == pytest.approx(0.0, abs=1e-6)
    assert objectives.approach_heading(90.0, CHANNELS, 15.0)(x[:1]).item() == pytest.approx(5.0 ** 2, rel=1e-3)
    back = LeaningFork()(torch.tensor([[0.0, 0.0, 2.5]]))  # heading 190 = -170 degrees
    assert objectives.approach_heading(170.0, CHANNELS, 0.0)(back).item() == pytest.approx(20.0 ** 2, rel=1e-3)


@pytest.mark.parametrize("tilt", [30.0, 45.0, 60.0])
def test_constrained_search_keeps_the_approach_level_prongs_and_leans_away(tilt: float) -> None:
    """2.5.3: the same approach direction, no prong lower than another, tilted away from the food,
    at 30, 45 and 60 degrees off vertical; the start tilt alone meets none of that reliably."""
    dec = LeaningFork()
    goal = objectives.combine((1.0, objectives.start_tilt(tilt, CHANNELS, BODY_Y)),
                              (10.0, objectives.approach_heading(90.0, CHANNELS)),
                              (10.0, objectives.level_prongs(CHANNELS)), (10.0, objectives.tilt_away(CHANNELS, BODY_Y)))
    res = search_latent(dec, goal, LEAN_BOX, restarts=8, seed=0)
    x = torch.as_tensor(res.trajectory[None], dtype=torch.float32)
    assert float(objectives.tilt_degrees(x[0, 0, 3:], BODY_Y)) == pytest.approx(tilt, abs=0.5)
    rep = objectives.constraint_report(res.trajectory, CHANNELS, heading=90.0, axis=BODY_Y)
    assert all(r["met"] for r in rep.values()), rep
    assert res.z[0] > 0  # phi > 0: leaning away, not the mirror-image tilt towards the food
    plain = search_latent(dec, objectives.start_tilt(tilt, CHANNELS, BODY_Y), LEAN_BOX, restarts=8, seed=0)
    missed = objectives.constraint_report(plain.trajectory, CHANNELS, heading=90.0, axis=BODY_Y)
    assert not all(r["met"] for r in missed.values())


def test_constraints_refuse_bad_settings() -> None:
    with pytest.raises(objectives.ObjectiveError, match="tolerance"):
        objectives.approach_heading(90.0, CHANNELS, -1.0)
    with pytest.raises(objectives.ObjectiveError, match="tolerance"):
        objectives.level_prongs(CHANNELS, 95.0)
    with pytest.raises(objectives.ObjectiveError, match="margin"):
        objectives.tilt_away(CHANNELS, margin_deg=90.0)
    with pytest.raises(objectives.ObjectiveError, match="quaternion"):
        objectives.level_prongs(["x", "y", "z"])
    with pytest.raises(objectives.ObjectiveError, match="quaternion"):
        objectives.tilt_away(["x", "y", "z"])  # at build time, not inside the search
    with pytest.raises(objectives.ObjectiveError, match="non-zero"):
        objectives.tilt_away(CHANNELS, (0.0, 0.0, 0.0))
    with pytest.raises(objectives.ObjectiveError, match="position"):
        objectives.approach_heading(0.0, ["rw", "rx", "ry", "rz"])
    # a path without orientation gets the constraints its channels allow
    rep = objectives.constraint_report(np.zeros((5, 3)) + np.linspace(0, 1, 5)[:, None] * [1, 0, -1], ["x", "y", "z"])
    assert set(rep) == {"approach_heading_deg"} and rep["approach_heading_deg"]["value"] == pytest.approx(0.0)


def test_cli_reports_and_warns_about_the_constraints(pca_fork: Path, tmp_path: Path) -> None:
    app = _app()
    js = tmp_path / "found.json"
    # the fork-like motions all come down along +x with level prongs: both hold
    res = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "45", "--restarts", "4",
                                   "--approach-heading", "0", "--level-prongs", "--out", str(js)])
    assert res.exit_code == 0, res.output
    facts = json.loads(js.read_text())
    assert set(facts["constraints"]) == {"approach_heading_deg", "prong_roll_deg"}
    assert all(c["met"] for c in facts["constraints"].values()) and "broke" not in res.output
    assert facts["start_tilt_deg"] == pytest.approx(45, abs=0.5)
    # none of them comes from the opposite side: said, not hidden
    res = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "45", "--restarts", "2",
                                   "--approach-heading", "180", "--json"])
    assert res.exit_code == 0 and "broke a constraint: approach_heading_deg" in res.stderr
    assert json.loads(res.stdout)["constraints"]["approach_heading_deg"]["met"] is False
    bad = CliRunner().invoke(app, ["find-latent", str(pca_fork), "--start-tilt", "45", "--level-prongs",
                                   "--level-tolerance", "120"])
    assert bad.exit_code == 2 and "constraints: level prongs" in bad.output


def test_the_default_tool_axis_is_the_forks_long_axis_in_the_real_demonstrations(fork_path: Path) -> None:
    """fork_yarn, read as the yarn scene reads it: the demonstrations start with the fork's long axis
    held low (median 72 degrees off vertical, 5-95 % 59-84), while body y, the face normal, points
    nearly straight up or down (median 19 degrees)."""
    from demospace.data import load

    data = load(str(fork_path), key="train")
    qi = objectives.quaternion_channels(list(data.channels))
    q = torch.as_tensor(data.values[:, 0, qi])
    tilt = objectives.tilt_degrees(q).numpy()
    assert objectives.FORK_HANDLE == (0.0, 0.0, -1.0)
    assert 55 < np.percentile(tilt, 5) and 65 < np.median(tilt) < 80
    assert np.median(objectives.tilt_degrees(q, BODY_Y).numpy()) < 30

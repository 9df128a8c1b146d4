"""The whole robot path: a model trained on the fork data -> decode -> place -> IK -> retime ->
plan file -> simulate (MuJoCo, PID at 500 Hz) -> export; the `demospace robot` commands; and
toppra as the oracle on a real (IK of a fork demonstration) joint path."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("casadi")

from demospace.data import load  # noqa: E402
from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.export import end_effector, read_csv, write_csv, write_json  # noqa: E402
from demospace.robot.plan import Plan, model_poses, plan_from_model, plan_path  # noqa: E402
from demospace.robot.retime import gen3_limits, retime  # noqa: E402
from demospace.robot.simulate import render_frames, save_gif, simulate  # noqa: E402
from demospace.trained import load_model  # noqa: E402

FORK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fork_yarn" / "train.npz"
pytestmark = pytest.mark.skipif(not FORK.exists(), reason="fork_yarn data not available")


#: the export rate of this module's tests; the plan is made for it (its points are vetted at that rate)
RATE = 20.0


@pytest.fixture(scope="module")
def plan(fork_model: Path) -> Plan:
    return plan_from_model(fork_model, [0.5, -0.5, 0.2], c_warp=0.05, grid=60, rate=RATE)


def test_plan_from_a_trained_model(plan: Plan, fork_model: Path) -> None:
    tm = load_model(fork_model)
    decoded = tm.decode([[0.5, -0.5, 0.2]])[0]  # physical units, decoded through TrainedModel
    np.testing.assert_allclose(plan.placement.apply(decoded)[:, :3], plan.target[:, :3], atol=1e-9)
    summ = plan.summary()
    assert summ["warp_cost"] <= 0.05 * (1 + 1e-6)
    assert summ["speed_margin"] >= 0 and summ["torque_margin"] >= 0
    assert summ["ik"]["max_position_error_mm"] < 0.1
    assert summ["path_deviation"]["max_mm"] < 5.0
    assert summ["source"]["z"] == [0.5, -0.5, 0.2]
    # uniform scaling takes longer than the warped timing
    uniform = retime(plan.path, gen3_limits(plan.robot, 0.0), grid=60)
    assert uniform.duration > plan.duration


def test_plan_file_round_trip_and_simulation(plan: Plan, tmp_path: Path) -> None:
    path = plan.save(tmp_path / "plan.json", rate=RATE)
    back = Plan.load(path)
    assert back.duration == pytest.approx(plan.duration, rel=1e-12)
    t = np.linspace(0, plan.duration, 37)
    np.testing.assert_allclose(back.sample(t)["q"], plan.sample(t)["q"], atol=1e-12)
    sim = simulate(back)
    s = sim.summary()
    assert s["ticks"] == len(sim.t) and sim.t[1] - sim.t[0] == pytest.approx(1 / 500)
    # the plan uses its limits to within the 1 % safety margin, so PID corrections may clip briefly
    assert s["tracking_error_max_mm"] < 2.0 and s["saturated_fraction"] < 0.02
    assert np.all(np.abs(sim.tau) <= plan.robot.torque_limits + 1e-9)
    pid = simulate(back, feedforward="none")  # pure PID tracks worse than with feedforward
    assert pid.summary()["tracking_error_rms_mm"] > s["tracking_error_rms_mm"]
    frames = render_frames(back, sim, fps=2, width=160, height=120, backend="matplotlib")
    assert len(frames) >= 2 and frames[0].shape == (120, 160, 3)
    assert save_gif(frames, tmp_path / "run.gif").stat().st_size > 0


def test_exports_have_the_joint_trajectory_layout(plan: Plan, tmp_path: Path) -> None:
    msg = json.loads(write_json(plan, tmp_path / "traj.json", rate=RATE).read_text())
    assert msg["joint_names"] == [f"joint_{i}" for i in range(1, 8)]
    pt = msg["points"]
    assert set(pt[0]) >= {"positions", "velocities", "accelerations", "time_from_start"}
    assert pt[0]["time_from_start"] == {"sec": 0, "nanosec": 0}
    last = pt[-1]["time_from_start"]
    assert last["sec"] + last["nanosec"] * 1e-9 == pytest.approx(plan.duration, abs=1e-9)
    # exactly trajectory_msgs/JointTrajectory's fields: the tool poses are beside the message, not in it
    assert set(msg) == {"header", "joint_names", "points"}
    ee = end_effector(plan, rate=RATE)
    assert len(ee["poses"]) == len(pt) and ee["fields"][3] == "rw"
    table = read_csv(write_csv(plan, tmp_path / "traj.csv", rate=RATE))
    np.testing.assert_allclose(table["q"], [p["positions"] for p in pt], atol=1e-7)
    with (tmp_path / "traj.csv").open() as fh:
        head = next(csv.reader(fh))
    assert head[:2] == ["time_s", "joint_1_pos"] and head[-1] == "ee_rz"
    # the tool pose written is where FK puts the tool
    np.testing.assert_allclose(table["ee"][5, :3], plan.robot.fk(table["q"][5])[0], atol=1e-6)


@pytest.fixture(scope="module")
def demo_plan() -> Plan:
    return plan_path(load(str(FORK)).values[11], c_warp=math.inf, grid=40, smooth=21, boundary="rest")


def test_toppra_oracle_on_a_fork_demonstration(demo_plan: Plan, plan: Plan) -> None:
    """C_warp = inf on real IK paths (not only synthetic sinusoids) against TOPP-RA."""
    from test_robot_retime import _toppra_time as toppra_time  # the same oracle set-up as the synthetic tests

    timed = retime(demo_plan.path, gen3_limits(demo_plan.robot, math.inf), grid=100, boundary="rest", safety=0.0,
                   midpoints=False)
    ref = toppra_time(demo_plan.robot, demo_plan.path, 100)
    assert timed.duration / timed.slowdown == pytest.approx(ref, rel=5e-3)
    # on the barely trained model's path toppra's seidel LPs stop short of the optimum (~0.6 %
    # with speed and torque limits, ~2.3 % with the driver's acceleration limits too); ours must
    # meet the same discretised limits (checked here) and never be slower
    timed = retime(plan.path, gen3_limits(plan.robot, math.inf), grid=100, boundary="rest", safety=0.0,
                   midpoints=False)
    ref = toppra_time(plan.robot, plan.path, 100)
    assert ref * (1 - 4e-2) <= timed.duration / timed.slowdown <= ref * (1 + 5e-3)
    assert _discrete_peak(plan, timed.s, timed.sd * timed.slowdown) <= 1 + 1e-6


def _discrete_peak(plan: Plan, s: np.ndarray, sd: np.ndarray) -> float:
    """Worst |value| / limit of joint speed, acceleration and torque at the grid points, each
    segment's acceleration at both of its ends (TOPP-RA's interpolation discretisation)."""
    from demospace.robot.retime import torque_coefficients

    robot, path = plan.robot, plan.path
    x = sd ** 2
    u = (x[1:] - x[:-1]) / (2 * np.diff(s))
    qs, qss = path(s, 1), path(s, 2)
    a, b, c = torque_coefficients(robot, path, s)
    peaks = [np.max(np.abs(qs) * sd[:, None] / robot.velocity_limits)]
    for lo, hi in ((slice(None, -1), slice(None, -1)), (slice(1, None), slice(1, None))):
        acc = qs[lo] * u[:, None] + qss[lo] * x[hi, None]
        tau = a[lo] * u[:, None] + b[lo] * x[hi, None] + c[lo]
        peaks += [np.max(np.abs(acc) / robot.acceleration_limits), np.max(np.abs(tau) / robot.torque_limits)]
    return float(max(peaks))


def test_plan_a_recording_and_errors(fork_model: Path, demo_plan: Plan) -> None:
    assert demo_plan.timing.sd[0] == 0 and demo_plan.summary()["torque_margin"] >= 0
    with pytest.raises(RobotError, match=r"pose path must be \(T, 7\)"):
        plan_path(np.zeros((20, 3)))
    tm = load_model(fork_model)  # a model with other channels is refused

    tm.normalizer.channels_ = ["x", "y", "z", "a", "b", "c", "d"]
    with pytest.raises(RobotError, match="needs poses"):
        model_poses(tm, [0, 0, 0])
    with pytest.raises(RobotError, match="not a demospace robot plan"):
        bad = Path(fork_model) / "config.json"
        Plan.load(bad)


def test_cli_plan_and_simulate(fork_model: Path, tmp_path: Path) -> None:
    import typer
    from typer.testing import CliRunner

    from demospace.robot.commands import register

    app = typer.Typer()

    @app.callback()
    def main() -> None:
        """demospace (test app)"""

    register(app)
    runner = CliRunner()
    out = tmp_path / "plan.json"
    r = runner.invoke(app, ["robot", "plan", str(fork_model), "--z", "0,0.3,-0.3", "--c-warp", "0.05",
                            "--grid", "40", "--out", str(out), "--csv", str(tmp_path / "plan.csv")])
    assert r.exit_code == 0, r.output
    assert "duration" in r.output and out.exists() and (tmp_path / "plan.csv").exists()
    assert "the controller's interpolation at 100 Hz keeps the limits" in r.output
    r = runner.invoke(app, ["robot", "simulate", str(out), "--json", str(tmp_path / "sim.json")])
    assert r.exit_code == 0, r.output
    assert "tracking error max" in r.output
    assert json.loads((tmp_path / "sim.json").read_text())["tracking_error_max_mm"] < 2.0
    r = runner.invoke(app, ["robot", "plan", str(fork_model), "--z", "0,1"])
    assert r.exit_code == 2 and "--z needs 3 numbers" in r.output
    r = runner.invoke(app, ["robot", "simulate", str(tmp_path / "missing.json")])
    assert r.exit_code == 2 and "does not exist" in r.output

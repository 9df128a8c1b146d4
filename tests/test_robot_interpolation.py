"""What the arm is commanded between exported points: the trajectory controller's interpolation
(quintic / cubic Hermite) against scipy's, its overshoot where the planned acceleration jumps, the
planner's slow-down that keeps it within the limits, and the point checks that fail closed."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("casadi")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.interpolate import BPoly  # noqa: E402

from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.export import _stamp, check_points, joint_trajectory, write_csv  # noqa: E402
from demospace.robot.interpolation import hermite, peaks, torque_peaks  # noqa: E402
from demospace.robot.model import RobotModel  # noqa: E402
from demospace.robot.plan import Plan, fit_to_controller, plan_path  # noqa: E402
from demospace.robot.retime import JointAccelLimit, JointPath, JointSpeedLimit, WarpBudget, retime  # noqa: E402


def _reference(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None,
               n: int = 20001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scipy's piecewise polynomial through the same end values, densely sampled: |v| and |a| peaks
    and the positions' range per joint."""
    # the knots and just before them: a cubic Hermite's acceleration jumps there, and peaks at an end
    tt = np.sort(np.concatenate([np.linspace(t[0], t[-1], n), t, t[1:] - 1e-9 * np.diff(t)]))
    vel, acc, pos = [], [], []
    for j in range(q.shape[1]):
        ders = [[q[i, j], qd[i, j]] + ([] if qdd is None else [qdd[i, j]]) for i in range(len(t))]
        bp = BPoly.from_derivatives(t, ders)
        vel.append(np.abs(bp(tt, 1)).max())
        acc.append(np.abs(bp(tt, 2)).max())
        pos.append(bp(tt))
    return np.array(vel), np.array(acc), np.array(pos)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 9), quintic=st.booleans())
def test_peaks_and_hermite_agree_with_scipy(seed: int, n: int, quintic: bool) -> None:
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.05, n - 1))])
    q, qd = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    qdd = rng.normal(size=(n, 3)) * 30 if quintic else None
    pk = peaks(t, q, qd, qdd)
    vel, acc, pos = _reference(t, q, qd, qdd)
    assert pk.kind == ("quintic" if quintic else "cubic")
    assert pk.acceleration is not None
    # exact for the acceleration, upper bounds for the velocity and the position: the dense reference
    # (a lower bound of the true peaks) lies at or below them, and close
    np.testing.assert_allclose(pk.acceleration, acc, rtol=1e-4)
    assert np.all(pk.acceleration >= acc * (1 - 1e-9))
    assert np.all(pk.velocity >= vel * (1 - 1e-9)) and np.all(pk.position_max >= pos.max(axis=1) - 1e-12)
    assert np.all(pk.position_min <= pos.min(axis=1) + 1e-12)
    np.testing.assert_allclose(pk.velocity, vel, rtol=3e-2)  # random points: jerks far above a plan's
    np.testing.assert_allclose(pk.position_max, pos.max(axis=1), rtol=1e-2, atol=1e-2)
    tt = np.linspace(t[0], t[-1], 97)
    p, v, a = hermite(t, q, qd, qdd, tt)
    for j in range(3):
        bp = BPoly.from_derivatives(t, [[q[i, j], qd[i, j]] + ([] if qdd is None else [qdd[i, j]])
                                        for i in range(n)])
        np.testing.assert_allclose(p[:, j], bp(tt), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(v[:, j], bp(tt, 1), rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(a[:, j], bp(tt, 2), rtol=1e-6, atol=1e-5)


def _bang_bang() -> tuple[RobotModel, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points of a rest-to-rest move of joint 1 sampled at 100 Hz: full acceleration, then full braking,
    the switch half-way between two points. Every point is within the limits."""
    robot = RobotModel.gen3()
    amax = float(robot.acceleration_limits[0])
    h, switch = 0.01, 0.255  # s
    t = np.arange(0, 52) * h
    a = np.where(t < switch, amax, -amax)
    v = np.where(t < switch, amax * t, amax * (2 * switch - t))
    p = np.where(t < switch, 0.5 * amax * t ** 2, amax * switch ** 2 - 0.5 * amax * (2 * switch - t) ** 2)
    q, qd, qdd = (np.zeros((len(t), robot.nq)) for _ in range(3))
    q[:, 0], qd[:, 0], qdd[:, 0] = p, v, a
    return robot, t, q, qd, qdd


def _message(robot: RobotModel, t: np.ndarray, q: np.ndarray, qd: np.ndarray | None,
             qdd: np.ndarray | None) -> dict:
    pts = [{"positions": q[i].tolist(), "velocities": [] if qd is None else qd[i].tolist(),
            "accelerations": [] if qdd is None else qdd[i].tolist(), "effort": [],
            "time_from_start": _stamp(float(t[i]))} for i in range(len(t))]
    return {"joint_names": robot.joint_names, "points": pts}


def test_the_quintic_overshoots_where_the_acceleration_switches_and_the_check_says_so() -> None:
    robot, t, q, qd, qdd = _bang_bang()
    amax = float(robot.acceleration_limits[0])
    assert np.max(np.abs(qdd[:, 0])) == amax  # the points themselves are at the limit, not over it
    pk = peaks(t, q, qd, qdd)
    assert pk.acceleration is not None
    _, acc, _ = _reference(t, q[:, :1], qd[:, :1], qdd[:, :1])
    assert pk.acceleration[0] == pytest.approx(acc[0], rel=1e-4)
    assert pk.acceleration[0] > 1.15 * amax  # 1.16x for a switch half-way between two points
    with pytest.raises(RobotError, match=r"between points 25 and 26, the controller's quintic interpolation .* "
                                         r"acceleration .* joint_1"):
        check_points(_message(robot, t, q, qd, qdd), robot)


def test_check_points_fails_closed_on_bad_limits_and_partial_fields() -> None:
    robot, t, q, qd, qdd = _bang_bang()
    slow = t * 2.0  # half the speed, a quarter of the acceleration: within every limit
    ok = _message(robot, slow, q, qd / 2, qdd / 4)
    report = check_points(ok, robot)
    assert report["interpolation"] == "quintic" and report["interpolated_acceleration_peak_ratio"] < 1
    assert "acceleration_peak_ratio" in report  # the robot's acceleration limits are the default
    vel = robot.velocity_limits.copy()
    for bad, what in ((np.where(np.arange(7) == 6, np.nan, vel), "finite and > 0"),
                      (np.where(np.arange(7) == 3, 0.0, vel), "finite and > 0"),
                      (-vel, "finite and > 0"), (vel[:6], "6 velocity limits"), ("fast", "not numbers")):
        with pytest.raises(RobotError, match=what):
            check_points(ok, robot, bad)
    with pytest.raises(RobotError, match="finite and > 0"):
        check_points(ok, robot, None, np.full(7, np.nan))
    partial = copy.deepcopy(ok)
    partial["points"][0]["velocities"] = []
    with pytest.raises(RobotError, match="point 0 has no velocities but point 1 has"):
        check_points(partial, robot)
    with pytest.raises(RobotError, match="positions only"):
        check_points(_message(robot, slow, q, None, None), robot)
    # a velocity 50x the limit is caught however the limits are given (the velocity check is never skipped)
    fast = _message(robot, slow, q, np.full_like(qd, 50.0), qdd / 4)
    with pytest.raises(RobotError, match="velocity of joint_1 at point 0"):
        check_points(fast, robot)


def test_torque_between_the_points_is_checked_against_inverse_dynamics() -> None:
    robot, t, q, qd, qdd = _bang_bang()
    q[:, 1] = 0.8  # the shoulder out, so that joint 1 carries an arm
    at_points = np.abs(robot.inverse_dynamics(q, qd, qdd)).max(axis=0)
    between, _ = torque_peaks(robot, t, q, qd, qdd)
    tt = np.linspace(t[0], t[-1], 20001)
    reference = np.abs(robot.inverse_dynamics(*hermite(t, q, qd, qdd, tt))).max(axis=0)
    np.testing.assert_allclose(between, reference, rtol=2e-3)  # sampled at 17 points an interval
    fast, _ = torque_peaks(robot, t, q, qd, qdd, exact=False)  # the planner's estimate
    np.testing.assert_allclose(fast, reference, rtol=1e-2)
    assert between[0] > at_points[0] * 1.01  # the quintic's overshoot asks for more torque than any point
    limits = robot.torque_limits.copy()
    limits[0] = (at_points[0] + between[0]) / 2  # every point keeps it, the motion between them does not
    slow = _message(robot, t, q, qd, qdd)
    with pytest.raises(RobotError, match=r"between points .* reaches a torque of .* on joint_1"):
        check_points(slow, robot, np.full(7, 10.0), np.full(7, 10.0), torque_limits=limits)


def _retimed_bang_bang() -> tuple[RobotModel, object, list]:
    robot = RobotModel.gen3()
    s = np.linspace(0.0, 1.0, 40)
    q = np.zeros((40, robot.nq))
    q[:, 0], q[:, 4] = 0.4 * s, 0.1 * s
    constraints = [JointSpeedLimit(tuple(robot.velocity_limits)), JointAccelLimit(tuple(robot.acceleration_limits)),
                   WarpBudget(math.inf)]
    timed = retime(JointPath(s, q, 12), constraints, grid=40, boundary="rest")
    return robot, timed, constraints


def test_fit_to_controller_slows_the_timing_until_the_interpolation_keeps_the_limits() -> None:
    robot, timed, constraints = _retimed_bang_bang()
    acc = robot.acceleration_limits

    def interpolated_peak(rate: float) -> float:
        smp = timed.sample_rate(rate)
        pk = peaks(smp["t"], smp["q"], smp["qd"], smp["qdd"])
        assert pk.acceleration is not None
        return float(np.max(pk.acceleration / acc))

    assert np.max(np.abs(timed.sample_rate(100.0)["qdd"]) / acc) <= 1.0  # the points keep the limit ...
    assert interpolated_peak(100.0) > 1.05  # ... the quintic between them does not (1.11x before the fix)
    before = timed.duration
    slow = fit_to_controller(timed, constraints, robot.velocity_limits, acc, 100.0, 0.995)
    assert slow > 1.0 and timed.duration == pytest.approx(before * slow, rel=1e-9)
    assert interpolated_peak(100.0) <= 0.995 * (1 + 1e-6)
    assert timed.check["controller_slowdown"] == pytest.approx(slow) and timed.check["controller_rate_hz"] == 100.0
    assert all(timed.check[k] > 0 for k in ("speed_margin", "accel_margin"))
    # a timing that already keeps the limits is left alone
    assert fit_to_controller(timed, constraints, robot.velocity_limits, acc, 100.0, 0.995) == 1.0


@pytest.fixture(scope="module")
def plan(fork: np.ndarray) -> Plan:
    return plan_path(fork[11], grid=40, smooth=21, c_warp=math.inf)


def test_a_plan_keeps_the_limits_between_its_exported_points(plan: Plan) -> None:
    msg = joint_trajectory(plan, 100.0)
    pts = msg["points"]
    t = np.array([p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in pts])
    q, qd, qdd = (np.array([p[k] for p in pts]) for k in ("positions", "velocities", "accelerations"))
    vel, acc, _ = _reference(t, q, qd, qdd, n=50001)
    assert np.max(acc / plan.robot.acceleration_limits) <= 1.0
    assert np.max(vel / plan.robot.velocity_limits) <= 1.0
    assert plan.summary()["controller_slowdown"] >= 1.0
    assert plan.verify(100.0)["interpolated_torque_peak_ratio"] <= 1.0
    # another export rate is checked again: it passes, or is refused naming the rate the plan was made for
    refused = 0
    for rate in (50.0, 250.0, 1000.0):
        try:
            report = plan.verify(rate)
        except RobotError as exc:
            refused += 1
            assert f"This plan was made for 100 Hz: export it at 100 Hz, or make it for {rate:g} Hz" in str(exc)
        else:
            assert report["interpolated_acceleration_peak_ratio"] <= 1.0 + 1e-6
    assert refused  # at least one of them (three of eight fork plans pass at 250 Hz)


def test_a_plan_made_before_the_fit_says_so_and_refit_mends_it(plan: Plan, tmp_path: Path) -> None:
    def unfitted(d: dict) -> None:  # the retiming's own timing, as plans were saved before the fit
        slow = d["timing"]["check"].pop("controller_slowdown")
        d["timing"]["check"].pop("controller_rate_hz")
        d["timing"]["sd"] = [v * slow for v in d["timing"]["sd"]]

    assert plan.timing.check["controller_slowdown"] > 1.0
    old = Plan.load(_tampered(plan, tmp_path, unfitted))
    with pytest.raises(RobotError, match="made before exports bounded the controller's interpolation"):
        old.verify()
    slow = old.refit(100.0)
    assert slow > 1.0 and old.verify()["interpolated_acceleration_peak_ratio"] <= 1.0
    assert old.exported is None and old.timing.check["controller_rate_hz"] == 100.0
    assert old.duration == pytest.approx(plan.duration, rel=2e-3)  # the same slow-down as the planner's


def _tampered(plan: Plan, tmp_path: Path, change) -> Path:  # type: ignore[no-untyped-def]
    src = tmp_path / "plan.json"
    plan.save(src)
    d = json.loads(src.read_text())
    change(d)
    out = tmp_path / "tampered.json"
    out.write_text(json.dumps(d))
    return out


def test_a_loaded_plan_is_checked_again_whatever_it_recorded(plan: Plan, tmp_path: Path) -> None:
    def heavier_tool(d: dict) -> None:
        d["robot"]["tool"]["mass"] = 12.0

    def faster(d: dict) -> None:
        d["timing"]["check"] = {}
        d["timing"]["sd"] = [3.0 * v for v in d["timing"]["sd"]]
        d["limits"]["velocity_limits"] = None

    def raised_limits(d: dict) -> None:
        d["limits"]["velocity_limits"] = [2.0 * v for v in d["limits"]["velocity_limits"]]

    def raised_robot(d: dict) -> None:  # the robot's own limits too, consistently: the file is data
        for where in (d["robot"], d["limits"]):
            where["velocity_limits"] = [4.0 * v for v in where["velocity_limits"]]
            where["acceleration_limits"] = [4.0 * v for v in where["acceleration_limits"]]
        d["robot"]["torque_limits"] = [10.0 * v for v in d["robot"]["torque_limits"]]
        d["timing"]["sd"] = [1.5 * v for v in d["timing"]["sd"]]

    for change, what in ((heavier_tool, "torque limit of joint .* is exceeded"),
                         (faster, "limit of joint .* is exceeded"),
                         (raised_limits, "velocity_limits .* are not its robot's limits times its scales")):
        loaded = Plan.load(_tampered(plan, tmp_path, change))
        for export in (loaded.verify, lambda p=loaded: write_csv(p, tmp_path / "x.csv"),
                       lambda p=loaded: p.save(tmp_path / "again.json")):
            with pytest.raises(RobotError, match=what):
                export()
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "again.json").exists()
    with pytest.raises(RobotError, match="looser than the shipped ones"):
        Plan.load(_tampered(plan, tmp_path, raised_robot))


def test_a_malformed_timing_is_refused_at_load(plan: Plan, tmp_path: Path) -> None:
    def short_s(d: dict) -> None:
        d["timing"]["s"] = d["timing"]["s"][:-1]

    def boundary(d: dict) -> None:
        d["timing"]["boundary"] = "sideways"

    def moving_rest(d: dict) -> None:
        d["timing"]["sd"][0] = 0.5

    def waypoints(d: dict) -> None:
        d["joint_path"]["q"] = [row[:6] for row in d["joint_path"]["q"]]

    for change, what in ((short_s, "rise strictly from 0 to 1"), (boundary, "not 'free' or 'rest'"),
                         (moving_rest, "starts and ends at rest"), (waypoints, "one row of 7 joint positions")):
        with pytest.raises(RobotError, match=what):
            Plan.load(_tampered(plan, tmp_path, change))

"""Output a ROS 2 user can load: the JointTrajectory with exactly the message's fields, the tool
poses beside it, a joint-name prefix, continuous joints wrapped at the start, a
FollowJointTrajectory goal, a rosbag2 bag read back with rosbags, and `simulate_points`, which
runs (and first vets) the exported points themselves."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("casadi")

from demospace.data import load  # noqa: E402
from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.export import check_points, end_effector, joint_trajectory, seconds, write_json  # noqa: E402
from demospace.robot.plan import Plan, plan_path  # noqa: E402
from demospace.robot.retime import JointPath, Retimed  # noqa: E402
from demospace.robot.simulate import hermite, simulate, simulate_points  # noqa: E402

FORK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fork_yarn" / "train.npz"
pytestmark = pytest.mark.skipif(not FORK.exists(), reason="fork_yarn data not available")

#: the export rate of this module's tests; the plan is made for it (its points are vetted at that rate)
RATE = 50.0
POINT_FIELDS = {"positions", "velocities", "accelerations", "effort", "time_from_start"}


@pytest.fixture(scope="module")
def plan() -> Plan:
    return plan_path(load(str(FORK)).values[11], grid=40, smooth=21, rate=RATE)


def _message_layout(msg: dict) -> None:
    """trajectory_msgs/msg/JointTrajectory exactly: header {stamp {sec, nanosec}, frame_id},
    joint_names, points of JointTrajectoryPoint, Durations of two ints."""
    assert set(msg) == {"header", "joint_names", "points"}
    assert set(msg["header"]) == {"stamp", "frame_id"} and set(msg["header"]["stamp"]) == {"sec", "nanosec"}
    for p in msg["points"]:
        assert set(p) == POINT_FIELDS and p["effort"] == []
        assert set(p["time_from_start"]) == {"sec", "nanosec"}
        assert all(type(v) is int for v in p["time_from_start"].values())
        assert 0 <= p["time_from_start"]["nanosec"] < 1_000_000_000
        assert len(p["positions"]) == len(p["velocities"]) == len(p["accelerations"]) == len(msg["joint_names"])


def test_joint_trajectory_is_exactly_the_message(plan: Plan, tmp_path: Path) -> None:
    msg = joint_trajectory(plan, rate=RATE)
    _message_layout(msg)
    assert msg["joint_names"] == [f"joint_{i}" for i in range(1, 8)] and msg["header"]["frame_id"] == "base_link"
    assert seconds(msg["points"][-1]["time_from_start"]) == pytest.approx(plan.duration, abs=1e-9)
    prefixed = json.loads(write_json(plan, tmp_path / "traj.json", rate=RATE, joint_prefix="left_").read_text())
    _message_layout(prefixed)
    assert prefixed["joint_names"] == [f"left_joint_{i}" for i in range(1, 8)]
    assert prefixed["header"]["frame_id"] == "left_base_link"
    assert prefixed["points"] == msg["points"]
    # the plan file: the message under joint_trajectory, the tool poses beside it
    saved = json.loads(plan.save(tmp_path / "plan.json", rate=RATE, joint_prefix="left_").read_text())
    _message_layout(saved["joint_trajectory"])
    ee = saved["end_effector"]
    assert ee == json.loads(json.dumps(end_effector(plan, RATE, "left_base_link")))
    assert len(ee["poses"]) == len(msg["points"]) and ee["fields"] == ["x", "y", "z", "rw", "rx", "ry", "rz"]
    np.testing.assert_allclose(ee["time_s"], [seconds(p["time_from_start"]) for p in msg["points"]], atol=1e-9)
    q5 = np.asarray(msg["points"][5]["positions"])
    np.testing.assert_allclose(ee["poses"][5][:3], plan.robot.fk(q5)[0], atol=1e-9)
    assert Plan.load(tmp_path / "plan.json").exported == saved["joint_trajectory"]


def test_continuous_joints_are_wrapped_at_the_start(plan: Plan) -> None:
    """The same motion with joints 1, 3, 5, 7 turned by whole turns exports the same points."""
    turns = np.array([1.0, 0.0, -1.0, 0.0, 2.0, 0.0, -1.0]) * 2 * np.pi
    assert plan.robot.continuous.tolist() == [True, False, True, False, True, False, True]
    path = JointPath(plan.s_target, plan.q_waypoints + turns, plan.path.segments)
    t = plan.timing
    shifted = dataclasses.replace(plan, path=path, q_waypoints=plan.q_waypoints + turns,
                                  timing=Retimed(path, t.s, t.sd, t.c_warp, t.boundary, check=t.check))
    assert np.abs(shifted.timing.sample(np.array([0.0]))["q"][0, 2]) > np.pi  # unwrapped inside
    a, b = joint_trajectory(plan, RATE), joint_trajectory(shifted, RATE)
    qa = np.asarray([p["positions"] for p in a["points"]])
    qb = np.asarray([p["positions"] for p in b["points"]])
    np.testing.assert_allclose(qb, qa, atol=1e-9)
    cont = plan.robot.continuous
    assert np.all(qa[0, cont] > -np.pi) and np.all(qa[0, cont] <= np.pi)
    # continuous from there: no step bigger than the speed limit allows (check_points' step test)
    report = check_points(b, plan.robot, plan.limits["velocity_limits"], plan.limits["acceleration_limits"])
    assert report["position_step_ratio"] <= 1.0 and report["points"] == len(qa)
    # the plan itself starts wrapped (plan_path shifts the IK solution)
    assert np.all(np.abs(plan.q_waypoints[0, cont]) <= np.pi)


def test_follow_joint_trajectory_goal(plan: Plan, tmp_path: Path) -> None:
    import yaml

    from demospace.robot.ros import follow_joint_trajectory_goal, write_goal

    goal = yaml.safe_load(write_goal(plan, tmp_path / "goal.yaml", rate=RATE, joint_prefix="arm_",
                                     goal_time_tolerance=0.25).read_text())
    assert set(goal) == {"trajectory", "path_tolerance", "goal_tolerance", "goal_time_tolerance"}
    _message_layout(goal["trajectory"])
    assert goal["trajectory"] == joint_trajectory(plan, RATE, "arm_")
    assert goal["goal_time_tolerance"] == {"sec": 0, "nanosec": 250_000_000}
    for tol in goal["path_tolerance"] + goal["goal_tolerance"]:
        assert set(tol) == {"name", "position", "velocity", "acceleration"}
    assert [t["name"] for t in goal["goal_tolerance"]] == goal["trajectory"]["joint_names"]
    assert goal["goal_tolerance"][0]["position"] == 0.01 and goal["path_tolerance"][0]["position"] == 0.1
    as_json = json.loads(write_goal(plan, tmp_path / "goal.json", rate=RATE, joint_prefix="arm_",
                                    goal_time_tolerance=0.25).read_text())
    assert as_json == goal
    with pytest.raises(RobotError, match="goal_tolerance must be a finite number"):
        follow_joint_trajectory_goal(plan, goal_tolerance=math.nan)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_reads_back(plan: Plan, tmp_path: Path, storage: str) -> None:
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from demospace.robot.ros import DEFAULT_TOOL_TOPIC, DEFAULT_TOPIC, read_bag, write_bag

    bag = write_bag(plan, tmp_path / "bag", rate=RATE, joint_prefix="left_", storage=storage,  # type: ignore[arg-type]
                    start_ns=1_700_000_000_123_456_789)
    back = read_bag(bag)
    assert back.pop("bag_time_ns") == 1_700_000_000_123_456_789
    ref = joint_trajectory(plan, RATE, "left_")
    assert back["joint_names"] == ref["joint_names"] and back["header"] == ref["header"]
    assert len(back["points"]) == len(ref["points"])
    for got, want in zip(back["points"], ref["points"], strict=True):
        assert got["time_from_start"] == want["time_from_start"]
        for key in ("positions", "velocities", "accelerations"):
            np.testing.assert_array_equal(got[key], want[key])  # float64 on the wire: exact
    # the plan's own motion: the bag's points are the plan sampled at their times
    t = np.asarray([seconds(p["time_from_start"]) for p in back["points"]])
    np.testing.assert_allclose([p["positions"] for p in back["points"]], plan.sample(t)["q"], atol=1e-9)
    with Reader(bag) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {DEFAULT_TOPIC: "trajectory_msgs/msg/JointTrajectory", DEFAULT_TOOL_TOPIC: "nav_msgs/msg/Path"}
        assert reader.message_count == 2
        ts = get_typestore(Stores.ROS2_HUMBLE)
        conn = next(c for c in reader.connections if c.topic == DEFAULT_TOOL_TOPIC)
        path_msg = ts.deserialize_cdr(next(reader.messages(connections=[conn]))[2], conn.msgtype)
        assert path_msg.header.frame_id == "left_base_link" and len(path_msg.poses) == len(ref["points"])
        p = path_msg.poses[5].pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], plan.robot.fk(ref["points"][5]["positions"])[0], atol=1e-9)
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == storage and info["version"] == 8
    assert list(bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
    with pytest.raises(RobotError, match="exists"):
        write_bag(plan, bag, storage=storage)  # type: ignore[arg-type]
    slower = Plan.load(plan.save(tmp_path / f"plan_{storage}.json", rate=RATE))
    slower.refit(20.0)  # a plan made for 50 Hz, fitted to a 20 Hz controller before it is sent there
    write_bag(slower, bag, rate=20.0, storage=storage, overwrite=True)  # type: ignore[arg-type]
    assert len(read_bag(bag)["points"]) == len(joint_trajectory(slower, 20.0)["points"])
    (tmp_path / "notabag").mkdir()
    with pytest.raises(RobotError, match="never replaced"):
        write_bag(plan, tmp_path / "notabag", overwrite=True)


def test_simulate_runs_the_exported_points(plan: Plan, tmp_path: Path) -> None:
    loaded = Plan.load(plan.save(tmp_path / "plan.json", rate=RATE))
    sim = simulate_points(loaded)
    s = sim.summary()
    assert s["source"] == "exported points" and s["interpolation"] == "quintic"
    assert s["points"] == len(loaded.exported["points"])  # type: ignore[index]
    assert s["tracking_error_max_mm"] < 2.0 and s["saturated_fraction"] < 0.02
    assert s["duration_s"] == pytest.approx(plan.duration, abs=1e-2)
    # between the points the interpolation follows the plan's own timing closely
    ref = simulate(loaded)
    assert np.abs(sim.q_planned[: len(ref.t)] - ref.q_planned[: len(sim.t)]).max() < 1e-4
    json.dumps(s)  # the summary is JSON (the CLI writes it)


def _bad(plan: Plan, edit) -> dict:  # noqa: ANN001
    traj = copy.deepcopy(joint_trajectory(plan, RATE))
    edit(traj["points"])
    return traj


def test_bad_points_are_errors_not_clean_results(plan: Plan) -> None:
    mid = len(joint_trajectory(plan, RATE)["points"]) // 2

    def nan(pts: list) -> None:
        pts[mid]["positions"][2] = math.nan

    def jump(pts: list) -> None:
        pts[mid]["positions"][0] += 3.0

    def late(pts: list) -> None:
        pts[mid]["time_from_start"] = dict(pts[mid - 1]["time_from_start"])

    def fast(pts: list) -> None:
        pts[mid]["velocities"][4] = 5.0

    def outside(pts: list) -> None:
        for p in pts:
            p["positions"][1] = 2.3  # joint 2 ends at 2.2497 rad

    cases = [(nan, r"positions of \(point, joint\) \(\d+, 2\) is not finite"), (jump, "joint_1 position jumps by 3"),
             (late, "increase strictly"), (fast, "velocity of joint_5 .* over its limit"),
             (outside, "outside its range")]
    for edit, message in cases:
        with pytest.raises(RobotError, match=message):
            simulate_points(plan, _bad(plan, edit))
    wrong = joint_trajectory(plan, RATE)
    wrong["joint_names"] = list(reversed(wrong["joint_names"]))
    with pytest.raises(RobotError, match="not the robot's"):
        simulate_points(plan, wrong)


def test_hermite_interpolates_like_a_trajectory_controller() -> None:
    t = np.array([0.0, 0.7, 1.5])
    q = np.array([[0.0], [1.0], [0.5]])
    qd = np.array([[0.3], [-0.2], [0.1]])
    qdd = np.array([[1.0], [2.0], [-1.0]])
    for k in range(3):  # through every point with its velocity and acceleration
        p, v, a = hermite(t, q, qd, qdd, t[k:k + 1])
        np.testing.assert_allclose([p[0, 0], v[0, 0], a[0, 0]], [q[k, 0], qd[k, 0], qdd[k, 0]], atol=1e-12)
    ts = np.linspace(0.0, 1.5, 3001)
    p, v, a = hermite(t, q, qd, qdd, ts)
    assert np.abs(np.gradient(p[:, 0], ts) - v[:, 0])[2:-2].max() < 1e-4
    p, v, _ = hermite(t, q, qd, None, ts)  # cubic: positions and velocities only
    np.testing.assert_allclose(p[[0, 1400, -1], 0], [0.0, 1.0, 0.5], atol=1e-12)
    assert np.all(hermite(t, q, qd, qdd, np.array([2.0]))[1] == 0)  # after the last point: at rest

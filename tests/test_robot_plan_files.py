"""What a plan promises once exported or read back: collisions checked densely enough along the whole
joint path and again for a plan file, CSV rows checked as written (with their accelerations), no sliver
of a last interval, and malformed plan files, tools and rates refused with one RobotError."""

from __future__ import annotations

import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("casadi")

from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.export import check_points, read_csv, write_csv  # noqa: E402
from demospace.robot.ik import IKOptions  # noqa: E402
from demospace.robot.model import RobotModel, StaticGeom, Tool  # noqa: E402
from demospace.robot.plan import Plan, check_joint_path, plan_path  # noqa: E402
from demospace.robot.retime import JointPath  # noqa: E402

RATE = 100.0


@pytest.fixture(scope="module")
def sparse_poses(fork: np.ndarray) -> np.ndarray:
    """Eight poses of demonstration 11: long waypoint intervals, where the arm moves most between them."""
    return fork[11][np.linspace(0, 199, 8).round().astype(int)]


@pytest.fixture(scope="module")
def sparse_plan(sparse_poses: np.ndarray) -> Plan:
    return plan_path(sparse_poses, grid=40)


@pytest.fixture(scope="module")
def plan_file(sparse_plan: Plan, tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    sparse_plan.save(path, RATE)
    return json.loads(path.read_text())


def _geom_points(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """The centres and the 8 bounding-box corners of every moving collision geom at configuration q."""
    m = robot.mj
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    moving = [g for g in range(m.ngeom) if (m.geom_contype[g] or m.geom_conaffinity[g]) and m.geom_bodyid[g] != 0]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    pts = []
    for g in moving:
        size = m.geom_size[g].copy()
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            size = np.array([size[0], size[0], size[1] + size[0]])
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            size = np.full(3, size[0])
        rot = d.geom_xmat[g].reshape(3, 3)
        pts.append(d.geom_xpos[g])
        pts.extend(d.geom_xpos[g] + (corners * size) @ rot.T)
    return np.asarray(pts)


# --- collision checks -------------------------------------------------------------------------------
def test_checked_configurations_are_close_enough_for_the_clearance(sparse_plan: Plan) -> None:
    coll = sparse_plan.collision
    clearance_mm = coll["required_clearance_mm"]
    assert coll["max_motion_between_checks_mm"] <= clearance_mm / 4 + 1e-9
    # the bound is a bound: no point of a geom's box moves further between two checked configurations
    s = np.linspace(0.0, 1.0, coll["configurations_checked"])  # about as dense as the check itself
    q = sparse_plan.path(s)
    bound = sparse_plan.robot.collisions().motion_bounds(q)
    moved = np.array([np.linalg.norm(_geom_points(sparse_plan.robot, b) - _geom_points(sparse_plan.robot, a),
                                     axis=1).max() for a, b in zip(q[:-1], q[1:], strict=True)])
    assert np.all(moved <= bound + 1e-12), float((moved - bound).max())
    # and every sample a 1 kHz export sends keeps the clearance the check promises between its configurations
    q_sent = sparse_plan.timing.sample_rate(1000.0)["q"]
    sent = sparse_plan.robot.collisions().check(q_sent).distance
    assert 1e3 * sent >= coll["min_clearance_mm"] - 2 * coll["max_motion_between_checks_mm"] - 1e-6


def test_a_thin_obstacle_between_the_waypoints_is_found() -> None:
    """The arm, upright, tilts at the shoulder through 0.9 rad over three waypoint intervals; a 1 mm sphere
    1.5 mm inside the gripper's tip where it is midway between two of the configurations four per waypoint
    interval (the old check) visited, 80 mm of tip travel apart, which never came near it."""
    s = np.linspace(0.0, 1.0, 4)
    q = np.zeros((4, 7))
    q[:, 1] = np.linspace(0.0, 0.9, 4)
    path = JointPath(s, q)
    robot = RobotModel.gen3()
    m = robot.mj
    d = mujoco.MjData(m)
    gid = m.geom("demospace_gripper").id
    d.qpos[:] = path(np.array([1 / 24]))[0]  # midway between the old check's first two configurations
    mujoco.mj_kinematics(m, d)
    radius, half = (float(v) for v in m.geom_size[gid, :2])
    axis = d.geom_xmat[gid].reshape(3, 3)[:, 2]
    axis = axis if axis[2] > 0 else -axis  # towards the tip: up, away from the shoulder
    obstacle = StaticGeom("thin", "sphere", (0.0005, 0.0, 0.0),
                          tuple(float(v) for v in d.geom_xpos[gid] + (half + radius - 0.0015) * axis))
    blocked = RobotModel.gen3(environment=(obstacle,))
    old = np.linspace(0.0, 1.0, 4 * 3 + 1)
    assert blocked.collisions().check(path(old)).distance > 0.005  # invisible to the old check
    with pytest.raises(RobotError, match="the joint path collides: .*thin"):
        check_joint_path(blocked, path, IKOptions(clearance=0.0), 4)
    assert check_joint_path(robot, path, IKOptions(clearance=0.0), 4)["max_motion_between_checks_mm"] <= 0.5 + 1e-9


def test_a_plan_file_is_collision_checked_again(plan_file: dict, tmp_path: Path) -> None:
    edited = copy.deepcopy(plan_file)
    edited["joint_path"]["q"] = [[v + (0.5 if j == 1 else 0.0) for j, v in enumerate(row)]
                                 for row in edited["joint_path"]["q"]]  # shoulder down: through the table
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(edited))
    plan = Plan.load(path)
    assert plan.collision["min_clearance_mm"] > 10  # what the file claims
    for use in (lambda: plan.verify(RATE), lambda: plan.save(tmp_path / "out.json", RATE),
                lambda: write_csv(plan, tmp_path / "out.csv", RATE)):
        with pytest.raises(RobotError, match="the joint path collides: table and"):
            use()
    assert not (tmp_path / "out.json").exists() and not (tmp_path / "out.csv").exists()
    # nor when the edit also says the plan was made without the check: a file is checked at the default clearance
    for record in ({"checked": False}, None):
        unchecked = copy.deepcopy(edited)
        if record is None:
            del unchecked["collision"]
        else:
            unchecked["collision"] = record
        path.write_text(json.dumps(unchecked))
        with pytest.raises(RobotError, match=r"the joint path collides: table and .*required clearance 10.0 mm"):
            Plan.load(path).verify(RATE)
    # an unedited file is checked once and saved with the fresh summary
    (tmp_path / "same.json").write_text(json.dumps(plan_file))
    same = Plan.load(tmp_path / "same.json")
    same.save(tmp_path / "again.json", RATE)
    assert json.loads((tmp_path / "again.json").read_text())["collision"] == plan_file["collision"]


# --- CSV and sampling -------------------------------------------------------------------------------
def test_csv_rows_carry_accelerations_and_are_checked_as_written(sparse_plan: Plan, tmp_path: Path) -> None:
    table = read_csv(write_csv(sparse_plan, tmp_path / "plan.csv", RATE))
    assert table["qdd"].shape == table["q"].shape
    names = sparse_plan.robot.joint_names
    points = [{"positions": q.tolist(), "velocities": v.tolist(), "accelerations": a.tolist(),
               "time_from_start": {"sec": int(t), "nanosec": round((t - int(t)) * 1e9)}}
              for t, q, v, a in zip(table["t"], table["q"], table["qd"], table["qdd"], strict=True)]
    vel = np.asarray(sparse_plan.limits["velocity_limits"])
    acc = np.asarray(sparse_plan.limits["acceleration_limits"])
    report = check_points({"joint_names": names, "points": points}, sparse_plan.robot, vel, acc)
    assert report["interpolation"] == "quintic"
    np.testing.assert_allclose(table["t"][-1], sparse_plan.duration, atol=1e-9)  # to the nanosecond


def test_the_last_interval_is_never_a_sliver(sparse_plan: Plan) -> None:
    timing = copy.copy(sparse_plan.timing)
    periods = math.floor(timing.duration * RATE)
    timing.sd = timing.sd * (timing.duration / ((periods + 3e-8) / RATE))  # T just past a whole period
    assert timing.duration * RATE - periods == pytest.approx(3e-8, abs=1e-9)
    t = timing.sample_rate(RATE)["t"]
    assert t[-1] == timing.duration and np.diff(t).min() >= 0.01 / RATE
    assert np.diff(t).max() <= 1.01 / RATE + 1e-12


# --- malformed inputs -------------------------------------------------------------------------------
@pytest.mark.parametrize(("edit", "phrase"), [
    (lambda d: d["timing"].__setitem__("check", [1, 2]), r"'timing.check' is list, not a JSON object"),
    (lambda d: d.__setitem__("robot", [1]), r"'robot' is list"),
    (lambda d: d["robot"].__setitem__("tool", [1]), r"'robot.tool' is list"),
    (lambda d: d.__setitem__("limits", [1]), r"'limits' is list"),
    (lambda d: d["limits"].__setitem__("c_warp", "x"), r"limits.c_warp is \"x\""),
    (lambda d: d["limits"].__setitem__("check_factor", 10**9), r"limits.check_factor is 1000000000"),
    (lambda d: d["limits"].__setitem__("safety", -5.0), r"limits.safety is -5.0"),
    (lambda d: d["robot"]["tool"].__setitem__("mass", -0.925), r"tool: mass must be a finite number >= 0"),
    (lambda d: d["robot"]["tool"].__setitem__("collision_radius", -1.0), r"tool: collision_radius must be"),
])
def test_a_malformed_plan_file_is_one_robot_error(plan_file: dict, tmp_path: Path, edit, phrase: str) -> None:
    bad = copy.deepcopy(plan_file)
    edit(bad)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(RobotError, match=phrase):
        Plan.load(path).verify(RATE)


def test_a_tool_that_is_not_a_rigid_body_is_refused() -> None:
    for bad, phrase in (({"mass": -1.0}, "mass must be"), ({"inertia": (0.1, -0.1, 0.1)}, "inertia must be"),
                        ({"quat": (0.0, 0.0, 0.0, 0.0)}, "not a rotation"), ({"pos": (0.0, math.nan, 0.0)}, "pos must"),
                        ({"collision_length": -0.1}, "collision_length must be")):
        with pytest.raises(RobotError, match=phrase):
            Tool(**bad)


def test_a_rate_that_is_not_a_number_or_far_too_high_is_refused_at_once(plan_file: dict, tmp_path: Path) -> None:
    (tmp_path / "plan.json").write_text(json.dumps(plan_file))
    plan = Plan.load(tmp_path / "plan.json")
    for rate in ("100", None, True):
        with pytest.raises(RobotError, match="export rate must be a number"):
            plan.refit(rate)  # type: ignore[arg-type]
    start = time.perf_counter()
    with pytest.raises(RobotError, match="more than the limit of 200,000"):
        plan.refit(1e6)
    assert time.perf_counter() - start < 5.0  # refused before sampling a million points


SLIDE = """
<mujoco>
  <worldbody>
    <body name="carriage">
      <joint name="lift" type="slide" axis="0 0 1" range="-1 1"/>
      <geom name="plate" type="box" size="0.2 0.1 0.01" pos="0.5 0 0"/>
      <body name="arm" pos="0.5 0 0">
        <joint name="turn" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom name="rod" type="capsule" size="0.01 0.1" pos="0.3 0 0" euler="0 90 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_the_motion_bound_holds_for_slide_and_hinge_joints() -> None:
    from types import SimpleNamespace

    from demospace.robot.collision import CollisionChecker

    m = mujoco.MjModel.from_xml_string(SLIDE)
    checker = CollisionChecker(SimpleNamespace(mj=m, nq=2))  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.uniform(-0.002, 0.002, size=(400, 2)), axis=0)
    reach = checker.reach(q)
    assert np.all(reach[:, 0] == 1.0)  # a slide moves what it carries by its own travel
    assert np.all(reach[:, 1] >= 0.4) and np.all(reach[:, 1] <= 0.42)  # the rod's far end: 0.3 + 0.1 + 0.01 m
    d = mujoco.MjData(m)

    def ends(qi: np.ndarray) -> np.ndarray:
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        rod = d.geom_xpos[m.geom("rod").id] + np.array([-1.0, 1.0])[:, None] * 0.11 * d.geom_xmat[m.geom("rod").id
                                                                                            ].reshape(3, 3)[:, 2]
        return np.vstack([rod, d.geom_xpos[m.geom("plate").id]])

    moved = np.array([np.linalg.norm(ends(b) - ends(a), axis=1).max() for a, b in zip(q[:-1], q[1:], strict=True)])
    assert np.all(moved <= checker.motion_bounds(q) + 1e-12)


def test_a_path_the_check_cannot_visit_densely_enough_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    import demospace.robot.plan as plan_module

    q = np.zeros((4, 7))
    q[:, 1] = np.linspace(0.0, 0.9, 4)
    monkeypatch.setattr(plan_module, "MAX_CHECK_CONFIGURATIONS", 200)
    with pytest.raises(RobotError, match="cannot visit it densely enough .* within 200 configurations"):
        check_joint_path(RobotModel.gen3(), JointPath(np.linspace(0.0, 1.0, 4), q), IKOptions(clearance=0.0), 4)


def test_a_check_factor_beyond_the_limit_is_refused_before_planning(sparse_poses: np.ndarray) -> None:
    start = time.perf_counter()
    with pytest.raises(RobotError, match="check factor must be a whole number from 1 to 1000"):
        plan_path(sparse_poses, grid=40, check_factor=1200)
    assert time.perf_counter() - start < 2.0

"""The yarn task on the simulated Gen3 (tasks/yarn/arm.py): placement, plate collisions, start
sampling, the fork following the simulated arm. Real MuJoCo, a real fork demonstration."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from demospace.data.channels import mat_to_quat, quat_to_mat  # noqa: E402
from demospace.robot.ik import track  # noqa: E402
from demospace.robot.model import RobotModel  # noqa: E402
from demospace.robot.placement import Placement  # noqa: E402
from demospace.tasks.errors import TaskError  # noqa: E402
from demospace.tasks.yarn.arm import (  # noqa: E402
    ARM_PLATE_CENTER,
    HOLDER_DEPTH,
    ArmReport,
    arm_placement,
    arm_robot,
    arm_trials,
    fork_tool,
    plate_geoms,
    sample_start,
)
from demospace.tasks.yarn.labels import demo_string_pose  # noqa: E402
from demospace.tasks.yarn.scene import TIP_FLOOR_Z, SceneSpec  # noqa: E402

#: a demonstration the arm can run when the fork sits 8 cm out in a holder (the fingertips on the
#: handle's end would meet the plate's rim, see arm.py), and its own string pose
DEMO = 61
HOLDER = HOLDER_DEPTH


def _tool_pose(robot: RobotModel, flange_pos: list[float], flange_rot: np.ndarray) -> np.ndarray:
    """The tool (fork tip) pose (7,) of a flange pose, through the robot's tool transform."""
    t = robot.tool
    p = np.asarray(flange_pos) + flange_rot @ np.asarray(t.pos)
    return np.concatenate([p, mat_to_quat(flange_rot @ quat_to_mat(np.asarray(t.quat)))])


def _reach(robot: RobotModel, pose: np.ndarray, start: list[float] | np.ndarray) -> np.ndarray:
    """A configuration that puts the tool at `pose` (IK from `start`, no collision check)."""
    res = track(robot, np.stack([pose, pose]), start)
    assert res.max_position_error < 1e-6 and res.orientation_error.max() < 1e-5
    return res.q[0]


@pytest.fixture(scope="module")
def placement() -> Placement:
    return arm_placement()


@pytest.fixture(scope="module")
def report(fork: np.ndarray, placement: Placement) -> ArmReport:
    path = fork[DEMO]
    return arm_trials(path, demo_string_pose(path), seeds=[0], placement=placement,
                      tool=fork_tool(grip_depth=HOLDER))


def test_the_plate_stands_on_the_robots_table(placement: Placement, fork: np.ndarray) -> None:
    geoms = {g.name: g for g in plate_geoms(placement)}
    floor = geoms["plate_floor"]
    assert floor.type == "cylinder"
    assert floor.pos[2] - floor.size[1] == pytest.approx(0.0, abs=1e-9)  # its underside on z = 0
    assert floor.pos[:2] == pytest.approx(ARM_PLATE_CENTER, abs=1e-9)
    assert len(geoms) > 10 and all(g.pos[2] > 0 for g in geoms.values())  # walls above the table
    robot = RobotModel.gen3()
    assert robot.mj.geom("table").pos[2] == 0.0  # the table the plate stands on is the robot's
    # the demonstrations' tips come down onto the placed floor's top (plus the prong radius)
    lowest = placement.apply(fork[DEMO])[:, 2].min()
    assert lowest == pytest.approx(2 * floor.size[1] + TIP_FLOOR_Z - SceneSpec().plate.floor_z, abs=0.002)
    # and the inverse placement brings them back
    np.testing.assert_allclose(placement.inverse().apply(placement.apply(fork[DEMO]))[:, :3], fork[DEMO][:, :3],
                               atol=1e-12)


def test_the_gripper_in_the_plate_wall_is_a_collision(placement: Placement) -> None:
    robot = arm_robot(placement)  # the fork held on the handle's end, plate as obstacles
    down = np.diag([1.0, -1.0, -1.0])  # flange z pointing down
    wall_x = ARM_PLATE_CENTER[0] - 0.08  # the wall nearest the base
    grip = robot.tool.collision_length
    elbow_up = [0.0, 0.5, 0.0, 1.5, 0.0, 1.0, 0.0]
    # the gripper capsule hangs from the flange to 55 mm above the floor's top (its 45 mm radius
    # clears the floor), across the wall's top (30 mm high)
    into = _reach(robot, _tool_pose(robot, [wall_x, 0.0, 0.02 + 0.055 + grip], down), elbow_up)
    rep = robot.collisions().check(into)
    assert rep.distance < -0.01 and rep.pair is not None
    assert rep.pair[0] == "demospace_gripper" and rep.pair[1].startswith("plate_wall")
    # the same arm without the plate sees nothing there
    bare = RobotModel.gen3(robot.tool)
    assert not any("plate_" in a + b for a, b, _ in bare.collisions().contacts(into))
    # 10 cm higher: no plate geom within the checker's horizon (50 mm)
    above = _reach(robot, _tool_pose(robot, [wall_x, 0.0, 0.02 + 0.155 + grip], down), elbow_up)
    assert not any("plate_" in a + b for a, b, _ in robot.collisions().contacts(above))


def test_sampled_start_keeps_clear_of_arm_table_and_plate(report: ArmReport) -> None:
    plan = report.plan
    assert any(g.name.startswith("plate_wall") for g in plan.robot.environment)
    q = plan.path(np.linspace(0.0, 1.0, 2001))
    rep = plan.robot.collisions().check(q)
    assert rep.distance >= 0.01
    assert plan.collision["checked"] and plan.collision["min_clearance_mm"] >= 10.0
    plan.verify()  # the Gen3 limits on the fine grid and at the exported points
    st = report.sampling
    assert st.tries == 1 + sum(st.rejected.values()) and len(st.q0) == 7
    # a plan file rebuilds the same obstacles
    back = RobotModel.from_dict(json.loads(json.dumps(plan.robot.to_dict())))
    assert back.environment == plan.robot.environment
    assert back.collisions().check(q).distance == pytest.approx(rep.distance, abs=1e-9)


def test_the_fork_follows_the_simulated_arm(report: ArmReport, fork: np.ndarray) -> None:
    path = fork[DEMO]
    assert report.position_error_mm.max() < 5.0  # IK + joint spline + PID tracking
    assert report.orientation_error_deg.max() < 2.0
    np.testing.assert_allclose(report.fork_path[0, :3], path[0, :3], atol=2e-3)
    np.testing.assert_allclose(report.fork_path[-1, :3], path[-1, :3], atol=2e-3)
    assert len(report.fork_path) == len(report.times)
    assert report.times[-1] == pytest.approx(report.plan.duration, abs=2e-3)  # the yarn ran at the arm's timing
    assert report.results[0].stable and math.isfinite(report.results[0].height)
    d = json.loads(json.dumps(report.to_dict()))
    assert d["trials"] == 1 and d["start_sampling"]["accepted"] == 1 and "one-way" in d["coupling"]


def test_an_unreachable_plate_is_a_one_line_error(fork: np.ndarray) -> None:
    far = arm_placement(center=(1.6, 0.0))
    with pytest.raises(TaskError, match=r"none of 3 sampled start.*not reached.*Move the plate") as exc:
        sample_start(fork[DEMO], arm_robot(far), far, tries=3)
    assert "\n" not in str(exc.value)
    with pytest.raises(TaskError, match="center must be two finite numbers"):
        arm_placement(center=(math.nan, 0.0))


def test_cli_runs_the_chosen_motion_on_the_arm(fork_model: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from demospace.cli import app

    out = tmp_path / "yarn"
    # a string whose nearest demonstration the arm can run with the fork in the holder
    args = ["task", "yarn", "--model", str(fork_model), "--string", "0.0009,0.0287,0.1364", "--out", str(out),
            "--method", "1nn", "--trials", "1", "--workers", "1", "--no-gif",
            "--arm", "--arm-trials", "1", "--arm-grip-depth", str(HOLDER)]
    res = CliRunner().invoke(app, args)
    if res.exit_code != 0 and "render" in res.output:
        pytest.skip(f"no offscreen rendering here: {res.output.strip()}")
    assert res.exit_code == 0, res.output
    arm = json.loads((out / "result.json").read_text())["arm"]
    assert "error" not in arm, arm.get("error")  # this demonstration's motion runs on the arm
    assert arm["trials"] == 1 and arm["start_sampling"]["accepted"] == 1 and "on the arm" in res.output
    plan = json.loads((out / "arm_plan.json").read_text())
    assert plan["joint_names"] and len(plan["points"]) > 10
    bad = CliRunner().invoke(app, [*args[:args.index("--arm-grip-depth")], "--arm-grip-depth", "nan"])
    assert bad.exit_code != 0 and "grip depth nan" in bad.output and "Traceback" not in bad.output


def test_a_bad_environment_geom_is_a_one_line_error() -> None:
    from demospace.robot.errors import RobotError
    from demospace.robot.model import StaticGeom

    with pytest.raises(RobotError, match="type must be one of box"):
        RobotModel.gen3(environment=(StaticGeom("lump", "mesh", (0.1, 0.1, 0.1), (0.5, 0.0, 0.1)),))
    with pytest.raises(RobotError, match="expected keys name, type, size, pos, quat"):
        StaticGeom.from_dict({"name": "lump", "type": "box"})

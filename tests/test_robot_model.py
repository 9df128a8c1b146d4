"""Robot model: the shipped Gen3 MJCF against the independent closed-form model of
pykinovagen3 (FK, Jacobian, mass matrix, Coriolis, gravity), limits, user models."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
kg3_fk = pytest.importorskip("kinova_gen3.kinematics.forward_kinematics")
from kinova_gen3.dynamics.coriolis import coriolis  # noqa: E402
from kinova_gen3.dynamics.gravity import gravity  # noqa: E402
from kinova_gen3.dynamics.mass_matrix import mass_matrix  # noqa: E402
from kinova_gen3.kinematics.jacobian import jacobian  # noqa: E402

from demospace.data.channels import quat_to_mat  # noqa: E402
from demospace.errors import DemospaceError  # noqa: E402
from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.model import GEN3_XML, RobotModel, Tool  # noqa: E402

# pykinovagen3 puts its end effector 0.0615 m below joint 7; Kinova's URDF (our flange) 0.061525 m
PYKINOVA_EE = Tool(pos=(0.0, 0.0, -0.000025))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def test_gen3_matches_pykinovagen3_on_100_configurations() -> None:
    robot = RobotModel.gen3(PYKINOVA_EE)
    rng = np.random.default_rng(0)
    g_ratio = 9.81 / 9.80665  # MuJoCo's default gravity vs pykinovagen3's standard gravity
    worst = dict.fromkeys(("fk", "rot", "jac", "mass", "coriolis", "gravity"), 0.0)
    for _ in range(100):
        q = rng.uniform(robot.lower.clip(-np.pi), robot.upper.clip(max=np.pi))
        qd = rng.uniform(-1.5, 1.5, 7)
        p, r = robot.fk(q)
        p_ref, r_ref = kg3_fk.forward_kinematics(q)
        worst["fk"] = max(worst["fk"], _rel(p, p_ref))
        worst["rot"] = max(worst["rot"], float(np.abs(r - r_ref).max()))
        worst["jac"] = max(worst["jac"], _rel(robot.jacobian(q), jacobian(q)))
        worst["mass"] = max(worst["mass"], _rel(robot.mass_matrix(q), mass_matrix(q)))
        g = robot.gravity(q)
        worst["gravity"] = max(worst["gravity"], _rel(g, gravity(q) * g_ratio))
        worst["coriolis"] = max(worst["coriolis"], _rel(robot.bias(q, qd) - g, coriolis(q, qd)))
    assert all(v < 1e-6 for v in worst.values()), worst


def test_gen3_limits_are_the_dissertations() -> None:
    robot = RobotModel.gen3(limits="dissertation")
    assert robot.velocity_limits.tolist() == [1.39] * 4 + [1.22] * 3
    assert robot.torque_limits.tolist() == [32.0] * 4 + [13.0] * 3
    assert robot.acceleration_limits is None
    # the default: Kinova's ROS 2 driver limits (ros2_kortex gen3 7dof joint_limits.yaml), A.11.2 torques
    driver = RobotModel.gen3()
    assert driver.velocity_limits.tolist() == [0.8727] * 7
    assert driver.acceleration_limits is not None and driver.acceleration_limits.tolist() == [1.0] * 4 + [10.0] * 3
    assert driver.torque_limits.tolist() == [32.0] * 4 + [13.0] * 3
    assert RobotModel.from_dict(driver.to_dict()).acceleration_limits.tolist() == [1.0] * 4 + [10.0] * 3
    with pytest.raises(RobotError, match="'driver' or 'dissertation'"):
        RobotModel.gen3(limits="fast")  # type: ignore[arg-type]
    # Gen3 user guide: joints 2, 4, 6 limited to 128.9, 147.8, 120.3 degrees; the others unlimited
    np.testing.assert_allclose(np.degrees(robot.upper[[1, 3, 5]]), [128.9, 147.8, 120.3], atol=1e-4)
    assert np.all(np.isinf(robot.upper[[0, 2, 4, 6]]))
    assert robot.joint_names == [f"joint_{i}" for i in range(1, 8)]


def test_tool_transform_and_payload() -> None:
    bare = RobotModel.gen3(Tool())
    tool = Tool(pos=(0.01, -0.02, 0.2), quat=(np.cos(0.3), 0.0, np.sin(0.3), 0.0), mass=0.5, com=(0, 0, 0.05))
    robot = RobotModel.gen3(tool)
    q = np.array([0.3, 0.5, -0.2, 1.2, 0.4, -0.6, 0.9])
    p0, r0 = bare.fk(q)
    p, r = robot.fk(q)
    np.testing.assert_allclose(p, p0 + r0 @ np.array(tool.pos), atol=1e-12)
    np.testing.assert_allclose(r, r0 @ quat_to_mat(np.array(tool.quat)), atol=1e-12)
    # the payload adds its weight: 0.5 kg more mass in the dynamics
    assert robot.mj.body_mass.sum() == pytest.approx(bare.mj.body_mass.sum() + 0.5)
    assert np.abs(robot.gravity(q) - bare.gravity(q)).max() > 0.1
    assert Tool.from_dict(tool.to_dict()) == tool


URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0 0 0.2"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0 0.15"/><mass value="0.5"/>
    <inertia ixx="0.005" iyy="0.005" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
</robot>
"""


def test_user_urdf_with_end_effector_body(tmp_path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(URDF)
    robot = RobotModel.from_file(path, ee="l2", velocity_limits=[2, 2], torque_limits=[10, 10],
                                 tool=Tool(pos=(0, 0, 0.3)))
    assert robot.nq == 2 and robot.joint_names == ["j1", "j2"]
    p, _ = robot.fk([0.0, 0.0])
    np.testing.assert_allclose(p, [0.0, 0.0, 0.7], atol=1e-12)
    p, _ = robot.fk([np.pi / 2, 0.0])  # rotate about y: the arm lies along +x
    np.testing.assert_allclose(p, [0.7, 0.0, 0.0], atol=1e-12)
    # static torque of the horizontal arm: 1 kg at 0.2 m + 0.5 kg at 0.55 m
    assert robot.gravity([np.pi / 2, 0.0])[0] == pytest.approx(-9.81 * (0.2 + 0.5 * 0.55), rel=1e-9)
    back = RobotModel.from_dict(robot.to_dict())
    np.testing.assert_allclose(back.fk([0.3, 0.2])[0], robot.fk([0.3, 0.2])[0])


def test_bad_models_are_robot_errors(tmp_path) -> None:
    with pytest.raises(RobotError, match="no site or body named 'nope'"):
        RobotModel.from_file(GEN3_XML, ee="nope", velocity_limits=[1] * 7, torque_limits=[1] * 7)
    with pytest.raises(RobotError, match="does not exist"):
        RobotModel.from_file(tmp_path / "missing.xml", ee="x", velocity_limits=[1], torque_limits=[1])
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint/></body></worldbody")
    with pytest.raises(RobotError, match="cannot load"):
        RobotModel.from_file(bad, ee="x", velocity_limits=[1], torque_limits=[1])
    (tmp_path / "a.urdf").write_text(URDF)
    with pytest.raises(RobotError, match="torque_limits must be 2 positive"):
        RobotModel.from_file(tmp_path / "a.urdf", ee="l2", velocity_limits=[1, 1], torque_limits=[1, -1])
    assert issubclass(RobotError, DemospaceError)


def test_lazy_package_and_missing_dependency_message() -> None:
    import demospace.robot as robot_pkg
    from demospace.robot.errors import require_module

    assert robot_pkg.RobotModel is RobotModel
    with pytest.raises(AttributeError):
        _ = robot_pkg.no_such_name
    with pytest.raises(RobotError, match=r"pip install 'demospace\[robot\]'"):
        require_module("no_such_module_for_demospace")

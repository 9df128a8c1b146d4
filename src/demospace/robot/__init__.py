"""Robot execution: Kinova Gen3 model, IK, time-optimal retiming with a warp budget,
simulated tracking and export (dissertation 2.5.2, 3.6, 3.7, A.11).

Needs the `robot` extra (mujoco, casadi). Names are imported lazily, so `import
demospace.robot` works without it and the first use says what to install.

    from demospace.robot import plan_from_model, simulate_points, write_bag, write_goal
    plan = plan_from_model("runs/fork", z=[0.0, 0.5, -1.0], c_warp=0.05, speed_scale=0.5)
    plan.save("plan.json"); print(plan.summary()["margins"], simulate_points(plan).summary())
    write_goal(plan, "goal.yaml"); write_bag(plan, "plan_bag")

Plans start and end at rest, respect the joint speed, acceleration and torque limits (the
Gen3's ROS 2 driver limits by default) on the fine check grid and at the exported points,
and keep clear of the table and the arm itself; each of these checks fails closed.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from demospace.robot.errors import RobotError

_EXPORTS = {
    "RobotModel": "model", "Tool": "model", "StaticGeom": "model", "FORK_IN_GRIPPER": "model", "wrap_offsets": "model",
    "CollisionChecker": "collision", "Clearance": "collision",
    "Placement": "placement", "smooth_poses": "placement",
    "IKOptions": "ik", "IKResult": "ik", "solve_path": "ik",
    "JointPath": "retime", "Constraint": "retime", "JointSpeedLimit": "retime", "JointTorqueLimit": "retime",
    "JointAccelLimit": "retime", "WarpBudget": "retime", "fine_check": "retime",
    "Retimed": "retime", "retime": "retime", "gen3_limits": "retime",
    "Plan": "plan", "plan_path": "plan", "plan_from_model": "plan", "model_poses": "plan",
    "SimResult": "simulate", "simulate": "simulate", "simulate_points": "simulate", "render_frames": "simulate",
    "save_gif": "simulate",
    "joint_trajectory": "export", "end_effector": "export", "check_points": "export", "write_csv": "export",
    "write_json": "export", "read_csv": "export",
    "follow_joint_trajectory_goal": "ros", "write_goal": "ros", "write_bag": "ros", "read_bag": "ros",
}

__all__ = ["RobotError", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f"demospace.robot.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'demospace.robot' has no attribute {name!r}")

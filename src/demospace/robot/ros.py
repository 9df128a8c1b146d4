"""ROS 2 files of a plan: a control_msgs/action/FollowJointTrajectory goal (YAML or JSON) and a
rosbag2 bag (MCAP or sqlite3) with the JointTrajectory on a topic.

The goal holds the fields every ROS 2 distribution's FollowJointTrajectory.Goal has
(trajectory, path_tolerance, goal_tolerance, goal_time_tolerance); the fields left out keep
their defaults when the YAML is loaded with `ros2 action send_goal` (or
`rosidl_runtime_py.set_message_fields`):

    ros2 action send_goal /joint_trajectory_controller/follow_joint_trajectory \\
        control_msgs/action/FollowJointTrajectory "$(cat goal.yaml)"

Bags are written with the pure-Python `rosbags` package (the `robot` extra) in rosbag2
metadata version 8 (the older of the two it writes), messages in CDR with the ROS 2 Humble
definitions: the trajectory (trajectory_msgs/msg/JointTrajectory) on `topic` and the planned
tool path (nav_msgs/msg/Path, base frame) on `tool_topic`, so

    ros2 bag play plan_bag --topics /joint_trajectory_controller/joint_trajectory

sends the motion to a running joint_trajectory_controller. `read_bag` reads one back.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from demospace.io_atomic import atomic_write_bytes
from demospace.robot.errors import RobotError, require_module
from demospace.robot.export import Exportable, _stamp, end_effector, joint_trajectory

#: where a ROS 2 joint_trajectory_controller named joint_trajectory_controller listens
DEFAULT_TOPIC = "/joint_trajectory_controller/joint_trajectory"
DEFAULT_TOOL_TOPIC = "/demospace/tool_path"
Storage = Literal["mcap", "sqlite3"]


def _tolerance(name: str, value: float) -> float:
    if not (value >= 0 and math.isfinite(value)):
        raise RobotError(f"{name} must be a finite number >= 0; got {value}.")
    return float(value)


def follow_joint_trajectory_goal(plan: Exportable, rate: float = 100.0, joint_prefix: str = "",
                                 path_tolerance: float = 0.1, goal_tolerance: float = 0.01,
                                 goal_velocity_tolerance: float = 0.05,
                                 goal_time_tolerance: float = 0.5) -> dict[str, Any]:
    """A FollowJointTrajectory goal: the plan's JointTrajectory, per-joint tolerances (rad,
    rad/s; the controller aborts when a joint leaves `path_tolerance` of the trajectory on the
    way or ends farther than `goal_tolerance` / `goal_velocity_tolerance` from the last point)
    and `goal_time_tolerance` (s, how late the goal may be reached)."""
    traj = joint_trajectory(plan, rate, joint_prefix)
    path_tol = _tolerance("path_tolerance", path_tolerance)
    goal_tol = _tolerance("goal_tolerance", goal_tolerance)
    vel_tol = _tolerance("goal_velocity_tolerance", goal_velocity_tolerance)
    names = traj["joint_names"]
    return {"trajectory": traj,
            "path_tolerance": [{"name": n, "position": path_tol, "velocity": 0.0, "acceleration": 0.0}
                               for n in names],
            "goal_tolerance": [{"name": n, "position": goal_tol, "velocity": vel_tol, "acceleration": 0.0}
                               for n in names],
            "goal_time_tolerance": _stamp(_tolerance("goal_time_tolerance", goal_time_tolerance))}


def write_goal(plan: Exportable, path: str | Path, rate: float = 100.0, joint_prefix: str = "",
               **tolerances: float) -> Path:
    """Write the FollowJointTrajectory goal: YAML for a .yaml / .yml path, JSON otherwise."""
    import yaml

    goal = follow_joint_trajectory_goal(plan, rate, joint_prefix, **tolerances)
    path = Path(path)
    text = (yaml.safe_dump(goal, sort_keys=False, default_flow_style=None) if path.suffix.lower() in (".yaml", ".yml")
            else json.dumps(goal, indent=1))
    atomic_write_bytes(path, text.encode())
    return path


def _typestore() -> Any:
    typesys = require_module("rosbags.typesys")
    return typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


def _trajectory_msg(ts: Any, traj: dict[str, Any]) -> Any:
    t = ts.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](**traj["header"]["stamp"]),
                                      frame_id=traj["header"]["frame_id"])
    points = [t["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.asarray(p["positions"], dtype=np.float64),
        velocities=np.asarray(p["velocities"], dtype=np.float64),
        accelerations=np.asarray(p["accelerations"], dtype=np.float64),
        effort=np.asarray(p["effort"], dtype=np.float64),
        time_from_start=t["builtin_interfaces/msg/Duration"](**p["time_from_start"])) for p in traj["points"]]
    return t["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(traj["joint_names"]),
                                                    points=points)


def _path_msg(ts: Any, ee: dict[str, Any], start_ns: int) -> Any:
    t = ts.types
    poses = []
    for time_s, pose in zip(ee["time_s"], ee["poses"], strict=True):
        ns = start_ns + int(round(time_s * 1e9))
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        x, y, z, rw, rx, ry, rz = (float(v) for v in pose)
        poses.append(t["geometry_msgs/msg/PoseStamped"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=ee["frame_id"]),
            pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                                             orientation=t["geometry_msgs/msg/Quaternion"](x=rx, y=ry, z=rz, w=rw))))
    stamp = t["builtin_interfaces/msg/Time"](sec=start_ns // 1_000_000_000, nanosec=start_ns % 1_000_000_000)
    return t["nav_msgs/msg/Path"](header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=ee["frame_id"]), poses=poses)


def write_bag(plan: Exportable, path: str | Path, rate: float = 100.0, joint_prefix: str = "",
              topic: str = DEFAULT_TOPIC, tool_topic: str | None = DEFAULT_TOOL_TOPIC, storage: Storage = "mcap",
              start_ns: int | None = None, overwrite: bool = False) -> Path:
    """Write a rosbag2 folder at `path` with the plan's JointTrajectory (one message on `topic`)
    and, unless tool_topic is None, the planned tool path (nav_msgs/Path). start_ns: the bag
    time of the messages (default: now). An existing bag folder is replaced only with overwrite."""
    rosbag2 = require_module("rosbags.rosbag2")
    if storage not in ("mcap", "sqlite3"):
        raise RobotError(f"bag storage must be 'mcap' or 'sqlite3'; got {storage!r}.")
    path = Path(path)
    if path.exists():
        if not (overwrite and path.is_dir() and (path / "metadata.yaml").exists()):
            raise RobotError(f"{path} exists; choose another bag folder"
                             + (" (it is not a rosbag2 folder, so it is never replaced)." if overwrite else
                                " or pass overwrite."))
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    traj = joint_trajectory(plan, rate, joint_prefix)  # vetted by check_points
    ts = _typestore()
    stamp = time.time_ns() if start_ns is None else int(start_ns)
    plugin = rosbag2.StoragePlugin.MCAP if storage == "mcap" else rosbag2.StoragePlugin.SQLITE3
    with rosbag2.Writer(path, version=8, storage_plugin=plugin) as writer:
        conn = writer.add_connection(topic, "trajectory_msgs/msg/JointTrajectory", typestore=ts)
        writer.write(conn, stamp, ts.serialize_cdr(_trajectory_msg(ts, traj), "trajectory_msgs/msg/JointTrajectory"))
        if tool_topic is not None:
            ee = end_effector(plan, rate, f"{joint_prefix}base_link")
            conn = writer.add_connection(tool_topic, "nav_msgs/msg/Path", typestore=ts)
            writer.write(conn, stamp, ts.serialize_cdr(_path_msg(ts, ee, stamp), "nav_msgs/msg/Path"))
    return path


def read_bag(path: str | Path, topic: str = DEFAULT_TOPIC) -> dict[str, Any]:
    """The first JointTrajectory on `topic` of a rosbag2 folder, as the dict `joint_trajectory`
    writes (plus `bag_time_ns`, the message's time in the bag)."""
    rosbag2 = require_module("rosbags.rosbag2")
    ts = _typestore()
    try:
        reader_cm = rosbag2.Reader(Path(path))
    except Exception as exc:  # rosbags raises its own errors for a missing or broken bag
        raise RobotError(f"{path}: not a readable rosbag2 folder ({exc}).") from None
    with reader_cm as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise RobotError(f"{path}: no topic {topic!r} (topics: {sorted({c.topic for c in reader.connections})}).")
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            return {"header": {"stamp": {"sec": int(msg.header.stamp.sec), "nanosec": int(msg.header.stamp.nanosec)},
                               "frame_id": str(msg.header.frame_id)},
                    "joint_names": [str(n) for n in msg.joint_names],
                    "points": [{"positions": p.positions.tolist(), "velocities": p.velocities.tolist(),
                                "accelerations": p.accelerations.tolist(), "effort": p.effort.tolist(),
                                "time_from_start": {"sec": int(p.time_from_start.sec),
                                                    "nanosec": int(p.time_from_start.nanosec)}}
                               for p in msg.points],
                    "bag_time_ns": int(stamp)}
    raise RobotError(f"{path}: topic {topic!r} has no message.")

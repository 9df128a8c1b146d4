"""From a latent (or a recorded pose path) to a timed joint trajectory: the robot pipeline.

    decode z (physical units) -> place in the workspace -> IK -> joint spline -> retime

`plan_from_model` decodes through `TrainedModel` (the one place that applies the model's
inverse normalisation); `plan_path` starts from a pose path (T, 7) in physical units.
A `Plan` saves to / loads from one JSON file (format "demospace-robot-plan") that holds what
is needed to rebuild the exact timing and a ROS-style JointTrajectory for replay.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.data.channels import POSE_CHANNELS
from demospace.robot.errors import RobotError
from demospace.robot.export import joint_trajectory
from demospace.robot.ik import IKOptions, IKResult, solve_path
from demospace.robot.model import RobotModel
from demospace.robot.placement import Placement, smooth_poses
from demospace.robot.retime import Boundary, JointPath, Retimed, gen3_limits, retime

if TYPE_CHECKING:
    from demospace.trained import TrainedModel

PLAN_FORMAT = "demospace-robot-plan"
PLAN_VERSION = 1


@dataclass
class Plan:
    """A retimed joint trajectory with everything that produced it."""

    robot: RobotModel
    placement: Placement
    target: np.ndarray  # (T, 7) tool poses in the base frame, at path positions s_target
    s_target: np.ndarray
    q_waypoints: np.ndarray  # (T, nq) IK solution at s_target
    path: JointPath
    timing: Retimed
    ik: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return self.timing.duration

    def sample(self, times: Any) -> dict[str, np.ndarray]:
        """t, s, q, qd, qdd at the given times plus the planned tool poses `ee` (N, 7)."""
        out = self.timing.sample(times)
        out["ee"] = self.robot.tool_poses(out["q"])
        return out

    def target_at(self, s: Any) -> np.ndarray:
        """Target tool positions (N, 3) at path positions s (linear between recorded poses)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
        return np.stack([np.interp(s, self.s_target, self.target[:, i]) for i in range(3)], axis=1)

    def path_deviation(self, factor: int = 4) -> dict[str, float]:
        """How far the planned tool path (FK of the joint spline) is from the target poses."""
        s = np.linspace(0.0, 1.0, (len(self.s_target) - 1) * factor + 1)
        q = self.path(s)
        pos = np.stack([self.robot.fk(qi)[0] for qi in q])
        err = np.linalg.norm(pos - self.target_at(s), axis=1)
        return {"max_mm": float(1e3 * err.max()), "rms_mm": float(1e3 * np.sqrt(np.mean(err ** 2)))}

    def summary(self) -> dict[str, Any]:
        return {"duration_s": self.duration, **{k: v for k, v in self.timing.summary().items() if k != "duration_s"},
                "ik": self.ik, "path_deviation": self.path_deviation(), "source": self.source}

    # --- files -------------------------------------------------------------------------
    def to_dict(self, rate: float = 100.0) -> dict[str, Any]:
        return {"format": PLAN_FORMAT, "version": PLAN_VERSION, "source": self.source,
                "robot": self.robot.to_dict(), "placement": self.placement.to_dict(),
                "target": {"channels": list(POSE_CHANNELS), "s": self.s_target.tolist(),
                           "poses": self.target.tolist()},
                "joint_path": {"s": self.s_target.tolist(), "q": self.q_waypoints.tolist(),
                               "segments": self.path.segments},
                "timing": {"s": self.timing.s.tolist(), "sd": self.timing.sd.tolist(),
                           "c_warp": _num(self.timing.c_warp),
                           "boundary": self.timing.boundary, "solver": self.timing.solver,
                           "iterations": self.timing.iterations, "solve_seconds": self.timing.solve_seconds,
                           "slowdown": self.timing.slowdown, "check": self.timing.check},
                "ik": self.ik, "summary": _jsonable(self.summary()),
                "joint_trajectory": joint_trajectory(self, rate)}

    def save(self, path: str | Path, rate: float = 100.0) -> Path:
        """Write the plan JSON (with a JointTrajectory sampled at `rate` Hz)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(_jsonable(self.to_dict(rate)), indent=1))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise RobotError(f"plan file {path} does not exist; write one with `demospace robot plan`.") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise RobotError(f"{path}: not a readable JSON plan ({exc}).") from None
        if not isinstance(d, dict) or d.get("format") != PLAN_FORMAT:
            raise RobotError(f"{path}: not a demospace robot plan (format marker {PLAN_FORMAT!r} missing).")
        if d.get("version") != PLAN_VERSION:
            raise RobotError(f"{path}: plan version {d.get('version')} is not supported (expected {PLAN_VERSION}).")
        try:
            robot = RobotModel.from_dict(d["robot"])
            jp = d["joint_path"]
            s_t = np.asarray(jp["s"], dtype=np.float64)
            q_w = np.asarray(jp["q"], dtype=np.float64)
            jpath = JointPath(s_t, q_w, jp.get("segments"))
            tm = d["timing"]
            c_warp = math.inf if tm["c_warp"] is None else float(tm["c_warp"])
            timing = Retimed(jpath, np.asarray(tm["s"], dtype=np.float64), np.asarray(tm["sd"], dtype=np.float64),
                             c_warp, tm["boundary"], tm.get("solve_seconds", 0.0), tm.get("solver", ""),
                             tm.get("iterations", 0), tm.get("slowdown", 1.0), tm.get("check", {}))
            target = np.asarray(d["target"]["poses"], dtype=np.float64)
            return cls(robot, Placement.from_dict(d["placement"]), target,
                       np.asarray(d["target"]["s"], dtype=np.float64), q_w, jpath, timing, d.get("ik", {}),
                       d.get("source", {}))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, RobotError):
                raise
            raise RobotError(f"{path}: malformed plan ({type(exc).__name__}: {exc}).") from None


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --- pipeline -----------------------------------------------------------------------------------
def plan_path(poses: Any, robot: RobotModel | None = None, placement: Placement | None = None,
              c_warp: float = 0.05, grid: int = 100, boundary: Boundary = "free", segments: int | None = None,
              q0: Any | None = None, ik_options: IKOptions | None = None, smooth: int = 0,
              safety: float = 0.01, s: Any | None = None, source: dict[str, Any] | None = None) -> Plan:
    """Plan a pose path (T, 7) x, y, z, rw, rx, ry, rz in physical units, demonstration frame.

    placement: demonstration -> base frame (default: `Placement.centered(poses)`);
    segments: pieces of the joint spline (default (grid - 1) // 3, so that spline knots fall
    on solver grid points and each piece spans 3 grid intervals); smooth: a Savitzky-Golay
    window for raw recordings (0: none); s: path positions of the poses (default uniform).
    """
    robot = robot or RobotModel.gen3()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise RobotError(f"pose path must be (T, 7) with channels {', '.join(POSE_CHANNELS)}; got {poses.shape}.")
    placement = placement or Placement.centered(poses)
    target = placement.apply(smooth_poses(poses, smooth) if smooth else poses)
    s_t = np.linspace(0.0, 1.0, len(target)) if s is None else np.asarray(s, dtype=np.float64)
    ik: IKResult = solve_path(robot, target, q0, ik_options)
    if segments is None:
        segments = max(1, min((grid - 1) // 3, len(s_t) - 3))
    jpath = JointPath(s_t, ik.q, segments)
    timing = retime(jpath, gen3_limits(robot, c_warp), grid=grid, boundary=boundary, safety=safety)
    return Plan(robot, placement, target, s_t, ik.q, jpath, timing, ik.summary(), dict(source or {}))


def model_poses(model: TrainedModel | str | Path, z: Any, times: Any | None = None) -> np.ndarray:
    """Decode one latent through a TrainedModel (or its folder) to a pose path (T, 7), physical units."""
    from demospace.trained import TrainedModel, load_model

    tm = model if isinstance(model, TrainedModel) else load_model(model)
    if tuple(tm.channels) != POSE_CHANNELS:
        raise RobotError(f"model {tm.folder} has channels {tm.channels}; the robot pipeline needs poses "
                         f"{list(POSE_CHANNELS)} (e.g. a model trained on the fork data).")
    return tm.decode(np.asarray(z, dtype=np.float32).reshape(1, -1), times)[0].astype(np.float64)


def plan_from_model(model: TrainedModel | str | Path, z: Any, placement: Placement | None = None,
                    **kwargs: Any) -> Plan:
    """Plan the motion a TrainedModel (or model folder) decodes from latent z.

    The default placement centres the model's mean path (z = 0), so that every latent is placed
    by the same transform and moving a slider moves the robot's path the same way.
    """
    from demospace.trained import TrainedModel, load_model

    tm = model if isinstance(model, TrainedModel) else load_model(model)
    poses = model_poses(tm, z)
    if placement is None:
        placement = Placement.centered(model_poses(tm, np.zeros(tm.latent_dim)))
    src = {"model": str(tm.folder), "family": tm.family, "z": [float(v) for v in np.ravel(z)]}
    return plan_path(poses, placement=placement, source=src, **kwargs)

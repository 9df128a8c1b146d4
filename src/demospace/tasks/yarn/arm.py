"""The chosen fork motion run on the simulated Gen3 holding the fork, with the yarn in the scene (3.7).

    demonstration frame --`arm_placement`--> base frame -> rejection-sampled start + plan
    -> `robot.simulate` (500 Hz PID) -> simulated fork pose -> back to the demonstration
    frame -> `YarnSim.rollout` with the fork following that pose

* Placement (`arm_placement`): the yarn scene is put in front of the arm by one fixed rigid
  transform, used for the plate and the fork path alike: turned by `ARM_YAW` about the
  vertical, the plate centre at `ARM_PLATE_CENTER` (0.75 m in front of the base) and the plate's
  underside (the scene's table top) on the robot model's table, the base's mounting plane z = 0.
* Tool (`fork_tool`): the scene's fork in a Robotiq 2F-85, read off the scene's "handle" geom:
  the fingertips close on the handle `GRIP_DEPTH` from its end, the flange is
  `FORK_IN_GRIPPER.collision_length` (0.15 m) further back along the handle's axis with its z
  axis pointing down the handle, and the tool frame is the fork frame (its origin the prong tips,
  the point the demonstrations track); payload and gripper collision capsule as
  `FORK_IN_GRIPPER`. Reading it off the scene keeps the hold right whichever way the scene's
  fork frame is drawn. The fork is held nearly flat while it scrapes along the floor and up the
  wall, so its handle's end passes low over the plate's rim on the demonstrator's side, and a
  gripper (collision capsule of 45 mm radius) on the bare handle's end meets the rim: with
  `GRIP_DEPTH` no sampled start works for any of every 20th demonstration (6 tries each).
  `grip_depth` < 0 models a holder that extends the handle; `HOLDER_DEPTH` (-0.08: the
  fingertips 8 cm beyond the handle's end) lets 10 of those 12 start, and is what the CLI's
  `--arm` uses unless told otherwise (the holder itself, a thin rod, is not collision-checked).
* Collisions (`arm_robot`): the plate's floor and wall boxes, read from the scene's MuJoCo model
  and placed, are the robot's `environment`, so every check of the robot pipeline (IK waypoints,
  the joint spline) covers them besides self-collisions and the table. The fork's tines are meant
  to touch the plate and are not checked; the gripper capsule is.
* Start (`sample_start`, 3.7's rejection sampling): random joint vectors inside the ranges
  (seeded); each is tracked along the whole path by IK and rejected if the path is unusable (not
  reached, out of range, a jump, near a singularity, closer than the clearance to the arm, the
  table or the plate at a waypoint), then planned (`plan_path`: the joint spline is collision-
  checked between waypoints and retimed under the Gen3 limits) and rejected if that fails. The
  first start that passes wins; the tries and the reasons for rejection are counted.
* Coupling: one-way. The arm is simulated alone (PID tracking, `robot.simulate`); the fork in
  the yarn scene is the mocap body, driven along the simulated tool pose (position and
  orientation at every control tick) at the plan's timing. The yarn (2 g) cannot push the 1 kg
  gripper and its PID-held arm measurably, so what the tracked arm does is what the fork does; a
  single MuJoCo model of arm and yarn (MjSpec attach) would need the PID loop rewritten around
  the scene's physics and contacts switched on selectively, for no measurable change.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from demospace.data.channels import mat_to_quat, quat_to_mat, rot_z
from demospace.robot.errors import RobotError
from demospace.robot.model import FORK_IN_GRIPPER, LimitSet, RobotModel, StaticGeom, Tool
from demospace.robot.placement import Placement
from demospace.tasks.errors import TaskError, require_module
from demospace.tasks.yarn.scene import SceneSpec, build_model
from demospace.tasks.yarn.sim import RolloutResult, StringPose, YarnSim, check_path

if TYPE_CHECKING:
    from demospace.robot.plan import Plan
    from demospace.robot.simulate import SimResult

#: where the plate centre goes in the base frame (x, y; m), and the turn of the scene about the
#: vertical (rad): the demonstrations' +y (their main direction of travel; the demonstrator's
#: hand, and so the gripper, is on the plate's -y side) becomes the robot's +x, with the plate
#: 0.75 m out, the robot pipeline's own default heading and distance (`robot.placement`). Of the
#: quarter and eighth turns and centres 0.45-0.85 m tried (every 20th demonstration, 6 sampled
#: starts each, the fork held 8 cm further out, see `fork_tool`), this reached the most (10 of 12).
ARM_PLATE_CENTER = (0.75, 0.0)
ARM_YAW = -math.pi / 2
#: how far from the handle's end the gripper's fingertips close on it (m; the 2F-85's pads are
#: about 4 cm long, so the fingers hold the handle's last 4 cm). Negative: the fork sits in a
#: holder that extends the handle, the fingertips that far beyond its end.
GRIP_DEPTH = 0.04
#: the hold the arm can run: the fork in a holder, the fingertips 8 cm beyond the handle's end
HOLDER_DEPTH = -0.08

_GEOM_NAMES = {"mjGEOM_BOX": "box", "mjGEOM_CYLINDER": "cylinder", "mjGEOM_CAPSULE": "capsule",
               "mjGEOM_SPHERE": "sphere", "mjGEOM_ELLIPSOID": "ellipsoid"}


def _plate_parts(spec: SceneSpec) -> list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray]]:
    """The plate's collision geoms in the scene (demonstration frame): (name, type, size, pos, quat),
    every fixed geom with contacts except the scene's own table."""
    mujoco = require_module("mujoco")
    m = build_model(spec)
    parts = []
    for i in range(m.ngeom):
        name = m.geom(i).name
        if m.geom_bodyid[i] != 0 or name == "table" or not (m.geom_contype[i] or m.geom_conaffinity[i]):
            continue
        kind = _GEOM_NAMES.get(mujoco.mjtGeom(int(m.geom_type[i])).name)
        if kind is None:
            raise TaskError(f"the yarn scene's plate geom {name!r} is not a box, cylinder, capsule or sphere; "
                            "the arm's collision check cannot place it.")
        parts.append((name, kind, m.geom_size[i].copy(), m.geom_pos[i].copy(), m.geom_quat[i].copy()))
    if not parts:
        raise TaskError("the yarn scene has no plate geoms to collision-check the arm against.")
    return parts


def _floor(spec: SceneSpec) -> tuple[str, str, np.ndarray, np.ndarray, np.ndarray]:
    parts = {p[0]: p for p in _plate_parts(spec)}
    if "floor" not in parts:
        raise TaskError("the yarn scene has no geom named 'floor' (the plate's floor disc).")
    return parts["floor"]


def fork_tool(spec: SceneSpec | None = None, grip_depth: float = GRIP_DEPTH,
              gripper: Tool = FORK_IN_GRIPPER) -> Tool:
    """The scene's fork held in the gripper (module docstring): the tool transform from the
    scene's "handle" geom (its longest axis, pointing away from the prong tips), the payload and
    the collision capsule (length = flange to fingertips) from `gripper`."""
    mujoco = require_module("mujoco")
    sp = spec or SceneSpec()
    if not (math.isfinite(grip_depth) and grip_depth < sp.fork.handle_length):
        raise TaskError(f"grip depth {grip_depth}: give a finite number of metres below the handle's length "
                        f"({sp.fork.handle_length} m); negative: the fork sits in a holder that far out.")
    m = build_model(sp)
    try:
        g = m.geom("handle").id
    except KeyError:
        raise TaskError("the yarn scene's fork has no geom named 'handle'; the arm cannot tell where to hold it.") \
            from None
    if m.geom_type[g] != int(mujoco.mjtGeom.mjGEOM_BOX):
        raise TaskError("the yarn scene's fork handle is not a box; the arm cannot tell where to hold it.")
    k = int(np.argmax(m.geom_size[g]))
    centre = m.geom_pos[g].astype(np.float64)
    axis = quat_to_mat(m.geom_quat[g])[:, k]
    axis = axis if axis @ centre > 0 else -axis  # away from the tips
    fingertips = centre + (float(m.geom_size[g][k]) - grip_depth) * axis
    flange = fingertips + gripper.collision_length * axis
    # the rotation taking the fork frame into the flange frame: -axis (down the handle) to +z
    v = np.cross(-axis, [0.0, 0.0, 1.0])
    c = float(-axis[2])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    rot = np.eye(3) + vx + vx @ vx / (1.0 + c) if c > -1.0 + 1e-9 else np.diag([1.0, -1.0, -1.0])
    pos = rot @ -flange
    q = mat_to_quat(rot)
    return replace(gripper, pos=(float(pos[0]), float(pos[1]), float(pos[2])),
                   quat=(float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def arm_placement(spec: SceneSpec | None = None, center: Sequence[float] = ARM_PLATE_CENTER,
                  yaw: float = ARM_YAW, lift: float = 0.0) -> Placement:
    """The fixed transform from the demonstration frame to the Gen3 base frame: turn by `yaw`
    about the vertical, put the plate centre at `center` (x, y in the base frame) and the plate's
    underside `lift` metres above the robot's table (z = 0, the base's mounting plane; 0: on it)."""
    sp = spec or SceneSpec()
    if len(center) != 2 or not all(math.isfinite(float(v)) for v in (*center, yaw, lift)):
        raise TaskError(f"arm placement: center must be two finite numbers (m) and yaw, lift finite; got {center}, "
                        f"{yaw}, {lift}.")
    fl = _floor(sp)
    r = rot_z(float(yaw))
    cx, cy = sp.plate.center
    bottom = float(fl[3][2] - fl[2][1])  # the floor cylinder's underside
    t = np.array([float(center[0]), float(center[1]), float(lift)]) - r @ np.array([cx, cy, bottom])
    return Placement(tuple(mat_to_quat(r).tolist()), (float(t[0]), float(t[1]), float(t[2])))


def plate_geoms(placement: Placement, spec: SceneSpec | None = None) -> tuple[StaticGeom, ...]:
    """The plate's floor and wall boxes in the base frame, as the robot's `environment`."""
    r = placement.rotation
    t = np.asarray(placement.translation)
    out = []
    for name, kind, size, pos, quat in _plate_parts(spec or SceneSpec()):
        p = r @ pos + t
        q = mat_to_quat(r @ quat_to_mat(quat))
        out.append(StaticGeom(f"plate_{name}", kind, (float(size[0]), float(size[1]), float(size[2])),
                              (float(p[0]), float(p[1]), float(p[2])),
                              (float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
    return tuple(out)


def arm_robot(placement: Placement, spec: SceneSpec | None = None, tool: Tool | None = None,
              limits: LimitSet = "driver") -> RobotModel:
    """The Gen3 holding the fork (`tool`, default `fork_tool(spec)`), with the placed plate as
    obstacles; `limits` as `RobotModel.gen3` ("driver": Kinova's ROS 2 driver limits,
    "dissertation": A.11.2)."""
    if limits not in ("driver", "dissertation"):
        raise TaskError(f"arm limits must be 'driver' or 'dissertation'; got {limits!r}.")
    return RobotModel.gen3(tool or fork_tool(spec), limits, environment=plate_geoms(placement, spec))


# --- start configurations -------------------------------------------------------------------------
@dataclass
class StartSampling:
    """How a start configuration was found: tries, rejections by reason, the accepted start."""

    tries: int
    rejected: dict[str, int]
    seed: int
    clearance: float  # m
    q0: list[float] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"tries": self.tries, "accepted": 1 if self.q0 else 0, "rejected": dict(self.rejected),
                "seed": self.seed, "required_clearance_mm": 1e3 * self.clearance, "q0": list(self.q0),
                "seconds": self.seconds}


def _plan_reason(exc: RobotError) -> str:
    """A short rejection reason for a RobotError of `plan_path` after the IK was accepted."""
    msg = str(exc)
    if "joint path" in msg and ("collides" in msg or "too close" in msg):
        return "spline collides"
    if "outside its range" in msg:
        return "spline leaves the joint ranges"
    return "timing infeasible"


def sample_start(path: Any, robot: RobotModel, placement: Placement, tries: int = 60, seed: int = 0,
                 clearance: float = 0.01, grid: int = 100, c_warp: float = 0.05,
                 smooth: int = 0) -> tuple[Plan, StartSampling]:
    """The first rejection-sampled start whose whole plan is feasible (module docstring), and the
    sampling statistics; a one-line TaskError if none of `tries` starts gives one. `path` (T, 7):
    fork poses in the demonstration frame; grid, c_warp, smooth: as `plan_path`."""
    from demospace.robot.ik import IKOptions, path_problem, track
    from demospace.robot.plan import plan_path

    if not (isinstance(tries, int) and tries >= 1):
        raise TaskError(f"start sampling: tries must be a positive integer; got {tries!r}.")
    if not (clearance >= 0 and math.isfinite(clearance)):
        raise TaskError(f"start sampling: clearance must be >= 0 m; got {clearance}.")
    t0 = time.perf_counter()
    opt = IKOptions(clearance=clearance, seed=seed)
    try:
        poses = np.asarray(path, dtype=np.float64)
        target = placement.apply(poses)
    except RobotError as exc:
        raise TaskError(f"arm: {exc}") from None
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower + opt.joint_margin, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper - opt.joint_margin, np.pi)
    rejected: dict[str, int] = {}
    first_collision = ""
    for k in range(1, tries + 1):
        q0 = rng.uniform(lo, hi)
        why = path_problem(robot, track(robot, target, q0, opt, stop_early=True), opt)
        if why is None:
            try:
                plan = plan_path(poses, robot, placement, c_warp=c_warp, grid=grid, q0=q0, ik_options=opt,
                                 smooth=smooth, source={"task": "yarn", "start_seed": seed, "start_try": k})
            except RobotError as exc:
                why = _plan_reason(exc)
            else:
                stats = StartSampling(k, rejected, seed, clearance, [float(v) for v in q0], time.perf_counter() - t0)
                return plan, stats
        key = why.split(" (")[0]
        rejected[key] = rejected.get(key, 0) + 1
        if key == "collides" and not first_collision:
            first_collision = "; the first collision: " + why.split(" (", 1)[1].rstrip(")")
    detail = ", ".join(f"{n}x {k}" for k, n in sorted(rejected.items(), key=lambda kv: -kv[1]))
    raise TaskError(f"arm: none of {tries} sampled start configurations gives a feasible, collision-free motion "
                    f"({detail}{first_collision}). Move the plate (arm_placement: centre, yaw), hold the fork "
                    f"further out (fork_tool grip_depth), lower the clearance ({1e3 * clearance:.0f} mm) or sample "
                    "more starts.")


# --- running it -----------------------------------------------------------------------------------
def simulated_fork_path(plan: Plan, sim: SimResult) -> np.ndarray:
    """The simulated tool (fork tip) poses (N, 7) at every control tick, in the demonstration frame."""
    return plan.placement.inverse().apply(plan.robot.tool_poses(sim.q))


def commanded_path(plan: Plan, path: Any, times: Any) -> np.ndarray:
    """The demonstration-frame path (T, 7, uniform in the plan's path position s) at the plan's
    path positions at `times`: what the fork is commanded to do at those times."""
    p = check_path(path)
    s = plan.timing.sample(np.minimum(np.asarray(times, dtype=np.float64), plan.duration))["s"]
    grid = np.linspace(0.0, 1.0, len(p))
    out = np.stack([np.interp(s, grid, p[:, k]) for k in range(7)], axis=1)
    out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return out


@dataclass
class ArmReport:
    """The chosen motion on the simulated arm: plan, tracking, start sampling, yarn trials."""

    plan: Plan  # its placement: demonstration -> base frame
    sampling: StartSampling
    fork_path: np.ndarray  # (N, 7) simulated fork poses, demonstration frame, one per control tick
    times: np.ndarray  # (N,) s
    position_error_mm: np.ndarray  # (N,) simulated fork tip vs the commanded path at the same time
    orientation_error_deg: np.ndarray  # (N,)
    seeds: list[int]
    results: list[RolloutResult]
    simulation: dict[str, Any] = field(default_factory=dict)  # `SimResult.summary()`
    wall_s: float = 0.0

    @property
    def success(self) -> float:
        return float(np.mean([r.success for r in self.results])) if self.results else float("nan")

    def to_dict(self) -> dict[str, Any]:
        from demospace.robot.retime import margins

        pe, oe = self.position_error_mm, self.orientation_error_deg
        return {"success_rate": self.success, "trials": len(self.results), "seeds": list(self.seeds),
                "trial_success": [bool(r.success) for r in self.results],
                "trial_heights_mm": [round(1e3 * r.height, 2) if math.isfinite(r.height) else None
                                     for r in self.results],
                "duration_s": float(self.times[-1]), "placement": self.plan.placement.to_dict(),
                "tool": self.plan.robot.tool.to_dict(),
                "tracking_error": {"position_max_mm": float(pe.max()),
                                   "position_rms_mm": float(np.sqrt(np.mean(pe ** 2))),
                                   "orientation_max_deg": float(oe.max())},
                "start_sampling": self.sampling.to_dict(),
                "plan": {"limits": self.plan.limits, "margins": margins(self.plan.timing.check),
                         "path_deviation": self.plan.path_deviation(), "ik": self.plan.ik},
                "collision": self.plan.collision, "simulation": self.simulation,
                "coupling": "one-way: the simulated arm's tool pose drives the scene's mocap fork",
                "wall_s": self.wall_s}


def arm_trials(path: Any, pose: StringPose, seeds: Sequence[int], spec: SceneSpec | None = None,
               placement: Placement | None = None, bend_sd: float = 0.35, tries: int = 60, start_seed: int = 0,
               clearance: float = 0.01, grid: int = 100, c_warp: float = 0.05, smooth: int = 0,
               limits: LimitSet = "driver", tool: Tool | None = None) -> ArmReport:
    """Run a fork path (T, 7, demonstration frame) on the simulated Gen3 and roll the yarn out at
    `pose` once per seed with the fork following the arm (module docstring). placement: default
    `arm_placement(spec)`; bend_sd: the yarn's resting-angle spread (as `YarnSim`); tries,
    start_seed, clearance: the start sampling; grid, c_warp, smooth: the plan (`plan_path`);
    limits: the Gen3's ("driver", the default, plans 2-4x slower than the demonstrations' 4 s;
    "dissertation": A.11.2); tool: the fork in the gripper (default `fork_tool(spec)`).
    Sequential; a TaskError (one line) when no start works or the robot pipeline refuses."""
    from demospace.robot.simulate import simulate

    t0 = time.perf_counter()
    sp = spec or SceneSpec()
    pose = pose.check(sp)
    placement = placement or arm_placement(sp)
    robot = arm_robot(placement, sp, tool, limits)
    plan, sampling = sample_start(path, robot, placement, tries, start_seed, clearance, grid, c_warp, smooth)
    try:
        sim = simulate(plan)
    except RobotError as exc:
        raise TaskError(f"arm: {exc}") from None
    fork = simulated_fork_path(plan, sim)
    want = commanded_path(plan, path, sim.t)
    pos_err = 1e3 * np.linalg.norm(fork[:, :3] - want[:, :3], axis=1)
    dot = np.clip(np.abs(np.sum(fork[:, 3:] * want[:, 3:], axis=1)), 0.0, 1.0)
    rot_err = np.degrees(2.0 * np.arccos(dot))
    yarn = YarnSim(sp, bend_sd=bend_sd)
    duration = float(sim.t[-1])
    results = [yarn.rollout(fork, pose, int(s), duration=duration) for s in seeds]
    summary = {k: v for k, v in sim.summary().items() if not isinstance(v, list | dict)}
    return ArmReport(plan, sampling, fork, sim.t, pos_err, rot_err, [int(s) for s in seeds], results,
                     summary, time.perf_counter() - t0)

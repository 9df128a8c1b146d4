"""The arm: a MuJoCo model with its end-effector (tool) frame and its limits.

`RobotModel.gen3()` loads the Kinova Gen3 model shipped with the package (gen3.xml, written
from Kinova's published link frames, masses and inertias; see the file's header). Its limits,
`limits="driver"` (default): the joint speed and acceleration limits of Kinova's ROS 2 driver
(0.8727 rad/s on every joint; 1.0 rad/s^2 on joints 1-4, 10.0 rad/s^2 on 5-7), which a plan
sent through it must respect, with the dissertation's torque limits; `limits="dissertation"`:
A.11.2 exactly (joint speed 1.39 rad/s for joints 1-4 and 1.22 rad/s for 5-7, the Gen3
actuators' rated speeds; torque 32 Nm for 1-4 and 13 Nm for 5-7; no acceleration limit).
`RobotModel.from_file()` takes any MJCF or URDF instead, with the name of the end-effector
site or body and the limits.

Contacts are disabled in every loaded model, so collision geometry never changes the
dynamics (`demospace.robot.collision` checks collisions in its own copy). `environment`: fixed
obstacles around the arm (`StaticGeom`, e.g. a plate on the table), added to the world body so
that the same collision checks cover them (they have no mass; the dynamics never see them).

Everything here is in the robot base frame, SI units, joint order of the model.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from demospace.data.channels import mat_to_quat, quat_normalize, quat_to_mat
from demospace.robot.errors import RobotError, require_module

if TYPE_CHECKING:
    from demospace.robot.collision import CollisionChecker

GEN3_XML = Path(__file__).with_name("gen3.xml")
GEN3_VELOCITY_LIMITS = (1.39, 1.39, 1.39, 1.39, 1.22, 1.22, 1.22)  # rad/s, A.11.2
GEN3_TORQUE_LIMITS = (32.0, 32.0, 32.0, 32.0, 13.0, 13.0, 13.0)  # Nm, A.11.2
# Kinova's ROS 2 driver limits for the 7-DOF Gen3: Kinovarobotics/ros2_kortex,
# kortex_description/arms/gen3/7dof/config/joint_limits.yaml (maximum_velocities,
# maximum_accelerations; the same keys the ROS 1 kortex_driver reads to vet trajectories).
GEN3_DRIVER_VELOCITY_LIMITS = (0.8727,) * 7  # rad/s (50 deg/s)
GEN3_DRIVER_ACCELERATION_LIMITS = (1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0)  # rad/s^2
LimitSet = Literal["driver", "dissertation"]


@dataclass(frozen=True)
class Tool:
    """A rigid tool at a fixed transform from the flange (the end-effector site/body).

    pos, quat (rw, rx, ry, rz): the tool frame (e.g. the fork tip) in the flange frame.
    mass, com (flange frame), inertia (principal moments, kg m^2): an optional payload
    (gripper + tool) added to the last link's dynamics. collision_length, collision_radius:
    a collision capsule from the flange along the tool axis (the gripper; 0: none); the tool
    itself (e.g. the fork's tines, which are meant to touch things) is not collision-checked.
    """

    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    collision_length: float = 0.0
    collision_radius: float = 0.0

    def __post_init__(self) -> None:
        """A RobotError for a tool that is not a rigid body: a payload or collision capsule that would be
        dropped (a negative mass, inertia or size) would leave torques and collisions checked without it."""
        sizes = {"pos": 3, "quat": 4, "com": 3, "inertia": 3}
        for name, n in sizes.items():
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(float(x)) for x in v):
                raise RobotError(f"tool: {name} must be {n} finite numbers; got {list(v)}.")
        for name in ("mass", "collision_length", "collision_radius"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise RobotError(f"tool: {name} must be a finite number >= 0; got {v} (a negative value would "
                                 "leave the payload or the gripper out of the torque and collision checks).")
        if min(self.inertia) < 0:
            raise RobotError(f"tool: inertia must be principal moments >= 0; got {list(self.inertia)}.")
        if math.hypot(*self.quat) < 1e-9:
            raise RobotError(f"tool: quat {list(self.quat)} is not a rotation (zero length).")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Tool:
        if not isinstance(d, dict):
            raise RobotError(f"tool: expected an object with keys pos, quat, mass, com, inertia; got "
                             f"{type(d).__name__}.")
        try:
            kw: dict[str, Any] = {k: tuple(float(x) for x in v) if isinstance(v, list) else float(v)
                                  for k, v in d.items()}
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, RobotError):
                raise
            raise RobotError(f"tool: {exc}; expected keys pos, quat, mass, com, inertia.") from None


#: The fork held in a Robotiq 2F-85 gripper, as in the dissertation's experiments (2.5.1).
#: The fork tip is 0.27 m out along the flange axis (0.15 m to the fingertips + 0.12 m of
#: fork), fork frame aligned with the flange frame: an assumed calibration, pass your own.
#: Payload: the 2F-85's 0.925 kg (datasheet) with its centre of mass assumed 0.06 m out
#: and the inertia of a solid cylinder (r 0.04 m, h 0.12 m). Collision: the gripper as a
#: capsule from the flange to the fingertips (0.15 m), radius 0.045 m (the 2F-85 is about
#: 0.085 m across); the fork beyond the fingertips is not checked.
FORK_IN_GRIPPER = Tool(pos=(0.0, 0.0, 0.27), mass=0.925, com=(0.0, 0.0, 0.06),
                       inertia=(0.0015, 0.0015, 0.00074), collision_length=0.15, collision_radius=0.045)


GEOM_TYPES = ("box", "cylinder", "capsule", "sphere", "ellipsoid")


@dataclass(frozen=True)
class StaticGeom:
    """A fixed obstacle in the base frame: a MuJoCo primitive `type` (one of `GEOM_TYPES`) with
    MuJoCo's `size` (half sizes; radius, half length ...), centre `pos` (m) and orientation `quat`
    (rw, rx, ry, rz). Collision-checked against the arm and the tool's collision capsule."""

    name: str
    type: str
    size: tuple[float, float, float]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StaticGeom:
        try:
            size, pos, quat = (tuple(float(x) for x in d[k]) for k in ("size", "pos", "quat"))
            geom = cls(str(d["name"]), str(d["type"]), size, pos, quat)  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError) as exc:
            raise RobotError(f"environment geom: {exc}; expected keys name, type, size, pos, quat.") from None
        return geom.check()

    def check(self) -> StaticGeom:
        """This geom, or a RobotError naming what is wrong with it."""
        vals = (*self.size, *self.pos, *self.quat)
        if (self.type not in GEOM_TYPES or len(self.size) != 3 or len(self.pos) != 3 or len(self.quat) != 4
                or not all(np.isfinite(vals)) or np.linalg.norm(self.quat) < 1e-9):
            raise RobotError(f"environment geom {self.name!r}: type must be one of {', '.join(GEOM_TYPES)} with 3 "
                             f"finite sizes, a finite position and a nonzero quaternion; got {self}.")
        return self


@dataclass
class RobotModel:
    """A fixed-base arm: MuJoCo model + data, tool site, joint limits.

    Build with `RobotModel.gen3()` or `RobotModel.from_file(...)`; the methods evaluate
    kinematics and dynamics at one configuration (they reuse one `MjData`, so a model is
    not safe to share between threads). acceleration_limits: rad/s^2 per joint, or None
    (no acceleration limit). environment: the obstacles `from_file` added to `mj` (a record, so
    that plan files rebuild them).
    """

    mj: Any
    site: str
    velocity_limits: np.ndarray
    torque_limits: np.ndarray
    source: str
    ee: str
    tool: Tool = field(default_factory=Tool)
    acceleration_limits: np.ndarray | None = None
    environment: tuple[StaticGeom, ...] = ()

    def __post_init__(self) -> None:
        mujoco = require_module("mujoco")
        self._mujoco = mujoco
        self.data = mujoco.MjData(self.mj)
        self.site_id = self.mj.site(self.site).id
        self.nq = int(self.mj.nq)
        self.mj.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)  # dynamics never feel contacts
        self.velocity_limits = np.asarray(self.velocity_limits, dtype=np.float64)
        self.torque_limits = np.asarray(self.torque_limits, dtype=np.float64)
        if self.acceleration_limits is not None:
            self.acceleration_limits = np.asarray(self.acceleration_limits, dtype=np.float64)
        self._collisions: CollisionChecker | None = None
        for name, lim in (("velocity_limits", self.velocity_limits), ("torque_limits", self.torque_limits),
                          ("acceleration_limits", self.acceleration_limits)):
            if lim is None:
                continue
            if lim.shape != (self.nq,) or not np.all(np.isfinite(lim)) or not np.all(lim > 0):
                raise RobotError(f"{self.source}: {name} must be {self.nq} positive numbers (one per joint); "
                                 f"got {lim.tolist()}.")

    # --- construction --------------------------------------------------------------
    @classmethod
    def gen3(cls, tool: Tool | None = FORK_IN_GRIPPER, limits: LimitSet = "driver",
             environment: tuple[StaticGeom, ...] = ()) -> RobotModel:
        """The shipped Kinova Gen3 with `tool` (default: the fork in the gripper) and the limits
        of `limits`: "driver" (Kinova's ROS 2 driver's joint speed and acceleration limits,
        A.11.2 torques) or "dissertation" (A.11.2 speeds and torques, no acceleration limit);
        `environment`: obstacles to collision-check besides the table."""
        if limits == "driver":
            vel, acc = GEN3_DRIVER_VELOCITY_LIMITS, GEN3_DRIVER_ACCELERATION_LIMITS
        elif limits == "dissertation":
            vel, acc = GEN3_VELOCITY_LIMITS, None
        else:
            raise RobotError(f"Gen3 limits must be 'driver' or 'dissertation'; got {limits!r}.")
        return cls.from_file(GEN3_XML, ee="flange", velocity_limits=vel, torque_limits=GEN3_TORQUE_LIMITS,
                             tool=tool or Tool(), source="gen3", acceleration_limits=acc, environment=environment)

    @classmethod
    def from_file(cls, path: str | Path, ee: str, velocity_limits: Any, torque_limits: Any,
                  tool: Tool | None = None, source: str | None = None,
                  acceleration_limits: Any | None = None, environment: tuple[StaticGeom, ...] = ()) -> RobotModel:
        """Load an MJCF or URDF arm. `ee`: the site or body the tool is attached to;
        `environment`: fixed obstacles (base frame) added to the world body.

        The model must have only the arm's hinge/slide joints (a fixed base, no gripper
        joints); URDF links joined by fixed joints are merged into their parent by MuJoCo,
        so name the moving link as `ee` and give the offset in `tool`.
        """
        mujoco = require_module("mujoco")
        path = Path(path)
        tool = tool or Tool()
        if not path.exists():
            raise RobotError(f"robot model file {path} does not exist.")
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            base_model = spec.compile()
        except Exception as exc:  # mujoco raises ValueError with its parser message
            raise RobotError(f"{path}: MuJoCo cannot load it as MJCF or URDF ({exc}).") from None
        if base_model.nq != base_model.nv or base_model.nq == 0 or np.any(base_model.jnt_type < 2):
            raise RobotError(f"{path}: expected a fixed-base arm with only hinge/slide joints "
                             f"(nq={base_model.nq}, nv={base_model.nv}).")
        # the tool site: ee frame (site pose in its body, or the body frame) composed with the tool
        names_sites = [base_model.site(i).name for i in range(base_model.nsite)]
        names_bodies = [base_model.body(i).name for i in range(base_model.nbody)]
        if ee in names_sites:
            sid = names_sites.index(ee)
            body = base_model.body(int(base_model.site_bodyid[sid])).name
            p0, r0 = base_model.site_pos[sid].copy(), quat_to_mat(base_model.site_quat[sid])
        elif ee in names_bodies:
            body, p0, r0 = ee, np.zeros(3), np.eye(3)
        else:
            raise RobotError(f"{path}: no site or body named {ee!r}; sites: {names_sites}, bodies: {names_bodies}.")
        p = p0 + r0 @ np.asarray(tool.pos, dtype=np.float64)
        r = r0 @ quat_to_mat(np.asarray(tool.quat, dtype=np.float64))
        bspec = spec.body(body)
        bspec.add_site(name="demospace_tool", pos=p.tolist(), quat=mat_to_quat(r).tolist())
        if np.linalg.norm(p - p0) > 1e-3:  # draw the tool (massless, no collisions)
            bspec.add_geom(name="demospace_tool_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.008, 0, 0],
                           fromto=np.concatenate([p0, p]).tolist(), density=0.0, contype=0, conaffinity=0,
                           rgba=[0.2, 0.2, 0.25, 1.0])
        if tool.mass > 0:
            payload = bspec.add_body(name="demospace_payload", pos=(p0 + r0 @ np.asarray(tool.com)).tolist(),
                                     quat=mat_to_quat(r0).tolist())
            payload.mass = float(tool.mass)
            payload.inertia = [max(float(v), 1e-9) for v in tool.inertia]
            payload.explicitinertial = True
        if tool.collision_length > 0 and tool.collision_radius > 0:  # the gripper, for collision checks only
            axis = (p - p0) / np.linalg.norm(p - p0) if np.linalg.norm(p - p0) > 1e-9 else r0[:, 2]
            end = p0 + axis * float(tool.collision_length)
            bspec.add_geom(name="demospace_gripper", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                           size=[float(tool.collision_radius), 0, 0], fromto=np.concatenate([p0, end]).tolist(),
                           density=0.0, contype=1, conaffinity=1, rgba=[0.3, 0.3, 0.32, 0.4])
        environment = tuple(g.check() for g in environment)
        for g in environment:  # world-body geoms: never checked against the table or each other
            spec.worldbody.add_geom(name=g.name, type=getattr(mujoco.mjtGeom, f"mjGEOM_{g.type.upper()}"),
                                    size=list(g.size), pos=list(g.pos), quat=list(g.quat), density=0.0,
                                    contype=1, conaffinity=1, rgba=[0.85, 0.85, 0.8, 0.6])
        try:
            mj = spec.compile()
        except Exception as exc:
            raise RobotError(f"{path}: cannot attach the tool ({exc}).") from None
        return cls(mj, "demospace_tool", np.asarray(velocity_limits, dtype=np.float64),
                   np.asarray(torque_limits, dtype=np.float64), source or str(path), ee, tool,
                   None if acceleration_limits is None else np.asarray(acceleration_limits, dtype=np.float64),
                   environment)

    def to_dict(self) -> dict[str, Any]:
        """What `from_dict` needs to rebuild this robot (stored in plan files; "environment" only
        when there are obstacles)."""
        out = {"source": self.source, "ee": self.ee, "tool": self.tool.to_dict(),
               "velocity_limits": self.velocity_limits.tolist(), "torque_limits": self.torque_limits.tolist(),
               "acceleration_limits": None if self.acceleration_limits is None else self.acceleration_limits.tolist(),
               "joint_names": self.joint_names}
        if self.environment:
            out["environment"] = [g.to_dict() for g in self.environment]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobotModel:
        """Rebuild a robot from `to_dict` (a missing acceleration_limits key: no acceleration limit)."""
        if not isinstance(d, dict):
            raise RobotError(f"robot description: expected a JSON object; got {type(d).__name__}.")
        try:
            tool = Tool.from_dict(d.get("tool", {}))
            acc = d.get("acceleration_limits")
            env = tuple(StaticGeom.from_dict(g) for g in d.get("environment") or [])
            if d["source"] == "gen3":
                rob = cls.gen3(tool, environment=env)
                vel, tau = (np.asarray(d[k], dtype=np.float64) for k in ("velocity_limits", "torque_limits"))
                acc_arr = None if acc is None else np.asarray(acc, dtype=np.float64)
                _gen3_limits_hold(vel, acc_arr, tau)
                return cls(rob.mj, rob.site, vel, tau, rob.source, rob.ee, tool, acc_arr, env)
            return cls.from_file(d["source"], d["ee"], d["velocity_limits"], d["torque_limits"], tool,
                                 acceleration_limits=acc, environment=env)
        except KeyError as exc:
            raise RobotError(f"robot description lacks the key {exc}.") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, RobotError):
                raise
            raise RobotError(f"robot description: its limits are not numbers ({exc}).") from None

    # --- facts -----------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        return [self.mj.joint(i).name or f"joint_{i + 1}" for i in range(self.mj.njnt)]

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (-inf where a joint turns freely)."""
        lim = self.mj.jnt_limited.astype(bool)
        return np.where(lim, self.mj.jnt_range[:, 0], -np.inf)

    @property
    def upper(self) -> np.ndarray:
        lim = self.mj.jnt_limited.astype(bool)
        return np.where(lim, self.mj.jnt_range[:, 1], np.inf)

    @property
    def continuous(self) -> np.ndarray:
        """Which joints turn without limit (hinges without a range: the Gen3's 1, 3, 5, 7)."""
        hinge = self.mj.jnt_type == int(self._mujoco.mjtJoint.mjJNT_HINGE)
        return np.asarray(hinge & ~self.mj.jnt_limited.astype(bool), dtype=bool)

    def collisions(self) -> CollisionChecker:
        """The `CollisionChecker` of this robot (built on first use, then kept)."""
        if self._collisions is None:
            from demospace.robot.collision import CollisionChecker

            self._collisions = CollisionChecker(self)
        return self._collisions

    # --- kinematics ------------------------------------------------------------------
    def _set(self, q: Any, qd: Any | None = None) -> None:
        self.data.qpos[:] = q
        self.data.qvel[:] = 0.0 if qd is None else qd

    def fk(self, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (3,) and rotation matrix (3, 3) in the base frame."""
        self._set(q)
        self._mujoco.mj_kinematics(self.mj, self.data)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def fk_pose(self, q: Any) -> np.ndarray:
        """Tool pose (7,): x, y, z, rw, rx, ry, rz."""
        p, r = self.fk(q)
        return np.concatenate([p, mat_to_quat(r)])

    def tool_poses(self, q: Any) -> np.ndarray:
        """Tool poses (N, 7) of joint configurations q (N, nq)."""
        return np.stack([self.fk_pose(qi) for qi in np.asarray(q, dtype=np.float64)])

    def jacobian(self, q: Any) -> np.ndarray:
        """Geometric Jacobian (6, nq) of the tool site: rows 0-2 linear, 3-5 angular, base frame."""
        self._set(q)
        self._mujoco.mj_kinematics(self.mj, self.data)
        self._mujoco.mj_comPos(self.mj, self.data)
        jac = np.zeros((6, self.nq))
        self._mujoco.mj_jacSite(self.mj, self.data, jac[:3], jac[3:], self.site_id)
        return jac

    def fk_jacobian(self, q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, rotation and Jacobian at once (one kinematics pass)."""
        jac = self.jacobian(q)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(3, 3).copy(), jac

    def body_positions(self, q: Any) -> np.ndarray:
        """Positions (nbody, 3) of every body origin (for drawing a stick figure)."""
        self._set(q)
        self._mujoco.mj_kinematics(self.mj, self.data)
        return self.data.xpos.copy()

    # --- dynamics --------------------------------------------------------------------
    def mass_matrix(self, q: Any) -> np.ndarray:
        self._set(q)
        self._mujoco.mj_forward(self.mj, self.data)
        out = np.zeros((self.nq, self.nq))
        full_mass_matrix(self._mujoco, self.mj, self.data, out)
        return out

    def bias(self, q: Any, qd: Any) -> np.ndarray:
        """C(q, qd) qd + g(q): Coriolis, centrifugal and gravity torques."""
        self._set(q, qd)
        self._mujoco.mj_forward(self.mj, self.data)
        return self.data.qfrc_bias.copy()

    def gravity(self, q: Any) -> np.ndarray:
        return self.bias(q, None)

    def inverse_dynamics(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """Joint torques M(q) qdd + C(q, qd) qd + g(q); rows of (N, nq) arrays give (N, nq)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, qd, qdd))
        out = np.empty_like(q)
        for i in range(q.shape[0]):
            self._set(q[i], qd[i])
            self.data.qacc[:] = qdd[i]
            self._mujoco.mj_inverse(self.mj, self.data)
            out[i] = self.data.qfrc_inverse
        return out


def _gen3_limits_hold(vel: np.ndarray, acc: np.ndarray | None, tau: np.ndarray) -> None:
    """A RobotError unless the Gen3 limits read from a file are no looser than one of the shipped sets
    ("driver": its speeds and accelerations; "dissertation": A.11.2's speeds, no acceleration limit) and
    A.11.2's torques: a plan file is data, and cannot raise the arm's limits."""
    def within(values: np.ndarray | None, bound: tuple[float, ...]) -> bool:
        return (values is not None and values.shape == (len(bound),) and bool(np.all(values > 0))
                and bool(np.all(values <= np.asarray(bound) * (1 + 1e-9))))

    sets = ((GEN3_DRIVER_VELOCITY_LIMITS, GEN3_DRIVER_ACCELERATION_LIMITS), (GEN3_VELOCITY_LIMITS, None))
    if not within(tau, GEN3_TORQUE_LIMITS) or not any(
            within(vel, v) and (a is None or within(acc, a)) for v, a in sets):
        driver = f"speeds {list(GEN3_DRIVER_VELOCITY_LIMITS)}, accelerations {list(GEN3_DRIVER_ACCELERATION_LIMITS)}"
        raise RobotError(
            f"robot description: the Gen3 limits it gives (speeds {vel.tolist()}, accelerations "
            f"{None if acc is None else acc.tolist()}, torques {tau.tolist()}) are looser than the shipped ones "
            f"(driver: {driver}; dissertation: speeds {list(GEN3_VELOCITY_LIMITS)}, no acceleration limit; "
            f"torques {list(GEN3_TORQUE_LIMITS)}) or not positive numbers; the plan is refused.")


def full_mass_matrix(mujoco: Any, m: Any, d: Any, out: np.ndarray) -> None:
    """Dense mass matrix into `out` (MuJoCo 4 takes (m, d, dst); MuJoCo 3 took (m, dst, d.qM))."""
    try:
        mujoco.mj_fullM(m, d, out)
    except TypeError:
        mujoco.mj_fullM(m, out, d.qM)


def wrap_offsets(robot: RobotModel, q0: Any) -> np.ndarray:
    """Multiples of 2 pi per joint that move each continuous joint of configuration q0 into
    (-pi, pi] (0 for limited joints). Adding them to a whole joint path wraps its start and keeps
    it continuous (the arm's pose is the same)."""
    q0 = np.asarray(q0, dtype=np.float64)
    if not np.all(np.isfinite(q0)):
        raise RobotError(f"joint configuration is not finite: {q0.tolist()}.")
    wrapped = np.pi - np.mod(np.pi - q0, 2.0 * np.pi)
    turns = np.round((wrapped - q0) / (2.0 * np.pi))
    return np.where(robot.continuous, turns * 2.0 * np.pi, 0.0)


def check_quaternions(quat: np.ndarray, where: str) -> np.ndarray:
    """Unit quaternions of a target path, or a RobotError naming the first bad row."""
    norms = np.linalg.norm(quat, axis=-1)
    bad = np.flatnonzero(~np.isfinite(norms) | (norms < 1e-6))
    if bad.size:
        raise RobotError(f"{where}: quaternion at step {int(bad[0])} is zero or not finite.")
    return quat_normalize(quat)

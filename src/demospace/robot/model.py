"""The arm: a MuJoCo model with its end-effector (tool) frame and its limits.

`RobotModel.gen3()` loads the Kinova Gen3 model shipped with the package (gen3.xml, written
from Kinova's published link frames, masses and inertias; see the file's header) with the
dissertation's limits (A.11.2: joint speed 1.39 rad/s for joints 1-4 and 1.22 rad/s for
5-7; torque 32 Nm for 1-4 and 13 Nm for 5-7). `RobotModel.from_file()` takes any MJCF or
URDF instead, with the name of the end-effector site or body and the limits.

Everything here is in the robot base frame, SI units, joint order of the model.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demospace.data.channels import mat_to_quat, quat_normalize, quat_to_mat
from demospace.robot.errors import RobotError, require_module

GEN3_XML = Path(__file__).with_name("gen3.xml")
GEN3_VELOCITY_LIMITS = (1.39, 1.39, 1.39, 1.39, 1.22, 1.22, 1.22)  # rad/s, A.11.2
GEN3_TORQUE_LIMITS = (32.0, 32.0, 32.0, 32.0, 13.0, 13.0, 13.0)  # Nm, A.11.2


@dataclass(frozen=True)
class Tool:
    """A rigid tool at a fixed transform from the flange (the end-effector site/body).

    pos, quat (rw, rx, ry, rz): the tool frame (e.g. the fork tip) in the flange frame.
    mass, com (flange frame), inertia (principal moments, kg m^2): an optional payload
    (gripper + tool) added to the last link's dynamics.
    """

    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Tool:
        try:
            kw: dict[str, Any] = {k: tuple(float(x) for x in v) if isinstance(v, list) else float(v)
                                  for k, v in d.items()}
            return cls(**kw)
        except TypeError as exc:
            raise RobotError(f"tool: {exc}; expected keys pos, quat, mass, com, inertia.") from None


#: The fork held in a Robotiq 2F-85 gripper, as in the dissertation's experiments (2.5.1).
#: The fork tip is 0.27 m out along the flange axis (0.15 m to the fingertips + 0.12 m of
#: fork), fork frame aligned with the flange frame: an assumed calibration, pass your own.
#: Payload: the 2F-85's 0.925 kg (datasheet) with its centre of mass assumed 0.06 m out
#: and the inertia of a solid cylinder (r 0.04 m, h 0.12 m).
FORK_IN_GRIPPER = Tool(pos=(0.0, 0.0, 0.27), mass=0.925, com=(0.0, 0.0, 0.06),
                       inertia=(0.0015, 0.0015, 0.00074))


@dataclass
class RobotModel:
    """A fixed-base arm: MuJoCo model + data, tool site, joint limits.

    Build with `RobotModel.gen3()` or `RobotModel.from_file(...)`; the methods evaluate
    kinematics and dynamics at one configuration (they reuse one `MjData`, so a model is
    not safe to share between threads).
    """

    mj: Any
    site: str
    velocity_limits: np.ndarray
    torque_limits: np.ndarray
    source: str
    ee: str
    tool: Tool = field(default_factory=Tool)

    def __post_init__(self) -> None:
        mujoco = require_module("mujoco")
        self._mujoco = mujoco
        self.data = mujoco.MjData(self.mj)
        self.site_id = self.mj.site(self.site).id
        self.nq = int(self.mj.nq)
        self.velocity_limits = np.asarray(self.velocity_limits, dtype=np.float64)
        self.torque_limits = np.asarray(self.torque_limits, dtype=np.float64)
        for name, lim in (("velocity_limits", self.velocity_limits), ("torque_limits", self.torque_limits)):
            if lim.shape != (self.nq,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
                raise RobotError(f"{self.source}: {name} must be {self.nq} positive numbers (one per joint); "
                                 f"got {lim.tolist()}.")

    # --- construction --------------------------------------------------------------
    @classmethod
    def gen3(cls, tool: Tool | None = FORK_IN_GRIPPER) -> RobotModel:
        """The shipped Kinova Gen3 with the A.11.2 limits and `tool` (default: the fork in the gripper)."""
        return cls.from_file(GEN3_XML, ee="flange", velocity_limits=GEN3_VELOCITY_LIMITS,
                             torque_limits=GEN3_TORQUE_LIMITS, tool=tool or Tool(), source="gen3")

    @classmethod
    def from_file(cls, path: str | Path, ee: str, velocity_limits: Any, torque_limits: Any,
                  tool: Tool | None = None, source: str | None = None) -> RobotModel:
        """Load an MJCF or URDF arm. `ee`: the site or body the tool is attached to.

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
        try:
            mj = spec.compile()
        except Exception as exc:
            raise RobotError(f"{path}: cannot attach the tool ({exc}).") from None
        return cls(mj, "demospace_tool", np.asarray(velocity_limits, dtype=np.float64),
                   np.asarray(torque_limits, dtype=np.float64), source or str(path), ee, tool)

    def to_dict(self) -> dict[str, Any]:
        """What `from_dict` needs to rebuild this robot (stored in plan files)."""
        return {"source": self.source, "ee": self.ee, "tool": self.tool.to_dict(),
                "velocity_limits": self.velocity_limits.tolist(), "torque_limits": self.torque_limits.tolist(),
                "joint_names": self.joint_names}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobotModel:
        try:
            tool = Tool.from_dict(d.get("tool", {}))
            if d["source"] == "gen3":
                rob = cls.gen3(tool)
                rob.velocity_limits = np.asarray(d["velocity_limits"], dtype=np.float64)
                rob.torque_limits = np.asarray(d["torque_limits"], dtype=np.float64)
                return rob
            return cls.from_file(d["source"], d["ee"], d["velocity_limits"], d["torque_limits"], tool)
        except KeyError as exc:
            raise RobotError(f"robot description lacks the key {exc}.") from None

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


def full_mass_matrix(mujoco: Any, m: Any, d: Any, out: np.ndarray) -> None:
    """Dense mass matrix into `out` (MuJoCo 4 takes (m, d, dst); MuJoCo 3 took (m, dst, d.qM))."""
    try:
        mujoco.mj_fullM(m, d, out)
    except TypeError:
        mujoco.mj_fullM(m, out, d.qM)


def check_quaternions(quat: np.ndarray, where: str) -> np.ndarray:
    """Unit quaternions of a target path, or a RobotError naming the first bad row."""
    norms = np.linalg.norm(quat, axis=-1)
    bad = np.flatnonzero(~np.isfinite(norms) | (norms < 1e-6))
    if bad.size:
        raise RobotError(f"{where}: quaternion at step {int(bad[0])} is zero or not finite.")
    return quat_normalize(quat)

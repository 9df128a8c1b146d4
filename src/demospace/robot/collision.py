"""Collision checking with MuJoCo contacts: the arm against itself, the table and the robot's
`environment` (fixed obstacles such as a plate, `model.StaticGeom`, part of the robot's model).

The robot's own model has contacts disabled (its dynamics never feel them, see model.py); a
`CollisionChecker` keeps a copy with contacts on and every geom's margin set to `horizon`, so
that MuJoCo's collision pass reports each pair of collision geoms (contype/conaffinity; parent
and child bodies and excluded pairs are skipped, as in simulation) closer than `horizon`, with
its signed distance (< 0: the geoms overlap). The clearance of a configuration is the smallest
such distance, `horizon` when no pair is that close.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from demospace.robot.errors import RobotError, require_module


class _Robot(Protocol):
    """What the checker reads of a `RobotModel` (typed so, this module does not import model.py)."""

    mj: Any
    nq: int

#: how far apart (m) two geoms may be and still be reported with their distance
DEFAULT_HORIZON = 0.05


@dataclass
class Clearance:
    """The closest approach along a sequence of configurations."""

    distance: float  # m, the smallest signed distance (horizon if nothing came closer)
    pair: tuple[str, str] | None  # the geoms (named after their bodies) of that distance
    index: int  # the configuration where it happened
    configurations: int  # how many were checked
    contacts: int  # pairs within the horizon, summed over all configurations
    horizon: float
    geoms: int  # collision geoms in the model

    def summary(self) -> dict[str, Any]:
        return {"min_clearance_mm": 1e3 * self.distance, "closest_pair": " - ".join(self.pair) if self.pair else None,
                "configurations_checked": self.configurations, "contacts_within_horizon": self.contacts,
                "horizon_mm": 1e3 * self.horizon, "collision_geoms": self.geoms}


class CollisionChecker:
    """Self-, table and environment collisions of one robot model (see the module docstring)."""

    def __init__(self, robot: _Robot, horizon: float = DEFAULT_HORIZON) -> None:
        mujoco = require_module("mujoco")
        if not (horizon > 0):
            raise RobotError(f"collision horizon must be > 0 m; got {horizon}.")
        self._mujoco = mujoco
        self.horizon = float(horizon)
        m = copy.deepcopy(robot.mj)
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        m.geom_margin[:] = self.horizon
        m.geom_gap[:] = 0.0
        self.mj, self.data = m, mujoco.MjData(m)
        self.nq = robot.nq
        self.names = [m.geom(i).name or m.body(int(m.geom_bodyid[i])).name for i in range(m.ngeom)]
        self.geoms = int(np.count_nonzero((m.geom_contype != 0) | (m.geom_conaffinity != 0)))
        self._moving_cache: tuple[np.ndarray, np.ndarray] | None = None

    def _moving(self) -> tuple[np.ndarray, np.ndarray]:
        """The moving collision geoms and, per joint, which of them it moves (nq, ngeom) bool."""
        m = self.mj
        active = ((m.geom_contype != 0) | (m.geom_conaffinity != 0)) & (m.geom_bodyid != 0)
        geoms = np.flatnonzero(active)
        moves = np.zeros((self.nq, len(geoms)), dtype=bool)
        for j in range(self.nq):
            jb = int(m.jnt_bodyid[j])
            for k, g in enumerate(geoms):
                b = int(m.geom_bodyid[g])
                while b > 0 and b != jb:
                    b = int(m.body_parentid[b])
                moves[j, k] = b == jb
        return geoms, moves

    def reach(self, qs: Any) -> np.ndarray:
        """Per configuration and joint (N, nq): how far a unit of the joint's motion can move a point of
        the collision geoms it carries. For a hinge, the largest distance of such a point (geom centre plus
        its bounding radius) from the joint's anchor, so that turning it by a small angle da moves no point
        by more than reach * da; for a slide joint, 1 (m per m)."""
        if self._moving_cache is None:
            self._moving_cache = self._moving()
        geoms, moves = self._moving_cache
        qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        m, d = self.mj, self.data
        slide = np.asarray(m.jnt_type[: self.nq] == self._mujoco.mjtJoint.mjJNT_SLIDE)
        rb = m.geom_rbound[geoms]
        out = np.zeros((len(qs), self.nq))
        for i, q in enumerate(qs):
            d.qpos[:] = q
            self._mujoco.mj_kinematics(m, d)
            dist = np.linalg.norm(d.geom_xpos[geoms][None, :, :] - d.xanchor[: self.nq, None, :], axis=2) + rb
            out[i] = np.where(moves, dist, 0.0).max(axis=1, initial=0.0)
        out[:, slide] = np.where(moves[slide].any(axis=1), 1.0, 0.0)
        return out

    def motion_bounds(self, qs: Any, reach: np.ndarray | None = None) -> np.ndarray:
        """Between consecutive configurations qs (N, nq): an upper bound (m) on how far any point of a
        collision geom moves along the chord between them (N - 1,), from `reach` at both ends (computed
        unless given, (N, nq))."""
        qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        r = self.reach(qs) if reach is None else reach
        return np.sum(np.maximum(r[:-1], r[1:]) * np.abs(np.diff(qs, axis=0)), axis=1)

    def contacts(self, q: Any) -> list[tuple[str, str, float]]:
        """Every pair closer than the horizon at configuration q: (geom, geom, signed distance m)."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.nq,) or not np.all(np.isfinite(q)):
            raise RobotError(f"collision check: configuration must be {self.nq} finite joint values; got {q.tolist()}.")
        d = self.data
        d.qpos[:] = q
        self._mujoco.mj_kinematics(self.mj, d)
        self._mujoco.mj_collision(self.mj, d)
        c = d.contact
        return [(self.names[int(c.geom1[i])], self.names[int(c.geom2[i])], float(c.dist[i])) for i in range(d.ncon)]

    def check(self, qs: Any) -> Clearance:
        """The closest approach over configurations qs (N, nq)."""
        qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        best, pair, where, total = self.horizon, None, 0, 0
        for i, q in enumerate(qs):
            found = self.contacts(q)
            total += len(found)
            for a, b, dist in found:
                if not np.isfinite(dist):
                    raise RobotError(f"collision check: MuJoCo returned a non-finite distance between {a} and {b}.")
                if dist < best:
                    best, pair, where = dist, (a, b), i
        return Clearance(float(best), pair, where, len(qs), total, self.horizon, self.geoms)


def require_clearance(report: Clearance, clearance: float, what: str, where: str = "") -> None:
    """A RobotError unless the closest approach is at least `clearance` (m)."""
    if not (report.distance >= clearance):
        a, b = report.pair or ("?", "?")
        state = "collides" if report.distance < 0 else "comes too close"
        raise RobotError(f"{what} {state}: {a} and {b} at {1e3 * report.distance:.1f} mm{where} (required clearance "
                         f"{1e3 * clearance:.1f} mm). Move the path (placement, e.g. --center higher or closer), "
                         "or pass another start configuration.")

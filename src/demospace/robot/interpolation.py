"""How a ROS 2 joint_trajectory_controller moves between the points of a JointTrajectory, and the
peaks of that motion.

The controller does not hold each point until the next one: it interpolates. With positions,
velocities and accelerations it fits a quintic polynomial per interval through the six end values,
with positions and velocities a cubic, with positions only a straight line. Where the planned joint
acceleration jumps inside an interval (the retiming's path acceleration is piecewise constant, so
it jumps at every solver grid point), the quintic through the two end points overshoots: for a
switch from +limit to -limit, 1.16 times the limit when it falls half-way between two points, up to
about 1.7 times just before a point. So limits checked at the points
alone do not bound what the arm is commanded; `peaks` bounds the interpolant itself.

Peaks are upper bounds. The acceleration's is exact (a cubic in time per interval for the quintic:
its extremes are at the ends or where its derivative, a quadratic, vanishes; linear for the cubic).
The velocity and the position are sampled at `SAMPLES` + 1 points per interval, and their peaks
raised by the most a function f can rise between samples delta apart, delta^2 / 8 max |f''| (f'' is
the jerk for the velocity, the acceleration for the position, both bounded exactly).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from demospace.robot.model import RobotModel

#: points per interval at which the interpolant's velocity and position are evaluated
SAMPLES = 16
#: intervals evaluated at once (bounds the memory of a long, finely sampled trajectory)
_CHUNK = 8192


@dataclass(frozen=True)
class Peaks:
    """Per-joint peaks of the controller's interpolant over the whole trajectory, each (nq,), and
    the interval where each joint's |velocity| and |acceleration| peak (None where not known)."""

    kind: str  # "quintic", "cubic" or "linear"
    velocity: np.ndarray
    acceleration: np.ndarray | None  # None for "linear" (its acceleration is an impulse at each point)
    position_min: np.ndarray
    position_max: np.ndarray
    velocity_interval: np.ndarray
    acceleration_interval: np.ndarray | None


def _coefficients(h: np.ndarray, p0: np.ndarray, p1: np.ndarray, v0: np.ndarray | None, v1: np.ndarray | None,
                  a0: np.ndarray | None, a1: np.ndarray | None) -> np.ndarray:
    """Coefficients (6, n, nq) of P(x) = sum_k c_k x^k on x = tau / h in [0, 1] through the end values
    (positions; velocities and accelerations in time units, None where the points have none): linear,
    cubic Hermite or quintic Hermite, as the controller picks them."""
    hh = h[:, None]
    d, zero = p1 - p0, np.zeros_like(p0)
    if v0 is None or v1 is None:  # linear
        return np.stack([p0, d, zero, zero, zero, zero])
    w0, w1 = v0 * hh, v1 * hh
    if a0 is None or a1 is None:  # cubic Hermite
        return np.stack([p0, w0, 3 * d - 2 * w0 - w1, -2 * d + w0 + w1, zero, zero])
    b0, b1 = a0 * hh ** 2, a1 * hh ** 2  # quintic Hermite
    return np.stack([p0, w0, b0 / 2, 10 * d - 6 * w0 - 4 * w1 - 1.5 * b0 + 0.5 * b1,
                     -15 * d + 8 * w0 + 7 * w1 + 1.5 * b0 - b1, 6 * d - 3 * w0 - 3 * w1 - 0.5 * b0 + 0.5 * b1])


def hermite(t_points: np.ndarray, q: np.ndarray, qd: np.ndarray | None, qdd: np.ndarray | None,
            times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities, accelerations at `times` between trajectory points, as the controller
    interpolates them (module docstring). Times outside the points hold the first / last point (at
    rest after the last)."""
    t_points = np.asarray(t_points, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    k = np.clip(np.searchsorted(t_points, times, side="right") - 1, 0, len(t_points) - 2)
    h = t_points[k + 1] - t_points[k]
    tau = np.clip((times - t_points[k]) / h, 0.0, 1.0)[:, None]
    c = _coefficients(h, q[k], q[k + 1], None if qd is None else qd[k], None if qd is None else qd[k + 1],
                      None if qdd is None else qdd[k], None if qdd is None else qdd[k + 1])
    hh = h[:, None]
    pos = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
    vel = (c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))) / hh
    acc = (2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))) / hh ** 2
    outside = (times < t_points[0]) | (times > t_points[-1])
    vel[outside] = 0.0
    acc[outside] = 0.0
    return pos, vel, acc


def _derivative(c: np.ndarray) -> np.ndarray:
    k = np.arange(1, len(c)).reshape(-1, *([1] * (c.ndim - 1)))
    return c[1:] * k


def _evaluate(c: np.ndarray, x: np.ndarray) -> np.ndarray:
    """P(x) for coefficients (K, n, nq) at points x (m,) of every interval: (m, n, nq)."""
    out = np.zeros((len(x), *c.shape[1:]))
    for ck in c[::-1]:
        out = out * x[:, None, None] + ck[None]
    return out


def _cubic_extremes(d: np.ndarray) -> np.ndarray:
    """max |A(x)| over x in [0, 1] of the cubics A with coefficients d (4, n, nq): the ends and the
    real roots in (0, 1) of A' (a quadratic), in closed form."""
    ends = np.maximum(np.abs(d[0]), np.abs(d.sum(axis=0)))
    q2, q1, q0 = 3 * d[3], 2 * d[2], d[1]  # A'(x) = q2 x^2 + q1 x + q0
    best = ends
    scale = np.maximum.reduce([np.abs(q2), np.abs(q1), np.abs(q0)]) + 1e-300
    with np.errstate(invalid="ignore", divide="ignore"):
        quadratic = np.abs(q2) > 1e-12 * scale
        disc = q1 ** 2 - 4 * q2 * q0
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
        candidates = [np.where(quadratic, (-q1 + root) / (2 * q2), np.nan),
                      np.where(quadratic, (-q1 - root) / (2 * q2), np.nan),
                      np.where(~quadratic & (np.abs(q1) > 1e-12 * scale), -q0 / q1, np.nan)]
    for x in candidates:
        inside = (x > 0) & (x < 1)  # False for NaN
        xs = np.where(inside, x, 0.0)
        value = ((d[3] * xs + d[2]) * xs + d[1]) * xs + d[0]
        best = np.where(inside, np.maximum(best, np.abs(value)), best)
    return best


def _quadratic_extremes(d: np.ndarray) -> np.ndarray:
    """max |A(x)| over x in [0, 1] of the quadratics with coefficients d (3, n, nq): ends and vertex."""
    best = np.maximum(np.abs(d[0]), np.abs(d.sum(axis=0)))
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(d[2] != 0, -d[1] / (2 * d[2]), np.nan)
    inside = (x > 0) & (x < 1)
    xs = np.where(inside, x, 0.0)
    return np.where(inside, np.maximum(best, np.abs((d[2] * xs + d[1]) * xs + d[0])), best)


def peaks(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None = None, qdd: np.ndarray | None = None) -> Peaks:
    """The peaks of the controller's interpolant through points at times t (N,) with positions q
    (N, nq) and, where given, velocities qd and accelerations qdd (N, nq): quintic with both, cubic
    with velocities only, linear with positions only. Times must increase strictly."""
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    n, nq = len(t) - 1, q.shape[1]
    kind = "linear" if qd is None else ("cubic" if qdd is None else "quintic")
    x = np.linspace(0.0, 1.0, SAMPLES + 1)
    vel, acc = np.zeros((n, nq)), np.zeros((n, nq))
    pmin, pmax = q.min(axis=0), q.max(axis=0)
    for lo in range(0, n, _CHUNK):
        sl = slice(lo, min(n, lo + _CHUNK))
        nx = slice(lo + 1, min(n, lo + _CHUNK) + 1)
        h = t[nx] - t[sl]
        if kind == "linear":
            vel[sl] = np.abs(q[nx] - q[sl]) / h[:, None]
            continue
        c = _coefficients(h, q[sl], q[nx], None if qd is None else qd[sl], None if qd is None else qd[nx],
                          None if qdd is None else qdd[sl], None if qdd is None else qdd[nx])
        dc = _derivative(c)
        ddc = _derivative(dc)
        hh = h[:, None]
        acc[sl] = _cubic_extremes(ddc) / hh ** 2  # exact; a cubic Hermite's is linear (d[2:] = 0)
        jerk = _quadratic_extremes(_derivative(ddc)) / hh ** 3
        rise = (hh / SAMPLES) ** 2 / 8  # times max |f''|: the most f rises between two samples
        vel[sl] = np.abs(_evaluate(dc, x)).max(axis=0) / hh + rise * jerk
        pos = _evaluate(c, x)
        pmin = np.minimum(pmin, (pos.min(axis=0) - rise * acc[sl]).min(axis=0))
        pmax = np.maximum(pmax, (pos.max(axis=0) + rise * acc[sl]).max(axis=0))
    has_acc = kind != "linear"
    return Peaks(kind, vel.max(axis=0), acc.max(axis=0) if has_acc else None, pmin, pmax,
                 vel.argmax(axis=0), acc.argmax(axis=0) if has_acc else None)


#: points per interval at which the interpolated motion's joint torques are evaluated
TORQUE_SAMPLES = 16


def torque_peaks(robot: RobotModel, t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None = None,
                 exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Peak |joint torque| (nq,) the interpolated motion asks for, and the interval where each joint's
    peaks, at `TORQUE_SAMPLES` + 1 points per interval of the interpolant (position, velocity and
    acceleration there).

    exact (the checks): MuJoCo inverse dynamics at each of those points. exact=False (the planner's
    search, about 10x faster): tau = M(q) a + tau0(q, qd), with the mass matrix M and the torque at zero
    acceleration tau0 computed at the points only and linear between them; close for a planned motion,
    where q and qd change little within one interval, not for arbitrary points."""
    t, q, qd = (np.asarray(a, dtype=np.float64) for a in (t, q, qd))
    n, nq = len(t) - 1, q.shape[1]
    if not exact:
        mass = np.stack([robot.mass_matrix(qi) for qi in q])
        tau0 = robot.inverse_dynamics(q, qd, np.zeros_like(q))
    x = np.linspace(0.0, 1.0, TORQUE_SAMPLES + 1)
    w = x[:, None, None]
    peak = np.zeros((n, nq))
    step = max(1, _CHUNK // 8)
    for lo in range(0, n, step):
        sl, nx = slice(lo, min(n, lo + step)), slice(lo + 1, min(n, lo + step) + 1)
        h = t[nx] - t[sl]
        c = _coefficients(h, q[sl], q[nx], qd[sl], qd[nx], None if qdd is None else qdd[sl],
                          None if qdd is None else qdd[nx])
        dc = _derivative(c)
        acc = _evaluate(_derivative(dc), x) / h[None, :, None] ** 2  # (m, n, nq)
        if exact:
            pos, vel = _evaluate(c, x), _evaluate(dc, x) / h[None, :, None]
            tau = robot.inverse_dynamics(pos.reshape(-1, nq), vel.reshape(-1, nq), acc.reshape(-1, nq))
            tau = tau.reshape(acc.shape)
        else:
            m_x = (1 - w[..., None]) * mass[sl][None] + w[..., None] * mass[nx][None]  # (m, n, nq, nq)
            tau = np.einsum("mnij,mnj->mni", m_x, acc) + (1 - w) * tau0[sl][None] + w * tau0[nx][None]
        peak[sl] = np.abs(tau).max(axis=0)
    return peak.max(axis=0), peak.argmax(axis=0)

"""Time-optimal retiming of a joint path under speed, torque and time-warping limits (A.11).

The dissertation (A.11.1-2) finds the fastest execution of a path by direct collocation in
time with Drake. Here the same problem is solved in path parameterisation, which is smaller
and better conditioned: the joint path q(s), s in [0, 1] (s = the model's canonical time,
so the uniform timing s = t / T replays the decoded motion at its own pace), is fixed, and
the unknowns are the path speeds y_i = ds/dt at grid points s_i. Between grid points
ds/dt squared is linear in s (constant path acceleration u_k), as in TOPP-RA, so

  time            T = sum_k 2 ds / (y_k + y_{k+1})
  joint speed     |q'(s_i)| y_i <= v_max
  joint torque    tau_min <= a(s_i) u_k + b(s_i) y_i^2 + c(s_i) <= tau_max  for i = k, k + 1

with a = M q', b = M q'' + C(q, q') q', c = g(q) from MuJoCo inverse dynamics along the
spline of the joint path. Each segment's torque is bounded at both of its ends with its own
acceleration (TOPP-RA's "interpolation" discretisation; bounding it at one end only lets the
torque swing far past the limit between grid points where ds/dt jumps), and by default both
limits are also imposed at segment midpoints (the collocation points of A.11.2), where
(ds/dt)^2 is the mean of its ends. The time-warping budget (A.23-A.24),
(1/T) int_0^T (T phi'(t) - 1) log(T phi'(t)) dt <= C_warp with phi' = ds/dt, is evaluated
*at grid points* (trapezoid in time, like A.32), so ds/dt cannot zig-zag between grid points
to break it. A rest end (ds/dt = 0) would make the integrand infinite at that grid point;
there the end segment's exact integral under its constant acceleration is used instead.

Joint accelerations d2q/dt2 = q'(s) u + q''(s) x are affine in the unknowns like torques and
are bounded the same way (`JointAccelLimit`).

Each limit is a `Constraint` (toppra's shape): on the solver grid it produces its own
`Terms` (its bound on uniform scaling, bounds on ds/dt, rows of the NLP written in the
shared CasADi symbols `Vars`) and on the fine grid its own `Check`. Adding a limit is adding
one subclass; the solver below knows none of them by name.

Special cases: C_warp = 0 is uniform time scaling, solved in closed form; C_warp = inf drops
the budget (the classic time-optimal problem, which TOPP-RA solves on the same grid without
the midpoints: the tests and benchmarks/retime_ratio.py use `toppra` as the oracle).
Otherwise CasADi builds the problem (once per grid shape, then cached) and IPOPT (with MUMPS,
shipped with casadi) solves it with exact derivatives, from the feasible uniform solution.

The fine check is the authority: the solution is evaluated on `check_factor` sub-intervals of
every solver segment; limits are scaled by (1 - safety) for the solve and, where the fine
check finds a value within less than safety / 2 of its limit, the whole timing is slowed
uniformly (closed form; this leaves the warp cost unchanged) until none is. A timing that
then still exceeds a limit there, or has a value that is not finite, is a RobotError.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from demospace.robot.errors import RobotError, require_module
from demospace.robot.model import RobotModel

Boundary = Literal["free", "rest"]


# --- the path ---------------------------------------------------------------------------
class JointPath:
    """A C2 cubic spline q(s) through (or, with `segments`, fitted to) joint waypoints at
    path positions s in [0, 1].

    segments=None interpolates the waypoints. segments=K fits a least-squares cubic spline
    with K uniform pieces instead: the path then has no detail finer than 1/K, so a retiming
    grid of a few points per piece sees everything the dynamics will (sensor noise in raw
    recordings otherwise shows up as joint accelerations between grid points).
    """

    def __init__(self, s: Any, q: Any, segments: int | None = None) -> None:
        from scipy.interpolate import CubicSpline, make_lsq_spline

        s, q = np.asarray(s, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or len(s) != len(q) or len(s) < 4:
            raise RobotError(f"joint path needs >= 4 waypoints (T, nq) with one s each; got s {s.shape}, q {q.shape}.")
        if not np.all(np.isfinite(q)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
            raise RobotError(f"joint path: waypoint {bad} is not finite (NaN or inf); nothing is timed.")
        if not np.all(np.isfinite(s)) or abs(s[0]) > 1e-12 or abs(s[-1] - 1.0) > 1e-12 or not np.all(np.diff(s) > 0):
            raise RobotError("joint path positions s must increase strictly from 0 to 1.")
        self.s, self.q, self.segments = s, q, segments
        if segments is None:
            spline = CubicSpline(s, q, axis=0, bc_type="not-a-knot")
            self.breakpoints = s[1:-1].copy()
        else:
            if not 1 <= segments <= len(s) - 3:
                raise RobotError(f"path segments must be in [1, {len(s) - 3}] for {len(s)} waypoints; got {segments}.")
            knots = np.concatenate([[0.0] * 4, np.linspace(0.0, 1.0, segments + 1)[1:-1], [1.0] * 4])
            spline = make_lsq_spline(s, q, knots, k=3, axis=0)
            self.breakpoints = np.linspace(0.0, 1.0, segments + 1)[1:-1]
        self._d = [spline, spline.derivative(1), spline.derivative(2)]

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    def __call__(self, s: Any, order: int = 0) -> np.ndarray:
        return self._d[order](np.clip(s, 0.0, 1.0))


# --- dynamics along the path ---------------------------------------------------------------
def torque_coefficients(robot: RobotModel, path: JointPath, s: np.ndarray) -> tuple[np.ndarray, ...]:
    """a, b, c (len(s), nq) with tau = a s'' + b s'^2 + c along the path (MuJoCo inverse dynamics)."""
    q, qs, qss = path(s, 0), path(s, 1), path(s, 2)
    zero = np.zeros_like(q)
    c = robot.inverse_dynamics(q, zero, zero)
    a = robot.inverse_dynamics(q, zero, qs) - c
    b = robot.inverse_dynamics(q, qs, qss) - c
    return a, b, c


# --- results --------------------------------------------------------------------------------
@dataclass
class Retimed:
    """A timing of a path: ds/dt at grid points, piecewise-constant path acceleration."""

    path: JointPath
    s: np.ndarray
    sd: np.ndarray
    c_warp: float
    boundary: str
    solve_seconds: float = 0.0
    solver: str = ""
    iterations: int = 0
    slowdown: float = 1.0
    check: dict[str, Any] = field(default_factory=dict)

    @property
    def sdd(self) -> np.ndarray:
        """Path acceleration on each segment (len(s) - 1,)."""
        return (self.sd[1:] ** 2 - self.sd[:-1] ** 2) / (2.0 * np.diff(self.s))

    @property
    def knot_times(self) -> np.ndarray:
        """Time at each grid point (0 ... T)."""
        dt = 2.0 * np.diff(self.s) / (self.sd[1:] + self.sd[:-1])
        return np.concatenate([[0.0], np.cumsum(dt)])

    @property
    def duration(self) -> float:
        return float(self.knot_times[-1])

    def warp_cost(self, exact: bool = False) -> float:
        """The A.23 time-warping cost of this timing: at grid points (what the solver bounds) or,
        with exact=True, integrated finely within segments (ds/dt is linear in time there)."""
        if not exact:
            return _warp_grid(self.sd, self.s, self.boundary == "rest")
        t = self.knot_times
        total = 0.0
        tt = np.linspace(0.0, 1.0, 201)
        for k in range(len(self.s) - 1):
            v = self.duration * (self.sd[k] + (self.sd[k + 1] - self.sd[k]) * tt)
            f = np.where(v > 0, (v - 1.0) * np.log(np.maximum(v, 1e-300)), 0.0)
            # integrable log singularity at a rest end: exact segment value instead of trapezoid
            if v[0] <= 0 or v[-1] <= 0:
                total += (t[k + 1] - t[k]) * _ramp(max(v[0], v[-1]))
            else:
                total += (t[k + 1] - t[k]) * float(np.trapezoid(f, tt))
        return total / self.duration

    def sample(self, times: Any) -> dict[str, np.ndarray]:
        """s, ds/dt, d2s/dt2 and q, dq/dt, d2q/dt2 at times (clipped to [0, T])."""
        times = np.clip(np.asarray(times, dtype=np.float64), 0.0, self.duration)
        kt = self.knot_times
        k = np.clip(np.searchsorted(kt, times, side="right") - 1, 0, len(self.s) - 2)
        tau = times - kt[k]
        u = self.sdd[k]
        s = np.minimum(self.s[k] + self.sd[k] * tau + 0.5 * u * tau ** 2, self.s[k + 1])
        sd = np.maximum(self.sd[k] + u * tau, 0.0)
        qs, qss = self.path(s, 1), self.path(s, 2)
        return {"t": times, "s": s, "sd": sd, "sdd": u, "q": self.path(s, 0), "qd": qs * sd[:, None],
                "qdd": qs * u[:, None] + qss * (sd ** 2)[:, None]}

    def sample_rate(self, rate: float) -> dict[str, np.ndarray]:
        """Samples every 1/rate seconds from 0 to T (T included). A regular sample closer to T than
        `LAST_INTERVAL_MIN` of a period is dropped, so the last interval is never a sliver (it is then up
        to 1 + LAST_INTERVAL_MIN periods long)."""
        periods = self.duration * rate
        n = max(2, int(math.ceil(periods - LAST_INTERVAL_MIN)) + 1)
        times = np.arange(n) / rate
        times[-1] = self.duration
        return self.sample(times)

    def end_speeds(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint velocities (nq,) at the start and at the end (zero with boundary "rest")."""
        return self.path(0.0, 1) * self.sd[0], self.path(1.0, 1) * self.sd[-1]

    def summary(self) -> dict[str, Any]:
        v0, v1 = self.end_speeds()
        return {"duration_s": self.duration, "c_warp": self.c_warp, "warp_cost": self.warp_cost(),
                "boundary": self.boundary, "starts_moving": bool(self.sd[0] > 0), "ends_moving": bool(self.sd[-1] > 0),
                "start_joint_speed": float(np.abs(v0).max()), "end_joint_speed": float(np.abs(v1).max()),
                "start_joint_velocities": [float(v) for v in v0], "end_joint_velocities": [float(v) for v in v1],
                "grid": len(self.s), "solver": self.solver,
                "iterations": self.iterations, "solve_seconds": self.solve_seconds, "slowdown": self.slowdown,
                **self.check}


# --- helpers -----------------------------------------------------------------------------------
#: the shortest last interval of `Retimed.sample_rate`, in periods of the sample rate
LAST_INTERVAL_MIN = 0.01
#: min over v > 0 of _ramp(v) / v (at v = 2.318), rounded down
_RAMP_PER_SPEED = 0.239


def _ramp(v: float) -> float:
    """(1/dt) int over a segment where T ds/dt rises linearly from 0 to v of (u - 1) log u dt."""
    if v <= 0:
        return math.inf
    return (v / 2.0 - 1.0) * math.log(v) - v / 4.0 + 1.0


def _warp_grid(sd: np.ndarray, s: np.ndarray, rest: bool) -> float:
    dt = 2.0 * np.diff(s) / (sd[1:] + sd[:-1])
    total_t = float(dt.sum())
    v = total_t * sd
    f = np.where(v > 0, (v - 1.0) * np.log(np.maximum(v, 1e-300)), np.inf)
    seg = dt * (f[:-1] + f[1:]) / 2.0
    if rest:
        seg[0] = dt[0] * _ramp(v[1])
        seg[-1] = dt[-1] * _ramp(v[-2])
    return float(seg.sum() / total_t)


def _r_interval(a_term: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """The interval of r >= 0 with lo <= a_term r + c <= hi for all entries (r scales the
    motion-dependent part, e.g. r = 1 / T^2 for uniform scaling); r_hi < r_lo when empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(a_term > 0, (hi - c) / a_term, np.where(a_term < 0, (lo - c) / a_term, np.inf))
        down = np.where(a_term > 0, (lo - c) / a_term, np.where(a_term < 0, (hi - c) / a_term, -np.inf))
    r_hi, r_lo = float(np.min(up)), max(0.0, float(np.max(down)))
    if np.any((a_term == 0) & ((c < lo) | (c > hi))):
        r_hi = -1.0
    return r_lo, r_hi


def _static_check(c: np.ndarray, lo: np.ndarray, hi: np.ndarray, s: np.ndarray) -> None:
    bad = np.argwhere((c < lo) | (c > hi))
    if bad.size:
        i, j = bad[0]
        raise RobotError(f"retiming: holding the arm still at s = {s[i]:.3f} already needs {c[i, j]:.1f} Nm on joint "
                         f"{j + 1} (limit {hi[j]:.1f} Nm): no timing can follow this path. Move the path "
                         "(placement) or lighten the tool.")



# --- what constraints are written in ----------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """Where one retiming's terms are evaluated: the path, the solver grid s (uniform in [0, 1]),
    the factor (1 - safety) the limits are scaled by, whether limits also hold at segment
    midpoints, and whether ds/dt is 0 at both ends (boundary "rest")."""

    path: JointPath
    s: np.ndarray
    scale: float = 1.0
    midpoints: bool = True
    rest: bool = False

    @property
    def mid(self) -> np.ndarray:
        """The segment midpoints (len(s) - 1,)."""
        return (self.s[:-1] + self.s[1:]) / 2.0


@dataclass(frozen=True)
class Vars:
    """The CasADi symbols of the retiming NLP on n grid points: ds/dt `y` (n,), x = y^2, the path
    acceleration `u` and the duration `dt` of each segment (n - 1,), the total time `total`."""

    ca: Any
    n: int
    y: Any
    x: Any
    u: Any
    dt: Any
    total: Any


@dataclass
class Terms:
    """One constraint's part of the problem on one grid.

    uniform_rate: the largest r = 1 / T^2 a uniform timing s = t / T may have (inf: no bound);
    y_max: upper bounds on ds/dt at the grid points; c_warp: the warp budget it sets (inf: none,
    0: uniform scaling only). NLP rows lbg <= g <= ubg: `build(vars)` returns (parameter
    symbols, row expressions); the solver is built once per grid size and `key`s, so `build`
    may depend only on `key`, and `params` are the parameters' values on this grid.
    """

    uniform_rate: float = math.inf
    y_max: np.ndarray | None = None
    c_warp: float = math.inf
    key: tuple[Any, ...] = ()
    build: Callable[[Vars], tuple[list[Any], list[Any]]] | None = None
    params: list[np.ndarray] = field(default_factory=list)
    lbg: list[np.ndarray] = field(default_factory=list)
    ubg: list[np.ndarray] = field(default_factory=list)


@dataclass(frozen=True)
class FineGrid:
    """A timing on the fine check grid: path positions s, (ds/dt)^2 x and d2s/dt2 u there.

    Every solver segment is sampled at both of its ends, so a grid point s_k appears twice:
    once with the path acceleration of the segment ending there, once with the next one's
    (joint accelerations and torques jump there); the joint spline's breakpoints are sampled
    too (joint accelerations peak there). `scale`: the fraction of each limit that
    `Check.r_max` is computed for (the slow-down aims below the limits by 1 - scale)."""

    path: JointPath
    s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    scale: float = 1.0


@dataclass
class Check:
    """One constraint's verdict on the fine grid: `fields` for `Retimed.check` (among them
    `<name>_margin`, 1 - worst |value| / limit, < 0 where exceeded, NaN where a value is not
    finite) and `r_max`, the largest r = 1 / K^2 for which slowing the timing uniformly by K
    keeps every value within `FineGrid.scale` times its limit."""

    fields: dict[str, Any]
    r_max: float


def _worst(name: str, value: np.ndarray, limit: np.ndarray, s: np.ndarray, r_max: float, unit: str,
           **extra: Any) -> Check:
    """The Check of per-joint values (len(s), nq) against per-joint limits (nq,): its margin,
    worst joint, where, the value and limit there, and the per-joint peaks."""
    mag = np.abs(value)
    finite = np.isfinite(mag)
    if not finite.all():  # fail closed: a NaN is reported as such, never as a margin
        i, j = np.argwhere(~finite)[0]
        return Check({f"{name}_margin": math.nan, f"{name}_worst_joint": int(j + 1), f"{name}_worst_s": float(s[i]),
                      f"{name}_worst_value": math.nan, f"{name}_limit": float(limit[j]), f"{name}_unit": unit,
                      f"{name}_peak": [math.nan] * mag.shape[1], **extra}, math.nan)
    ratio = mag / limit
    i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
    return Check({f"{name}_margin": float(1.0 - ratio[i, j]), f"{name}_worst_joint": int(j + 1),
                  f"{name}_worst_s": float(s[i]), f"{name}_worst_value": float(mag[i, j]),
                  f"{name}_limit": float(limit[j]), f"{name}_unit": unit,
                  f"{name}_peak": [float(v) for v in mag.max(0)], **extra}, r_max)


def _finite_terms(name: str, *arrays: np.ndarray) -> None:
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise RobotError(f"retiming: the {name} limit's coefficients along the path are not finite (NaN or inf): "
                             "the joint path or the robot model is broken; nothing is timed.")


# --- the constraints ----------------------------------------------------------------------------
class Constraint(ABC):
    """A retiming limit: its own terms for the solver and its own check on the fine grid."""

    #: prefix of its fields in `Retimed.check`
    name: ClassVar[str] = ""
    #: whether it limits the motion (a retiming needs at least one that does)
    bounds_motion: ClassVar[bool] = True

    @abstractmethod
    def terms(self, grid: Grid) -> Terms:
        """Its part of the problem on the solver grid (a RobotError if no timing can meet it)."""

    def check(self, fine: FineGrid) -> Check | None:
        """Its margin on the fine grid; None: nothing to check."""
        return None


def _limits(name: str, limits: Any) -> np.ndarray:
    lim = np.asarray(limits, dtype=np.float64)
    if lim.ndim != 1 or not np.all(np.isfinite(lim)) or not np.all(lim > 0):
        raise RobotError(f"{name} limits must be positive finite numbers, one per joint; got {np.ravel(lim).tolist()}.")
    return lim


@dataclass(frozen=True)
class JointSpeedLimit(Constraint):
    """|dq_j/dt| <= limits_j (rad/s): ds/dt <= v_j / |q_j'(s)| at grid points, and for
    (ds/dt)^2 at segment midpoints."""

    limits: tuple[float, ...]
    name: ClassVar[str] = "speed"

    def terms(self, grid: Grid) -> Terms:
        vel = _limits("joint speed", self.limits) * grid.scale
        qs = np.abs(grid.path(grid.s, 1))
        _finite_terms(self.name, qs)
        need = float(np.max(qs / vel))
        with np.errstate(divide="ignore"):
            out = Terms(uniform_rate=1.0 / need ** 2 if need > 0 else math.inf, y_max=np.min(vel / qs, axis=1))
            if grid.midpoints:
                x_mid_max = np.min((vel / np.abs(grid.path(grid.mid, 1))) ** 2, axis=1)
                out.key, out.build = ("midpoints",), _midpoint_x
                out.lbg, out.ubg = [np.zeros(len(x_mid_max))], [x_mid_max]
        return out

    def check(self, fine: FineGrid) -> Check:
        lim = _limits("joint speed", self.limits)
        speed = fine.path(fine.s, 1) * np.sqrt(fine.x)[:, None]
        with np.errstate(invalid="ignore"):
            peak = float(np.max(np.abs(speed) / (lim * fine.scale)))
        r_max = math.nan if not math.isfinite(peak) else (1.0 / peak ** 2 if peak > 0 else math.inf)
        return _worst(self.name, speed, lim, fine.s, r_max, "rad/s")


def _midpoint_x(v: Vars) -> tuple[list[Any], list[Any]]:
    """(ds/dt)^2 at segment midpoints, the mean of its ends."""
    return [], [(v.x[:-1] + v.x[1:]) / 2.0]


class _AffineLimit(Constraint):
    """|a(s) u + b(s) x + c(s)| <= limits_j per joint (u = d2s/dt2, x = (ds/dt)^2), on each
    segment at its start, end and (with midpoints) middle, with the segment's own u: the shape
    of joint torques (a = M q', b = M q'' + C q', c = g) and of joint accelerations (a = q',
    b = q'', c = 0)."""

    unit: ClassVar[str] = ""
    limits: tuple[float, ...]

    @abstractmethod
    def coefficients(self, path: JointPath, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """a, b, c (len(s), nq) along the path."""

    def _coefficients(self, path: JointPath, s: np.ndarray) -> tuple[np.ndarray, ...]:
        a, b, c = self.coefficients(path, s)
        _finite_terms(self.name, a, b, c)
        return a, b, c

    def terms(self, grid: Grid) -> Terms:
        lim = _limits(self.name, self.limits)
        a, b, c = self._coefficients(grid.path, grid.s)
        _static_check(c, -lim, lim, grid.s)
        lo, hi = -lim * grid.scale, lim * grid.scale
        r_lo, r_hi = _r_interval(b, c, lo, hi)
        if r_hi < r_lo:
            raise RobotError(f"retiming: no uniform time scaling of this path meets the {self.name} limits.")
        where: list[tuple[np.ndarray, ...]] = [(a[:-1], b[:-1], c[:-1]), (a[1:], b[1:], c[1:])]  # starts, ends
        if grid.midpoints:
            where.append(self._coefficients(grid.path, grid.mid))  # middles
        nq, k = a.shape[1], len(where)

        def build(v: Vars) -> tuple[list[Any], list[Any]]:
            ca, params, rows = v.ca, [], []
            for xs in (v.x[:-1], v.x[1:], (v.x[:-1] + v.x[1:]) / 2.0)[:k]:
                sa, sb = ca.SX.sym("a", v.n - 1, nq), ca.SX.sym("b", v.n - 1, nq)
                params += [ca.reshape(sa, -1, 1), ca.reshape(sb, -1, 1)]
                rows.append(ca.reshape(sa * ca.repmat(v.u, 1, nq) + sb * ca.repmat(xs, 1, nq), -1, 1))
            return params, rows

        return Terms(uniform_rate=r_hi, key=(nq, k), build=build,
                     params=[m.reshape(-1, order="F") for ai, bi, _ in where for m in (ai, bi)],
                     lbg=[(lo[None, :] - ci).reshape(-1, order="F") for _, _, ci in where],
                     ubg=[(hi[None, :] - ci).reshape(-1, order="F") for _, _, ci in where])

    def check(self, fine: FineGrid) -> Check:
        a, b, c = self.coefficients(fine.path, fine.s)
        lim = _limits(self.name, self.limits)
        moving = a * fine.u[:, None] + b * fine.x[:, None]
        value = moving + c
        if np.all(np.isfinite(value)):
            _, r_hi = _r_interval(moving, c, -lim * fine.scale, lim * fine.scale)
        else:
            r_hi = math.nan
        return _worst(self.name, value, lim, fine.s, r_hi, self.unit)


@dataclass(frozen=True)
class JointTorqueLimit(_AffineLimit):
    """|tau_j| <= limits_j (Nm), tau = a u + b x + c from the robot's rigid-body dynamics
    (`torque_coefficients`), on each segment at its start, end and (with midpoints) middle."""

    robot: RobotModel
    limits: tuple[float, ...]
    name: ClassVar[str] = "torque"
    unit: ClassVar[str] = "Nm"

    def coefficients(self, path: JointPath, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b, c = torque_coefficients(self.robot, path, s)
        return a, b, c

    def check(self, fine: FineGrid) -> Check:
        out = super().check(fine)
        out.fields["peak_torque"] = out.fields["torque_peak"]  # the name of earlier plan files
        return out


@dataclass(frozen=True)
class JointAccelLimit(_AffineLimit):
    """|d2q_j/dt2| <= limits_j (rad/s^2). Along the path d2q/dt2 = q'(s) u + q''(s) x, affine
    in the unknowns like a torque (a = q', b = q'', c = 0), so it is bounded the same way: on
    each segment at its start, end and (with midpoints) middle, with the segment's own u.

    No jerk limit: with piecewise-constant path acceleration (this formulation, as TOPP-RA's)
    joint accelerations jump at every grid point, so jerk is unbounded by construction; a jerk
    limit needs a higher-order parameterisation (u continuous in s), i.e. other terms for every
    constraint. The ROS 2 joint_trajectory_controller interpolates the exported points with
    quintic splines through positions, velocities and accelerations."""

    limits: tuple[float, ...]
    name: ClassVar[str] = "accel"
    unit: ClassVar[str] = "rad/s^2"

    def coefficients(self, path: JointPath, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qs = path(s, 1)
        return qs, path(s, 2), np.zeros_like(qs)


@dataclass(frozen=True)
class WarpBudget(Constraint):
    """(1/T) int (T phi' - 1) log(T phi') dt <= c_warp at grid points; 0 = uniform scaling, inf = no budget."""

    c_warp: float
    name: ClassVar[str] = "warp"
    bounds_motion: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not (self.c_warp >= 0):  # also catches NaN
            raise RobotError(f"c_warp must be >= 0 (0: uniform scaling only, inf: no budget); got {self.c_warp}.")

    def terms(self, grid: Grid) -> Terms:
        if self.c_warp == 0 and grid.rest:
            raise RobotError("c_warp = 0 allows only uniform time scaling, which cannot stop at the ends: use "
                             "boundary='free', or c_warp > 0 with boundary='rest'.")
        if self.c_warp == 0 or not math.isfinite(self.c_warp):
            return Terms(c_warp=self.c_warp)  # solved in closed form / no row
        rest = grid.rest
        if rest:  # each end segment costs dt ramp(v) >= 2 ds min_v ramp(v) / v of T: a bound on the grid
            floor = 4.0 * _RAMP_PER_SPEED * float(np.max(np.diff(grid.s)))
            if self.c_warp < floor:
                need = math.ceil(4.0 * _RAMP_PER_SPEED / self.c_warp) + 1
                raise RobotError(f"with boundary 'rest' the warp budget c_warp = {self.c_warp:g} cannot be met on a "
                                 f"{len(grid.s)}-point grid: the two end segments, which start and stop at rest, "
                                 f"alone cost at least {floor:.4f}. Use a grid of >= {need} points, c_warp >= "
                                 f"{floor:.4f}, or boundary='free'.")

        def build(v: Vars) -> tuple[list[Any], list[Any]]:
            ca = v.ca
            c_warp = ca.SX.sym("c_warp")
            w = v.total * v.y
            f = (w - 1.0) * ca.log(w)
            seg = v.dt * (f[:-1] + f[1:]) / 2.0
            if rest:  # exact integral over an end segment whose ds/dt starts (or ends) at 0
                def ramp(r: Any) -> Any:
                    return (r / 2.0 - 1.0) * ca.log(r) - r / 4.0 + 1.0
                seg = ca.vertcat(v.dt[0] * ramp(w[1]), seg[1:-1], v.dt[-1] * ramp(w[-2]))
            return [c_warp], [ca.sum1(seg) - c_warp * v.total]  # (1/T) sum(...) <= C_warp, times T > 0

        return Terms(c_warp=self.c_warp, key=(rest,), build=build, params=[np.array([self.c_warp])],
                     lbg=[np.array([-np.inf])], ubg=[np.zeros(1)])


def _scale(name: str, value: float) -> float:
    if not (0.0 < value <= 1.0):  # also catches NaN
        raise RobotError(f"{name} must be in (0, 1] (a fraction of the robot's limits); got {value}.")
    return float(value)


def gen3_limits(robot: RobotModel, c_warp: float = 0.05, speed_scale: float = 1.0,
                accel_scale: float = 1.0) -> list[Constraint]:
    """The robot's own limits plus a warp budget (A.11.2 uses C_warp = 0.05): joint speeds
    (times `speed_scale`), joint accelerations where the robot has acceleration limits (times
    `accel_scale`; the Gen3's driver limits by default, see `RobotModel.gen3`) and torques.
    The scales, in (0, 1], slow a plan down for first trials on hardware."""
    speed_scale, accel_scale = _scale("speed_scale", speed_scale), _scale("accel_scale", accel_scale)
    out: list[Constraint] = [JointSpeedLimit(tuple(float(v) for v in robot.velocity_limits * speed_scale))]
    if robot.acceleration_limits is not None:
        out.append(JointAccelLimit(tuple(float(v) for v in robot.acceleration_limits * accel_scale)))
    out += [JointTorqueLimit(robot, tuple(robot.torque_limits)), WarpBudget(c_warp)]
    return out


# --- the solver ---------------------------------------------------------------------------------
_SOLVERS: dict[tuple[Any, ...], Any] = {}


def _nlp(n: int, rows: Sequence[tuple[Constraint, Terms]], options: dict[str, Any]) -> Any:
    """The IPOPT problem on n grid points with the constraints' rows, built once per shape and
    cached (CasADi's derivative generation is most of the cost; the path enters through parameters).

    Unknowns w = (y_0 .. y_{n-1}, T), objective T; parameters: the grid spacing, then each
    constraint's; rows: T = sum of the segment durations, then each constraint's.
    """
    key = (n, tuple((type(c), t.key) for c, t in rows), tuple(sorted(options.items())))
    if key in _SOLVERS:
        return _SOLVERS[key]
    ca = require_module("casadi")
    y = ca.SX.sym("y", n)
    total = ca.SX.sym("T")
    ds = ca.SX.sym("ds", n - 1)
    x = y ** 2
    dt = 2.0 * ds / (y[:-1] + y[1:])
    v = Vars(ca, n, y, x, (x[1:] - x[:-1]) / (2.0 * ds), dt, total)
    params, g = [ds], [total - ca.sum1(dt)]
    for _, t in rows:
        assert t.build is not None
        p, r = t.build(v)
        params += p
        g += r
    nlp = {"x": ca.vertcat(y, total), "f": total, "g": ca.vertcat(*g), "p": ca.vertcat(*params)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
            "ipopt.acceptable_tol": 1e-8, "ipopt.max_iter": 3000, "ipopt.linear_solver": "mumps", **options}
    solver = ca.nlpsol("retime", "ipopt", nlp, opts)
    _SOLVERS[key] = solver
    return solver


def _ipopt(grid: Grid, terms: Sequence[tuple[Constraint, Terms]], y_max: np.ndarray, y0: np.ndarray,
           options: dict[str, Any] | None) -> tuple[np.ndarray, int, str]:
    """Solve the retiming NLP from y0 with ds/dt <= y_max and the constraints' rows."""
    s, n = grid.s, len(grid.s)
    rows = [(c, t) for c, t in terms if t.build is not None]
    solver = _nlp(n, rows, dict(options or {}))
    params = [np.diff(s), *(p for _, t in rows for p in t.params)]
    lbg = [np.zeros(1), *(b for _, t in rows for b in t.lbg)]
    ubg = [np.zeros(1), *(b for _, t in rows for b in t.ubg)]
    lbx = np.append(np.full(n, 1e-6 * float(np.max(y0))), 0.0)
    ubx = np.append(y_max, np.inf)
    if grid.rest:
        lbx[[0, n - 1]] = ubx[[0, n - 1]] = 0.0
    y_init = np.clip(y0, lbx[:n], ubx[:n])
    t_init = float(np.sum(2.0 * np.diff(s) / (y_init[:-1] + y_init[1:])))
    sol = solver(x0=np.append(y_init, t_init), lbx=lbx, ubx=ubx, p=np.concatenate(params),
                 lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    stats = solver.stats()
    status = str(stats.get("return_status", ""))
    if not stats.get("success", False) and status not in ("Solved_To_Acceptable_Level",):
        raise RobotError(f"retiming: IPOPT did not converge ({status}). Try a coarser grid, boundary='free', "
                         "or a larger c_warp.")
    return np.maximum(np.asarray(sol["x"]).ravel()[:n], 0.0), int(stats.get("iter_count", 0)), status


# --- the fine check ------------------------------------------------------------------------------
def check_grid(timed: Retimed, factor: int = 10, scale: float = 1.0, min_points: int = 1000) -> FineGrid:
    """The timing on `factor` sub-intervals of every solver segment (more where needed for
    `min_points` in all), both ends of each and the path's spline breakpoints included, each
    point with its segment's path acceleration."""
    if factor < 1:
        raise RobotError(f"check factor must be >= 1; got {factor}.")
    s, n = timed.s, len(timed.s)
    sub = max(factor, -(-min_points // (n - 1)))
    k = np.repeat(np.arange(n - 1), sub + 1)
    ss = s[k] + np.tile(np.linspace(0.0, 1.0, sub + 1), n - 1) * np.diff(s)[k]
    knots = np.asarray(getattr(timed.path, "breakpoints", ()), dtype=np.float64)
    if knots.size:
        kk = np.clip(np.searchsorted(s, knots, side="right") - 1, 0, n - 2)
        order = np.argsort(np.concatenate([ss, knots]), kind="stable")
        ss, k = np.concatenate([ss, knots])[order], np.concatenate([k, kk])[order]
    u = timed.sdd[k]
    x = np.maximum(timed.sd[k] ** 2 + 2.0 * u * (ss - s[k]), 0.0)
    return FineGrid(timed.path, ss, x, u, scale)


def fine_check(timed: Retimed, constraints: Sequence[Constraint], factor: int = 10,
               scale: float = 1.0) -> tuple[dict[str, Any], float]:
    """Each constraint's margins (1 - |value| / limit; < 0 means exceeded, NaN not finite) on
    `factor` sub-intervals of every solver segment (`check_grid`), and the uniform slow-down
    (>= 1; NaN if none can) that would keep every value within `scale` times its limit.
    Of several constraints with one name, the tightest is reported (a NaN always)."""
    check_factor_in_range(factor)
    grid = check_grid(timed, factor, scale)
    out: dict[str, Any] = {"check_grid": len(grid.s)}
    r_max = math.inf  # scaling time by K multiplies x, u by r = 1 / K^2
    for c in constraints:
        res = c.check(grid)
        if res is None:
            continue
        margin = f"{c.name}_margin"
        new, cur = float(res.fields[margin]), float(out.get(margin, math.inf))
        if not math.isnan(cur) and (math.isnan(new) or new < cur):
            out.update(res.fields)
        r_max = math.nan if math.isnan(res.r_max) or math.isnan(r_max) else min(r_max, res.r_max)
    if math.isnan(r_max) or r_max <= 0:
        return out, math.nan
    return out, 1.0 if r_max >= 1.0 else 1.0 / math.sqrt(r_max)


def margins(check: dict[str, Any]) -> dict[str, float]:
    """The `<name>_margin` entries of a check."""
    return {k[: -len("_margin")]: float(v) for k, v in check.items() if k.endswith("_margin")}


def require_margins(check: dict[str, Any], where: str = "retiming") -> None:
    """A RobotError naming the limit, the joint and by how much, unless every margin is >= 0 (NaN fails)."""
    for name, m in margins(check).items():
        if m >= 0:
            continue
        joint, unit = check.get(f"{name}_worst_joint", "?"), check.get(f"{name}_unit", "")
        value, limit = check.get(f"{name}_worst_value", math.nan), check.get(f"{name}_limit", math.nan)
        at = check.get(f"{name}_worst_s")
        pos = f" at s = {at:.4f}" if isinstance(at, float) else ""
        grid = f" on the {check['check_grid']}-point check grid" if "check_grid" in check else ""
        if math.isnan(m):
            raise RobotError(f"{where}: the {name} of joint {joint} is not finite (NaN or inf){pos}{grid}: the plan "
                             "is refused (a safety check fails closed).")
        raise RobotError(f"{where}: the {name} limit of joint {joint} is exceeded by {-100 * m:.3f} % ({value:.6g} "
                         f"{unit} against {limit:.6g} {unit}){pos}{grid}.")


#: the most fine-check sub-intervals per solver segment (`check_factor`): a bound on the check's memory
MAX_CHECK_FACTOR = 1000


def check_factor_in_range(factor: int) -> None:
    """A RobotError unless `factor` is a whole number from 1 to MAX_CHECK_FACTOR."""
    if isinstance(factor, bool) or not isinstance(factor, int | np.integer) or not 1 <= factor <= MAX_CHECK_FACTOR:
        raise RobotError(f"check factor must be a whole number from 1 to {MAX_CHECK_FACTOR} (fine-check points per "
                         f"solver segment); got {factor!r}.")


# --- the entry point ---------------------------------------------------------------------------
def retime(path: JointPath, constraints: Sequence[Constraint], grid: int = 100, boundary: Boundary = "free",
           safety: float = 0.01, check_factor: int = 10, midpoints: bool = True,
           ipopt_options: dict[str, Any] | None = None) -> Retimed:
    """Fastest timing of `path` under `constraints` (JointSpeedLimit, JointAccelLimit,
    JointTorqueLimit, WarpBudget, ...).

    grid: solver grid points (uniform in s). boundary: "free" (end speeds free, as in A.11)
    or "rest" (ds/dt = 0, so joint velocities are 0, at both ends). safety: the solver works
    with limits scaled by (1 - safety). The fine check is the authority: on `check_factor`
    sub-intervals of every segment, the timing is slowed uniformly (closed form; the warp cost
    is unchanged) until every value keeps a margin of safety / 2 below its limit (so that a yet
    finer resampling stays within the limits), and a timing that still exceeds a limit there,
    or whose values are not finite, is a RobotError naming the limit, the joint and by how much.
    midpoints: impose the limits at segment midpoints too (False gives exactly TOPP-RA's
    "interpolation" problem).
    """
    t0 = time.perf_counter()
    if grid < 3:
        raise RobotError(f"retiming grid must have >= 3 points; got {grid}.")
    if boundary not in ("free", "rest"):
        raise RobotError(f"boundary must be 'free' or 'rest'; got {boundary!r}.")
    if not 0 <= safety < 0.5:
        raise RobotError(f"safety must be in [0, 0.5); got {safety}.")
    check_factor_in_range(check_factor)
    for c in constraints:
        if not isinstance(c, Constraint):
            raise RobotError(f"unknown retiming constraint {c!r}; use JointSpeedLimit, JointAccelLimit, "
                             "JointTorqueLimit, WarpBudget (or another Constraint).")
    if not any(c.bounds_motion for c in constraints):
        raise RobotError("retiming needs at least a JointSpeedLimit or a JointTorqueLimit.")
    g = Grid(path, np.linspace(0.0, 1.0, grid), 1.0 - safety, midpoints, boundary == "rest")
    terms = [(c, c.terms(g)) for c in constraints]
    c_warp = min(t.c_warp for _, t in terms)
    r_max = min(t.uniform_rate for _, t in terms)  # r = 1 / T^2 of uniform scaling s = t / T
    if not math.isfinite(r_max) or r_max <= 0:
        raise RobotError("retiming: the path does not move (or no limit binds): nothing to time.")
    t_uniform = 1.0 / math.sqrt(r_max)
    if c_warp == 0:
        sd, iters, solver = np.full(grid, 1.0 / t_uniform), 0, "closed-form uniform scaling"
    else:
        y_max = np.full(grid, 1e3 / t_uniform)
        for _, t in terms:
            if t.y_max is not None:
                y_max = np.minimum(y_max, t.y_max)
        sd, iters, solver = _ipopt(g, terms, y_max, np.full(grid, 1.0 / t_uniform), ipopt_options)
        solver = f"ipopt ({solver})"
    if not np.all(np.isfinite(sd)):
        raise RobotError("retiming: the solver returned a non-finite timing; nothing is planned from it.")
    timed = Retimed(path, g.s, sd, c_warp, boundary, solver=solver, iterations=iters)
    target = 1.0 - safety / 2.0  # the fraction of each limit the fine check allows
    check, slow = fine_check(timed, constraints, check_factor, target)
    for _ in range(4):  # one slow-down meets the target up to rounding; the rest is for safety
        if not math.isfinite(slow) or slow <= 1.0 + 1e-12:
            break
        slow *= 1.0 + 1e-9
        timed.sd = timed.sd / slow
        timed.slowdown *= slow
        check, slow = fine_check(timed, constraints, check_factor, target)
    require_margins(check)
    timed.check = check
    timed.solve_seconds = time.perf_counter() - t0
    return timed

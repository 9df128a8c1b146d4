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

Special cases: C_warp = 0 is uniform time scaling, solved in closed form; C_warp = inf drops
the budget (the classic time-optimal problem, which TOPP-RA solves on the same grid without
the midpoints: the tests and benchmarks/retime_ratio.py use `toppra` as the oracle).
Otherwise CasADi builds the problem (once per grid shape, then cached) and IPOPT (with MUMPS,
shipped with casadi) solves it with exact derivatives, from the feasible uniform solution.

The solution is checked on a grid `check_factor` times finer; limits are scaled by
(1 - safety) for the solve and, should the fine check still find a limit exceeded, the whole
timing is slowed uniformly (closed form; this leaves the warp cost unchanged) until it is not.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from demospace.robot.errors import RobotError, require
from demospace.robot.model import RobotModel

Boundary = Literal["free", "rest"]


# --- the path ---------------------------------------------------------------------------
class JointPath:
    """A C2 cubic spline q(s) through (or, with `segments`, fitted to) joint waypoints at
    path positions s in [0, 1].

    segments=None interpolates the waypoints. segments=K fits a least-squares cubic spline
    with K uniform pieces instead: the path then has no detail finer than 1/K, so a retiming
    grid of a few points per piece sees everything the dynamics will (sensor noise in raw
    recordings otherwise shows up as joint accelerations between grid points). The fit's
    deviation from the waypoints is reported by `max_deviation`.
    """

    def __init__(self, s: Any, q: Any, segments: int | None = None) -> None:
        from scipy.interpolate import CubicSpline, make_lsq_spline

        s, q = np.asarray(s, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or len(s) != len(q) or len(s) < 4:
            raise RobotError(f"joint path needs >= 4 waypoints (T, nq) with one s each; got s {s.shape}, q {q.shape}.")
        if abs(s[0]) > 1e-12 or abs(s[-1] - 1.0) > 1e-12 or np.any(np.diff(s) <= 0):
            raise RobotError("joint path positions s must increase strictly from 0 to 1.")
        self.s, self.q, self.segments = s, q, segments
        if segments is None:
            spline = CubicSpline(s, q, axis=0, bc_type="not-a-knot")
        else:
            if not 1 <= segments <= len(s) - 3:
                raise RobotError(f"path segments must be in [1, {len(s) - 3}] for {len(s)} waypoints; got {segments}.")
            knots = np.concatenate([[0.0] * 4, np.linspace(0.0, 1.0, segments + 1)[1:-1], [1.0] * 4])
            spline = make_lsq_spline(s, q, knots, k=3, axis=0)
        self._d = [spline, spline.derivative(1), spline.derivative(2)]

    @property
    def max_deviation(self) -> np.ndarray:
        """Largest |q(s_i) - q_i| per joint over the waypoints (0 when interpolating)."""
        return np.abs(self(self.s) - self.q).max(0)

    @property
    def dof(self) -> int:
        return int(self.q.shape[1])

    def __call__(self, s: Any, order: int = 0) -> np.ndarray:
        return self._d[order](np.clip(s, 0.0, 1.0))


# --- limits (small composable objects, toppra-style) -----------------------------------------
@dataclass(frozen=True)
class JointSpeedLimit:
    """|dq_j/dt| <= limits_j (rad/s)."""

    limits: tuple[float, ...]


@dataclass(frozen=True)
class JointTorqueLimit:
    """|tau_j| <= limits_j (Nm), tau from the robot's rigid-body dynamics."""

    robot: RobotModel
    limits: tuple[float, ...]


@dataclass(frozen=True)
class WarpBudget:
    """(1/T) int (T phi' - 1) log(T phi') dt <= c_warp; 0 = uniform scaling, inf = no budget."""

    c_warp: float

    def __post_init__(self) -> None:
        if not (self.c_warp >= 0):  # also catches NaN
            raise RobotError(f"c_warp must be >= 0 (0: uniform scaling only, inf: no budget); got {self.c_warp}.")


def gen3_limits(robot: RobotModel, c_warp: float = 0.05) -> list[Any]:
    """The robot's own speed and torque limits plus a warp budget (A.11.2 uses C_warp = 0.05)."""
    return [JointSpeedLimit(tuple(robot.velocity_limits)), JointTorqueLimit(robot, tuple(robot.torque_limits)),
            WarpBudget(c_warp)]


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
        """Samples every 1/rate seconds from 0 to T (T included)."""
        n = max(2, int(math.ceil(self.duration * rate)) + 1)
        times = np.minimum(np.arange(n) / rate, self.duration)
        return self.sample(times)

    def summary(self) -> dict[str, Any]:
        return {"duration_s": self.duration, "c_warp": self.c_warp, "warp_cost": self.warp_cost(),
                "boundary": self.boundary, "grid": len(self.s), "solver": self.solver,
                "iterations": self.iterations, "solve_seconds": self.solve_seconds, "slowdown": self.slowdown,
                **self.check}


# --- helpers -----------------------------------------------------------------------------------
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


def _collect(constraints: list[Any]) -> tuple[np.ndarray | None, JointTorqueLimit | None, float]:
    vel, torque, c_warp = None, None, math.inf
    for c in constraints:
        if isinstance(c, JointSpeedLimit):
            lim = np.asarray(c.limits, dtype=np.float64)
            vel = lim if vel is None else np.minimum(vel, lim)
        elif isinstance(c, JointTorqueLimit):
            torque = c
        elif isinstance(c, WarpBudget):
            c_warp = min(c_warp, float(c.c_warp))
        else:
            raise RobotError(f"unknown retiming constraint {c!r}; use JointSpeedLimit, JointTorqueLimit, WarpBudget.")
    return vel, torque, c_warp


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


# --- the solvers ------------------------------------------------------------------------------
def _uniform(s: np.ndarray, qs: np.ndarray, vel: np.ndarray | None, abc: tuple[np.ndarray, ...] | None,
             lo: np.ndarray | None, hi: np.ndarray | None) -> float:
    """Closed-form shortest duration of uniform scaling s = t / T (C_warp = 0)."""
    r_max = math.inf  # r = 1 / T^2
    if vel is not None:
        need = np.max(np.abs(qs) / vel)
        if need > 0:
            r_max = min(r_max, 1.0 / need ** 2)
    if abc is not None:
        _a, b, c = abc
        r_lo, r_hi = _r_interval(b, c, lo, hi)
        if r_hi < r_lo:
            raise RobotError("retiming: no uniform time scaling of this path meets the torque limits.")
        r_max = min(r_max, r_hi)
    if not math.isfinite(r_max) or r_max <= 0:
        raise RobotError("retiming: the path does not move (or no limit binds): nothing to time.")
    return 1.0 / math.sqrt(r_max)


_SOLVERS: dict[tuple[Any, ...], Any] = {}


def _nlp(n: int, nq: int, torque: bool, warp: bool, rest: bool, options: dict[str, Any]) -> Any:
    """The IPOPT problem for a grid of n points, built once per shape and cached (CasADi's
    derivative generation is most of the cost; the path enters through parameters).

    Unknowns w = (y_0 .. y_{n-1}, T); parameters: the grid spacing, the torque coefficients
    a, b at both ends and the middle of each segment (when torque is limited) and C_warp.
    """
    key = (n, nq, torque, warp, rest, tuple(sorted(options.items())))
    if key in _SOLVERS:
        return _SOLVERS[key]
    ca = require("casadi")
    y = ca.SX.sym("y", n)
    total = ca.SX.sym("T")
    ds = ca.SX.sym("ds", n - 1)
    params = [ds]
    x = y ** 2
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    dt = 2.0 * ds / (y[:-1] + y[1:])
    g = [total - ca.sum1(dt), (x[:-1] + x[1:]) / 2.0]  # duration; ds/dt^2 at segment midpoints
    if torque:
        for xs in (x[:-1], x[1:], (x[:-1] + x[1:]) / 2.0):  # segment start, end, middle
            a, b = ca.SX.sym("a", n - 1, nq), ca.SX.sym("b", n - 1, nq)
            params += [ca.reshape(a, -1, 1), ca.reshape(b, -1, 1)]
            g.append(ca.reshape(a * ca.repmat(u, 1, nq) + b * ca.repmat(xs, 1, nq), -1, 1))
    if warp:
        c_warp = ca.SX.sym("c_warp")
        params.append(c_warp)
        v = total * y
        f = (v - 1.0) * ca.log(v)
        seg = dt * (f[:-1] + f[1:]) / 2.0
        if rest:  # exact integral over an end segment whose ds/dt starts (or ends) at 0
            def ramp(w: Any) -> Any:
                return (w / 2.0 - 1.0) * ca.log(w) - w / 4.0 + 1.0
            seg = ca.vertcat(dt[0] * ramp(v[1]), seg[1:-1], dt[-1] * ramp(v[-2]))
        g.append(ca.sum1(seg) - c_warp * total)  # (1/T) sum(...) <= C_warp, times T > 0
    nlp = {"x": ca.vertcat(y, total), "f": total, "g": ca.vertcat(*g), "p": ca.vertcat(*params)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
            "ipopt.acceptable_tol": 1e-8, "ipopt.max_iter": 3000, "ipopt.linear_solver": "mumps", **options}
    solver = ca.nlpsol("retime", "ipopt", nlp, opts)
    _SOLVERS[key] = solver
    return solver


def _ipopt(s: np.ndarray, y_max: np.ndarray, x_mid_max: np.ndarray, abc: list[tuple[np.ndarray, ...]] | None,
           lo: np.ndarray | None, hi: np.ndarray | None, c_warp: float, rest: bool, y0: np.ndarray,
           options: dict[str, Any] | None) -> tuple[np.ndarray, int, str]:
    """Solve the retiming NLP; abc: (a, b, c) at segment starts, ends and midpoints."""
    n = len(s)
    warp = math.isfinite(c_warp)
    nq = abc[0][0].shape[1] if abc is not None else 0
    solver = _nlp(n, nq, abc is not None, warp, rest, dict(options or {}))
    params = [np.diff(s)]
    lbg = [np.zeros(1), np.zeros(n - 1)]
    ubg = [np.zeros(1), x_mid_max]
    if abc is not None:
        for a, b, c in abc:
            params += [a.reshape(-1, order="F"), b.reshape(-1, order="F")]
            lbg.append((lo[None, :] - c).reshape(-1, order="F"))
            ubg.append((hi[None, :] - c).reshape(-1, order="F"))
    if warp:
        params.append(np.array([c_warp]))
        lbg.append(np.array([-np.inf]))
        ubg.append(np.zeros(1))
    lbx = np.append(np.full(n, 1e-6 * float(np.max(y0))), 0.0)
    ubx = np.append(y_max, np.inf)
    if rest:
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
def fine_check(timed: Retimed, constraints: list[Any], factor: int = 10) -> tuple[dict[str, Any], float]:
    """Worst speed and torque margins (1 - |value| / limit; < 0 means exceeded) on a grid `factor`
    times finer than the solver's, and the uniform slow-down (>= 1) that would make both >= 0."""
    vel, torque, _ = _collect(constraints)
    s = timed.s
    fine = np.linspace(0.0, 1.0, (len(s) - 1) * factor + 1)
    k = np.clip(np.searchsorted(s, fine, side="right") - 1, 0, len(s) - 2)
    x = timed.sd[k] ** 2 + 2.0 * timed.sdd[k] * (fine - s[k])
    x = np.maximum(x, 0.0)
    u = timed.sdd[k]
    qs = timed.path(fine, 1)
    out: dict[str, Any] = {"check_grid": len(fine)}
    r_max = math.inf  # scaling time by K multiplies x, u by r = 1 / K^2
    if vel is not None:
        ratio = np.abs(qs) * np.sqrt(x)[:, None] / vel
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        out.update(speed_margin=float(1.0 - ratio[i, j]), speed_worst_joint=int(j + 1), speed_worst_s=float(fine[i]))
        peak = float(ratio.max())
        if peak > 0:
            r_max = min(r_max, 1.0 / peak ** 2)
    if torque is not None:
        a, b, c = torque_coefficients(torque.robot, timed.path, fine)
        lim = np.asarray(torque.limits, dtype=np.float64)
        moving = a * u[:, None] + b * x[:, None]
        tau = moving + c
        ratio = np.abs(tau) / lim
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        out.update(torque_margin=float(1.0 - ratio[i, j]), torque_worst_joint=int(j + 1),
                   torque_worst_s=float(fine[i]), peak_torque=[float(v) for v in np.abs(tau).max(0)])
        r_lo, r_hi = _r_interval(moving, c, -lim, lim)
        r_max = min(r_max, r_hi)
    slow = 1.0 if r_max >= 1.0 else 1.0 / math.sqrt(max(r_max, 1e-300))
    return out, slow


# --- the entry point ---------------------------------------------------------------------------
def retime(path: JointPath, constraints: list[Any], grid: int = 100, boundary: Boundary = "free",
           safety: float = 0.01, check_factor: int = 10, midpoints: bool = True,
           ipopt_options: dict[str, Any] | None = None) -> Retimed:
    """Fastest timing of `path` under `constraints` (JointSpeedLimit, JointTorqueLimit, WarpBudget).

    grid: solver grid points (uniform in s). boundary: "free" (end speeds free, as in A.11)
    or "rest" (ds/dt = 0, so joint velocities are 0, at both ends). safety: the solver works
    with limits scaled by (1 - safety); the fine check (check_factor x finer) then slows the
    result uniformly if a limit is still exceeded between grid points. midpoints: impose the
    limits at segment midpoints too (False gives exactly TOPP-RA's "interpolation" problem).
    """
    t0 = time.perf_counter()
    if grid < 3:
        raise RobotError(f"retiming grid must have >= 3 points; got {grid}.")
    if boundary not in ("free", "rest"):
        raise RobotError(f"boundary must be 'free' or 'rest'; got {boundary!r}.")
    if not 0 <= safety < 0.5:
        raise RobotError(f"safety must be in [0, 0.5); got {safety}.")
    vel, torque, c_warp = _collect(constraints)
    if vel is None and torque is None:
        raise RobotError("retiming needs at least a JointSpeedLimit or a JointTorqueLimit.")
    rest = boundary == "rest"
    if rest and c_warp == 0:
        raise RobotError("c_warp = 0 allows only uniform time scaling, which cannot stop at the ends: use "
                         "boundary='free', or c_warp > 0 with boundary='rest'.")
    s = np.linspace(0.0, 1.0, grid)
    qs = path(s, 1)
    scale = 1.0 - safety
    vel_s = None if vel is None else vel * scale
    abc = lo = hi = None
    if torque is not None:
        lim = np.asarray(torque.limits, dtype=np.float64)
        abc = torque_coefficients(torque.robot, path, s)
        _static_check(abc[2], -lim, lim, s)
        lo, hi = -lim * scale, lim * scale
    t_uniform = _uniform(s, qs, vel_s, abc, lo, hi)
    if c_warp == 0:
        sd, iters, solver = np.full(grid, 1.0 / t_uniform), 0, "closed-form uniform scaling"
    else:
        with np.errstate(divide="ignore"):
            y_max = np.min(vel_s / np.abs(qs), axis=1) if vel_s is not None else np.full(grid, np.inf)
        y_max = np.minimum(y_max, 1e3 / t_uniform)
        # the limits are also imposed at segment midpoints (where ds/dt^2 is the mean of its ends)
        sm = (s[:-1] + s[1:]) / 2.0
        if vel_s is not None and midpoints:
            with np.errstate(divide="ignore"):
                x_mid_max = np.min((vel_s / np.abs(path(sm, 1))) ** 2, axis=1)
        else:
            x_mid_max = np.full(grid - 1, np.inf)
        seg_abc = None
        if abc is not None:
            mid_abc = torque_coefficients(torque.robot, path, sm) if midpoints else None
            if not midpoints:  # the start values again: a duplicate, harmless constraint
                mid_abc = tuple(v[:-1] for v in abc)
            seg_abc = [tuple(v[:-1] for v in abc), tuple(v[1:] for v in abc), mid_abc]
        sd, iters, solver = _ipopt(s, y_max, x_mid_max, seg_abc, lo, hi, c_warp, rest,
                                   np.full(grid, 1.0 / t_uniform), ipopt_options)
        solver = f"ipopt ({solver})"
    timed = Retimed(path, s, sd, c_warp, boundary, solver=solver, iterations=iters)
    check, slow = fine_check(timed, constraints, check_factor)
    if slow > 1.0 + 1e-12:
        timed.sd = timed.sd / slow
        timed.slowdown = slow
        check, _ = fine_check(timed, constraints, check_factor)
    timed.check = check
    timed.solve_seconds = time.perf_counter() - t0
    return timed

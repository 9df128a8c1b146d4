"""Retiming: C_warp = inf against toppra (TOPP-RA), C_warp = 0 against uniform scaling found
independently, the warp budget, boundaries, the fine-grid check and its safety margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("casadi")
toppra = pytest.importorskip("toppra")
import toppra.algorithm as ta  # noqa: E402
import toppra.constraint as tc  # noqa: E402

from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.model import RobotModel, Tool  # noqa: E402
from demospace.robot.retime import (  # noqa: E402
    Check,
    Constraint,
    FineGrid,
    Grid,
    JointPath,
    JointSpeedLimit,
    JointTorqueLimit,
    Terms,
    Vars,
    WarpBudget,
    gen3_limits,
    retime,
    torque_coefficients,
)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    # the A.11.2 speed and torque limits (no acceleration limit): these tests are about the
    # speed/torque/warp problem; the driver limits with accelerations are in test_robot_safety.py
    return RobotModel.gen3(limits="dissertation")


def _smooth_path(seed: int = 0) -> JointPath:
    """A smooth joint path: a sweep plus two harmonics, inside the Gen3's ranges."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, 200)
    base = np.array([0.0, 0.3, 0.0, 1.9, 0.0, 0.8, 0.0])
    amp = rng.uniform(0.2, 0.5, 7) * np.array([1.0, 0.3, 1.0, 0.3, 1.0, 0.6, 1.0])  # little shoulder/elbow sag
    ph = rng.uniform(0, 2 * np.pi, 7)
    q = base + amp * (np.sin(np.pi * s[:, None] + ph) - np.sin(ph)) + 0.1 * np.sin(3 * np.pi * s[:, None] + ph)
    return JointPath(s, q)


class _ToppraPath(toppra.interpolator.AbstractGeometricPath):
    def __init__(self, path: JointPath) -> None:
        self.path = path

    def __call__(self, s, order=0):  # noqa: ANN001, ANN204
        return self.path(np.asarray(s, dtype=float), order)

    @property
    def dof(self) -> int:
        return self.path.dof

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, 1.0])


def _toppra_time(robot: RobotModel, path: JointPath, grid: int) -> float:
    vlim = np.stack([-robot.velocity_limits, robot.velocity_limits], 1)
    tlim = np.stack([-robot.torque_limits, robot.torque_limits], 1)
    cons = [tc.JointVelocityConstraint(vlim),
            tc.JointTorqueConstraint(lambda q, qd, qdd: robot.inverse_dynamics(q, qd, qdd)[0], tlim, np.zeros(7),
                                     discretization_scheme=tc.DiscretizationType.Interpolation)]
    if robot.acceleration_limits is not None:  # the Gen3's driver limits
        alim = np.stack([-robot.acceleration_limits, robot.acceleration_limits], 1)
        cons.append(tc.JointAccelerationConstraint(alim, discretization_scheme=tc.DiscretizationType.Interpolation))
    gp = np.linspace(0.0, 1.0, grid)
    sd = ta.TOPPRA(cons, _ToppraPath(path), gridpoints=gp, solver_wrapper="seidel").compute_parameterization(0, 0)[1]
    return float(np.sum(2 * np.diff(gp) / (sd[1:] + sd[:-1])))


@pytest.mark.parametrize("seed", [0, 1])
def test_no_budget_agrees_with_toppra(robot: RobotModel, seed: int) -> None:
    path = _smooth_path(seed)
    timed = retime(path, gen3_limits(robot, math.inf), grid=100, boundary="rest", safety=0.0, midpoints=False)
    ours = timed.duration / timed.slowdown  # before the fine-grid slow-down, the problem toppra solves
    ref = _toppra_time(robot, path, 100)
    assert ours == pytest.approx(ref, rel=5e-3)
    assert timed.sd[0] == 0 and timed.sd[-1] == 0


def _uniform_by_bisection(robot: RobotModel, path: JointPath, grid: int) -> float:
    """Shortest uniform duration T, found by bisection on the constraints (independent of the closed form)."""
    s = np.linspace(0, 1, grid)
    qs = path(s, 1)
    a, b, c = torque_coefficients(robot, path, s)

    def ok(t: float) -> bool:
        return bool(np.all(np.abs(qs) / t <= robot.velocity_limits)
                    and np.all(np.abs(b / t ** 2 + c) <= robot.torque_limits))

    lo, hi = 1e-3, 1e3
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def test_zero_budget_is_uniform_scaling(robot: RobotModel) -> None:
    path = _smooth_path(2)
    timed = retime(path, gen3_limits(robot, 0.0), grid=100, safety=0.0, check_factor=1)
    assert timed.solver.startswith("closed-form")
    assert np.allclose(timed.sd, timed.sd[0])  # ds/dt constant
    assert timed.duration == pytest.approx(_uniform_by_bisection(robot, path, 100), rel=5e-3)
    assert timed.warp_cost() == pytest.approx(0.0, abs=1e-12)
    # a tiny budget, solved by IPOPT, lands just below uniform scaling
    near = retime(path, gen3_limits(robot, 1e-8), grid=100, safety=0.0, check_factor=1)
    assert near.duration <= timed.duration * (1 + 1e-6)
    assert near.duration == pytest.approx(timed.duration, rel=5e-3)


@pytest.fixture(scope="module")
def budgets(robot: RobotModel) -> dict[float, object]:
    path = _smooth_path(3)
    return {c: retime(path, gen3_limits(robot, c), grid=60) for c in (0.0, 0.01, 0.05, math.inf)}


def test_budget_is_kept_and_buys_time(budgets: dict) -> None:
    t = {c: r.duration for c, r in budgets.items()}
    assert t[0.0] >= t[0.01] >= t[0.05] >= t[math.inf]
    assert t[0.0] > 1.05 * t[0.05]  # warping is worth something on this path
    for c in (0.01, 0.05):
        assert budgets[c].warp_cost() <= c * (1 + 1e-6)  # at grid points (what is constrained)
        assert budgets[c].warp_cost(exact=True) == pytest.approx(budgets[c].warp_cost(), rel=0.2, abs=2e-3)
    assert budgets[math.inf].warp_cost() > 0.05


def test_results_never_exceed_the_limits_on_the_fine_grid(budgets: dict) -> None:
    for timed in budgets.values():
        assert timed.check["speed_margin"] >= -1e-9
        assert timed.check["torque_margin"] >= -1e-9
        assert timed.check["check_grid"] >= 10 * (len(timed.s) - 1)


def test_slowdown_restores_the_limits_when_the_grid_is_coarse(robot: RobotModel) -> None:
    path = _smooth_path(4)
    timed = retime(path, gen3_limits(robot, math.inf), grid=8, safety=0.0, midpoints=False)
    assert timed.slowdown >= 1.0
    assert timed.check["speed_margin"] >= -1e-9 and timed.check["torque_margin"] >= -1e-9


def test_sampling_is_consistent(budgets: dict) -> None:
    timed = budgets[0.05]
    smp = timed.sample_rate(500.0)
    assert smp["t"][0] == 0.0 and smp["t"][-1] == pytest.approx(timed.duration)
    assert smp["s"][0] == 0.0 and smp["s"][-1] == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.diff(smp["s"]) >= -1e-12)
    # velocities are the time derivative of the positions
    fd = np.gradient(smp["q"], smp["t"], axis=0)
    assert np.abs(fd[5:-5] - smp["qd"][5:-5]).max() < 2e-2 * np.abs(smp["qd"]).max()


def test_rest_boundary_stops_the_joints(robot: RobotModel) -> None:
    timed = retime(_smooth_path(5), gen3_limits(robot, 0.05), grid=50, boundary="rest")
    assert timed.sd[0] == 0.0 and timed.sd[-1] == 0.0
    smp = timed.sample(np.array([0.0, timed.duration]))
    np.testing.assert_allclose(smp["qd"], 0.0, atol=1e-12)
    assert timed.warp_cost() <= 0.05 * (1 + 1e-6)


def test_user_errors(robot: RobotModel) -> None:
    path = _smooth_path(6)
    with pytest.raises(RobotError, match="c_warp = 0 allows only uniform"):
        retime(path, gen3_limits(robot, 0.0), boundary="rest")
    with pytest.raises(RobotError, match="c_warp must be >= 0"):
        WarpBudget(-1.0)
    with pytest.raises(RobotError, match="boundary"):
        retime(path, gen3_limits(robot), boundary="stop")  # type: ignore[arg-type]
    heavy = RobotModel.gen3(Tool(pos=(0, 0, 0.2), mass=30.0, com=(0, 0, 0.1)))
    with pytest.raises(RobotError, match="holding the arm still"):
        retime(path, [JointSpeedLimit(tuple(heavy.velocity_limits)),
                      JointTorqueLimit(heavy, tuple(heavy.torque_limits))])
    with pytest.raises(RobotError, match="increase strictly"):
        JointPath(np.array([0, 0.5, 0.4, 1.0]), np.zeros((4, 7)))


class _JointAccelLimit(Constraint):
    """|d2q_j/dt2| = |q_j' u + q_j'' x| <= limit at segment starts and ends: a limit added as one class."""

    name = "accel"

    def __init__(self, limit: float) -> None:
        self.limit = limit

    def terms(self, grid: Grid) -> Terms:
        qs, qss = grid.path(grid.s, 1), grid.path(grid.s, 2)
        lim = np.full(qs.shape[1], self.limit * grid.scale)
        nq = qs.shape[1]

        def build(v: Vars) -> tuple[list, list]:
            a, b = v.ca.SX.sym("a", v.n - 1, 2 * nq), v.ca.SX.sym("b", v.n - 1, 2 * nq)
            u = v.ca.repmat(v.u, 1, 2 * nq)
            x = v.ca.horzcat(v.ca.repmat(v.x[:-1], 1, nq), v.ca.repmat(v.x[1:], 1, nq))
            return [v.ca.reshape(a, -1, 1), v.ca.reshape(b, -1, 1)], [v.ca.reshape(a * u + b * x, -1, 1)]

        a = np.hstack([qs[:-1], qs[1:]]).reshape(-1, order="F")
        b = np.hstack([qss[:-1], qss[1:]]).reshape(-1, order="F")
        bound = np.tile(lim, 2).repeat(len(grid.s) - 1)
        peak = float(np.max(np.abs(qss) / lim))  # uniform scaling: u = 0, x = 1 / T^2
        return Terms(uniform_rate=1.0 / peak if peak > 0 else math.inf, key=(nq,), build=build,
                     params=[a, b], lbg=[-bound], ubg=[bound])

    def check(self, fine: FineGrid) -> Check:
        acc = fine.path(fine.s, 1) * fine.u[:, None] + fine.path(fine.s, 2) * fine.x[:, None]
        ratio = np.abs(acc) / self.limit
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        return Check({"accel_margin": float(1.0 - ratio[i, j])}, 1.0 / float(ratio.max()))


def test_a_new_limit_is_one_constraint_class(robot: RobotModel) -> None:
    path = _smooth_path(7)
    speed = [JointSpeedLimit(tuple(robot.velocity_limits)), WarpBudget(0.05)]
    free = retime(path, speed, grid=40)
    limited = retime(path, [*speed, _JointAccelLimit(2.0)], grid=40)
    assert limited.check["accel_margin"] >= -1e-9 and limited.check["speed_margin"] >= -1e-9
    assert limited.duration > free.duration and "accel_margin" not in free.check
    assert limited.warp_cost() <= 0.05 * (1 + 1e-6)
    with pytest.raises(RobotError, match="unknown retiming constraint"):
        retime(path, [*speed, object()])  # type: ignore[list-item]


def test_every_torque_limit_counts(robot: RobotModel) -> None:
    """Two torque limits: the tighter one binds whichever comes first (the solver once kept only the last)."""
    path = _smooth_path(7)
    speed = JointSpeedLimit(tuple(robot.velocity_limits))
    loose = JointTorqueLimit(robot, tuple(robot.torque_limits))
    tight = JointTorqueLimit(robot, tuple(0.7 * np.asarray(robot.torque_limits)))
    alone = retime(path, [speed, tight], grid=30)
    for limits in ([speed, tight, loose], [speed, loose, tight]):
        both = retime(path, limits, grid=30)
        assert both.duration == pytest.approx(alone.duration, rel=1e-6)
    assert alone.duration > retime(path, [speed, loose], grid=30).duration

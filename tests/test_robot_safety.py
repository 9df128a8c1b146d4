"""Plans that are safe to send to hardware: rest-to-rest by default, the Gen3 driver's joint
acceleration limits in the retiming problem (toppra as the oracle), speed/accel scales, the
fine-grid check as the authority, checks that fail closed on NaN, collision checking against
the arm itself and the table, and a property test over latents and pose paths."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("casadi")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.export import check_points, joint_trajectory  # noqa: E402
from demospace.robot.ik import IKOptions, solve_path  # noqa: E402
from demospace.robot.model import RobotModel  # noqa: E402
from demospace.robot.placement import Placement  # noqa: E402
from demospace.robot.plan import Plan, check_joint_path, plan_from_model, plan_path  # noqa: E402
from demospace.robot.retime import (  # noqa: E402
    Check,
    Constraint,
    FineGrid,
    Grid,
    JointAccelLimit,
    JointPath,
    JointSpeedLimit,
    Retimed,
    Terms,
    fine_check,
    gen3_limits,
    margins,
    require_margins,
    retime,
)

FORK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fork_yarn" / "train.npz"
needs_fork = pytest.mark.skipif(not FORK.exists(), reason="fork_yarn data not available")


@pytest.fixture(scope="module")
def driver() -> RobotModel:
    return RobotModel.gen3()


@pytest.fixture(scope="module")
def rest_plan(fork: np.ndarray) -> Plan:
    return plan_path(fork[11], grid=40, smooth=21)  # the defaults: rest, driver limits, collision checks


def _resampled_peaks(plan: Plan, rate: float = 1000.0) -> dict[str, float]:
    """Worst |value| / limit of joint speed and acceleration sampled in time at `rate` Hz."""
    smp = plan.timing.sample_rate(rate)
    vel = np.asarray(plan.limits["velocity_limits"])
    acc = np.asarray(plan.limits["acceleration_limits"])
    return {"speed": float(np.max(np.abs(smp["qd"]) / vel)), "accel": float(np.max(np.abs(smp["qdd"]) / acc))}


# --- rest to rest -----------------------------------------------------------------------------
def test_rest_is_the_default_and_free_says_it_moves(rest_plan: Plan, fork: np.ndarray) -> None:
    summ = rest_plan.summary()
    assert summ["boundary"] == "rest" and summ["starts_moving"] is False and summ["ends_moving"] is False
    assert summ["start_joint_speed"] == 0.0 and summ["end_joint_speed"] == 0.0
    ends = rest_plan.sample(np.array([0.0, rest_plan.duration]))
    np.testing.assert_allclose(ends["qd"], 0.0, atol=1e-12)
    saved = rest_plan.to_dict()  # at the rate it was planned for (100 Hz)
    assert saved["summary"]["starts_moving"] is False and saved["timing"]["boundary"] == "rest"
    pts = saved["joint_trajectory"]["points"]
    assert max(map(abs, pts[0]["velocities"] + pts[-1]["velocities"])) < 1e-12
    free = plan_path(fork[11], grid=40, smooth=21, boundary="free")
    fs = free.summary()
    assert fs["starts_moving"] is True and fs["ends_moving"] is True
    v0 = free.sample(np.array([0.0]))["qd"][0]
    assert fs["start_joint_speed"] == pytest.approx(np.abs(v0).max(), rel=1e-9) and fs["start_joint_speed"] > 0.01
    assert json.loads(json.dumps(free.to_dict()["summary"]))["starts_moving"] is True


# --- acceleration limits and scales ---------------------------------------------------------------
def test_acceleration_limits_against_toppra(driver: RobotModel) -> None:
    """The driver's acceleration limits as a Constraint: the same optimum as toppra's
    JointAccelerationConstraint (with speed and torque limits too) on a smooth path."""
    from test_robot_retime import _smooth_path, _toppra_time

    path = _smooth_path(0)
    limits = gen3_limits(driver, math.inf)
    assert [type(c).__name__ for c in limits] == ["JointSpeedLimit", "JointAccelLimit", "JointTorqueLimit",
                                                  "WarpBudget"]
    timed = retime(path, limits, grid=100, boundary="rest", safety=0.0, midpoints=False)
    ours = timed.duration / timed.slowdown
    ref = _toppra_time(driver, path, 100)
    assert ours == pytest.approx(ref, rel=5e-3)
    assert timed.check["accel_margin"] >= 0 and timed.check["accel_unit"] == "rad/s^2"
    # the acceleration limit binds: without it (A.11.2 limits) the same path is much faster
    fast = retime(path, gen3_limits(RobotModel.gen3(limits="dissertation"), math.inf), grid=100, boundary="rest")
    assert fast.duration < 0.7 * timed.duration and "accel_margin" not in fast.check


def test_speed_and_accel_scales(rest_plan: Plan, fork: np.ndarray, tmp_path: Path) -> None:
    slow = plan_path(fork[11], grid=40, smooth=21, speed_scale=0.5, accel_scale=0.25)
    assert slow.duration > 1.5 * rest_plan.duration
    lim = slow.limits
    assert lim["speed_scale"] == 0.5 and lim["accel_scale"] == 0.25
    np.testing.assert_allclose(lim["velocity_limits"], 0.5 * slow.robot.velocity_limits)
    np.testing.assert_allclose(lim["acceleration_limits"], 0.25 * np.asarray(slow.robot.acceleration_limits))
    assert max(_resampled_peaks(slow).values()) <= 1.0  # against the scaled limits
    back = Plan.load(slow.save(tmp_path / "slow.json", rate=20.0))
    assert back.limits["speed_scale"] == 0.5 and back.limits["accel_scale"] == 0.25
    speed, accel = back.constraints()[:2]
    assert isinstance(speed, JointSpeedLimit) and isinstance(accel, JointAccelLimit)
    np.testing.assert_allclose(speed.limits, lim["velocity_limits"])
    np.testing.assert_allclose(accel.limits, lim["acceleration_limits"])
    assert json.loads((tmp_path / "slow.json").read_text())["summary"]["limits"]["speed_scale"] == 0.5
    for bad in (0.0, 1.5, -1.0, math.nan):
        with pytest.raises(RobotError, match=r"speed_scale must be in \(0, 1\]"):
            gen3_limits(slow.robot, speed_scale=bad)
        with pytest.raises(RobotError, match=r"accel_scale must be in \(0, 1\]"):
            plan_path(fork[11], grid=40, accel_scale=bad)


# --- the fine check is the authority ---------------------------------------------------------------
@pytest.mark.parametrize(("grid", "boundary"), [(20, "free"), (30, "free"), (30, "rest"), (60, "rest")])
def test_plans_meet_every_limit_whatever_the_grid(rest_plan: Plan, grid: int, boundary: str) -> None:
    """Coarse solver grids once left plans 0.11 % over a speed limit with a reported margin of 0:
    now every margin keeps safety / 2 on the check grid and a 10x finer resampling passes."""
    cons = rest_plan.constraints()
    timed = retime(rest_plan.path, cons, grid=grid, boundary=boundary)  # type: ignore[arg-type]
    m = margins(timed.check)
    assert set(m) == {"speed", "accel", "torque"}
    assert min(m.values()) >= 0.005 - 1e-9  # safety 0.01 / 2
    finer, _ = fine_check(timed, cons, factor=100)
    assert min(margins(finer).values()) >= 0
    plan = dataclasses.replace(rest_plan, timing=timed)
    assert max(_resampled_peaks(plan, 2000.0).values()) <= 1.0
    assert plan.verify(rate=100.0)["points"] > 2


class _Exceeded(Constraint):
    """A limit whose fine check always finds it exceeded (or not finite), whatever the timing."""

    name = "fake"

    def __init__(self, margin: float) -> None:
        self.margin = margin

    def terms(self, grid: Grid) -> Terms:
        return Terms()

    def check(self, fine: FineGrid) -> Check:
        return Check({"fake_margin": self.margin, "fake_worst_joint": 3, "fake_worst_value": 1.0011,
                      "fake_limit": 1.0, "fake_unit": "rad/s", "fake_worst_s": 0.25}, math.inf)


def test_a_plan_over_a_limit_is_an_error(driver: RobotModel, rest_plan: Plan) -> None:
    speed = JointSpeedLimit(tuple(driver.velocity_limits))
    with pytest.raises(RobotError, match=r"fake limit of joint 3 is exceeded by 0\.110 % \(1\.0011 rad/s against 1 "):
        retime(rest_plan.path, [speed, _Exceeded(-0.0011)], grid=30)
    with pytest.raises(RobotError, match="fake of joint 3 is not finite"):
        retime(rest_plan.path, [speed, _Exceeded(math.nan)], grid=30)
    with pytest.raises(RobotError, match="speed limit of joint 2 is exceeded"):
        require_margins({"speed_margin": -0.01, "speed_worst_joint": 2})
    # a stored plan whose margins were lost (null in JSON) is refused, not trusted
    tampered = dataclasses.replace(rest_plan, timing=dataclasses.replace(rest_plan.timing,
                                                                          check={**rest_plan.timing.check,
                                                                                 "torque_margin": math.nan}))
    with pytest.raises(RobotError, match="torque of joint"):
        tampered.verify()


# --- fail closed ---------------------------------------------------------------------------------
def test_non_finite_values_fail_closed(rest_plan: Plan, fork: np.ndarray) -> None:
    poses = fork[11].copy()
    poses[40, 1] = np.nan
    with pytest.raises(RobotError, match="pose 40 is not finite"):
        plan_path(poses, grid=40)
    q = rest_plan.q_waypoints.copy()
    q[5, 2] = np.inf
    with pytest.raises(RobotError, match="waypoint 5 is not finite"):
        JointPath(rest_plan.s_target, q, 10)
    target = rest_plan.target[:10].copy()
    target[3, 0] = np.nan
    with pytest.raises(RobotError, match="target path: pose 3 is not finite"):
        solve_path(rest_plan.robot, target)
    # a broken robot model (NaN mass): the torques along the path are not finite
    broken = RobotModel.gen3()
    broken.mj.body_mass[4] = np.nan
    with pytest.raises(RobotError, match="torque limit's coefficients along the path are not finite"):
        retime(rest_plan.path, gen3_limits(broken), grid=30, boundary="rest")
    # NaN in a timing: every margin is NaN, not 0, and export refuses it
    sd = rest_plan.timing.sd.copy()
    sd[7] = np.nan
    bad = Retimed(rest_plan.path, rest_plan.timing.s, sd, 0.05, "rest")
    check, slow = fine_check(bad, rest_plan.constraints())
    assert all(math.isnan(v) for v in margins(check).values()) and math.isnan(slow)
    with pytest.raises(RobotError, match="not finite"):
        require_margins(check)
    with pytest.raises(RobotError, match="not finite"):
        joint_trajectory(dataclasses.replace(rest_plan, timing=bad))
    traj = joint_trajectory(rest_plan, 20.0)
    traj["points"][3]["accelerations"][6] = math.nan
    with pytest.raises(RobotError, match=r"accelerations of \(point, joint\) \(3, 6\) is not finite"):
        check_points(traj, rest_plan.robot)


def test_a_nan_weight_model_is_refused(fork_model: Path) -> None:
    import torch

    from demospace.trained import load_model

    tm = load_model(fork_model)
    with torch.no_grad():
        for p in tm.model.parameters():
            p.fill_(math.nan)
    with pytest.raises(RobotError, match="not finite"):
        plan_from_model(tm, [0.0, 0.0, 0.0], grid=40)


# --- collisions -------------------------------------------------------------------------------------
def test_collision_geometry_is_on_and_the_dynamics_ignore_it(driver: RobotModel) -> None:
    import mujoco

    m = driver.mj
    names = [m.geom(i).name for i in range(m.ngeom)]
    links = [i for i, n in enumerate(names) if n.endswith("_link")]
    assert len(links) == 8 and np.all(m.geom_contype[links] == 1) and np.all(m.geom_conaffinity[links] == 1)
    table = names.index("table")
    assert m.geom_type[table] == mujoco.mjtGeom.mjGEOM_PLANE and m.geom_pos[table][2] == 0.0  # the base height
    assert m.geom_contype[table] == 1 and "demospace_gripper" in names
    assert m.geom_contype[names.index("demospace_tool_geom")] == 0  # the fork is drawn, not checked
    assert np.all(m.geom_size[links, :2] > 0)
    # the geoms carry no mass: the links weigh what the MJCF's inertials (Kinova's URDF) say
    np.testing.assert_allclose(m.body_mass[1:9], [1.697, 1.3773, 1.1636, 1.1636, 0.9302, 0.6781, 0.6781, 0.5006])
    checker = driver.collisions()
    into_table = [0.0, 2.2, 0.0, 0.0, 0.0, 0.0, 0.0]  # shoulder tipped past horizontal
    folded = [0.0, 0.0, 0.0, 2.5, 0.0, 2.0, 0.0]  # wrist folded back onto the upper arm
    assert any(a == "table" and d < 0 for a, _, d in checker.contacts(into_table))
    assert any(a == "half_arm_1_link" and b == "bracelet_link" and d < 0 for a, b, d in checker.contacts(folded))
    assert checker.check([np.zeros(7), folded]).index == 1
    # the dynamics model never makes contacts: no constraint forces where the checker finds collisions
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    d = mujoco.MjData(m)
    d.qpos[:] = into_table
    mujoco.mj_forward(m, d)
    assert d.ncon == 0 and np.all(d.qfrc_constraint == 0)
    np.testing.assert_allclose(driver.gravity(into_table), driver.inverse_dynamics(into_table, np.zeros(7),
                                                                                   np.zeros(7))[0])


def test_colliding_starts_and_paths_are_rejected(driver: RobotModel, fork: np.ndarray, rest_plan: Plan) -> None:
    low = Placement.centered(fork, center=(0.6, 0.0, 0.0)).apply(fork[7])  # the arm would sweep the table
    with pytest.raises(RobotError, match="no collision-free start configuration.*collides.*table"):
        solve_path(driver, low, options=IKOptions(seed=1))
    # without the collision check the same search accepts a start whose path goes through the table
    blind = solve_path(driver, low, options=IKOptions(seed=1, collision=False))
    assert driver.collisions().check(blind.q).distance < 0
    with pytest.raises(RobotError, match="from the given start configuration: the path collides"):
        solve_path(driver, low, q0=blind.q[0])
    # every start keeps the wrist's own links ~30 mm apart: a 50 mm clearance admits none
    with pytest.raises(RobotError, match="no collision-free start configuration.*lower the required clearance"):
        solve_path(driver, rest_plan.target, options=IKOptions(seed=1, samples=6, clearance=0.05))
    # the joint spline itself, between waypoints: through a colliding configuration is an error
    s = np.linspace(0.0, 1.0, 6)
    q = np.zeros((6, 7))
    q[:, 1] = np.linspace(0.0, 2.2, 6)
    with pytest.raises(RobotError, match="the joint path collides: table and"):
        check_joint_path(driver, JointPath(s, q), IKOptions(), 6)
    coll = rest_plan.summary()["collision"]
    assert coll["checked"] and coll["min_clearance_mm"] >= 10.0 and coll["configurations_checked"] > 100
    assert rest_plan.ik["waypoint_min_clearance_mm"] >= 10.0


# --- property test -----------------------------------------------------------------------------------
def _assert_safe(plan: Plan) -> None:
    """Every limit on a 10x resampled grid and in time, at rest at both ends, collision-free."""
    finer, _ = fine_check(plan.timing, plan.constraints(), factor=10 * int(plan.limits["check_factor"]))
    assert set(margins(finer)) == {"speed", "accel", "torque"} and min(margins(finer).values()) >= 0, finer
    assert max(_resampled_peaks(plan, 1000.0).values()) <= 1.0
    v0, v1 = plan.timing.end_speeds()
    assert np.all(v0 == 0) and np.all(v1 == 0) and not plan.summary()["starts_moving"]
    traj = joint_trajectory(plan, 100.0)
    q = np.asarray([p["positions"] for p in traj["points"]])
    assert plan.robot.collisions().check(q).distance >= 0.01


#: the prior's box (the library's validated box, where there is one, lies inside the region the
#: model was trained on; a 40-step model's embedding statistics are not yet meaningful)
BOX = 1.0


@needs_fork
@settings(max_examples=4, deadline=None, derandomize=True, database=None)
@given(z=st.lists(st.floats(-BOX, BOX, allow_nan=False), min_size=3, max_size=3))
def test_every_plan_of_a_latent_in_the_box_is_safe(fork_model: Path, z: list[float]) -> None:
    _assert_safe(plan_from_model(fork_model, z, grid=40))


@needs_fork
@settings(max_examples=3, deadline=None, derandomize=True, database=None)
@given(index=st.integers(0, 40), dx=st.floats(-0.05, 0.05), dz=st.floats(0.0, 0.1),
       scale=st.sampled_from([1.0, 0.5]))
def test_every_plan_of_a_placed_recording_is_safe(fork: np.ndarray, index: int, dx: float, dz: float,
                                                   scale: float) -> None:
    placement = Placement.centered(fork, center=(0.75 + dx, 0.0, 0.2 + dz))
    _assert_safe(plan_path(fork[index], placement=placement, grid=40, smooth=21, speed_scale=scale,
                           accel_scale=scale))


# --- a validated entry's box holds in the Python API and with --allow-outside-box (a review, 2026-12-24) ----
@needs_fork
def test_plan_from_model_holds_an_entrys_validated_box(fork_model: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from demospace.cli import app
    from demospace.library import Library, SafetyError, SafetyLimits
    from demospace.library.safety import trajectory_failures
    from demospace.trained import load_model

    lib = Library(tmp_path / "lib")
    lib.add(fork_model, task="pick up yarn", name="fork")
    tm = load_model(fork_model)
    cand = lib.get("fork").box()
    z = np.random.default_rng(0).uniform(cand.lo, cand.hi, size=(600, 3))
    top = tm.decode(z)[:, :, 2].max(axis=1)
    limits = SafetyLimits(workspace={"z": (-10.0, float(np.quantile(top, 0.8)))})
    box = lib.validate("fork", limits, n_samples=600)[0].box()
    roles = list(tm.normalizer.roles_)
    out = z[~box.contains(z)]
    failing = [bool(trajectory_failures(tr, tm.channels, roles, limits)) for tr in tm.decode(out)]
    fine = [v for v, f in zip(out, failing, strict=True) if not f]
    bad = [v for v, f in zip(out, failing, strict=True) if f]
    assert fine and bad
    for model in ("fork", lib.root / "fork", lib.root / "fork" / "model", load_model(lib.root / "fork" / "model")):
        with pytest.raises(SafetyError, match="outside the validated box"):
            plan_from_model(model, fine[0], library=lib.root, grid=40)
    with pytest.raises(SafetyError, match="the trajectory"):  # the opt-out is for the box, not for the limits
        plan_from_model("fork", bad[0], library=lib.root, grid=40, allow_outside_box=True)
    res = CliRunner().invoke(app, ["robot", "plan", "fork", "--library", str(lib.root), "--allow-outside-box",
                                   "--z", ",".join(f"{v:.9f}" for v in bad[0]), "--out", str(tmp_path / "p.json")])
    assert res.exit_code == 2 and "the trajectory" in res.output and not (tmp_path / "p.json").exists()

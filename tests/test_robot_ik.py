"""IK along a whole fork demonstration placed in the Gen3 workspace; placement; smoothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from demospace.data.channels import quat_to_mat  # noqa: E402
from demospace.robot.errors import RobotError  # noqa: E402
from demospace.robot.ik import IKOptions, solve_path, track  # noqa: E402
from demospace.robot.model import RobotModel  # noqa: E402
from demospace.robot.placement import DEFAULT_CENTER, Placement, smooth_poses  # noqa: E402

FORK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fork_yarn" / "train.npz"


def angle_between(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Angles (rad) between rotations (..., 3, 3)."""
    r = np.einsum("...ij,...kj->...ik", r_a, r_b)
    return np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.gen3()


def test_placement_centres_and_rotates(fork: np.ndarray) -> None:
    pl = Placement.centered(fork)
    placed = pl.apply(fork)
    pos = placed[..., :3].reshape(-1, 3)
    np.testing.assert_allclose((pos.min(0) + pos.max(0)) / 2, DEFAULT_CENTER, atol=1e-9)
    # a rigid motion: distances and relative rotations are kept
    d0 = np.linalg.norm(fork[0, 1:, :3] - fork[0, :-1, :3], axis=1)
    d1 = np.linalg.norm(placed[0, 1:, :3] - placed[0, :-1, :3], axis=1)
    np.testing.assert_allclose(d0, d1, atol=1e-12)
    r0, r1 = quat_to_mat(fork[0, :, 3:]), quat_to_mat(placed[0, :, 3:])
    np.testing.assert_allclose(angle_between(r0[1:], r0[:-1]), angle_between(r1[1:], r1[:-1]), atol=1e-6)
    # the demonstration's +y becomes the robot's +x
    np.testing.assert_allclose(pl.rotation @ [0, 1, 0], [1, 0, 0], atol=1e-12)
    assert Placement.from_dict(pl.to_dict()) == pl
    with pytest.raises(RobotError, match=r"\(T, 7\)"):
        pl.apply(np.zeros((10, 3)))


def test_ik_follows_a_fork_demonstration(fork: np.ndarray, robot: RobotModel) -> None:
    poses = Placement.centered(fork).apply(fork[7])
    opt = IKOptions(seed=3)
    res = solve_path(robot, poses, options=opt)
    assert res.max_position_error < 1e-6 and res.orientation_error.max() < 1e-5
    assert res.min_manipulability >= opt.min_manipulability and res.accepted >= 1
    assert np.all(res.q >= robot.lower + opt.joint_margin) and np.all(res.q <= robot.upper - opt.joint_margin)
    assert np.abs(np.diff(res.q, axis=0)).max() <= opt.max_step
    # FK of the solution is the target
    for i in (0, 100, 199):
        p, r = robot.fk(res.q[i])
        np.testing.assert_allclose(p, poses[i, :3], atol=1e-6)
        assert angle_between(r, quat_to_mat(poses[i, 3:])) < 1e-5
    # seeded: the same search gives the same path; a given start is followed from there
    again = solve_path(robot, poses, options=opt)
    np.testing.assert_array_equal(again.q, res.q)
    from_start = solve_path(robot, poses, q0=res.q[0], options=opt)
    np.testing.assert_allclose(from_start.q, res.q, atol=1e-5)
    assert res.summary()["min_manipulability"] == pytest.approx(res.min_manipulability)


def test_unreachable_paths_are_explained(fork: np.ndarray, robot: RobotModel) -> None:
    far = Placement.centered(fork, center=(2.5, 0.0, 0.3)).apply(fork[0])
    with pytest.raises(RobotError, match=r"none of 5 sampled start configurations.*not reached"):
        solve_path(robot, far, options=IKOptions(samples=5))
    with pytest.raises(RobotError, match="given start configuration"):
        solve_path(robot, far, q0=np.zeros(7))
    res = track(robot, far, np.zeros(7), stop_early=True)
    assert res.max_position_error > 0.5


def test_smoothing_removes_noise_and_keeps_unit_quaternions(fork: np.ndarray) -> None:
    raw = fork[0]
    sm = smooth_poses(raw, 21)
    np.testing.assert_allclose(np.linalg.norm(sm[:, 3:], axis=1), 1.0, atol=1e-12)
    rough = lambda x: np.abs(np.diff(x, 2, axis=0)).mean()  # noqa: E731
    assert rough(sm[:, :3]) < 0.5 * rough(raw[:, :3])
    assert np.abs(sm[:, :3] - raw[:, :3]).max() < 0.01  # within a centimetre of the recording
    np.testing.assert_array_equal(smooth_poses(raw, 0), raw)

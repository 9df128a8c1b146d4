"""`demospace.data.channels`: roles, the quaternion order and the rotation helpers (numpy and torch)."""

from __future__ import annotations

import numpy as np
import pytest

from demospace.data.channels import (
    POSE_CHANNELS,
    POSITION,
    QUATERNION,
    infer_roles,
    mat_to_quat,
    quat_normalize,
    quat_rotate,
    quat_rotate_torch,
    quat_to_mat,
    quaternion_order,
    role_indices,
    rot_z,
    rotvec_error,
)


def test_pose_channels_roles_and_order() -> None:
    roles = infer_roles(POSE_CHANNELS)
    assert roles == [POSITION] * 3 + [QUATERNION] * 4
    assert role_indices(roles, POSITION) == [0, 1, 2]
    assert quaternion_order(POSE_CHANNELS) == [3, 4, 5, 6]
    assert quaternion_order(POSE_CHANNELS, roles) == [3, 4, 5, 6]


def test_quaternion_order_follows_the_names() -> None:
    assert quaternion_order(["x", "y", "z", "qx", "qy", "qz", "qw"]) == [6, 3, 4, 5]  # scalar-last
    assert quaternion_order(["t", "rz", "rx", "ry", "rw"], ["other"] + [QUATERNION] * 4) == [4, 2, 3, 1]
    quat = ["x", "y", "z", "quat[0]", "quat[1]", "quat[2]", "quat[3]"]
    assert quaternion_order(quat) == [3, 4, 5, 6]  # no w named: scalar-first
    assert quaternion_order(["x", "y", "z"]) is None
    assert quaternion_order(["a", "b", "c", "d"], [QUATERNION] * 3 + ["other"]) is None


def test_rotation_helpers_round_trip() -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    np.testing.assert_allclose(mat_to_quat(quat_to_mat(q)), q, atol=1e-12)
    r = quat_to_mat(q)
    for a, b in zip(r[:-1], r[1:], strict=True):
        v = rotvec_error(b, a)  # the rotation vector takes a to b
        ang = np.linalg.norm(v)
        k = v / ang
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx
        np.testing.assert_allclose(rot @ a, b, atol=1e-9)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_rotate_matches_the_matrix_and_torch_matches_numpy() -> None:
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    q = 3.0 * rng.normal(size=(20, 4))  # not unit: both rotations normalise
    v = np.array([0.0, 1.0, 0.0])
    ref = quat_to_mat(q) @ v
    np.testing.assert_allclose(quat_rotate(q, v), ref, atol=1e-12)
    qt = torch.tensor(q, requires_grad=True)
    out = quat_rotate_torch(qt, torch.tensor(v))
    np.testing.assert_allclose(out.detach().numpy(), ref, atol=1e-12)
    out.sum().backward()
    assert qt.grad is not None and torch.isfinite(qt.grad).all()


def test_normalize_floors_zero_quaternions_only_when_asked() -> None:
    q = np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]])
    with np.errstate(invalid="ignore"):
        assert np.isnan(quat_normalize(q)[0]).all()
    np.testing.assert_array_equal(quat_normalize(q, eps=1e-12), [[0, 0, 0, 0], [1, 0, 0, 0]])
    np.testing.assert_array_equal(quat_rotate(q[0], [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0])  # zero: unrotated

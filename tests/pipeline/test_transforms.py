"""Tests of the rigid-transform helpers against hand values, scipy-free identities and pinocchio."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from server.errors import InvalidInputError
from server.pipeline.transforms import (
    invert_transform,
    make_transform,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    rot_z,
    yaw_from_rotation,
)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_wxyz_to_matrix(q / np.linalg.norm(q))


def test_rot_z_turns_x_toward_y() -> None:
    np.testing.assert_allclose(rot_z(math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(rot_z(0.3) @ [0.0, 0.0, 2.0], [0.0, 0.0, 2.0])


def test_make_transform_maps_points_and_defaults_to_identity() -> None:
    T = make_transform(rot_z(math.pi / 2), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(T @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0], atol=1e-15)
    np.testing.assert_array_equal(make_transform(), np.eye(4))


def test_invert_transform_is_the_inverse() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = make_transform(_random_rotation(rng), rng.normal(size=3))
        np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)


def test_quaternion_hand_values() -> None:
    # 90 deg about z: w = cos 45 deg, z = sin 45 deg.
    h = math.sqrt(0.5)
    np.testing.assert_allclose(
        quat_wxyz_to_matrix([h, 0.0, 0.0, h]), rot_z(math.pi / 2), atol=1e-15
    )
    np.testing.assert_allclose(
        matrix_to_quat_wxyz(rot_z(math.pi / 2)), [h, 0.0, 0.0, h], atol=1e-15
    )
    np.testing.assert_allclose(quat_wxyz_to_matrix([2.0, 0.0, 0.0, 0.0]), np.eye(3))


def test_quaternion_round_trip_keeps_w_non_negative() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        back = matrix_to_quat_wxyz(quat_wxyz_to_matrix(q))
        assert back[0] >= 0.0
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-12)


def test_wxyz_xyzw_order_agrees_with_pinocchio() -> None:
    q_wxyz = np.array([0.9, 0.1, 0.2, 0.3])
    q_wxyz /= np.linalg.norm(q_wxyz)
    q_pin = pin.Quaternion(*q_wxyz)  # pinocchio's constructor takes (w, x, y, z) ...
    np.testing.assert_allclose(quat_wxyz_to_xyzw(q_wxyz), q_pin.coeffs())  # ... and stores xyzw
    np.testing.assert_allclose(quat_xyzw_to_wxyz(q_pin.coeffs()), q_wxyz)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q_wxyz), q_pin.toRotationMatrix(), atol=1e-12)
    R = rot_z(0.7)
    np.testing.assert_allclose(
        quat_wxyz_to_xyzw(matrix_to_quat_wxyz(R)), pin.Quaternion(R).coeffs(), atol=1e-12
    )


def test_yaw_from_rotation() -> None:
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.5):
        assert yaw_from_rotation(rot_z(yaw)) == pytest.approx(yaw, abs=1e-12)
    # A small tilt after the yaw leaves the heading of the x axis unchanged when the tilt is
    # about that x axis.
    c, s = math.cos(0.1), math.sin(0.1)
    tilt_about_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    assert yaw_from_rotation(rot_z(1.2) @ tilt_about_x) == pytest.approx(1.2, abs=1e-12)


@pytest.mark.parametrize(
    ("call", "arg"),
    [
        (make_transform, np.eye(2)),
        (invert_transform, np.eye(3)),
        (quat_wxyz_to_matrix, np.zeros(4)),
        (quat_wxyz_to_xyzw, [1.0, 0.0, 0.0]),
        (yaw_from_rotation, np.full((3, 3), np.nan)),
    ],
)
def test_bad_shapes_and_values_are_rejected(call, arg) -> None:
    with pytest.raises(InvalidInputError):
        call(arg)

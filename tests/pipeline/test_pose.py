"""`Pose` and `wrap_angle`: property tests of the maths (seeded random samples) and known answers.

REP 103 is checked against scipy's own z-y-x intrinsic Euler angles, not against our formula.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from server.errors import InvalidInputError
from server.pipeline.pose import Pose, interpolate_pose
from server.pipeline.transforms import rot_z, wrap_angle

N = 500


def _random_poses(seed: int, n: int = N) -> list[Pose]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x, y, z = rng.uniform(-100.0, 100.0, 3)
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        out.append(Pose(x, y, z, yaw, roll=roll, pitch=pitch))
    return out


def _assert_same_pose(a: Pose, b: Pose, tol: float = 1e-9) -> None:
    np.testing.assert_allclose([a.x, a.y, a.z], [b.x, b.y, b.z], atol=tol)
    for u, v in ((a.roll, b.roll), (a.pitch, b.pitch), (a.yaw, b.yaw)):
        assert abs(wrap_angle(u - v)) < tol


# --- REP 103 --------------------------------------------------------------------------------


def test_rotation_is_rz_ry_rx_as_scipy_composes_it() -> None:
    for p in _random_poses(1):
        # Intrinsic z-y-x ("ZYX" upper case in scipy) = Rz(yaw) Ry(pitch) Rx(roll).
        expected = Rotation.from_euler("ZYX", [p.yaw, p.pitch, p.roll]).as_matrix()
        np.testing.assert_allclose(p.rotation(), expected, atol=1e-12)
        composed = (
            Rotation.from_euler("z", p.yaw)
            * Rotation.from_euler("y", p.pitch)
            * Rotation.from_euler("x", p.roll)
        ).as_matrix()
        np.testing.assert_allclose(p.rotation(), composed, atol=1e-12)


def test_known_attitudes_in_the_flu_body() -> None:
    # Positive pitch about y (left) turns the nose (x) down; positive roll lifts y (left) up.
    nose = Pose(0.0, 0.0, 0.0, 0.0, pitch=0.3).rotation()[:, 0]
    np.testing.assert_allclose(nose, [math.cos(0.3), 0.0, -math.sin(0.3)], atol=1e-15)
    left = Pose(0.0, 0.0, 0.0, 0.0, roll=0.3).rotation()[:, 1]
    np.testing.assert_allclose(left, [0.0, math.cos(0.3), math.sin(0.3)], atol=1e-15)
    # Yaw 90 deg faces +y; with pitch the nose keeps that heading and dips.
    nose = Pose(0.0, 0.0, 0.0, math.pi / 2, pitch=0.2).rotation()[:, 0]
    np.testing.assert_allclose(nose, [0.0, math.cos(0.2), -math.sin(0.2)], atol=1e-15)


def test_a_level_pose_is_exactly_rz_of_its_yaw() -> None:
    for yaw in (0.0, 0.7, -2.9, math.pi):
        assert Pose(1.0, 2.0, 3.0, yaw).rotation().tobytes() == rot_z(yaw).tobytes()


def test_matrix_places_the_body_origin_and_maps_body_points() -> None:
    p = Pose(1.0, -2.0, 3.5, 0.4, roll=-0.2, pitch=0.1)
    T = p.as_matrix()
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(T[:3, 3], [1.0, -2.0, 3.5])
    p_body = np.array([0.5, 0.1, -0.3])
    np.testing.assert_allclose((T @ [*p_body, 1.0])[:3], p.rotation() @ p_body + [1.0, -2.0, 3.5])


# --- round trips ----------------------------------------------------------------------------


def test_pose_matrix_pose_round_trip() -> None:
    for p in _random_poses(2):
        _assert_same_pose(Pose.from_matrix(p.as_matrix()), p)


def test_matrix_pose_matrix_round_trip_for_any_rotation() -> None:
    rng = np.random.default_rng(3)
    # Any rotation, gimbal lock included.
    rotations = [
        *Rotation.random(N, random_state=4).as_matrix(),
        Rotation.from_euler("ZYX", [0.3, math.pi / 2, 0.2]).as_matrix(),
        Rotation.from_euler("ZYX", [-1.0, -math.pi / 2, 0.5]).as_matrix(),
    ]
    for R in rotations:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.uniform(-10, 10, 3)
        p = Pose.from_matrix(T)
        assert -math.pi < p.roll <= math.pi and -math.pi < p.yaw <= math.pi
        assert -math.pi / 2 <= p.pitch <= math.pi / 2
        np.testing.assert_allclose(p.as_matrix(), T, atol=1e-9)


def test_gimbal_lock_puts_the_whole_turn_in_yaw() -> None:
    R = Rotation.from_euler("ZYX", [0.5, math.pi / 2, 0.2]).as_matrix()
    p = Pose.from_rotation([0.0, 0.0, 0.0], R)
    assert p.roll == 0.0
    assert p.pitch == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(p.rotation(), R, atol=1e-9)


def test_a_level_matrix_gives_positive_zero_roll_and_pitch() -> None:
    p = Pose.from_matrix(Pose(1.0, 2.0, 3.0, 2.5).as_matrix())
    assert math.copysign(1.0, p.roll) == 1.0 and math.copysign(1.0, p.pitch) == 1.0
    assert p == Pose(1.0, 2.0, 3.0, 2.5)


def test_from_matrix_refuses_what_is_not_a_rigid_transform() -> None:
    with pytest.raises(InvalidInputError, match="shape"):
        Pose.from_matrix(np.eye(3))
    with pytest.raises(InvalidInputError, match="not a rotation"):
        Pose.from_matrix(np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(InvalidInputError, match="not a rotation"):
        Pose.from_matrix(np.diag([-1.0, 1.0, 1.0, 1.0]))  # a reflection
    with pytest.raises(InvalidInputError, match="finite"):
        Pose.from_rotation([0.0, math.nan, 0.0], np.eye(3))


def test_dicts() -> None:
    p = Pose(1.0, 2.0, 3.0, 0.5, roll=0.1, pitch=-0.2)
    assert p.as_dict() == {"x": 1.0, "y": 2.0, "z": 3.0, "roll": 0.1, "pitch": -0.2, "yaw": 0.5}
    assert p.as_xyz_yaw_dict() == {"x": 1.0, "y": 2.0, "z": 3.0, "yaw": 0.5}
    assert Pose.from_dict(p.as_dict()) == p
    assert Pose.from_dict(p.as_xyz_yaw_dict()) == Pose(1.0, 2.0, 3.0, 0.5)
    with pytest.raises(InvalidInputError, match="yaw"):
        Pose.from_dict({"x": 1.0, "y": 2.0, "z": 3.0})
    with pytest.raises(InvalidInputError, match="heading"):
        Pose.from_dict({"x": 1.0, "y": 2.0, "z": 3.0, "yaw": 0.0, "heading": 1.0})


def test_the_four_dof_constructor_keeps_its_meaning() -> None:
    p = Pose(1.0, 2.0, 3.0, 0.5)
    assert (p.yaw, p.roll, p.pitch) == (0.5, 0.0, 0.0)
    with pytest.raises(TypeError):
        Pose(1.0, 2.0, 3.0, 0.5, 0.1, 0.2)  # type: ignore[misc]  # roll and pitch by name only


# --- distance, wrap, interpolation ----------------------------------------------------------


def test_distance_to() -> None:
    d, dyaw = Pose(0.0, 0.0, 0.0, 3.0).distance_to(Pose(3.0, 4.0, 0.0, -3.0))
    assert d == pytest.approx(5.0)
    assert dyaw == pytest.approx(2 * math.pi - 6.0)  # the short way across +-pi
    # Heading only: roll and pitch do not count.
    assert Pose(0.0, 0.0, 0.0, 0.1, roll=0.5).distance_to(Pose(0.0, 0.0, 0.0, 0.1, pitch=0.5)) == (
        0.0,
        0.0,
    )
    for a, b in zip(_random_poses(5, 100), _random_poses(6, 100), strict=True):
        d, dyaw = a.distance_to(b)
        assert (d, dyaw) == b.distance_to(a)
        assert 0.0 <= dyaw <= math.pi
        assert d == pytest.approx(
            float(np.linalg.norm(a.as_matrix()[:3, 3] - b.as_matrix()[:3, 3]))
        )


def test_wrap_angle() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(2 * math.pi) == 0.0
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi)
    rng = np.random.default_rng(8)
    for a in rng.uniform(-50.0, 50.0, N):
        w = wrap_angle(a)
        assert -math.pi < w <= math.pi
        assert wrap_angle(w) == w  # in range: unchanged, bit for bit
        turns = (a - w) / (2 * math.pi)
        assert turns == pytest.approx(round(turns), abs=1e-9)
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-12)
        assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-12)


def test_interpolation_goes_the_short_way_round() -> None:
    a = Pose(0.0, 0.0, 0.0, 3.0, roll=-3.0, pitch=0.1)
    b = Pose(2.0, -2.0, 1.0, -3.0, roll=3.0, pitch=0.3)
    mid = interpolate_pose(a, b, 0.5)
    _assert_same_pose(mid, Pose(1.0, -1.0, 0.5, math.pi, roll=math.pi, pitch=0.2))
    assert interpolate_pose(a, b, 0.0) == a
    _assert_same_pose(interpolate_pose(a, b, 1.0), b)
    _assert_same_pose(interpolate_pose(a, b, 7.0), b)  # clipped
    _assert_same_pose(interpolate_pose(a, b, -1.0), a)

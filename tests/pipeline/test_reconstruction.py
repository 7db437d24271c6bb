"""Tests of the laser plane and ray/plane triangulation against hand-computed points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import InvalidInputError
from server.pipeline.reconstruction import laser_plane_in_camera, transform_points, triangulate
from server.pipeline.transforms import make_transform, quat_wxyz_to_matrix, rot_z

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def test_triangulate_hand_computed_points_on_a_side_plane() -> None:
    # Plane x = 0.1 m. Pixel (r 240, c 370): l = (0.1, 0, 1), lambda = 0.1 / 0.1 = 1.
    # Pixel (r 340, c 420): l = (0.2, 0.2, 1), lambda = 0.1 / 0.2 = 0.5.
    peaks = np.array([[240.0, 370.0], [340.0, 420.0]])
    points = triangulate(peaks, K, [0.1, 0.0, 0.0], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(points, [[0.1, 0.0, 1.0], [0.1, 0.1, 0.5]], atol=1e-15)


def test_triangulate_on_a_floor_plane_scales_the_ray() -> None:
    peaks = np.array([[0.0, 0.0], [479.0, 639.0], [240.0, 320.0]])
    points = triangulate(peaks, K, [0.3, -0.2, 2.0], [0.0, 0.0, -1.0])
    expected = 2.0 * np.array([[-0.64, -0.48, 1.0], [0.638, 0.478, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(points, expected, atol=1e-14)


def test_triangulate_with_skewed_intrinsics_matches_the_inverse_camera_matrix() -> None:
    K_skew = np.array([[480.0, 3.0, 300.0], [0.0, 510.0, 250.0], [0.0, 0.0, 1.0]])
    peaks = np.array([[10.0, 20.0], [400.0, 600.0]])
    points = triangulate(peaks, K_skew, [0.0, 0.0, 1.5], [0.0, 0.0, 1.0])
    rays = (np.linalg.inv(K_skew) @ np.c_[peaks[:, ::-1], np.ones(2)].T).T
    np.testing.assert_allclose(points, 1.5 * rays, atol=1e-14)


def test_triangulate_recovers_points_projected_from_random_planes() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        normal = rng.normal(size=3)
        point = np.array([0.0, 0.0, rng.uniform(0.5, 3.0)])
        # Points on the plane in front of the camera: random offsets projected onto the plane.
        offsets = rng.normal(scale=0.3, size=(50, 3))
        on_plane = point + offsets - np.outer(offsets @ normal, normal) / (normal @ normal)
        on_plane = on_plane[on_plane[:, 2] > 0.1]
        uv = (K @ (on_plane / on_plane[:, 2:3]).T).T
        peaks = uv[:, [1, 0]]
        cos_ray = (
            np.abs(on_plane @ normal) / np.linalg.norm(on_plane, axis=1) / np.linalg.norm(normal)
        )
        expected = on_plane[cos_ray > 1e-2]
        np.testing.assert_allclose(triangulate(peaks, K, point, normal), expected, rtol=1e-9)


def test_triangulate_drops_parallel_rays_rays_behind_and_non_finite_peaks() -> None:
    # Plane x = 0.1: column 320 gives a ray inside a parallel plane, column 270 meets the plane
    # behind the camera (lambda = -1), nan peaks have no ray; only (240, 370) survives.
    peaks = np.array(
        [[240.0, 320.0], [240.0, 270.0], [np.nan, 300.0], [240.0, np.inf], [240.0, 370.0]]
    )
    points = triangulate(peaks, K, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(points, [[0.1, 0.0, 1.0]])
    # A grazing ray (cos 0.005, under the default 1e-2) goes too, but is kept on request.
    grazing = np.array([[240.0, 320.0 + 2.5]])
    assert triangulate(grazing, K, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0]).shape == (0, 3)
    kept = triangulate(grazing, K, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0], min_ray_plane_cos=1e-3)
    np.testing.assert_allclose(kept, [[0.1, 0.0, 20.0]], rtol=1e-12)
    assert triangulate(np.empty((0, 2)), K, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0]).shape == (0, 3)


def test_laser_plane_in_camera_is_the_laser_x_axis_and_origin() -> None:
    T_cam_laser = make_transform(rot_z(math.pi / 2), [0.2, -0.1, 0.05])
    plane = laser_plane_in_camera(T_cam_laser)
    np.testing.assert_allclose(plane.normal, [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(plane.point, [0.2, -0.1, 0.05])
    point, normal = plane  # unpacks as (P0, n)
    assert point is plane.point and normal is plane.normal


def test_points_of_the_laser_plane_triangulate_back() -> None:
    # Points in the laser frame with x = 0 lie on the plane of light; after mapping to the
    # camera, projecting and triangulating, they come back.
    c, s = math.cos(0.4), math.sin(0.4)
    R_cam_laser = quat_wxyz_to_matrix([math.cos(0.3), 0.0, math.sin(0.3), 0.0]) @ np.array(
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    )
    T_cam_laser = make_transform(R_cam_laser, [0.3, 0.0, 0.1])
    p_laser = np.c_[np.zeros(30), np.linspace(-0.4, 0.4, 30), np.linspace(0.8, 1.6, 30)]
    p_cam = transform_points(T_cam_laser, p_laser)
    uv = (K @ (p_cam / p_cam[:, 2:3]).T).T
    plane = laser_plane_in_camera(T_cam_laser)
    np.testing.assert_allclose(triangulate(uv[:, [1, 0]], K, *plane), p_cam, rtol=1e-10)


def test_transform_points_matches_homogeneous_product() -> None:
    rng = np.random.default_rng(4)
    T = make_transform(quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(size=3))
    p = rng.normal(size=(10, 3))
    expected = (T @ np.c_[p, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(transform_points(T, p), expected, atol=1e-14)


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros((3, 3)), K, [0, 0, 1], [0, 0, 1]),
        (np.zeros((3, 2)), np.eye(2), [0, 0, 1], [0, 0, 1]),
        (np.zeros((3, 2)), K, [0, 0], [0, 0, 1]),
        (np.zeros((3, 2)), K, [0, 0, 1], [0, 0, 0]),
    ],
)
def test_triangulate_rejects_bad_arguments(args) -> None:
    with pytest.raises(InvalidInputError):
        triangulate(*args)


def test_laser_plane_and_transform_reject_bad_shapes() -> None:
    with pytest.raises(InvalidInputError):
        laser_plane_in_camera(np.eye(3))
    with pytest.raises(InvalidInputError):
        transform_points(np.eye(4), np.zeros((4, 2)))

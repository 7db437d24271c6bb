"""Tests of the camera motion from tracked template poses against known camera motions."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest

from server.errors import InvalidInputError, PipelineError
from server.pipeline.motion import altitude_from_scale, camera_motion
from server.pipeline.tracking import TemplateTracker
from server.pipeline.transforms import invert_transform, make_transform, rot_z

from .synthetic import FloorScene, Similarity, to_uint8, underwater_floor

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


class Pose(NamedTuple):
    x: float
    y: float
    theta: float
    scale: float = 1.0
    converged: bool = True


def _project(K: np.ndarray, T_cam0_camt: np.ndarray, altitude0_m: float, pose0: Pose) -> Pose:
    """Exact template pose at t: project the template's centre and x-axis tip floor points."""
    K_inv = np.linalg.inv(K)
    tip0 = (pose0.x + math.cos(pose0.theta), pose0.y + math.sin(pose0.theta))
    floor_cam0 = [altitude0_m * (K_inv @ (u, v, 1.0)) for u, v in ((pose0.x, pose0.y), tip0)]
    T_camt_cam0 = invert_transform(T_cam0_camt)
    pixels = []
    for p in floor_cam0:
        q = T_camt_cam0[:3, :3] @ p + T_camt_cam0[:3, 3]
        pixels.append((K @ (q / q[2]))[:2])
    (x, y), tip = pixels
    dx, dy = tip - (x, y)
    return Pose(x, y, math.atan2(dy, dx), pose0.scale * math.hypot(dx, dy))


MOTIONS = [
    make_transform(rot_z(0.3), [0.12, -0.07, 0.2]),
    make_transform(rot_z(-1.1), [-0.4, 0.25, -0.3]),
    make_transform(rot_z(2.8), [0.01, 0.02, 0.0]),
    make_transform(rot_z(0.0), [0.0, 0.0, 0.5]),
]


@pytest.mark.parametrize("T_true", MOTIONS)
@pytest.mark.parametrize(
    "pose0", [Pose(320.0, 240.0, 0.0), Pose(101.5, 402.0, 0.4), Pose(600.0, 30.0, -2.0)]
)
def test_exact_template_poses_give_the_camera_motion(T_true: np.ndarray, pose0: Pose) -> None:
    altitude0 = 1.5
    poset = _project(K, T_true, altitude0, pose0)
    altitude_t = altitude0 - T_true[2, 3]
    np.testing.assert_allclose(
        camera_motion(pose0, poset, K, altitude0, altitude_t), T_true, atol=1e-12
    )
    # The scale says the same as the altitude when fx = fy.
    np.testing.assert_allclose(camera_motion(pose0, poset, K, altitude0), T_true, atol=1e-12)
    assert altitude_from_scale(pose0, poset, altitude0) == pytest.approx(altitude_t, rel=1e-12)


def test_non_square_pixels_and_skew_with_a_measured_altitude() -> None:
    K_odd = np.array([[480.0, 2.0, 300.0], [0.0, 530.0, 250.0], [0.0, 0.0, 1.0]])
    T_true = make_transform(rot_z(0.7), [0.2, -0.1, -0.15])
    pose0 = Pose(150.0, 380.0, 0.25)
    poset = _project(K_odd, T_true, 2.0, pose0)
    np.testing.assert_allclose(camera_motion(pose0, poset, K_odd, 2.0, 2.15), T_true, atol=1e-12)


def test_signs_of_image_motion() -> None:
    z = 2.0
    # The floor patch moves +x in the image: the camera moved -x (by 10 px * Z / f).
    T = camera_motion(Pose(320.0, 240.0, 0.0), Pose(330.0, 240.0, 0.0), K, z, z)
    np.testing.assert_allclose(T[:3, 3], [-10.0 * z / 500.0, 0.0, 0.0], atol=1e-15)
    # ... and +y in the image: the camera moved -y.
    T = camera_motion(Pose(320.0, 240.0, 0.0), Pose(320.0, 245.0, 0.0), K, z, z)
    np.testing.assert_allclose(T[:3, 3], [0.0, -5.0 * z / 500.0, 0.0], atol=1e-15)
    # The template turns by +0.2 rad in the image: the camera turned by -0.2 rad.
    T = camera_motion(Pose(320.0, 240.0, 0.1), Pose(320.0, 240.0, 0.3), K, z, z)
    np.testing.assert_allclose(T[:3, :3], rot_z(-0.2), atol=1e-15)
    # The camera rose 0.3 m: z of the translation is -0.3 (its z axis points at the floor).
    T = camera_motion(Pose(320.0, 240.0, 0.0), Pose(320.0, 240.0, 0.0, 2.0 / 2.3), K, z)
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, -0.3], atol=1e-12)


def test_pure_rotation_about_the_optical_axis_has_no_translation() -> None:
    # A template away from the principal point swings around it when the camera only turns;
    # the paper's formula, read as a rotation about the template, would call that a move.
    pose0 = Pose(520.0, 140.0, 0.0)
    poset = _project(K, make_transform(rot_z(0.25)), 1.5, pose0)
    assert math.hypot(poset.x - pose0.x, poset.y - pose0.y) > 40.0
    T = camera_motion(pose0, poset, K, 1.5, 1.5)
    np.testing.assert_allclose(T, make_transform(rot_z(0.25)), atol=1e-12)
    naive_x = (pose0.x - poset.x) * 1.5 / 500.0
    assert abs(naive_x) > 0.05  # metres of motion that did not happen


def test_motion_from_tracked_renders_of_a_moving_camera() -> None:
    # Render the floor through two camera poses, track the patch and recover the motion.
    f, c = 500.0, np.array([160.0, 120.0])
    K_small = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    z0 = 1.5
    scene = FloorScene(underwater_floor((700, 700), np.random.default_rng(30)))
    floor0 = Similarity(160.0, 120.0, 0.0, 1.0)
    roi = (90, 40, 96, 96)  # off the principal point
    first = to_uint8(scene.render(floor0, (240, 320)), np.random.default_rng(31))
    tracker = TemplateTracker(first, roi)
    track0 = tracker.track(first)
    for psi, t_xyz in (
        (0.05, (0.02, -0.015, 0.03)),
        (-0.12, (-0.03, 0.01, -0.05)),
        (0.2, (0.0, 0.02, 0.0)),
    ):
        T_true = make_transform(rot_z(psi), t_xyz)
        zt = z0 - t_xyz[2]
        # Pixels at t from pixels at the start: q_t = c + f m_t, m_t = (Z0 R^T m_0 - R^T T) / Zt.
        rt = rot_z(-psi)[:2, :2]
        image_t_from_0 = np.eye(3)
        image_t_from_0[:2, :2] = z0 / zt * rt
        image_t_from_0[:2, 2] = c - z0 / zt * rt @ c - f * rt @ np.asarray(t_xyz[:2]) / zt
        m = image_t_from_0 @ floor0.matrix()
        floor_t = Similarity(
            m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0]), math.hypot(m[0, 0], m[1, 0])
        )
        frame = to_uint8(scene.render(floor_t, (240, 320)), np.random.default_rng(32))
        track_t = tracker.track(frame)
        assert track_t.converged
        T = camera_motion(track0, track_t, K_small, z0)  # altitude from the scale
        np.testing.assert_allclose(T[:3, :3], T_true[:3, :3], atol=2e-4)
        np.testing.assert_allclose(T[:3, 3], T_true[:3, 3], atol=1e-3)
        T_alt = camera_motion(track0, track_t, K_small, z0, zt)
        np.testing.assert_allclose(T_alt[:3, 3], T_true[:3, 3], atol=3e-4)


def test_lost_tracks_and_bad_inputs_are_rejected() -> None:
    good = Pose(320.0, 240.0, 0.0)
    with pytest.raises(PipelineError):
        camera_motion(good, good._replace(converged=False), K, 1.0)
    with pytest.raises(InvalidInputError):
        camera_motion(good, good, np.eye(2), 1.0)
    with pytest.raises(InvalidInputError):
        camera_motion(good, good, K, 0.0)
    with pytest.raises(InvalidInputError):
        camera_motion(good, good, K, 1.0, -1.0)
    with pytest.raises(InvalidInputError):
        camera_motion(good, good._replace(scale=0.0), K, 1.0)

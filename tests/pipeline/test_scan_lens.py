"""The per-frame path through a lens: frames rendered through a known OpenCV lens give the
tracking and the points of the same frames seen by a pinhole, and with no lens the path is
exactly the composition of its parts, as before the lens existed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.config import load_config
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.laser import detect_peaks, laser_mask
from server.pipeline.motion import camera_motion
from server.pipeline.reconstruction import transform_points, triangulate
from server.pipeline.scan import (
    MIN_DEPTH_M,
    STRIPE_MOTION_PX,
    ScanReconstructor,
    reject_isolated_peaks,
    remove_self_points,
    smooth_stripe,
)
from server.pipeline.tracking import TemplateTracker
from tests.pipeline.synthetic import (
    FloorScene,
    Similarity,
    add_stripe,
    add_stripe_at,
    pinhole_coordinates,
    render_floor_at,
    to_uint8,
    underwater_floor,
)

SHAPE = (480, 640)
K = np.array([[554.3, 0.0, 319.5], [0.0, 554.3, 239.5], [0.0, 0.0, 1.0]])
DIVE = (-0.15, 0.03, 0.0005, -0.0004, 0.0)  # the sim's dive lens
FLOOR_Z_M = 1.0  # the floor's depth along the optical axis (the camera looks straight down)
ROI = (440, 40, 160, 160)  # a corner patch, clear of the stripe
ELBOW_RAD = np.linspace(1.82, 1.92, 6)  # the stripe 100-200 px left of the centre


@pytest.fixture(scope="module")
def kinematics() -> RobotKinematics:
    return RobotKinematics.from_robot(load_config().robot)


def _joints(elbow: float) -> dict[str, float]:
    return {**load_config().robot.postures.scan, "Elbow": float(elbow), "JawOpening": 0.0}


def _stripe_col(kinematics: RobotKinematics, elbow: float):
    """The pinhole column of the stripe on the floor plane z = FLOOR_Z_M, per row."""
    plane = kinematics.laser_plane(_joints(elbow))
    n, d = plane.normal, float(plane.point @ plane.normal)

    def col(rows):
        y = (np.asarray(rows, dtype=np.float64) - K[1, 2]) / K[1, 1]
        x = (d / FLOOR_Z_M - n[1] * y - n[2]) / n[0]
        return K[0, 0] * x + K[0, 2]

    return col


def _poses() -> list[Similarity]:
    """The floor's pose in the image per frame: a drift and a yaw (the camera at one height)."""
    return [
        Similarity(320.0 + 6.0 * k, 240.0 - 4.0 * k, math.radians(1.5 * k), 1.0)
        for k in range(len(ELBOW_RAD))
    ]


@pytest.fixture(scope="module")
def frames(kinematics) -> dict[str, list[np.ndarray]]:
    """The same scene through a pinhole and through the dive lens (sensor noise alike)."""
    scene = FloorScene(underwater_floor((900, 900), np.random.default_rng(5)))
    u, v = pinhole_coordinates(K, DIVE, SHAPE)
    out: dict[str, list[np.ndarray]] = {"pinhole": [], "lens": []}
    for k, (pose, elbow) in enumerate(zip(_poses(), ELBOW_RAD, strict=True)):
        col = _stripe_col(kinematics, elbow)
        pin = scene.render(pose, SHAPE)
        add_stripe(pin, col, sigma_px=1.5, strength=0.8)
        raw = render_floor_at(scene, pose, u, v)
        add_stripe_at(raw, u, v, col, sigma_px=1.5, strength=0.8)
        out["pinhole"].append(to_uint8(pin, np.random.default_rng(k)))
        out["lens"].append(to_uint8(raw, np.random.default_rng(k)))
    return out


def _run(frames, kinematics, distortion):
    recon = ScanReconstructor(frames[0], K, ROI, kinematics, FLOOR_Z_M, distortion=distortion)
    return [
        recon.process(rgb, 0.1 * k, _joints(e), None)
        for k, (rgb, e) in enumerate(zip(frames, ELBOW_RAD, strict=True))
    ]


def test_frames_through_a_lens_track_and_triangulate_as_through_a_pinhole(
    frames, kinematics
) -> None:
    pinhole = _run(frames["pinhole"], kinematics, (0.0,) * 5)
    lens = _run(frames["lens"], kinematics, DIVE)
    naive = _run(frames["lens"], kinematics, (0.0,) * 5)  # the lens ignored
    for p, q, elbow in zip(pinhole, lens, ELBOW_RAD, strict=True):
        assert p.converged and q.converged
        # The template's pose: pinhole pixels of K in both.
        assert abs(q.track_x_px - p.track_x_px) < 0.02
        assert abs(q.track_y_px - p.track_y_px) < 0.02
        assert abs(q.track_theta_rad - p.track_theta_rad) < 2e-4
        np.testing.assert_allclose(q.T_cam0_camt, p.T_cam0_camt, atol=2e-4)
        # The floor's points lie on the floor (z = FLOOR_Z_M in the scan frame).
        assert len(q.points_cam0) > 400
        assert np.abs(q.points_cam0[:, 2] - FLOOR_Z_M).max() < 6e-4
        assert np.abs(p.points_cam0[:, 2] - FLOOR_Z_M).max() < 6e-4
        # The live overlay's peaks are raw pixels: on the stripe as the lens bends it.
        col = _stripe_col(kinematics, elbow)
        assert np.abs(p.peaks[:, 1] - col(p.peaks[:, 0])).max() < 0.2
        assert np.abs(q.peaks[:, 1] - col(q.peaks[:, 0])).max() > 1.0
    # Without the undistortion the stripe bends into a curve of wrong depths.
    worst = max(float(np.abs(r.points_cam0[:, 2] - FLOOR_Z_M).max()) for r in naive if r.converged)
    assert worst > 0.02


def test_with_no_lens_the_path_is_its_parts_bit_for_bit(frames, kinematics) -> None:
    video = frames["pinhole"]
    got = _run(video, kinematics, (0.0,) * 5)
    # The parts, composed as the per-frame path always did.
    tracker = TemplateTracker(video[0], roi=ROI)
    track0 = tracker.track(video[0])
    last = np.empty((0, 2))
    for k, (rgb, elbow) in enumerate(zip(video, ELBOW_RAD, strict=True)):
        joints = _joints(elbow)
        ignore = laser_mask(rgb.shape, last, half_width_px=STRIPE_MOTION_PX * rgb.shape[1] / 640)
        track = tracker.track(rgb, ignore=ignore)
        peaks = detect_peaks(rgb)
        last = peaks
        T = camera_motion(track0, track, K, FLOOR_Z_M, None)
        plane = kinematics.laser_plane(joints)
        peaks = smooth_stripe(reject_isolated_peaks(peaks))
        pts = triangulate(peaks, K, plane.point, plane.normal)
        z = pts[:, 2]
        pts = pts[(z >= MIN_DEPTH_M) & (z <= FLOOR_Z_M + 0.05)]
        pts = remove_self_points(pts, kinematics.link_segments_camera(joints))
        r = got[k]
        assert (r.track_x_px, r.track_y_px, r.track_theta_rad) == (track.x, track.y, track.theta)
        np.testing.assert_array_equal(r.peaks, peaks)
        np.testing.assert_array_equal(r.T_cam0_camt, T)
        np.testing.assert_array_equal(r.points_cam0, transform_points(T, pts))

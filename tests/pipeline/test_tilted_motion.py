"""The camera motion of a vehicle that rolls and pitches, on a textured floor plane imaged through
its exact homography from known camera poses: `floor_motion` with the attitude gets 0Mt back,
the 4-DOF `camera_motion` bends it; and the IMU's smoothing (`AttitudeSeries`)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from server.errors import InvalidInputError
from server.pipeline.attitude import AttitudeSeries, tilt_rotation
from server.pipeline.motion import camera_motion, euler_xyz, floor_motion
from server.pipeline.pose import Pose
from server.pipeline.tracking import TemplateTracker, TrackResult
from server.pipeline.transforms import rot_z

from .synthetic import to_uint8, underwater_floor

K = np.array([[554.3, 0.0, 319.5], [0.0, 554.3, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
ROI = (30, 30, 200, 200)  # a corner patch, as `choose_template` picks
# The camera's mount: looking straight down from a level vehicle (x forward = image -y).
R_VC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
TEXTURE_M_PER_PX = 0.002
TEXTURE_PX = 1200
SUPERSAMPLE = 3  # the image is rendered this much finer, then area-averaged (no aliasing)


@pytest.fixture(scope="module")
def floor_texture() -> np.ndarray:
    return underwater_floor((TEXTURE_PX, TEXTURE_PX), np.random.default_rng(5))


def camera(x: float, y: float, z: float, yaw: float, roll: float, pitch: float) -> np.ndarray:
    """T_world_camera (4, 4) of a camera on a vehicle at that pose (REP 103 angles)."""
    return Pose(x, y, z, yaw, roll=roll, pitch=pitch).as_matrix() @ np.block(
        [[R_VC, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]
    )


def floor_plane(slope_deg: float, azimuth_deg: float) -> np.ndarray:
    """T_world_floor: the floor's texture plane (x, y, 0), tilted by the slope about a
    horizontal axis at that azimuth, through the world's origin."""
    a = math.radians(azimuth_deg)
    tilt = Pose(0.0, 0.0, 0.0, 0.0, roll=math.radians(slope_deg)).rotation()
    R = rot_z(a) @ tilt @ rot_z(-a)
    T = np.eye(4)
    T[:3, :3] = R
    return T


def render(
    texture: np.ndarray, T_world_camera: np.ndarray, T_world_floor: np.ndarray
) -> np.ndarray:
    """The image of the textured floor (texture centred on the floor's origin, 2 mm per px)."""
    T_cf = np.linalg.solve(T_world_camera, T_world_floor)
    c = (TEXTURE_PX - 1) / 2.0
    S = np.array(
        [
            [TEXTURE_M_PER_PX, 0.0, -c * TEXTURE_M_PER_PX],
            [0.0, TEXTURE_M_PER_PX, -c * TEXTURE_M_PER_PX],
            [0.0, 0.0, 1.0],
        ]
    )
    # Pixel centres: a fine pixel (i, j) covers coarse pixel ((i + 0.5) / n - 0.5, ...).
    n = SUPERSAMPLE
    fine = np.array([[n, 0.0, (n - 1) / 2.0], [0.0, n, (n - 1) / 2.0], [0.0, 0.0, 1.0]])
    H = fine @ K @ np.column_stack([T_cf[:3, 0], T_cf[:3, 1], T_cf[:3, 3]]) @ S
    big = cv2.warpPerspective(texture, H, (SIZE[0] * n, SIZE[1] * n), flags=cv2.INTER_LINEAR)
    image = cv2.resize(big, SIZE, interpolation=cv2.INTER_AREA)
    return to_uint8(image, np.random.default_rng(int(1e6 * T_world_camera[0, 3]) % 1000))


def template_depth(
    T_world_camera: np.ndarray, T_world_floor: np.ndarray, u: float, v: float
) -> float:
    """z along the optical axis of the floor point on pixel (u, v)'s ray [m]."""
    T_cf = np.linalg.solve(T_world_camera, T_world_floor)
    n, p0 = T_cf[:3, 2], T_cf[:3, 3]
    m = np.linalg.solve(K, (u, v, 1.0))
    return float((n @ p0) / (n @ m))


# The camera at the scan's start and at t: a drift of centimetres, a turn of 2 deg, and the
# vehicle's roll and pitch swinging by about a degree in between, as on a dive.
START = (0.0, 0.0, 1.0, 0.3, math.radians(0.4), math.radians(-0.6))
LATER = (0.03, -0.02, 0.98, 0.3 + math.radians(2.0), math.radians(-0.3), math.radians(0.5))


def _tracks(
    texture: np.ndarray, T_wf: np.ndarray
) -> tuple[TrackResult, TrackResult, np.ndarray, np.ndarray]:
    T_w0, T_wt = camera(*START), camera(*LATER)
    frame0, framet = render(texture, T_w0, T_wf), render(texture, T_wt, T_wf)
    tracker = TemplateTracker(frame0, ROI)
    track0, trackt = tracker.track(frame0), tracker.track(framet)
    assert track0.converged and trackt.converged
    return track0, trackt, T_w0, T_wt


def _gravity(pose: tuple[float, ...]) -> np.ndarray:
    return tilt_rotation(pose[4], pose[5]) @ R_VC


def _errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    angle = math.degrees(math.acos(min(1.0, (np.trace(dR) - 1.0) / 2.0)))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), angle


@pytest.mark.parametrize("slope_deg", [0.0, 6.0])
def test_the_attitude_gets_0mt_back_on_a_tilted_camera_over_a_level_or_sloping_floor(
    floor_texture: np.ndarray, slope_deg: float
) -> None:
    T_wf = floor_plane(slope_deg, 40.0)
    track0, trackt, T_w0, T_wt = _tracks(floor_texture, T_wf)
    T_true = np.linalg.solve(T_w0, T_wt)
    assert np.linalg.norm(T_true[:3, 3]) > 0.035  # the camera did move
    d0 = template_depth(T_w0, T_wf, track0.x, track0.y)
    normal0 = np.linalg.solve(T_w0, T_wf)[:3, 2]  # the floor's normal in cam0...
    normal0 = normal0 if normal0[2] > 0 else -normal0  # ...toward the floor
    # What is left is the tracker's: its similarity fits the floor's homography to a few
    # 1e-4 in scale (0.6 mm of depth here).
    motion = floor_motion(track0, trackt, K, _gravity(START), _gravity(LATER), normal0)
    err_m, err_deg = _errors(motion.transform(d0), T_true)
    assert err_m < 0.0012, f"{1e3 * err_m:.2f} mm"
    assert err_deg < 0.03
    # The depth ratio is the template's own depth at t over d0.
    zt = template_depth(T_wt, T_wf, trackt.x, trackt.y)
    assert motion.depth_ratio * d0 == pytest.approx(zt, abs=0.001)
    # The floor taken as level (the gravity's down): the same on the level floor, a
    # millimetre more on the sloping one.
    level = _gravity(START).T @ (0.0, 0.0, -1.0)
    motion = floor_motion(track0, trackt, K, _gravity(START), _gravity(LATER), level)
    err_m, err_deg = _errors(motion.transform(d0), T_true)
    assert err_m < (0.0012 if slope_deg == 0.0 else 0.002), f"{1e3 * err_m:.2f} mm"
    assert err_deg < 0.03
    # The 4-DOF motion (a camera parallel to the floor) with the true ranges along its axis:
    # the tilt reads as centimetres of translation.
    a0 = template_depth(T_w0, T_wf, 319.5, 239.5)
    at = template_depth(T_wt, T_wf, 319.5, 239.5)
    err_m, err_deg = _errors(camera_motion(track0, trackt, K, a0, at), T_true)
    assert err_m > 0.015 and err_deg > 1.0, f"{1e3 * err_m:.1f} mm, {err_deg:.2f} deg"


def test_with_no_tilt_and_a_level_floor_it_is_the_4dof_motion() -> None:
    """Level camera, level floor, fx = fy: `camera_motion` with the depth from the scale."""
    down = np.diag([1.0, -1.0, -1.0])
    rng = np.random.default_rng(1)
    for _ in range(20):
        x0, y0, xt, yt = rng.uniform(50, 590, 4)
        t0 = TrackResult(x0, y0, rng.uniform(-1, 1), 1.0, True, 0, 0.0, 1.0, 1.0)
        tt = TrackResult(xt, yt, rng.uniform(-1, 1), rng.uniform(0.9, 1.1), True, 0, 0.0, 1.0, 1.0)
        T6 = floor_motion(t0, tt, K, down, down, (0.0, 0.0, 1.0)).transform(1.3)
        np.testing.assert_allclose(T6, camera_motion(t0, tt, K, 1.3), rtol=0, atol=1e-12)


def test_a_template_ray_that_misses_the_floor_is_refused() -> None:
    down = np.diag([1.0, -1.0, -1.0])
    t0 = TrackResult(300.0, 200.0, 0.0, 1.0, True, 0, 0.0, 1.0, 1.0)
    with pytest.raises(InvalidInputError, match="does not meet the floor"):
        floor_motion(t0, t0, K, down, down, (0.0, 0.0, -1.0))


def test_the_angles_are_extrinsic_xyz() -> None:
    R = Pose(0.0, 0.0, 0.0, 0.4, roll=-0.1, pitch=0.2).rotation()
    assert euler_xyz(R) == pytest.approx((-0.1, 0.2, 0.4), abs=1e-12)
    roll, pitch, yaw = euler_xyz(rot_z(0.7))
    assert (roll, pitch) == (0.0, 0.0) and math.copysign(1.0, pitch) == 1.0 and yaw == 0.7


def test_attitude_fits_reproduce_a_line_live_and_a_parabola_at_the_end() -> None:
    t = np.arange(0.0, 4.0, 0.05)
    series = AttitudeSeries(window_s=1.0)
    series.add(t, np.stack([0.01 + 0.002 * t, -0.02 + 0.001 * t**2], axis=1))
    roll, _ = series.causal_at(3.0)
    assert roll == pytest.approx(0.016, abs=1e-12)
    roll, pitch = series.smoothed_at(2.0)
    assert (roll, pitch) == pytest.approx((0.014, -0.016), abs=1e-12)
    # Samples at or before the newest are ignored (states overlap between frames).
    series.add([3.0, 3.95], [[9.0, 9.0], [9.0, 9.0]])
    assert len(series) == len(t)


def test_attitude_smoothing_takes_most_of_the_imus_noise() -> None:
    """A slow swing (0.5 deg, 4 s period) under 0.1 deg of white noise at 20 Hz: the live line
    is no worse than the raw samples (its lag bends the swing), the final parabola takes
    three quarters of the noise away."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 8.0, 0.05)
    true = np.radians(0.5) * np.sin(2 * np.pi * t / 4.0)
    noisy = true + np.radians(0.1) * rng.standard_normal(t.size)
    series = AttitudeSeries()
    series.add(t, np.stack([noisy, noisy], axis=1))
    frames = np.arange(2.0, 7.0, 1 / 15)
    true_f = np.interp(frames, t, true)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    raw = rms(np.interp(frames, t, noisy) - true_f)
    live = rms(np.array([series.causal_at(f)[0] for f in frames]) - true_f)
    final = rms(np.array([series.smoothed_at(f)[0] for f in frames]) - true_f)
    assert live < raw
    assert final < 0.25 * raw

"""The lens: raw pixels of a camera with OpenCV's distortion and pinhole pixels of its K,
against OpenCV's own projection (cv2.projectPoints) and undistortion (cv2.undistortPoints)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from server.errors import InvalidInputError
from server.pipeline.lens import Lens
from tests.pipeline.synthetic import pinhole_coordinates

K = np.array([[554.3, 0.0, 319.5], [0.0, 554.3, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
# The sim's dive lens (`sim.camera.distortion`) and a stronger one with k3 and tangential terms.
DIVE = (-0.15, 0.03, 0.0005, -0.0004, 0.0)
STRONG = (-0.28, 0.09, -0.0012, 0.0009, -0.012)


def _points(n: int, seed: int = 0) -> np.ndarray:
    """Camera-frame points (n, 3) whose rays span the whole 640x480 image."""
    rng = np.random.default_rng(seed)
    xy = np.stack((rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n)), axis=1)
    z = rng.uniform(0.4, 2.0, n)
    return np.column_stack((xy * z[:, None], z))


def _project(points: np.ndarray, distortion) -> np.ndarray:
    """cv2.projectPoints, as (n, 2) [row, col]."""
    d = None if distortion is None else np.asarray(distortion, np.float64)
    uv, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, d)
    return uv.reshape(-1, 2)[:, ::-1]


@pytest.mark.parametrize("distortion", [DIVE, STRONG])
def test_peaks_at_known_distorted_pixels_map_to_their_pinhole_pixels(distortion) -> None:
    points = _points(500)
    raw = _project(points, distortion)
    pinhole = _project(points, None)
    lens = Lens(K, distortion, SIZE)
    got = lens.undistort_peaks(raw)
    assert np.abs(raw - pinhole).max() > 20.0  # the lens moves the corners by tens of pixels
    np.testing.assert_allclose(got, pinhole, rtol=0, atol=1e-4)
    # OpenCV's undistortPoints run to convergence gives the same pixels.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.undistortPoints(
        raw[:, ::-1].reshape(-1, 1, 2).copy(), K, np.asarray(distortion), P=K, criteria=criteria
    ).reshape(-1, 2)
    np.testing.assert_allclose(got, xy[:, ::-1], rtol=0, atol=1e-4)


@pytest.mark.parametrize("distortion", [DIVE, STRONG])
def test_pinhole_pixels_distort_where_opencv_projects_them(distortion) -> None:
    points = _points(300, seed=1)
    lens = Lens(K, distortion, SIZE)
    np.testing.assert_allclose(
        lens.distort_peaks(_project(points, None)), _project(points, distortion), atol=1e-9
    )
    # And back.
    raw = _project(points, distortion)
    np.testing.assert_allclose(lens.distort_peaks(lens.undistort_peaks(raw)), raw, atol=1e-4)


def test_the_identity_lens_changes_nothing() -> None:
    lens = Lens(K, (0.0,) * 5, SIZE)
    assert lens.identity
    peaks = np.array([[10.0, 20.25], [400.5, 600.75]])
    assert lens.undistort_peaks(peaks) is not None
    np.testing.assert_array_equal(lens.undistort_peaks(peaks), peaks)
    np.testing.assert_array_equal(lens.distort_peaks(peaks), peaks)
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    assert lens.undistort_image(rgb) is rgb
    np.testing.assert_array_equal(lens.undistort_window(rgb, 10, 20, 110, 220), rgb[20:220, 10:110])


def _dot(u: np.ndarray, v: np.ndarray, centre_uv: tuple[float, float]) -> np.ndarray:
    """A Gaussian dot (sigma 1.5 px) at `centre_uv` of the pinhole view, at pixels seeing (u, v)."""
    d2 = (u - centre_uv[0]) ** 2 + (v - centre_uv[1]) ** 2
    return 200.0 * np.exp(-0.5 * d2 / 1.5**2)


def _centroid(img: np.ndarray, near_uv: tuple[float, float]) -> tuple[float, float]:
    u0, v0 = int(round(near_uv[0])), int(round(near_uv[1]))
    patch = img[v0 - 8 : v0 + 9, u0 - 8 : u0 + 9].astype(np.float64)
    vv, uu = np.mgrid[v0 - 8 : v0 + 9, u0 - 8 : u0 + 9]
    return float((patch * uu).sum() / patch.sum()), float((patch * vv).sum() / patch.sum())


def test_the_view_puts_a_known_point_at_its_pinhole_pixel() -> None:
    # A raw frame of dots at known points (each at its distorted pixel); in the undistorted
    # view each dot is centred on the point's pinhole projection.
    u, v = pinhole_coordinates(K, DIVE, (480, 640))
    points = np.array([[-0.5, -0.35, 1.0], [0.45, 0.3, 1.0], [0.0, 0.0, 1.0], [0.3, -0.38, 1.0]])
    pinhole = _project(points, None)[:, ::-1]  # (u, v)
    raw_img = np.zeros((480, 640), np.float64)
    for p in pinhole:
        raw_img += _dot(u, v, (p[0], p[1]))
    raw = np.clip(np.rint(raw_img), 0, 255).astype(np.uint8)
    lens = Lens(K, DIVE, SIZE)
    view = lens.undistort_image(np.dstack([raw] * 3))
    assert view.shape == (480, 640, 3)
    raw_at = _project(points, DIVE)[:, ::-1]
    for p, r in zip(pinhole, raw_at, strict=True):
        assert np.hypot(*np.subtract(_centroid(raw, r), r)) < 0.1  # the dot is where it is seen
        got = _centroid(view[..., 1], p)
        assert np.hypot(got[0] - p[0], got[1] - p[1]) < 0.1, (got, p)
    # A window of the view, resampled alone, is that part of the view.
    np.testing.assert_array_equal(
        lens.undistort_window(raw, 100, 50, 300, 260), lens.undistort_image(raw)[50:260, 100:300]
    )


def test_bad_lenses_are_refused() -> None:
    with pytest.raises(InvalidInputError):
        Lens(K, (0.1, 0.2), SIZE)
    with pytest.raises(InvalidInputError):
        Lens(K, (float("nan"), 0, 0, 0, 0), SIZE)
    lens = Lens(K, DIVE, SIZE)
    with pytest.raises(InvalidInputError):
        lens.undistort_image(np.zeros((240, 320, 3), np.uint8))

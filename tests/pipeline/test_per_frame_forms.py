"""The per-frame path's fast forms give, bit for bit, what their direct forms give on the
same inputs: the tracker's gray window read through the lens (against OpenCV's gray image
and remap of the whole frame), the robot's own points (against the distance of every point
to every capsule), the stripe filter's two-way links (against the offset-by-offset loop),
and scratch arrays that carry nothing from one frame or thread to the next."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from server.pipeline.laser import detect_stripe
from server.pipeline.lens import Lens
from server.pipeline.scan import remove_self_points
from server.pipeline.stripe_filter import _both_ways
from server.pipeline.tracking import TemplateTracker
from tests.pipeline.synthetic import FloorScene, Similarity, add_stripe, to_uint8, underwater_floor

SIZE = (320, 240)
K = np.array([[277.0, 0.0, 159.5], [0.0, 277.0, 119.5], [0.0, 0.0, 1.0]])
REFERENCE = (40, 255, 60)


@pytest.mark.parametrize(
    "distortion",
    [
        (-0.15, 0.03, 0.0005, -0.0004, 0.0),
        (-0.28, 0.09, -0.0012, 0.0009, -0.012),
        (0.2, -0.05, 0, 0, 0),
    ],
)
def test_gray_windows_are_the_remapped_gray_frame(distortion) -> None:
    lens = Lens(K, distortion, SIZE)
    read = lens.gray_window_reader()
    rng = np.random.default_rng(4)
    w, h = SIZE
    for k in range(40):
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        x0, y0 = int(rng.integers(0, w - 8)), int(rng.integers(0, h - 8))
        x1, y1 = int(rng.integers(x0 + 8, w + 1)), int(rng.integers(y0 + 8, h + 1))
        if k % 8 == 0:
            x0, y0, x1, y1 = 0, 0, w, h  # the whole view: every border is clamped
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        want = lens.undistort_window(gray, x0, y0, x1, y1)
        np.testing.assert_array_equal(read(rgb, x0, y0, x1, y1), want)
        np.testing.assert_array_equal(read(gray, x0, y0, x1, y1), want)  # gray passes through
    # Float frames (gray levels) are made gray whole, as the direct form does.
    rgb32 = rgb.astype(np.float32)
    want32 = lens.undistort_window(cv2.cvtColor(rgb32, cv2.COLOR_RGB2GRAY), 5, 7, 90, 80)
    np.testing.assert_array_equal(read(rgb32, 5, 7, 90, 80), want32)


def test_the_identity_lens_reads_the_gray_slice() -> None:
    rgb = np.random.default_rng(5).integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8)
    read = Lens(K, (0.0,) * 5, SIZE).gray_window_reader()
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(read(rgb, 10, 20, 110, 220), gray[20:220, 10:110])


def _outside_all_capsules(points: np.ndarray, segments) -> np.ndarray:
    """The direct form: every point against every capsule."""
    keep = np.ones(len(points), dtype=bool)
    for a, b, r in segments:
        ab = b - a
        t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d2 = np.sum((points - (a + t[:, None] * ab)) ** 2, axis=1)
        keep &= d2 > r * r
    return keep


def test_self_points_are_those_inside_a_capsule() -> None:
    rng = np.random.default_rng(6)
    removed = 0
    for trial in range(300):
        segments = [
            (rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3, float(rng.uniform(0.0, 0.2)))
            for _ in range(int(rng.integers(1, 9)))
        ]
        if trial % 7 == 0:
            a, _, r = segments[0]
            segments[0] = (a, a.copy(), r)  # a sphere
        points = rng.normal(size=(int(rng.integers(60, 400)), 3)) * 0.4
        # Points on a capsule's surface, to within rounding.
        a, b, r = segments[0]
        t = rng.uniform(-0.2, 1.2, 50)
        d = rng.normal(size=(50, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        points[:50] = a + t[:, None] * (b - a) + d * r * (1.0 + rng.normal(size=(50, 1)) * 1e-15)
        if trial % 5 == 0:
            points[55] = np.nan
            points[56] = (np.inf, 0.0, 1.0)
            points[57] = (np.inf, -np.inf, 1.0)
        with np.errstate(invalid="ignore"):
            want = points[_outside_all_capsules(points, segments)]
            got = remove_self_points(points, segments)
        np.testing.assert_array_equal(got, want)
        removed += len(points) - len(want)
    assert removed > 3000  # the capsules do hold points
    assert remove_self_points(np.empty((0, 3)), segments).shape == (0, 3)
    np.testing.assert_array_equal(remove_self_points(points, []), points)


def test_two_way_links_are_the_offset_loop() -> None:
    rng = np.random.default_rng(7)
    for n, r in ((1, 1), (5, 3), (40, 5), (300, 20)):
        linked = rng.random((n, 2 * r + 1)) < 0.6
        want = linked.copy()
        padded = np.concatenate(
            (np.zeros((r, 2 * r + 1), bool), linked, np.zeros((r, 2 * r + 1), bool))
        )
        for k in range(2 * r + 1):
            o = k - r
            if o:
                want[:, k] &= padded[r + o : r + o + n, 2 * r - k]
        np.testing.assert_array_equal(_both_ways(linked, r), want)


def _floor_video(n: int) -> list[np.ndarray]:
    scene = FloorScene(underwater_floor((700, 700), np.random.default_rng(8)))
    video = []
    for k in range(n):
        img = scene.render(
            Similarity(160.0 + 3.0 * k, 120.0 - 2.0 * k, 0.01 * k), (SIZE[1], SIZE[0])
        )
        add_stripe(img, lambda rows, k=k: 80.0 + 6.0 * k + 0.1 * rows, sigma_px=1.5, strength=0.9)
        video.append(to_uint8(img, np.random.default_rng(k)))
    return video


def test_the_tracker_keeps_nothing_between_frames_but_its_pose() -> None:
    video = _floor_video(4)
    roi = (210, 10, 100, 100)
    one = TemplateTracker(video[0], roi)
    for frame in video[1:3]:
        one.track(frame)
    start = (262.0, 56.0, 0.02, 1.0)
    again = TemplateTracker(video[0], roi)
    # From the same start the frame gives the same result, whatever came before.
    assert one.track(video[3], start=start) == again.track(video[3], start=start)


def test_peaks_keep_nothing_between_frames_or_threads() -> None:
    video = _floor_video(3)
    first = [detect_stripe(frame, REFERENCE) for frame in video]
    again = [detect_stripe(frame, REFERENCE) for frame in reversed(video)][::-1]
    results: list = [None] * len(video)

    def run(k: int) -> None:
        for _ in range(5):
            results[k] = detect_stripe(video[k], REFERENCE)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(video))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b, c in zip(first, again, results, strict=True):
        assert len(a.peaks) > 100
        for x, y, z in zip(a, b, c, strict=True):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)

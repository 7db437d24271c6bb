"""Tests of the ESM template tracker on exactly warped synthetic floors."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from server.errors import InvalidInputError
from server.pipeline.laser import detect_peaks, laser_mask
from server.pipeline.tracking import TemplateTracker, TrackResult

from .synthetic import FloorScene, Similarity, add_blob, add_stripe, to_uint8, underwater_floor

SHAPE = (240, 320)  # frame (H, W)
ROI = (112, 72, 96, 96)  # template (x, y, w, h): centred in the frame
CENTRE0 = (112 + 47.5, 72 + 47.5)
CAMERA0 = Similarity(160.0, 120.0, 0.0, 1.0)  # where the floor sits in the first frame


@pytest.fixture(scope="module")
def scene() -> FloorScene:
    return FloorScene(underwater_floor((700, 700), np.random.default_rng(20)))


def _frame(
    scene: FloorScene, pose: Similarity, seed: int, stripe_col: float | None = None
) -> np.ndarray:
    img = scene.render(pose, SHAPE)
    if stripe_col is not None:
        add_stripe(img, lambda r: stripe_col + 0.2 * (r - 120.0), sigma_px=2.0, strength=0.9)
    return to_uint8(img, np.random.default_rng(seed))


def _truth(pose: Similarity) -> tuple[float, float, float, float]:
    """Template pose in a frame whose floor sits at `pose` (the first frame's is CAMERA0)."""
    m = pose.matrix() @ np.linalg.inv(CAMERA0.matrix())
    x, y, _ = m @ [CENTRE0[0], CENTRE0[1], 1.0]
    return x, y, math.atan2(m[1, 0], m[0, 0]), math.hypot(m[0, 0], m[1, 0])


def _corner_error(result: TrackResult, truth: tuple[float, float, float, float]) -> float:
    """RMS distance [px] between the tracked and true template corners."""
    h = (ROI[2] - 1) / 2
    corners = np.array([[-h, -h, 1.0], [h, -h, 1.0], [h, h, 1.0], [-h, h, 1.0]]).T
    expected = Similarity(*truth).matrix() @ corners
    return float(np.sqrt(np.mean(np.sum((result.matrix() @ corners - expected)[:2] ** 2, axis=0))))


def test_first_frame_gives_the_roi_centre(scene: FloorScene) -> None:
    frame = _frame(scene, CAMERA0, 1)
    result = TemplateTracker(frame, ROI).track(frame)
    assert result.converged and result.correlation > 0.99
    assert (result.x, result.y) == pytest.approx(CENTRE0, abs=1e-3)
    assert result.theta == pytest.approx(0.0, abs=1e-4) and result.scale == pytest.approx(
        1.0, abs=1e-4
    )


@pytest.mark.parametrize(
    "pose",
    [
        Similarity(163.3, 118.6, 0.0, 1.0),
        Similarity(150.2, 127.9, math.radians(4.0), 1.0),
        Similarity(170.7, 112.4, math.radians(-7.0), 1.06),
        Similarity(158.1, 124.3, math.radians(2.0), 0.95),
    ],
)
def test_known_similarity_is_recovered(scene: FloorScene, pose: Similarity) -> None:
    tracker = TemplateTracker(_frame(scene, CAMERA0, 2), ROI)
    result = tracker.track(_frame(scene, pose, 3))
    truth = _truth(pose)
    assert result.converged
    assert _corner_error(result, truth) < 0.05
    assert result.theta == pytest.approx(truth[2], abs=1e-3)
    assert result.scale == pytest.approx(truth[3], abs=1e-3)
    assert result.iterations < 40


def test_start_20_px_and_10_deg_off_converges(scene: FloorScene) -> None:
    tracker = TemplateTracker(_frame(scene, CAMERA0, 4), ROI)
    pose = Similarity(160.0, 120.0, math.radians(10.0), 1.0)
    truth = _truth(pose)
    start = (truth[0] + 14.0, truth[1] - 14.0, truth[2] - math.radians(10.0), 1.0)  # 19.8 px away
    result = tracker.track(_frame(scene, pose, 5), start=start)
    assert result.converged and _corner_error(result, truth) < 0.05


def test_stays_locked_while_a_laser_stripe_sweeps_the_template(scene: FloorScene) -> None:
    for use_mask in (False, True):
        tracker = TemplateTracker(_frame(scene, CAMERA0, 6), ROI)
        worst = 0.0
        for k in range(12):
            pose = Similarity(160.0 + 0.7 * k, 120.0 - 0.4 * k, 0.004 * k, 1.0 + 0.002 * k)
            frame = _frame(scene, pose, 7 + k, stripe_col=100.0 + 11.0 * k)
            ignore = laser_mask(frame.shape, detect_peaks(frame)) if use_mask else None
            result = tracker.track(frame, ignore)
            assert result.converged, f"lost at frame {k} (mask {use_mask})"
            worst = max(worst, _corner_error(result, _truth(pose)))
        assert worst < (0.06 if use_mask else 0.1)


def test_ignore_mask_is_left_out_of_the_fit(scene: FloorScene) -> None:
    # Scribble over the template where the mask says so: with the mask the pose is as good as
    # on the clean frame, and fewer pixels are reported visible.
    tracker = TemplateTracker(_frame(scene, CAMERA0, 8), ROI)
    pose = Similarity(162.0, 121.0, 0.01, 1.0)
    frame = _frame(scene, pose, 9)
    ignore = np.zeros(SHAPE, bool)
    ignore[60:180, 150:175] = True
    frame[ignore] = 255
    result = tracker.track(frame, ignore)
    assert result.converged and _corner_error(result, _truth(pose)) < 0.05
    assert 0.6 < result.visible < 0.85


def test_reports_loss_on_garbage_and_keeps_the_last_good_pose(scene: FloorScene) -> None:
    tracker = TemplateTracker(_frame(scene, CAMERA0, 10), ROI)
    pose = Similarity(163.0, 118.0, 0.02, 1.0)
    good = tracker.track(_frame(scene, pose, 11))
    assert good.converged
    rng = np.random.default_rng(12)
    noise = rng.integers(0, 256, (*SHAPE, 3), dtype=np.uint8)
    other_floor = to_uint8(underwater_floor(SHAPE, rng), rng)
    for garbage in (noise, other_floor, np.full((*SHAPE, 3), 90, np.uint8)):
        lost = tracker.track(garbage)
        assert not lost.converged
        assert (lost.x, lost.y, lost.theta, lost.scale) == (good.x, good.y, good.theta, good.scale)
    again = tracker.track(_frame(scene, pose, 13))  # the patch comes back
    assert again.converged and _corner_error(again, _truth(pose)) < 0.05


def test_gray_frames_match_rgb_frames(scene: FloorScene) -> None:
    first = _frame(scene, CAMERA0, 14)
    pose = Similarity(157.0, 123.0, -0.03, 1.0)
    frame = _frame(scene, pose, 15)
    rgb = TemplateTracker(first, ROI).track(frame)
    gray = TemplateTracker(cv2.cvtColor(first, cv2.COLOR_RGB2GRAY), ROI).track(
        cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
    )
    assert gray.converged and (gray.x, gray.y, gray.theta) == pytest.approx(
        (rgb.x, rgb.y, rgb.theta), abs=1e-6
    )


def test_template_partly_outside_the_frame(scene: FloorScene) -> None:
    tracker = TemplateTracker(_frame(scene, CAMERA0, 16), ROI)
    pose = Similarity(160.0 + 135.0, 120.0 + 30.0, 0.0, 1.0)  # template centre at x 294.5, edge 342
    result = tracker.track(
        _frame(scene, pose, 17), start=(_truth(pose)[0] - 3.0, _truth(pose)[1] + 2.0, 0.0, 1.0)
    )
    assert result.converged and 0.6 < result.visible < 0.85
    assert _corner_error(result, _truth(pose)) < 0.1


def test_bad_arguments_are_rejected(scene: FloorScene) -> None:
    frame = _frame(scene, CAMERA0, 18)
    for roi in ((-1, 0, 50, 50), (300, 0, 50, 50), (0, 0, 4, 4)):
        with pytest.raises(InvalidInputError):
            TemplateTracker(frame, roi)
    with pytest.raises(InvalidInputError):
        TemplateTracker(np.full(SHAPE, 100, np.uint8), ROI)  # nothing to track
    with pytest.raises(InvalidInputError):
        TemplateTracker(frame[..., :2], ROI)
    tracker = TemplateTracker(frame, ROI)
    with pytest.raises(InvalidInputError):
        tracker.track(frame, np.zeros((10, 10), bool))
    with pytest.raises(InvalidInputError):
        tracker.track(frame, start=(0.0, 0.0, 0.0, -1.0))


def test_roi_on_the_frame_edge(scene: FloorScene) -> None:
    roi = (0, 0, 96, 96)
    tracker = TemplateTracker(_frame(scene, CAMERA0, 19), roi)
    pose = Similarity(163.0, 122.0, 0.01, 1.0)  # the patch moves into the frame
    m = pose.matrix() @ np.linalg.inv(CAMERA0.matrix())
    x, y, _ = m @ [47.5, 47.5, 1.0]
    result = tracker.track(_frame(scene, pose, 20))
    assert result.converged
    assert (result.x, result.y, result.theta) == pytest.approx((x, y, 0.01), abs=0.02)


@pytest.mark.parametrize("radius_px", [28.0, 32.0])
def test_stripe_over_a_lit_green_patch_keeps_the_track(scene: FloorScene, radius_px: float) -> None:
    # The stripe crosses a bright green patch (algae in the laser's light) in the template,
    # and the mask hides both: 38 % or 46 % of the template, but most of the coarsest level
    # once pyrDown spreads the mask. There the true offset has too little overlap for the
    # correlation search, which locks elsewhere; the tracker must still find the known pose
    # from the previous one.
    tracker = TemplateTracker(_frame(scene, CAMERA0, 1), ROI)
    pose = Similarity(163.0, 118.5, 0.01, 1.005)
    img = scene.render(pose, SHAPE)
    centre_rc = (120.0, 160.0)
    add_blob(img, centre_rc, radius_px, rgb=(60.0, 230.0, 90.0))
    add_stripe(img, lambda r: 150.0 + 0.1 * (r - 120.0), sigma_px=2.0, strength=0.9)
    frame = to_uint8(img, np.random.default_rng(2))
    yy, xx = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    ignore = np.hypot(yy - centre_rc[0], xx - centre_rc[1]) < radius_px + 3.0
    ignore |= laser_mask(frame.shape, detect_peaks(frame))
    # The usual coarse-to-fine path alone (what the tracker did before its retry) loses it.
    pyramid, origin = tracker._pyramid(frame, (*CENTRE0, 0.0, 1.0), 3)
    masks = tracker._mask_pyramid(ignore, origin, [p.shape for p in pyramid])
    usual = tracker._coarse_to_fine(
        pyramid, masks, origin, (*CENTRE0, 0.0, 1.0), 1.0, 0.0, search=True
    )
    assert not tracker._locked(usual)
    result = tracker.track(frame, ignore)
    assert result.converged and result.correlation > 0.99
    assert _corner_error(result, _truth(pose)) < 0.05

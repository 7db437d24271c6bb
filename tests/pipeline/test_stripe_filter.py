"""Which peaks are the laser: green blobs, algae-coloured patches and lit specks of marine
snow in rows the stripe is not in (or beside it) make no peaks once filtered, while every
peak of the true stripe is kept; the laser's fan bounds where a point can be."""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from server.pipeline.laser import StripePeaks, detect_peaks, detect_stripe
from server.pipeline.reconstruction import in_laser_fan
from server.pipeline.stripe_filter import StripeFilter
from tests.pipeline.synthetic import (
    LASER_RGB,
    add_blob,
    add_stripe,
    texture,
    to_uint8,
    underwater_floor,
)

SHAPE = (480, 640)
REFERENCE = (40, 255, 60)
MOTION_PX = 12.0


def _algae_patch(img, centre_rc, radius_px, rng) -> None:
    """A blotchy patch of the laser's colour, desaturated and darkened (as the sim's algae)."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = np.hypot(yy - centre_rc[0], xx - centre_rc[1]) - radius_px
    blotch = np.clip(0.5 + 0.8 * texture((h, w), rng, (2.0, 5.0)), 0.0, 1.0)
    alpha = (special.expit(-d / 2.0) * blotch)[..., None]
    desat, bright = rng.uniform(0.2, 0.5), rng.uniform(0.4, 0.7)
    colour = bright * ((1 - desat) * LASER_RGB + desat * float(LASER_RGB @ [0.3, 0.59, 0.11]))
    img[...] = img * (1.0 - alpha) + alpha * colour.astype(np.float32)


def _scene(seed: int):
    """A stripe in rows 240-479 and, in rows 0-229, green blobs, algae patches and specks.

    Returns the image, the stripe's centre per row, and the rows the clutter covers."""
    rng = np.random.default_rng(seed)
    img = underwater_floor(SHAPE, rng)
    c0, slope = rng.uniform(200, 440), rng.uniform(-0.2, 0.2)

    def centre(r):
        return c0 + slope * (r - 240.0)

    add_stripe(img, centre, sigma_px=1.5, strength=0.7, rows=(240, 480))
    clutter: set[int] = set()
    for k in range(9):
        r, c = rng.uniform(15, 215), rng.uniform(30, 610)
        if k % 3 == 0:  # a green blob (a green object, a sponge)
            rad = rng.uniform(3.0, 15.0)
            add_blob(img, (r, c), rad, (34.0, 150.0, 62.0))
        elif k % 3 == 1:  # algae
            rad = rng.uniform(8.0, 30.0)
            _algae_patch(img, (r, c), rad, rng)
        else:  # a speck of marine snow lit by the sheet: bright laser green
            rad = rng.uniform(1.0, 3.0)
            add_blob(img, (r, c), rad, tuple(rng.uniform(0.6, 1.0) * LASER_RGB))
        clutter |= set(range(max(0, int(r - rad - 2)), min(230, int(r + rad + 3))))
    return to_uint8(img, rng), centre, clutter


def test_blobs_algae_and_specks_in_rows_without_stripe_make_no_peaks() -> None:
    clutter_rows = found_before = found_after = stripe_rows = kept = 0
    for seed in range(16):
        image, centre, clutter = _scene(seed)
        stripe = detect_stripe(image, REFERENCE)
        np.testing.assert_array_equal(stripe.peaks, detect_peaks(image, REFERENCE))
        filtered = StripeFilter((SHAPE[1], SHAPE[0]), MOTION_PX)(stripe)
        before = {int(r) for r in stripe.peaks[:, 0]} & clutter
        after = {int(r) for r in filtered[:, 0]} & clutter
        clutter_rows += len(clutter)
        found_before += len(before)
        found_after += len(after)
        # Every peak of the true stripe is kept.
        on = np.abs(stripe.peaks[:, 1] - centre(stripe.peaks[:, 0])) < 1.0
        true_peaks = stripe.peaks[on & (stripe.peaks[:, 0] >= 240)]
        stripe_rows += len(true_peaks)
        kept += len({tuple(p) for p in true_peaks} & {tuple(p) for p in filtered})
        # Nothing kept off the stripe.
        assert np.all(np.abs(filtered[:, 1] - centre(filtered[:, 0])) < 1.0)
    assert stripe_rows > 16 * 230
    assert kept == stripe_rows
    # Today's failure: a good share of the clutter's rows get a peak ...
    assert found_before / clutter_rows > 0.2
    # ... and none once filtered.
    assert found_after / clutter_rows < 0.005


def test_specks_beside_the_stripe_in_its_rows_are_dropped() -> None:
    rng = np.random.default_rng(7)
    img = underwater_floor(SHAPE, rng)

    def centre(r):
        return 300.0 + 0.1 * (r - 240.0)

    add_stripe(img, centre, sigma_px=1.5, strength=0.5)
    speck_rows = []
    for r in (60.0, 150.0, 260.0, 390.0):
        side = 1 if r < 200 else -1
        add_blob(img, (r, centre(r) + side * rng.uniform(15.0, 60.0)), 2.0, tuple(LASER_RGB))
        speck_rows += range(int(r) - 3, int(r) + 4)
    stripe = detect_stripe(to_uint8(img, rng), REFERENCE)
    off = np.abs(stripe.peaks[:, 1] - centre(stripe.peaks[:, 0])) > 1.0
    assert off.sum() >= 8  # the brighter specks win their rows
    filtered = StripeFilter((SHAPE[1], SHAPE[0]), MOTION_PX)(stripe)
    assert np.all(np.abs(filtered[:, 1] - centre(filtered[:, 0])) < 1.0)
    assert len(filtered) >= (~off).sum()  # every stripe peak stays


def _peaks(rows, cols, sigma=1.5) -> StripePeaks:
    rows = np.asarray(rows, dtype=np.float64)
    order = np.argsort(rows)
    return StripePeaks(
        np.stack((rows[order], np.asarray(cols, dtype=np.float64)[order]), axis=1),
        np.full(len(rows), sigma),
        np.full(len(rows), 40.0),
    )


def test_a_curved_dim_and_broken_stripe_is_kept() -> None:
    rng = np.random.default_rng(3)
    rows = np.arange(20, 460)
    # On an object the stripe curves (up to 2 px per row); dim, it loses rows and wanders.
    cols = 320.0 + 200.0 * np.sin((rows - 20) / 100.0) + rng.normal(0.0, 0.8, rows.size)
    present = (rows % 12) < 7  # pieces of 7 rows, gaps of 5
    filt = StripeFilter((640, 480), MOTION_PX)
    kept = filt(_peaks(rows[present], cols[present], sigma=2.5))
    assert len(kept) == present.sum()


def test_a_short_piece_is_kept_when_it_follows_the_stripe_from_frame_to_frame() -> None:
    # A stone in the stripe's path: 5 rows stepped 9 px off the stripe's line, frame after
    # frame as the stripe sweeps 3 px per frame; a lit speck in one frame, where it stays.
    filt = StripeFilter((640, 480), MOTION_PX)
    rows = np.arange(0, 480)
    stone = (rows >= 200) & (rows < 205)
    results = []
    for k in range(3):
        cols = 300.0 + 3.0 * k + 0.05 * rows + np.where(stone, 9.0, 0.0)
        peaks_rows, peaks_cols = list(rows), list(cols)
        if k == 2:  # the speck replaces the stripe in its rows
            for r in range(100, 104):
                peaks_cols[r] = 420.0
        results.append(filt(_peaks(peaks_rows, peaks_cols)))
    kept_rows = [set(r[:, 0].astype(int)) for r in results]
    stone_rows = set(range(200, 205))
    assert not stone_rows & kept_rows[0]  # nothing says yet it is no speck
    assert stone_rows <= kept_rows[1]  # then it follows the stripe's shift
    assert stone_rows <= kept_rows[2]
    assert not set(range(100, 104)) & kept_rows[2]  # the speck, new and off the stripe
    assert len(kept_rows[2]) == 480 - 4


def test_a_patch_that_stays_put_while_the_stripe_sweeps_is_dropped() -> None:
    # Green algae in rows the stripe is not in: its peaks at one column (the patch's greenest
    # pixel, 1 px of noise, the vehicle's drift moving it 0.2 px per frame), 40 rows tall and
    # as narrow as the stripe, so a piece by its shape; the stripe sweeps 2.6 px per frame,
    # within the frame-to-frame tolerance of standing still.
    rng = np.random.default_rng(5)
    filt = StripeFilter((640, 480), MOTION_PX)
    patch_rows, stripe_rows = np.arange(100, 140), np.arange(200, 480)
    patch_kept, stripe_kept = [], []
    for k in range(30):
        stripe_cols = 500.0 - 2.6 * k + 0.05 * stripe_rows
        patch_cols = 300.0 + 0.2 * k + rng.normal(0.0, 1.0, patch_rows.size)
        kept = filt(_peaks(np.r_[patch_rows, stripe_rows], np.r_[patch_cols, stripe_cols]))
        rows = kept[:, 0].astype(int)
        patch_kept.append(int(np.isin(rows, patch_rows).sum()))
        stripe_kept.append(int(np.isin(rows, stripe_rows).sum()))
    assert stripe_kept == [stripe_rows.size] * 30  # every stripe peak, every frame
    # Until the stripe is 12 px from where it was, nothing tells the patch from the stripe ...
    assert patch_kept[0] == patch_rows.size
    # ... from then on (5 frames at 2.6 px) the patch makes (almost) no peak.
    assert patch_kept[5] <= 2
    assert patch_kept[6:] == [0] * 24


def test_no_peaks_and_lone_frames() -> None:
    filt = StripeFilter((320, 240), 6.0)
    assert filt(_peaks([], [])).shape == (0, 2)
    assert filt(_peaks([10], [100.0])).shape == (0, 2)  # a lone peak is no stripe
    assert len(filt(_peaks(range(0, 240), [160.0] * 240))) == 240


def test_points_outside_the_fan_or_behind_the_emitter_are_not_lit() -> None:
    # The laser at (0.3, 0, 0) in the camera frame, its beam (z) along the camera's z, its
    # fan spreading along y (the laser frame's y = the camera's y).
    T = np.eye(4)
    T[:3, 3] = (0.3, 0.0, 0.0)
    half = math.radians(30.0)
    points = np.array(
        [
            [0.3, 0.0, 1.0],  # on the beam's centre
            [0.3, math.tan(math.radians(29.0)), 1.0],  # inside the fan
            [0.3, -math.tan(math.radians(31.0)), 1.0],  # just outside it
            [0.3, 0.0, -0.5],  # behind the emitter
            [0.3, 0.2, 0.05],  # ahead of the emitter but far outside the fan
        ]
    )
    np.testing.assert_array_equal(in_laser_fan(points, T, half), [True, True, False, False, False])
    # A rotated laser: its beam along the camera's x.
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # laser z -> camera x
    T[:3, :3] = R
    np.testing.assert_array_equal(
        in_laser_fan(np.array([[1.3, 0.1, 0.0], [-0.7, 0.0, 0.0]]), T, half), [True, False]
    )

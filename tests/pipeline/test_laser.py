"""Tests of laser peak detection on synthetic stripes with known centres."""

from __future__ import annotations

import numpy as np
import pytest

from server.errors import InvalidInputError
from server.pipeline.laser import detect_peaks, laser_mask

from .synthetic import (
    add_stripe,
    dark_floor,
    saturated_stripe_scene,
    stripe_scene,
    to_uint8,
    underwater_floor,
)

SHAPE = (120, 200)


def _errors(peaks: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column errors of peaks on rows the stripe spans, and the rows of peaks off the stripe."""
    truth_col = dict(zip(truth[:, 0].astype(int), truth[:, 1], strict=True))
    assert np.all(np.diff(peaks[:, 0]) > 0), "one peak per row, sorted by row"
    on = np.array([int(r) in truth_col for r in peaks[:, 0]], bool)
    errors = np.array([c - truth_col[int(r)] for r, c in peaks[on]])
    return errors, peaks[~on, 0]


@pytest.mark.parametrize("sigma_px", [1.0, 2.0, 3.0])
def test_clean_vertical_stripes_are_found_to_a_few_hundredths(sigma_px: float) -> None:
    scene = stripe_scene(SHAPE, seed=1, textured=False, sigma_px=sigma_px, noise_sigma=0.0)
    peaks = detect_peaks(scene.image)
    errors, stray = _errors(peaks, scene.truth)
    assert len(errors) == SHAPE[0] and stray.size == 0
    assert np.max(np.abs(errors)) < 0.02
    np.testing.assert_array_equal(peaks[:, 0], np.arange(SHAPE[0]))  # rows are integers


@pytest.mark.parametrize(
    ("sigma_px", "strength", "slope", "curvature_px"),
    [(1.0, 0.8, 0.3, 0.0), (1.5, 0.6, -0.5, 10.0), (2.0, 1.0, 0.0, -15.0), (3.0, 1.2, 0.2, 8.0)],
)
def test_slanted_and_curved_stripes_on_textured_floor(
    sigma_px, strength, slope, curvature_px
) -> None:
    scene = stripe_scene(
        SHAPE, seed=2, sigma_px=sigma_px, strength=strength, slope=slope, curvature_px=curvature_px
    )
    errors, stray = _errors(detect_peaks(scene.image), scene.truth)
    assert stray.size == 0
    assert len(errors) >= 0.9 * SHAPE[0]
    assert np.max(np.abs(errors)) < 0.5
    assert np.sqrt(np.mean(errors**2)) < 0.1


def test_saturated_stripe_is_centred_on_its_clipped_core() -> None:
    # Strength 1.5 clips the green channel over several pixels; the score dips there.
    scene = stripe_scene(SHAPE, seed=3, sigma_px=2.5, strength=1.5, textured=False, noise_sigma=0.0)
    assert np.count_nonzero(scene.image[..., 1] == 255) > 3 * SHAPE[0]
    errors, stray = _errors(detect_peaks(scene.image), scene.truth)
    assert len(errors) == SHAPE[0] and stray.size == 0
    assert np.max(np.abs(errors)) < 0.02


def test_a_stripe_saturated_under_255_on_a_pale_surface_is_centred_on_its_flat_top() -> None:
    # The dive sim's full well (235) and blooming, then the water's gain: the green channel
    # tops out flat at about 230 over ~10 px while the blue one still rises under it, so the
    # score dips in the middle: its shoulders, 3-5 px either side, are not the centre.
    errors, found = [], 0
    rows = 0
    for seed in range(6):
        scene = saturated_stripe_scene(SHAPE, seed)
        green = scene.image[..., 1]
        assert 225 <= green.max() < 255
        e, stray = _errors(detect_peaks(scene.image), scene.truth)
        assert stray.size == 0
        errors.append(e)
        found += e.size
        rows += len(scene.truth)
    err = np.abs(np.concatenate(errors))
    assert found >= 0.97 * rows
    assert np.percentile(err, 95) < 0.5
    assert np.mean(err > 1.0) < 0.01


def test_dim_stripe_on_dim_water_is_found() -> None:
    scene = stripe_scene(SHAPE, seed=4, strength=0.3, brightness=0.5, sigma_px=1.5)
    errors, stray = _errors(detect_peaks(scene.image), scene.truth)
    assert stray.size == 0
    assert len(errors) >= 0.9 * SHAPE[0]
    assert np.sqrt(np.mean(errors**2)) < 0.1


def test_greenish_blob_next_to_the_stripe_neither_moves_nor_adds_peaks() -> None:
    # The stripe spans the top 80 rows; a blob sits beside it, its edge 12 px from the
    # stripe centre, and reaches rows below the stripe's end.
    kwargs = dict(seed=5, sigma_px=1.5, strength=0.6, rows=(0, 80))
    with_blob = stripe_scene(SHAPE, blob_offset_px=32.0, blob_radius_px=20.0, **kwargs)
    without = stripe_scene(SHAPE, **kwargs)
    peaks_blob = detect_peaks(with_blob.image)
    errors, stray = _errors(peaks_blob, with_blob.truth)
    assert stray.size == 0, f"peaks on the blob in rows {stray}"
    assert len(errors) >= 0.95 * 80 and np.max(np.abs(errors)) < 0.3
    # Rows beside the blob keep the peaks they had without it.
    peaks_plain = detect_peaks(without.image)
    common, i_blob, i_plain = np.intersect1d(
        peaks_blob[:, 0], peaks_plain[:, 0], return_indices=True
    )
    assert common.size >= 0.95 * 80
    assert np.max(np.abs(peaks_blob[i_blob, 1] - peaks_plain[i_plain, 1])) < 0.1


def test_paper_centroid_would_be_pulled_by_the_blob() -> None:
    # The same blob scene read the paper's way (RGB distance to green under 180, centroid of
    # each row's segmented pixels) lands far from the stripe: the case this detector exists for.
    scene = stripe_scene(
        SHAPE, seed=5, sigma_px=1.5, strength=0.6, rows=(0, 80), blob_offset_px=32.0
    )
    distance = np.linalg.norm(scene.image.astype(float) - [0.0, 255.0, 0.0], axis=2)
    row = 60  # through the blob
    cols = np.flatnonzero(distance[row] < 180.0)
    assert abs(cols.mean() - scene.truth[row, 1]) > 3.0
    peak = detect_peaks(scene.image)
    assert abs(peak[peak[:, 0] == row, 1][0] - scene.truth[row, 1]) < 0.3


def test_rows_without_stripe_and_blank_frames_give_no_peaks() -> None:
    rng = np.random.default_rng(6)
    floor = to_uint8(underwater_floor(SHAPE, rng), rng)
    assert detect_peaks(floor).shape == (0, 2)
    scene = stripe_scene(SHAPE, seed=6, rows=(30, 70))
    peaks = detect_peaks(scene.image)
    assert peaks[:, 0].min() >= 30 and peaks[:, 0].max() < 70


@pytest.mark.parametrize("rgb", [(1.0, 1.0, 1.0), (1.0, 1.0, 0.0), (0.0, 0.6, 1.0)])
def test_lines_of_other_colours_are_rejected(rgb) -> None:
    # White, yellow and cyan lines as bright as the laser are not laser light.
    img = dark_floor(SHAPE)
    cols = np.arange(SHAPE[1], dtype=np.float64)
    profile = np.exp(-0.5 * ((cols - 100.0) / 1.5) ** 2)
    img += (200.0 * profile[None, :, None] * np.asarray(rgb)).astype(np.float32)
    assert detect_peaks(to_uint8(img, np.random.default_rng(7))).shape == (0, 2)


def test_reference_colour_selects_the_laser_channel() -> None:
    img = dark_floor(SHAPE)
    truth = add_stripe(img, lambda r: 80.0 + 0.1 * r, sigma_px=1.5, strength=0.8)
    red = to_uint8(img[..., [1, 0, 2]], np.random.default_rng(8))  # a red laser
    assert detect_peaks(red).shape == (0, 2)  # not green
    peaks = detect_peaks(red, reference_rgb=(255, 40, 60))
    errors, stray = _errors(peaks, truth)
    assert len(errors) == SHAPE[0] and stray.size == 0
    assert np.sqrt(np.mean(errors**2)) < 0.04 and np.max(np.abs(errors)) < 0.15  # noise sigma 2


def test_stripes_near_the_left_and_right_borders() -> None:
    for col in (4.0, 195.0):
        img = dark_floor(SHAPE)
        add_stripe(img, lambda r, c=col: np.full_like(r, c), sigma_px=1.0)
        assert detect_peaks(to_uint8(img, np.random.default_rng(9))).shape == (0, 2)
    for col in (12.0, 187.0):
        img = dark_floor(SHAPE)
        add_stripe(img, lambda r, c=col: np.full_like(r, c), sigma_px=1.0)
        peaks = detect_peaks(to_uint8(img, np.random.default_rng(9)))
        assert peaks.shape == (SHAPE[0], 2) and np.max(np.abs(peaks[:, 1] - col)) < 0.15


def test_odd_image_width_is_accepted() -> None:
    img = dark_floor((40, 101))
    add_stripe(img, lambda r: np.full_like(r, 50.5), sigma_px=1.5)
    peaks = detect_peaks(to_uint8(img, np.random.default_rng(10)))
    assert peaks.shape == (40, 2) and np.max(np.abs(peaks[:, 1] - 50.5)) < 0.15


def test_laser_mask_covers_the_stripe_and_its_neighbour_rows() -> None:
    peaks = np.array([[10.0, 50.3], [11.0, 51.0], [40.0, 2.0]])
    mask = laser_mask((60, 100, 3), peaks, half_width_px=3.0)
    assert mask.shape == (60, 100) and mask.dtype == bool
    np.testing.assert_array_equal(np.flatnonzero(mask[10]), np.arange(47, 55))
    assert mask[9, 50] and mask[12, 50] and not mask[13, 50]  # one row either side
    np.testing.assert_array_equal(np.flatnonzero(mask[40]), np.arange(0, 6))  # clipped at 0
    assert mask.sum() == mask[9:13].sum() + mask[39:42].sum()
    assert not laser_mask((5, 5), np.empty((0, 2))).any()


def test_laser_mask_of_a_detected_stripe_holds_its_light() -> None:
    scene = stripe_scene(SHAPE, seed=11, sigma_px=2.0, textured=False, noise_sigma=0.0)
    mask = laser_mask(scene.image.shape, detect_peaks(scene.image))
    added = scene.image[..., 1].astype(float) - dark_floor(SHAPE)[..., 1]
    assert added[mask].sum() > 0.99 * added.sum()


def test_bad_inputs_are_rejected() -> None:
    good = np.zeros((10, 40, 3), np.uint8)
    for bad in (
        np.zeros((10, 40), np.uint8),
        np.zeros((10, 40, 3), np.float32),
        np.zeros((10, 8, 3), np.uint8),
    ):
        with pytest.raises(InvalidInputError):
            detect_peaks(bad)
    with pytest.raises(InvalidInputError):
        detect_peaks(good, reference_rgb=(0, 0, 0))
    with pytest.raises(InvalidInputError):
        detect_peaks(good, max_distance=0.0)

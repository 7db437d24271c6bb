"""The truth side of the coverage figures (tests/evaluation.py): a box's upper surface, its
area-weighted samples, the floor that hides part of it, and what a cloud covers of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.drivers.sim.floor import FloorTruth
from tests.evaluation import covered, navigation_to_truth, upper_surface_samples
from tests.objects import box

SIZE_M = (0.08, 0.05, 0.045)


def _rotated_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _flat_floor(z_of_x: tuple[float, float]) -> FloorTruth:
    """A floor z = a + b x [m] over +/-0.2 m (a height field: exact for a plane in x)."""
    a, b = z_of_x
    xs = np.linspace(-0.2, 0.2, 41)
    z = np.tile(a + b * xs, (41, 1))
    return FloorTruth(z_mean=a, origin_xy=(-0.2, -0.2), spacing_m=0.01, z=z)


def test_an_upright_box_has_its_top_as_upper_surface() -> None:
    v, f = box(SIZE_M)
    s = upper_surface_samples(v, f, spacing_m=0.001)
    assert s.area_m2 == pytest.approx(0.08 * 0.05, rel=1e-12)
    assert len(s.points) == 4000  # one per mm^2
    np.testing.assert_allclose(s.points[:, 2], 0.045, atol=1e-12)
    assert np.all(np.abs(s.points[:, 0]) <= 0.04) and np.all(np.abs(s.points[:, 1]) <= 0.025)
    np.testing.assert_allclose(s.normals, np.tile([0.0, 0.0, 1.0], (4000, 1)), atol=1e-12)
    # Uniform by area: each quarter of the top holds a quarter of the samples (binomial,
    # sigma 27 of 1000).
    quarters = np.histogram2d(s.points[:, 0], s.points[:, 1], bins=2)[0]
    assert np.all(np.abs(quarters - 1000) < 110)


def test_a_tilted_box_shows_its_top_and_the_side_turned_up() -> None:
    v, f = box(SIZE_M)
    # Tilted 30 deg about x: the top's normal z is cos 30, the +y side's sin 30 (> 0.3).
    s30 = upper_surface_samples(v @ _rotated_x(math.radians(30)).T, f, 0.001)
    assert s30.area_m2 == pytest.approx(0.08 * 0.05 + 0.08 * 0.045, rel=1e-12)
    assert np.all(s30.normals[:, 2] > 0.3)
    top = np.isclose(s30.normals[:, 2], math.cos(math.radians(30)))
    # Samples split between the faces by their areas (sigma 0.6 %).
    assert np.mean(top) == pytest.approx(0.004 / 0.0076, abs=0.03)
    # Tilted 80 deg: the top's normal z is cos 80 = 0.17, below the threshold: the side only.
    s80 = upper_surface_samples(v @ _rotated_x(math.radians(80)).T, f, 0.001)
    assert s80.area_m2 == pytest.approx(0.08 * 0.045, rel=1e-12)
    np.testing.assert_allclose(s80.normals[:, 2], math.sin(math.radians(80)), atol=1e-12)


def test_the_floor_hides_what_lies_below_it() -> None:
    v, f = box(SIZE_M)
    # The floor crosses the top at x = 0, over it for x > 0: half the top is hidden.
    s = upper_surface_samples(v, f, 0.001, floor=_flat_floor((0.045, 0.1)))
    assert np.all(s.points[:, 0] <= 0.0)
    assert s.area_m2 == pytest.approx(0.002, rel=0.05)
    assert upper_surface_samples(v, f, 0.001, floor=_flat_floor((0.05, 0.0))).area_m2 == 0.0


def test_a_cloud_covers_what_lies_within_3_mm_of_it() -> None:
    v, f = box(SIZE_M)
    s = upper_surface_samples(v, f, 0.001)
    gx, gy = np.meshgrid(np.arange(-0.04, 0.0401, 0.002), np.arange(-0.025, 0.0251, 0.002))
    grid = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.045)], 1)
    # A 2 mm grid on the top: every sample is within 1.5 mm of a grid point.
    assert covered(s, grid).all()
    # The same grid 4 mm above: none.
    assert not covered(s, grid + [0.0, 0.0, 0.004]).any()
    # Only the x < 0 half: that half and a 3 mm band past its edge, (40 + 3) / 80 of the top.
    half = grid[grid[:, 0] <= 0.0]
    assert covered(s, half).mean() == pytest.approx(43 / 80, abs=0.03)
    assert not covered(s, np.empty((0, 3))).any()


def test_the_navigation_world_maps_to_the_true_one_through_the_first_frame() -> None:
    T_true = np.eye(4)
    T_true[:3, :3] = _rotated_x(0.2)
    T_true[:3, 3] = [1.0, 2.0, -3.0]
    T_est = np.eye(4)
    T_est[:3, 3] = [1.05, 1.9, -3.1]
    M = navigation_to_truth(T_true, T_est)
    # A point in front of the estimated camera lands as far in front of the true one.
    p_cam = np.array([0.1, -0.05, 1.2, 1.0])
    np.testing.assert_allclose(M @ (T_est @ p_cam), T_true @ p_cam, atol=1e-12)

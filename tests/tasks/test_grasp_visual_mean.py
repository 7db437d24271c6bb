"""The execution's targets take the mean offset of the visual fixes of the last `NAV_MEAN_S`
(`FixMean`):
each fix is the camera's pose minus one navigation sample, whose white noise (a dive's 5 mm
per axis) a setpoint following single fixes would chase, the vehicle then never settling
within the 1 cm tolerance (every dive pre-grasp timed out so)."""

from __future__ import annotations

import math

import numpy as np

from server.pipeline.relocalisation import FixMean, Relocalisation
from server.tasks.station_keeping import NAV_MEAN_S

TRUE_OFFSET_M = (0.012, -0.007, 0.004)
TRUE_DYAW_RAD = 0.006
FRAME_S = 1.0 / 15.0


def _fix(stamp_s: float, noise_m: np.ndarray, dyaw_rad: float = TRUE_DYAW_RAD) -> Relocalisation:
    dx, dy, dz = (t + n for t, n in zip(TRUE_OFFSET_M, noise_m, strict=True))
    return Relocalisation(True, dx, dy, dz, dyaw_rad, stamp_s, stamp_s)


def test_the_mean_of_the_window_removes_the_navigation_s_white_noise() -> None:
    rng = np.random.default_rng(3)
    mean = FixMean(NAV_MEAN_S)
    worst_single = worst_mean = 0.0
    for k in range(200):
        noise = rng.normal(0.0, 0.005, size=3)  # the dive's INS: 5 mm per axis and sample
        out = mean.add(_fix(k * FRAME_S, noise))
        if k * FRAME_S >= NAV_MEAN_S:
            err = np.subtract((out.dx_m, out.dy_m, out.dz_m), TRUE_OFFSET_M)
            worst_mean = max(worst_mean, float(np.linalg.norm(err)))
            worst_single = max(worst_single, float(np.linalg.norm(noise)))
    # A single fix is off by up to ~2 cm; the 0.5 s mean of 8 fixes by its 1/sqrt(8).
    assert worst_single > 0.015
    assert worst_mean < 0.008
    # The window holds the fixes of the last NAV_MEAN_S only (8 at 15 fps).
    assert len(mean._fixes) == math.floor(NAV_MEAN_S / FRAME_S) + 1


def test_a_constant_offset_is_returned_exactly_and_a_repeated_fix_counts_once() -> None:
    mean = FixMean(NAV_MEAN_S)
    zero = np.zeros(3)
    for k in range(10):
        out = mean.add(_fix(k * FRAME_S, zero))
    np.testing.assert_allclose((out.dx_m, out.dy_m, out.dz_m), TRUE_OFFSET_M, atol=1e-15)
    n = len(mean._fixes)
    # The same fix read again (no new frame yet) is not counted twice, and a fix 2 cm off
    # moves the mean by 2 cm / (n + 1), not more.
    again = mean.add(_fix(9 * FRAME_S, np.array([0.02, 0.0, 0.0])))
    assert len(mean._fixes) == n
    assert again.dx_m == TRUE_OFFSET_M[0] and again.fix_stamp_s == 9 * FRAME_S
    new = mean.add(_fix(10 * FRAME_S, np.array([0.02, 0.0, 0.0])))
    assert math.isclose(new.dx_m, TRUE_OFFSET_M[0] + 0.02 / len(mean._fixes), abs_tol=1e-12)


def test_the_heading_offset_is_averaged_on_the_circle() -> None:
    mean = FixMean(NAV_MEAN_S)
    zero = np.zeros(3)
    mean.add(_fix(0.0, zero, math.pi - 0.01))
    out = mean.add(_fix(FRAME_S, zero, -math.pi + 0.03))
    # pi - 0.01 and -pi + 0.03 are 0.04 rad apart across the wrap: their mean is -pi + 0.01.
    assert math.isclose(out.dyaw_rad, -math.pi + 0.01, abs_tol=1e-9)

"""The floor's depth under the template from the stripe (a sloping floor with an object on it,
by hand), and the fusion of a noisy, biased DVL with outliers and the stripe's readings
against the true depth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.pipeline.altitude import (
    DVL_NOISE_M,
    TemplateDepthFusion,
    dvl_template_depth,
    laser_floor_depth,
)

DOWN = np.array([0.0, 0.0, 1.0])  # a level camera looking down: gravity along its axis


def stripe_on_floor(
    rng: np.random.Generator, *, x_m: float, slope_along: float, slope_across: float
) -> tuple[np.ndarray, float, float]:
    """Stripe points (N, 3) in the camera: a line on the floor at x = x_m, the floor
    z = 1 + slope_across x + slope_along y, an object 8-12 cm tall standing on a third of the
    stripe, 0.3 mm of noise; and (the floor's depth on the ray through (-0.3, -0.2, 1), the
    ray's floor point's signed distance from the stripe's line [m, along the floor, about
    the camera's x])."""
    y = np.linspace(-0.35, 0.35, 240)
    z = 1.0 + slope_across * x_m + slope_along * y
    on_object = np.abs(y - 0.05) < 0.12
    z = z - np.where(on_object, 0.08 + 0.04 * np.cos(8 * (y - 0.05)), 0.0)
    points = np.stack([np.full_like(y, x_m), y, z], axis=1)
    points += rng.normal(0.0, 0.0003, points.shape)
    m = np.array([-0.3, -0.2, 1.0])
    depth = 1.0 / (1.0 - slope_across * m[0] - slope_along * m[1])
    return points, depth, depth * m[0] - x_m


@pytest.mark.parametrize("x_m", [-0.28, 0.0, 0.25])
def test_the_stripe_gives_the_floor_depth_under_the_template(x_m: float) -> None:
    """A floor sloping 5 deg along the stripe: the line fit carries it to the template's ray
    exactly wherever the stripe is; the object on the stripe is left out."""
    points, depth, lateral = stripe_on_floor(
        np.random.default_rng(1), x_m=x_m, slope_along=math.tan(math.radians(5.0)), slope_across=0.0
    )
    reading = laser_floor_depth(points, DOWN, (-0.3, -0.2, 1.0))
    assert reading is not None
    assert reading.depth_m == pytest.approx(depth, abs=2e-4)
    assert reading.lateral_m == pytest.approx(lateral, abs=2e-3)
    assert reading.points < len(points) * 0.8  # the object's points are not floor


def test_a_slope_across_the_stripe_costs_the_slope_times_the_distance() -> None:
    slope = math.tan(math.radians(3.0))
    points, depth, lateral = stripe_on_floor(
        np.random.default_rng(2), x_m=0.25, slope_along=0.0, slope_across=slope
    )
    reading = laser_floor_depth(points, DOWN, (-0.3, -0.2, 1.0))
    assert reading is not None
    assert reading.lateral_m == pytest.approx(lateral, rel=0.03)  # where the ray meets it
    # The floor's depth where the stripe is, carried level to the template's ray.
    assert reading.depth_m - depth == pytest.approx(-slope * lateral, rel=0.1)


def test_too_few_floor_points_give_no_reading() -> None:
    assert laser_floor_depth(np.zeros((5, 3)) + (0, 0, 1), DOWN, (0.0, 0.0, 1.0)) is None


def test_the_dvls_range_is_carried_to_the_templates_ray() -> None:
    # A camera pitched 10 deg over a level floor 1 m below: its axis meets the floor at
    # 1 / cos(10 deg); the ray through (0.1, 0, 1) meets it where n . X = 1.
    a = math.radians(10.0)
    down = np.array([math.sin(a), 0.0, math.cos(a)])
    m = np.array([0.1, 0.0, 1.0])
    depth = dvl_template_depth(1.0 / math.cos(a), down, down, m)
    assert depth == pytest.approx(1.0 / (down @ m), abs=1e-12)
    assert dvl_template_depth(None, down, down, m) is None  # type: ignore[arg-type]


def test_the_fused_depth_beats_the_dvl_against_the_truth() -> None:
    """Ten seconds at 15 fps: the template's true depth heaves by 2 cm; the DVL (1 cm noise,
    held at 5 Hz, 1 % outliers of 0.1-2 times the altitude, and 3 cm short where its beams
    meet the object) and, on two frames in three, the stripe (1 mm noise, a 2 mm laser bias,
    and the floor's 3 deg slope across the stripe over its distance to the template) read
    it; the template's scale gives the depth ratio to 2e-4."""
    rng = np.random.default_rng(7)
    n = 150
    t = np.arange(n) / 15.0
    d0 = 0.96
    truth = d0 * (1.0 + 0.02 * np.sin(t / 2.0))
    rho = truth / d0 * (1.0 + rng.normal(0.0, 2e-4, n))
    dvl_samples = truth[::3] - 0.03 + rng.normal(0.0, 0.01, (n + 2) // 3)
    wild = rng.random(dvl_samples.size) < 0.01
    wild[5] = True  # at least one
    dvl_samples[wild] = truth[::3][wild] * rng.uniform(0.1, 2.0, int(wild.sum()))
    dvl = np.repeat(dvl_samples, 3)[:n]
    lateral = np.linspace(-0.5, 0.5, n)  # the stripe sweeps past the template
    laser = truth + 0.002 + math.tan(math.radians(3.0)) * lateral + rng.normal(0.0, 0.001, n)
    has_laser = rng.random(n) < 2 / 3
    fusion, dvl_only = TemplateDepthFusion(), TemplateDepthFusion()
    fused = np.empty(n)
    for k in range(n):
        fusion.add_dvl(dvl[k] / rho[k], DVL_NOISE_M / rho[k])
        dvl_only.add_dvl(dvl[k] / rho[k], DVL_NOISE_M / rho[k])
        if has_laser[k]:
            sigma = math.hypot(0.004, 0.02 * lateral[k])
            fusion.add_laser(laser[k] / rho[k], sigma / rho[k], lateral[k])
        fused[k] = fusion.estimate_m * rho[k]

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    dvl_error = rms(dvl - truth)
    assert dvl_error > 0.05  # the outliers
    # Once the stripe has passed the template (and at the end, for the whole scan).
    final = fusion.estimate_m * rho
    assert rms(final - truth) < 0.004
    assert rms(fused[n // 2 :] - truth[n // 2 :]) < 0.004
    assert rms(fused - truth) < dvl_error / 5
    # Its frame-to-frame noise is the scale ratio's, not the DVL's centimetre.
    assert float(np.std(np.diff(final - truth))) < 0.0005
    # The DVL alone: the outliers are gone, its bias stays.
    alone = dvl_only.estimate_m * rho
    assert rms(alone - truth) == pytest.approx(0.03, abs=0.006)

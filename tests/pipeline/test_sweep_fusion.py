"""A later sweep's registration refinement, floor residual, the turn's waypoints and the floor
template's predicted pose, against hand-made answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.pipeline.sweep_fusion import (
    MAX_SHIFT_M,
    arc_waypoints,
    floor_residual_mm,
    refine_registration,
    template_pose,
    transform_points,
)


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _T(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _scene(rng: np.random.Generator, spacing_m: float = 0.003) -> np.ndarray:
    """A floor 1 m below the camera (z along the optical axis) with a box on it: points of the
    floor and of the box's top and four sides, cam0 [m]."""
    g = np.arange(-0.15, 0.15, spacing_m)
    x, y = np.meshgrid(g, g)
    floor = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 1.0)])
    floor = floor[~((np.abs(floor[:, 0]) < 0.04) & (np.abs(floor[:, 1]) < 0.03))]
    h = np.arange(0.0, 0.04, spacing_m)
    top = floor[:0]
    bx, by = np.meshgrid(np.arange(-0.04, 0.04, spacing_m), np.arange(-0.03, 0.03, spacing_m))
    top = np.column_stack([bx.ravel(), by.ravel(), np.full(bx.size, 0.96)])
    sides = []
    for u in np.arange(-0.04, 0.04, spacing_m):
        for z in h:
            sides += [[u, -0.03, 1.0 - z], [u, 0.03, 1.0 - z]]
    for v in np.arange(-0.03, 0.03, spacing_m):
        for z in h:
            sides += [[-0.04, v, 1.0 - z], [0.04, v, 1.0 - z]]
    pts = np.concatenate([floor, top, np.array(sides)])
    return pts + rng.normal(0.0, 0.0002, pts.shape)


def test_refinement_undoes_a_small_error_the_surfaces_constrain() -> None:
    rng = np.random.default_rng(0)
    ref = _scene(rng)
    # The later sweep: the same surfaces from a camera turned half a turn and shifted, its
    # points in its own frame camk; the odometry's pose of it errs by 5 mm and 0.6 deg of
    # roll (a yaw this box's flanks, 8 cm apart, would hardly fix: the odometry's stays).
    T_true = _T(_rot("z", math.pi), [0.01, -0.02, 0.0])
    pts_camk = transform_points(np.linalg.inv(T_true), _scene(np.random.default_rng(1)))
    error = _T(_rot("x", 0.006), [0.004, -0.003, 0.002])
    reg = refine_registration(ref, pts_camk, error @ T_true)
    assert reg.refined and reg.reason is None
    # On the scene (a turn about an axis through it and a shift of the camera are much the
    # same for a scene this small, 1 m away): where the truth puts the points.
    before = transform_points(error @ T_true, pts_camk) - transform_points(T_true, pts_camk)
    after = transform_points(reg.T_cam0_camk, pts_camk) - transform_points(T_true, pts_camk)
    assert np.sqrt(np.mean(np.sum(before**2, axis=1))) > 0.008
    assert np.sqrt(np.mean(np.sum(after**2, axis=1))) < 0.0003
    assert reg.rms_mm is not None and reg.rms_mm < 0.5


def test_over_a_level_floor_alone_only_height_roll_and_pitch_move() -> None:
    g = np.arange(-0.2, 0.2, 0.004)
    x, y = np.meshgrid(g, g)
    floor = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 1.0)])
    T_init = _T(_rot("x", 0.01), [0.005, 0.007, 0.003])  # the truth is the identity
    reg = refine_registration(floor, floor, T_init)
    assert reg.refined
    moved = transform_points(reg.T_cam0_camk, floor)
    assert np.abs(moved[:, 2] - 1.0).max() < 1e-4  # back on the floor
    # Along the floor nothing constrains it: the odometry's x, y stay.
    assert reg.T_cam0_camk[:2, 3] == pytest.approx(T_init[:2, 3], abs=1e-3)


def test_a_large_correction_is_refused_and_the_odometry_kept() -> None:
    ref = _scene(np.random.default_rng(0))
    T_init = _T(np.eye(3), [0.0, 0.0, 0.008])
    reg = refine_registration(ref, ref, T_init, max_shift_m=0.005)
    assert not reg.refined and reg.shift_m > 0.005
    assert "mm" in (reg.reason or "")
    np.testing.assert_array_equal(reg.T_cam0_camk, T_init)
    assert MAX_SHIFT_M > 0.005


def test_no_overlap_no_registration_and_no_residual() -> None:
    ref = _scene(np.random.default_rng(0))
    far = ref + [1.0, 0.0, 0.0]
    reg = refine_registration(ref, far, np.eye(4))
    assert not reg.refined and "overlaps" in (reg.reason or "")
    assert floor_residual_mm(ref, far) is None


def test_the_floor_residual_is_the_rms_distance_to_the_floor() -> None:
    g = np.arange(-0.1, 0.1, 0.004)
    x, y = np.meshgrid(g, g)
    floor = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 1.0)])
    rng = np.random.default_rng(2)
    later = floor[::3] + [0.001, 0.001, 0.0]
    later[:, 2] += 0.002 * np.where(rng.random(len(later)) < 0.5, -1.0, 1.0)
    assert floor_residual_mm(floor, later) == pytest.approx(2.0, abs=1e-6)


def test_the_turn_keeps_its_fixed_point_in_place() -> None:
    o = np.array([0.77, 0.06])
    R = _rot("z", math.pi)[:2, :2]
    p = o - R @ o
    steps = arc_waypoints(float(p[0]), float(p[1]), math.pi)
    assert len(steps) == 18 and steps[-1] == (float(p[0]), float(p[1]), math.pi)
    for x, y, yaw in steps:
        # The object, at o in the start body frame, is at o in each waypoint's body frame.
        c, s = math.cos(yaw), math.sin(yaw)
        d = o - [x, y]
        np.testing.assert_allclose([c * d[0] + s * d[1], -s * d[0] + c * d[1]], o, atol=1e-12)
    assert arc_waypoints(0.1, -0.2, 0.05) == [(0.1, -0.2, 0.05)]


def test_the_template_pose_follows_the_camera() -> None:
    K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    n0, h0 = np.array([0.0, 0.0, 1.0]), 1.0  # a floor 1 m along the axis
    roi = (100, 60, 41, 41)  # centre (120, 80)
    assert template_pose(roi, K, n0, h0, np.eye(4)) == pytest.approx((120.0, 80.0, 0.0, 1.0))
    # The camera 0.1 m along +x and turned 90 deg about its axis, 0.2 m nearer the floor.
    T = _T(_rot("z", math.pi / 2), [0.1, 0.0, 0.2])
    x, y, theta, scale = template_pose(roi, K, n0, h0, T)
    P = np.array([(120 - 160) / 300.0, (80 - 120) / 300.0, 1.0])  # the centre's floor point
    q = np.linalg.inv(T)[:3, :3] @ P + np.linalg.inv(T)[:3, 3]
    assert (x, y) == pytest.approx(tuple((K @ (q / q[2]))[:2]))
    assert theta == pytest.approx(-math.pi / 2)
    assert scale == pytest.approx(1.0 / 0.8)

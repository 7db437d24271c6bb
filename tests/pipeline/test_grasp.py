"""Tests of grasp planning on synthetic clouds (floor plus a box) with hand-computed answers."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from server.config import load_config
from server.errors import InvalidInputError, PipelineError
from server.pipeline.grasp import (
    GraspConfig,
    crop_slab,
    estimate_floor_z,
    plan_grasp,
    remove_outliers,
    surface_clusters,
    voxel_downsample,
)
from server.pipeline.transforms import make_transform, quat_wxyz_to_matrix, rot_z

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
IMAGE = (640, 480)
# Camera 1 m over the floor looking straight down: image right = world +x, image down = world -y.
R_DOWN = np.diag([1.0, -1.0, -1.0])
T_WC = make_transform(R_DOWN, [0.8, 0.15, 1.0])
STEP = 0.005
# Voxels smaller than the 5 mm sample spacing: downsampling keeps every synthetic point.
FINE = GraspConfig(voxel_m=0.002)


def _grid(a: tuple[float, float], b: tuple[float, float]) -> tuple[npt.NDArray, npt.NDArray]:
    """Sample centres STEP apart, offset by STEP / 2 so none sits on a slab boundary."""
    ga = np.arange(a[0] + STEP / 2, a[1], STEP)
    gb = np.arange(b[0] + STEP / 2, b[1], STEP)
    A, B = np.meshgrid(ga, gb, indexing="ij")
    return A.ravel(), B.ravel()


def box_scene(
    size: tuple[float, float, float] = (0.3, 0.1, 0.12),
    centre_xy: tuple[float, float] = (0.8, 0.15),
    yaw_rad: float = 0.0,
    floor_z: float = 0.0,
) -> npt.NDArray[np.float64]:
    """(N, 3) world points of a floor patch and a box standing on it (top, four sides)."""
    lx, ly, h = size
    x, y = _grid((-0.4, 0.4), (-0.3, 0.3))
    outside = (np.abs(x) > lx / 2) | (np.abs(y) > ly / 2)
    parts = [np.column_stack((x[outside], y[outside], np.zeros(outside.sum())))]
    x, y = _grid((-lx / 2, lx / 2), (-ly / 2, ly / 2))
    parts.append(np.column_stack((x, y, np.full(x.size, h))))
    # Sides stop 5 mm under the top edge so the top face alone is the closest band.
    for along, fixed, sign in ((lx, ly, 1.0), (lx, ly, -1.0), (ly, lx, 1.0), (ly, lx, -1.0)):
        a, z = _grid((-along / 2, along / 2), (0.0, h - STEP))
        side = np.column_stack((a, np.full(a.size, sign * fixed / 2), z))
        parts.append(side if along == lx else side[:, [1, 0, 2]])
    local = np.vstack(parts)
    return local @ rot_z(yaw_rad).T + np.array([centre_xy[0], centre_xy[1], floor_z])


def _project(
    T_wc: npt.NDArray[np.float64], p_world: npt.ArrayLike, k: npt.NDArray[np.float64] = K
) -> npt.NDArray:
    p = (np.asarray(p_world, dtype=np.float64) - T_wc[:3, 3]) @ T_wc[:3, :3]
    uv = p @ k.T
    return uv[:2] / uv[2]


# ----------------------------------------------------------------------------- grasp frame


def test_grasp_across_a_box_matches_the_hand_computed_frame() -> None:
    # Clicks at v = 190 and 290 (u = 320): rays y_c/z_c = -0.1 and +0.1 in the plane x_c = 0.
    # Slab: world x in 0.8 +/- 0.015. Top points there: the 6 x 20 samples of the top at z 0.12,
    # depth 0.88, centred on (0.8, 0.15). Farthest: floor beside the box, depth 1.0, so h = 0.12,
    # gd = min(0.12, e = 0.05, floor limit 0.12 - 0.01 - 0.04 = 0.07) = 0.05 and CtG = (0, 0, 0.93).
    plan = plan_grasp(box_scene(), T_WC, K, IMAGE, (320, 190), (320, 290), FINE)
    np.testing.assert_allclose(plan.T_camera_grasp[:3, 3], [0.0, 0.0, 0.93], atol=1e-12)
    np.testing.assert_allclose(plan.T_camera_grasp[:3, :3], np.eye(3), atol=1e-15)  # Y = (0, 1, 0)
    np.testing.assert_allclose(plan.T_world_grasp[:3, 3], [0.8, 0.15, 0.07], atol=1e-12)
    # Z down, Y along image down = world -y, X = Y x Z = world +x.
    np.testing.assert_allclose(plan.T_world_grasp[:3, :3], R_DOWN, atol=1e-15)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, 0.07], atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(plan.quaternion_wxyz), R_DOWN, atol=1e-12)
    assert plan.depth_m == pytest.approx(0.05) and plan.depth_limit == "envelope"
    assert plan.height_m == pytest.approx(0.12)
    assert plan.floor_z_m == pytest.approx(0.0, abs=1e-12)
    assert plan.fingertip_clearance_m == pytest.approx(0.07 - 0.04)
    # Width: the top and the two long sides (y = 0.1 and 0.2) down to the fingertips at z 0.03.
    assert plan.width_m == pytest.approx(0.1, abs=1e-12)
    np.testing.assert_allclose(plan.closest_world, [0.8, 0.15, 0.12], atol=1e-12)
    assert plan.farthest_world[2] == pytest.approx(0.0, abs=1e-12)
    # In the slab: 6 columns of x; top 6 x 20, long sides 6 x 2 x 23, floor 6 x 2 x 10 beside.
    assert plan.points_used == 6 * 20 + 6 * 2 * 23 + 6 * 2 * 10
    assert plan.points_world.shape == (plan.points_used, 3)
    assert np.all(np.abs(plan.points_world[:, 0] - 0.8) < 0.015)


def test_oblique_clicks_with_non_square_pixels_set_y_from_du_fx_and_dv_fy() -> None:
    k = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    yaw = 0.6
    T_wc = make_transform(rot_z(yaw) @ R_DOWN, [0.8, 0.15, 1.0])
    # du = 60, dv = 80: (60 / 500, 80 / 400) = (0.12, 0.2), normalised (0.5145, 0.8575).
    p1, p2 = (290.0, 200.0), (350.0, 280.0)
    # The clicks' midpoint is the principal point, so the slab plane holds the optical axis,
    # which meets the middle of the box: slab, wedge and box top are symmetric about it and
    # c is on the axis. The rays at the top (+/-(0.054, 0.09) m) pass the box's edges, so the
    # floor is in the slab too and h = 0.1.
    cloud = box_scene(size=(0.12, 0.12, 0.1), centre_xy=(0.8, 0.15))
    plan = plan_grasp(cloud, T_wc, k, IMAGE, p1, p2, dataclasses.replace(FINE, max_opening_m=0.25))
    y = np.array([0.12, 0.2, 0.0]) / math.hypot(0.12, 0.2)
    x = np.array([y[1], -y[0], 0.0])  # Y x Z
    np.testing.assert_allclose(
        plan.T_camera_grasp[:3, :3], np.column_stack((x, y, [0, 0, 1])), atol=1e-12
    )
    np.testing.assert_allclose(plan.T_world_grasp, T_wc @ plan.T_camera_grasp, atol=1e-15)
    assert np.linalg.det(plan.T_world_grasp[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(plan.T_camera_grasp[:3, 3], [0.0, 0.0, 0.95], atol=1e-9)
    assert plan.height_m == pytest.approx(0.1) and plan.depth_m == pytest.approx(0.05)


def test_a_yawed_box_across_its_width_is_grasped_at_its_middle() -> None:
    yaw = math.radians(35.0)
    centre = (0.85, 0.1)
    cloud = box_scene(size=(0.3, 0.08, 0.15), centre_xy=centre, yaw_rad=yaw)
    across = rot_z(yaw)[:, 1]  # the box's short axis in the world
    top = np.array([*centre, 0.15])
    p1 = _project(T_WC, top - 0.07 * across)
    p2 = _project(T_WC, top + 0.07 * across)
    plan = plan_grasp(cloud, T_WC, K, IMAGE, p1, p2, FINE)
    np.testing.assert_allclose(plan.position, [*centre, 0.10], atol=2e-3)
    # The jaw closes along the box's short axis, pointing straight down.
    np.testing.assert_allclose(plan.T_world_grasp[:3, 1], across, atol=1e-9)
    np.testing.assert_allclose(plan.T_world_grasp[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    assert plan.width_m == pytest.approx(0.08, abs=0.006)


def test_the_floor_is_estimated_from_the_cloud() -> None:
    cloud = box_scene(floor_z=0.3)
    T_wc = make_transform(R_DOWN, [0.8, 0.15, 1.3])
    plan = plan_grasp(cloud, T_wc, K, IMAGE, (320, 190), (320, 290), FINE)
    assert plan.floor_z_m == pytest.approx(0.3)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, 0.37], atol=1e-12)
    # A few stray points under the floor do not move the estimate.
    stray = np.column_stack((np.full(20, 0.5), np.linspace(0.0, 0.3, 20), np.full(20, -0.5)))
    assert estimate_floor_z(np.vstack((cloud, stray))) == pytest.approx(0.3)


def test_outliers_in_the_slab_do_not_become_the_closest_point() -> None:
    stray = np.array([[0.8, 0.15, 0.3], [0.805, 0.13, 0.5]])  # floating specks above the box
    plan = plan_grasp(np.vstack((box_scene(), stray)), T_WC, K, IMAGE, (320, 190), (320, 290), FINE)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, 0.07], atol=1e-12)
    assert not np.any(plan.points_world[:, 2] > 0.13)


def test_the_depth_is_cut_to_keep_the_fingertips_over_the_floor() -> None:
    # A 0.08 m box: gd = 0.05 would put the tips at 0.03 - 0.04 < 0.01 over the floor;
    # limited to 0.08 - 0.01 - 0.04 = 0.03 they stop exactly at the clearance.
    plan = plan_grasp(
        box_scene(size=(0.3, 0.1, 0.08)), T_WC, K, IMAGE, (320, 190), (320, 290), FINE
    )
    assert plan.depth_limit == "floor"
    assert plan.depth_m == pytest.approx(0.03)
    assert plan.fingertip_clearance_m == pytest.approx(0.01)
    strict = dataclasses.replace(FINE, limit_depth_by_floor=False)
    with pytest.raises(PipelineError, match="fingertips would go below the floor") as info:
        plan_grasp(box_scene(size=(0.3, 0.1, 0.08)), T_WC, K, IMAGE, (320, 190), (320, 290), strict)
    assert info.value.code == "grasp_fingertips_below_floor"
    assert "0.020 m too low" in info.value.message


def test_a_low_object_fails_on_the_floor() -> None:
    # 0.055 m: the deepest grasp clear of the floor is 0.005 m, under the 0.01 m minimum.
    with pytest.raises(PipelineError, match="fingertips would go below the floor") as info:
        plan_grasp(box_scene(size=(0.3, 0.1, 0.055)), T_WC, K, IMAGE, (320, 190), (320, 290), FINE)
    assert info.value.code == "grasp_fingertips_below_floor"
    assert "0.005 m" in info.value.message


def test_a_negative_min_depth_lets_h_stop_above_a_low_object() -> None:
    # 0.03 m: keeping the tips 0.01 m up needs H 0.03 - 0.01 - 0.04 = -0.02 m "deep", i.e. 0.02 m
    # above the top; allowed down to -0.03, the tips take the object's lowest 0.02 m.
    low = box_scene(size=(0.3, 0.1, 0.03))
    lenient = dataclasses.replace(FINE, min_depth_m=-0.03)
    plan = plan_grasp(low, T_WC, K, IMAGE, (320, 190), (320, 290), lenient)
    assert plan.depth_limit == "floor"
    assert plan.depth_m == pytest.approx(-0.02)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, 0.05], atol=1e-12)
    assert plan.fingertip_clearance_m == pytest.approx(0.01)
    assert plan.width_m == pytest.approx(0.1)  # between the box's sides, top to fingertips
    # Not that far: the message says how deep it would have to go.
    with pytest.raises(PipelineError, match="fingertips would go below the floor") as info:
        plan_grasp(
            low,
            T_WC,
            K,
            IMAGE,
            (320, 190),
            (320, 290),
            dataclasses.replace(FINE, min_depth_m=-0.015),
        )
    assert "-0.020 m, under the -0.015 m minimum" in info.value.message
    # H may not rise so far that the fingertips miss the object altogether.
    with pytest.raises(InvalidInputError) as err:
        GraspConfig(min_depth_m=-0.04)
    assert err.value.message.startswith("GraspConfig.min_depth_m = -0.04 is invalid: must be above")


def test_an_object_wider_than_the_jaw_is_refused() -> None:
    cloud = box_scene(size=(0.3, 0.2, 0.12))
    # Rays at y_c/z_c = -0.15 and +0.15 cover the 0.2 m wide top at 0.88 m depth.
    with pytest.raises(PipelineError, match="0.200 m wide") as info:
        plan_grasp(cloud, T_WC, K, IMAGE, (320, 165), (320, 315), FINE)
    assert info.value.code == "grasp_too_wide"
    assert plan_grasp(
        cloud, T_WC, K, IMAGE, (320, 165), (320, 315), dataclasses.replace(FINE, max_opening_m=0.25)
    ).width_m == pytest.approx(0.2)


def test_too_few_points_in_the_slab_is_refused() -> None:
    cloud = box_scene()
    sparse = cloud[np.abs(cloud[:, 0] - 0.8) > 0.02]  # nothing scanned under the clicks
    with pytest.raises(PipelineError, match="too few points in the slab") as info:
        plan_grasp(sparse, T_WC, K, IMAGE, (320, 190), (320, 290), FINE)
    assert info.value.code == "grasp_too_few_points"
    with pytest.raises(PipelineError, match="1000 needed"):
        plan_grasp(
            cloud,
            T_WC,
            K,
            IMAGE,
            (320, 190),
            (320, 290),
            dataclasses.replace(FINE, min_points=1000),
        )


def test_clicks_on_the_floor_only_are_too_flat() -> None:
    with pytest.raises(PipelineError, match="flat") as info:
        plan_grasp(box_scene(), T_WC, K, IMAGE, (150, 150), (150, 250), FINE)
    assert info.value.code == "grasp_too_flat"


def test_a_camera_not_looking_down_is_refused() -> None:
    # Looking along world +x: image right = world -y, image down = world down.
    sideways = make_transform(
        np.column_stack(([0, -1, 0], [0, 0, -1], [1, 0, 0])), [0.0, 0.15, 0.06]
    )
    with pytest.raises(PipelineError, match="look down"):
        plan_grasp(box_scene(), sideways, K, IMAGE, (320, 190), (320, 290), FINE)


@pytest.mark.parametrize(
    "p1, p2, match",
    [
        ((320, 200), (320, 200), "p1 = .* and p2 = .* must be at least 1 px apart"),
        ((320, 200), (320.5, 200.5), "p1 = .* and p2"),
        ((640, 200), (320, 200), "p1 = .* is outside the 640x480 image"),
        ((320, 200), (320, -1), "p2 = .* is outside"),
        ((320, 200), (320, 480), "p2 = .* is outside"),
        ((320, 200, 1), (320, 250), "p1 must be a pixel"),
        ((math.nan, 200), (320, 250), "p1 must be a pixel"),
    ],
)
def test_bad_clicks_are_invalid_input(p1: tuple, p2: tuple, match: str) -> None:
    for call in (
        lambda: plan_grasp(box_scene(), T_WC, K, IMAGE, p1, p2),
        lambda: crop_slab(box_scene(), T_WC, K, IMAGE, p1, p2, 0.03),
    ):
        with pytest.raises(InvalidInputError, match=match):
            call()


def test_bad_slab_width_and_config_name_the_field() -> None:
    with pytest.raises(InvalidInputError, match="width_m"):
        plan_grasp(box_scene(), T_WC, K, IMAGE, (320, 190), (320, 290), width_m=0.0)
    with pytest.raises(InvalidInputError, match="GraspConfig.envelope_m"):
        GraspConfig(envelope_m=-0.05)
    with pytest.raises(InvalidInputError, match="GraspConfig.min_points"):
        GraspConfig(min_points=0)
    with pytest.raises(InvalidInputError, match="GraspConfig.floor_percentile"):
        GraspConfig(floor_percentile=80.0)


@pytest.mark.parametrize(
    "field, value, problem",
    [
        ("slab_width_m", 0.0, "must be > 0 and <= 0.5 m"),
        ("slab_width_m", "0.03", "must be > 0 and <= 0.5 m"),
        ("voxel_m", math.nan, "must be > 0 and <= 0.1 m"),
        ("top_band_m", -0.001, "must be in 0..0.1 m"),
        ("min_points", 20.5, "must be an integer in 1..100000"),
        ("outlier_min_neighbours", True, "must be an integer in 0..100"),
        ("floor_percentile", math.inf, "must be in 0..50 %"),
    ],
)
def test_config_refuses_a_bad_value_in_one_line(field: str, value: object, problem: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        GraspConfig(**{field: value})
    assert info.value.message == f"GraspConfig.{field} = {value!r} is invalid: {problem}"


def test_a_wider_slab_keeps_more_points() -> None:
    narrow = plan_grasp(box_scene(), T_WC, K, IMAGE, (320, 190), (320, 290), FINE, width_m=0.01)
    wide = plan_grasp(box_scene(), T_WC, K, IMAGE, (320, 190), (320, 290), FINE, width_m=0.05)
    assert narrow.points_used * 5 == wide.points_used  # 2 columns of x against 10
    np.testing.assert_allclose(narrow.T_world_grasp, wide.T_world_grasp, atol=1e-12)


# ----------------------------------------------------------------------------- slab, filters


def test_crop_slab_keeps_exactly_the_points_between_the_rays_near_their_plane() -> None:
    # Camera frame = world. Rays through v = 190 and 290 at u = 320: (0, -/+0.1, 1), plane x = 0.
    T = np.eye(4)
    points = np.array(
        [
            [0.014, 0.0, 1.0],  # 0 in: 14 mm from the plane
            [-0.014, 0.05, 0.8],  # 1 in
            [0.016, 0.0, 1.0],  # 2 out: 16 mm from the plane
            [0.0, 0.099, 1.0],  # 3 in: just inside ray 2
            [0.0, 0.101, 1.0],  # 4 out: past ray 2
            [0.0, -0.101, 1.0],  # 5 out: past ray 1
            [0.0, -0.0985, 0.995],  # 6 in: just inside ray 1
            [0.0, 0.0, -1.0],  # 7 out: behind the camera
            [0.0, 0.05, -1.0],  # 8 out: behind, between the rays' backward extensions
            [np.nan, 0.0, 1.0],  # 9 out: not a point
            [0.01, 0.29, 3.0],  # 10 in: far, y/z = 0.0967
            [0.0, 0.0, 0.0],  # 11 in: the camera centre is on both rays
        ]
    )
    idx = crop_slab(points, T, K, IMAGE, (320, 190), (320, 290), 0.03)
    assert idx.tolist() == [0, 1, 3, 6, 10, 11]
    # The order of the clicks does not matter.
    assert crop_slab(points, T, K, IMAGE, (320, 290), (320, 190), 0.03).tolist() == idx.tolist()


def test_crop_slab_agrees_with_an_angle_construction_on_random_clouds() -> None:
    rng = np.random.default_rng(8)
    for _ in range(20):
        yaw = rng.uniform(-math.pi, math.pi)
        T_wc = make_transform(rot_z(yaw) @ R_DOWN, [rng.uniform(-1, 1), rng.uniform(-1, 1), 1.0])
        p1 = rng.uniform([0, 0], IMAGE)
        p2 = rng.uniform([0, 0], IMAGE)
        width = rng.uniform(0.01, 0.1)
        cloud = T_wc[:3, 3] + rng.uniform([-0.8, -0.8, -1.2], [0.8, 0.8, 0.2], size=(4000, 3))
        idx = crop_slab(cloud, T_wc, K, IMAGE, p1, p2, width)
        # Independent: an orthonormal basis (a along ray 1, b in the plane, n), angles by atan2.
        p_cam = (cloud - T_wc[:3, 3]) @ T_wc[:3, :3]
        r1 = np.linalg.inv(K) @ [*p1, 1.0]
        r2 = np.linalg.inv(K) @ [*p2, 1.0]
        a = r1 / np.linalg.norm(r1)
        n = np.cross(r1, r2)
        n /= np.linalg.norm(n)
        b = np.cross(n, a)
        ray2_angle = math.atan2(r2 @ b, r2 @ a)
        angle = np.arctan2(p_cam @ b, p_cam @ a)
        expected = np.flatnonzero(
            (np.abs(p_cam @ n) <= width / 2) & (angle >= 0) & (angle <= ray2_angle)
        )
        assert idx.tolist() == expected.tolist()
        assert len(idx) > 0


def test_remove_outliers_drops_isolated_points_and_keeps_the_surface() -> None:
    x, y = _grid((0.0, 0.1), (0.0, 0.1))
    surface = np.column_stack((x, y, np.zeros(x.size)))
    specks = np.array([[0.05, 0.05, 0.05], [0.3, 0.0, 0.0], [0.2, 0.2, 0.2]])
    pair = np.array([[0.5, 0.5, 0.5], [0.503, 0.5, 0.5]])  # two neighbours are not three
    cloud = np.vstack((surface, specks, pair))
    kept = remove_outliers(cloud, radius_m=0.01, min_neighbours=3)
    assert kept.tolist() == list(range(len(surface)))
    assert remove_outliers(cloud, radius_m=0.01, min_neighbours=1).tolist() == [
        *range(len(surface)),
        len(cloud) - 2,
        len(cloud) - 1,
    ]
    assert remove_outliers(np.empty((0, 3)), 0.01, 3).shape == (0,)


def test_voxel_downsample_averages_each_voxel() -> None:
    points = np.array(
        [
            [0.001, 0.001, 0.001],
            [0.003, 0.002, 0.001],  # one voxel [0, 0.004)^3
            [0.005, 0.0, 0.0],  # the next along x
            [-0.001, 0.0, 0.0],  # negative side: its own voxel
        ]
    )
    out = voxel_downsample(points, 0.004)
    np.testing.assert_allclose(out, [[-0.001, 0.0, 0.0], [0.002, 0.0015, 0.001], [0.005, 0.0, 0.0]])
    cloud = np.random.default_rng(2).uniform(0.0, 0.1, size=(5000, 3))
    down = voxel_downsample(cloud, 0.01)
    assert len(down) == len(np.unique(np.floor(cloud / 0.01), axis=0)) and len(down) <= 1000
    np.testing.assert_allclose(down.mean(axis=0), cloud.mean(axis=0), atol=2e-3)


# ----------------------------------------------------------------------------- the jaw itself


def test_jaw_defaults_match_the_robot_model() -> None:
    """fingertip_reach_m and max_opening_m against the MJCF's fingers, through MuJoCo."""
    model = mujoco.MjModel.from_xml_path(str(load_config().robot.description_path))
    data = mujoco.MjData(model)
    corners = np.array(
        [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
    )
    reach, gaps = [], {}
    for opening in np.linspace(-0.35, 0.75, 23):
        data.qpos[:] = 0.0
        data.qpos[model.joint("vehicle_z").qposadr[0]] = 1.35
        data.qpos[model.joint("JawOpening").qposadr[0]] = opening
        data.qpos[model.joint("JawMimic").qposadr[0]] = opening
        mujoco.mj_kinematics(model, data)
        hand = data.site("hand")
        R_wh = hand.xmat.reshape(3, 3)
        tips = []
        for name in ("finger1", "finger2"):
            geom = data.geom(name)
            box = geom.xpos + (corners * model.geom(name).size) @ geom.xmat.reshape(3, 3).T
            in_hand = (box - hand.xpos) @ R_wh  # (8, 3) corners in H
            reach.append(in_hand[:, 2].max())
            tips.append(in_hand[in_hand[:, 2] > in_hand[:, 2].max() - 0.013])
        # Gap between the fingers' inner faces along Y at their tips.
        gaps[round(float(opening), 3)] = (
            tips[0][:, 1].min() - tips[1][:, 1].max()
            if tips[0][:, 1].mean() > 0
            else tips[1][:, 1].min() - tips[0][:, 1].max()
        )
    config = GraspConfig()
    assert max(reach) == pytest.approx(config.fingertip_reach_m, abs=2e-3)
    assert gaps[0.75] > config.max_opening_m
    assert gaps[0.0] == pytest.approx(
        0.07 + 2 * 0.002, abs=1e-3
    )  # hinges 0.07 apart, faces 2 mm out


def test_a_clump_of_strays_over_the_object_does_not_set_the_depth() -> None:
    # Twenty strays 16 cm over the box top, each within 1 cm of the others: the radius filter
    # keeps them all (each has neighbours), but as a patch they are a speck next to the box.
    rng = np.random.default_rng(4)
    clump = np.array([0.8, 0.15, 0.28]) + rng.uniform(-0.006, 0.006, size=(20, 3))
    cloud = np.vstack((box_scene(), clump))
    plan = plan_grasp(cloud, T_WC, K, IMAGE, (320, 190), (320, 290), FINE)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, 0.07], atol=1e-12)
    assert not np.any(plan.points_world[:, 2] > 0.13)
    # Without the patch rule the clump is the top: the grasp would close on water.
    loose = dataclasses.replace(FINE, cluster_min_points=1, cluster_min_fraction=0.0)
    assert plan_grasp(cloud, T_WC, K, IMAGE, (320, 190), (320, 290), loose).position[2] > 0.2


def test_surface_clusters_keep_the_big_patches_only() -> None:
    rng = np.random.default_rng(0)
    xs, ys = np.meshgrid(np.arange(0, 0.2, 0.01), np.arange(0, 0.1, 0.01))
    sheet = np.column_stack((xs.ravel(), ys.ravel(), np.zeros(xs.size)))  # 200 points, 1 cm apart
    second = sheet[:60] + [0.0, 0.0, 0.5]  # 60 points, far from the first: a patch of its own
    speck = rng.uniform(0, 0.005, size=(5, 3)) + [0.1, 0.05, 0.3]
    points = np.vstack((sheet, second, speck))
    kept = surface_clusters(points, 0.015, 12)
    assert kept.tolist() == list(range(len(sheet) + len(second)))
    # A fraction of all points: the 60-point patch is 22 % of the 265 points.
    kept = surface_clusters(points, 0.015, 12, min_fraction=0.3)
    assert kept.tolist() == list(range(len(sheet)))
    assert surface_clusters(np.zeros((0, 3)), 0.015, 12).size == 0

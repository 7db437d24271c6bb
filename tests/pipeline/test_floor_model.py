"""The floor under a grasp on a sloping, rippled seabed (`floor_model`, used by the depth limit
and the approach check): the floor's own slope and ripples are floor, a rock is an obstacle.

The synthetic seabed: z = tan(5 deg) (y - 0.15) + 0.0075 cos(2 pi (x - 0.8) / 0.15), a 5 deg
slope rising along world +y and sand ripples 1.5 cm from crest to trough whose crest runs
along y through x = 0.8, sampled every 2.5 mm over x 0.575..1.025 and y 0.04..0.26. A box 0.3 x 0.07 m, its top
level at z = 0.09, stands on it centred on (0.8, 0.15); the camera looks straight down from
1 m over that point, so the clicks' slab is world x = 0.8 +/- half its width.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest

from server.config import Config, load_config
from server.errors import PipelineError
from server.pipeline.floor_model import FloorModel, fit_floor
from server.pipeline.grasp import GraspConfig, PreparedCloud, crop_slab, plan_grasp
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import approach_vehicle_poses, check_approach, plan_grasp_motion
from server.pipeline.transforms import make_transform

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
IMAGE = (640, 480)
T_WC = make_transform(np.diag([1.0, -1.0, -1.0]), [0.8, 0.15, 1.0])
SLOPE = math.tan(math.radians(5.0))
RIPPLE_M = 0.0075  # half the crest-to-trough height
WAVELENGTH_M = 0.10
CREST_Y = 0.235  # a crest under the uphill finger's open tip, a node 0.06 m from the centre
STEP = 0.005
TOP_Z = 0.09
# Tips 0.06 m either side of the grasp centre: on the centres of the heightfield's cells
# (their edges 0.02 m apart from the cloud's lowest x 0.575 and y 0.04).
GRASP = dataclasses.replace(GraspConfig(), max_opening_m=0.12)


def seabed_z(x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The synthetic seabed's z at world x, y [m]."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return np.asarray(
        SLOPE * (y - 0.15) + RIPPLE_M * np.cos(2.0 * math.pi * (y - CREST_Y) / WAVELENGTH_M),
        np.float64,
    )


def seabed_scene(
    top_z: float = TOP_Z, rock: tuple[float, float, float, float] | None = None
) -> npt.NDArray[np.float64]:
    """(N, 3) world points of the seabed, the box (top and sides, down to the seabed) and an
    optional rock (x, y, height, radius [m]): a dome over the seabed, sampled every 2.5 mm."""
    lx, ly = 0.3, 0.07
    fine = STEP / 2
    gx, gy = np.meshgrid(0.575 + fine * np.arange(181), 0.04 + fine * np.arange(89), indexing="ij")
    x, y = gx.ravel(), gy.ravel()
    out = (np.abs(x - 0.8) > lx / 2) | (np.abs(y - 0.15) > ly / 2)
    parts = [np.column_stack((x[out], y[out], seabed_z(x[out], y[out])))]
    along_x = 0.8 - lx / 2 + STEP / 2 + STEP * np.arange(round(lx / STEP))
    along_y = 0.15 - ly / 2 + STEP / 2 + STEP * np.arange(round(ly / STEP))
    tx, ty = np.meshgrid(along_x, along_y, indexing="ij")
    parts.append(np.column_stack((tx.ravel(), ty.ravel(), np.full(tx.size, top_z))))
    sides = [(a, 0.15 + s * ly / 2) for a in along_x for s in (-1, 1)]
    sides += [(0.8 + s * lx / 2, a) for a in along_y for s in (-1, 1)]
    for sx, sy in sides:
        zs = np.arange(float(seabed_z(sx, sy)) + STEP / 2, top_z - STEP, STEP)
        parts.append(np.column_stack((np.full(zs.size, sx), np.full(zs.size, sy), zs)))
    if rock is not None:
        cx, cy, h, r = rock
        g = np.arange(-r, r + 1e-9, 0.0025)
        rx, ry = (a.ravel() for a in np.meshgrid(cx + g, cy + g, indexing="ij"))
        d = np.hypot(rx - cx, ry - cy)
        k = d <= r
        dome = h * np.sqrt(1.0 - (d[k] / r) ** 2)
        parts.append(np.column_stack((rx[k], ry[k], seabed_z(rx[k], ry[k]) + dome)))
    return np.vstack(parts)


def _pixel(p_world: npt.ArrayLike) -> npt.NDArray[np.float64]:
    p = (np.asarray(p_world, dtype=np.float64) - T_WC[:3, 3]) @ T_WC[:3, :3]
    uv = p @ K.T
    return np.asarray(uv[:2] / uv[2], np.float64)


# Clicks across the box's narrow side, at its top: the jaw closes along world y.
P1 = _pixel([0.8, 0.09, TOP_Z])
P2 = _pixel([0.8, 0.21, TOP_Z])


def test_the_floor_model_follows_the_slope_and_the_ripples() -> None:
    points = seabed_scene()
    model = fit_floor(points, float(np.percentile(points[:, 2], 5.0)))
    # Where the seabed is seen, 4 cm or more from the box, the model is within the error of
    # a 2 cm cell's median on the steepest flank: (2 pi 0.0075 / 0.10 + tan 5 deg) 0.01 =
    # 5.6 mm at a cell's edge; under the 10 mm clearance, so no seabed point is an obstacle.
    x, y = points[:, 0], points[:, 1]
    seabed = np.abs(points[:, 2] - seabed_z(x, y)) < 1e-12
    clear = seabed & ((np.abs(x - 0.8) > 0.19) | (np.abs(y - 0.15) > 0.075))
    err = model.over(points[clear])
    assert np.abs(err).max() < 0.0057
    assert np.median(np.abs(err)) < 0.0015
    # The box's top stands 7 cm and more over it.
    assert model.over(points[points[:, 2] == TOP_Z]).min() > 0.07
    # One height (the cloud's 5th percentile) leaves the uphill seabed 2.5 cm over it.
    assert (points[seabed, 2] - np.percentile(points[:, 2], 5.0)).max() > 0.025


def test_a_level_floor_is_the_level_plane_and_nothing_more() -> None:
    x, y = (a.ravel() for a in np.meshgrid(np.arange(0.0, 0.5, 0.005), np.arange(0.0, 0.5, 0.005)))
    floor = np.column_stack((x, y, np.full(x.size, -0.2)))
    post = np.column_stack((np.full(20, 0.25), np.full(20, 0.25), np.linspace(-0.2, 0.0, 20)))
    model = fit_floor(np.vstack((floor, post)), -0.2)
    np.testing.assert_allclose(model.plane, [0.0, 0.0, -0.2], atol=1e-12)
    assert model.relief.size == 0
    assert FloorModel.level(-0.2).height_at(np.array([3.0, -1.0])) == pytest.approx(-0.2)


def _robot() -> tuple[Config, RobotKinematics, VehicleArmIK]:
    config = load_config()
    return (
        config,
        RobotKinematics.from_robot(config.robot),
        VehicleArmIK.from_robot(config.robot, config.ik),
    )


def test_a_box_on_a_rippled_slope_plans_with_the_depth_from_the_local_floor() -> None:
    config, kinematics, ik = _robot()
    points = seabed_scene()
    prepared = PreparedCloud.of(points, T_WC, GRASP.floor_percentile)
    # A 2 cm slab: the seabed 1..1.5 cm across from the fingers is outside it.
    planned = plan_grasp_motion(
        points,
        T_WC,
        K,
        IMAGE,
        P1,
        P2,
        0.02,
        (0.8, 0.15, 1.2, 0.0),
        ik=ik,
        kinematics=kinematics,
        grasp=GRASP,
        approach=config.execution,
        prepared=prepared,
    )
    plan = planned.plan
    # The floor under the jaw is the highest of the floor model at the centre (under the box,
    # unseen: the plane, about 0) and at the tips 0.06 m either side: uphill, on the ripple's
    # node, tan(5 deg) 0.06 + 0 = 0.005249 m (downhill, in a trough: -0.0124 m). gd = min(h,
    # e = 0.05, floor limit 0.09 - 0.005249 - 0.01 - 0.04 = 0.034751) = 0.034751 m; the
    # median of the tip's 2 cm cell on the ripple's flank is within 1 mm of it.
    floor_under = SLOPE * 0.06
    assert plan.floor_z_m == pytest.approx(floor_under, abs=1e-3)
    assert plan.depth_limit == "floor"
    assert plan.depth_m == pytest.approx(TOP_Z - floor_under - 0.05, abs=1e-3)
    np.testing.assert_allclose(plan.position, [0.8, 0.15, TOP_Z - plan.depth_m], atol=1e-9)
    assert plan.fingertip_clearance_m == pytest.approx(0.01, abs=1e-9)
    # The same path against one floor height (the cloud's 5th percentile, -0.0129 m) takes
    # the seabed beside the open uphill fingertip (the crest, 0.014 m) for an obstacle.
    slab = crop_slab(points, T_WC, K, IMAGE, P1, P2, 0.02)
    path = approach_vehicle_poses(
        planned.T_world_grasp,
        planned.ik.q_vehicle,
        config.execution.pregrasp_offset_m,
        config.execution.approach_steps,
    )
    with pytest.raises(PipelineError, match="scanned points outside the grasp slab"):
        check_approach(
            points,
            slab,
            prepared.floor_z_m,
            path,
            planned.ik.arm_joints,
            planned.jaw_open_rad,
            kinematics=kinematics,
            floor_clearance_m=GRASP.floor_clearance_m,
            approach=config.execution,
        )
    # With the floor model the same check passes.
    check_approach(
        points,
        slab,
        prepared.floor,
        path,
        planned.ik.arm_joints,
        planned.jaw_open_rad,
        kinematics=kinematics,
        floor_clearance_m=GRASP.floor_clearance_m,
        approach=config.execution,
    )


def test_a_rock_beside_the_box_on_the_slope_is_still_an_obstacle() -> None:
    config, kinematics, ik = _robot()
    # A rock 3 cm high, 1.5 cm in radius, 1.5 cm across (x) from the downhill finger's way
    # down, 3 cm from the box: outside the 2 cm slab, 1 cm from the finger, it stands more
    # than 2 cm over the seabed.
    points = seabed_scene(rock=(0.815, 0.07, 0.03, 0.015))
    with pytest.raises(PipelineError, match=r"scanned points outside the grasp slab, \d+ mm over"):
        plan_grasp_motion(
            points,
            T_WC,
            K,
            IMAGE,
            P1,
            P2,
            0.02,
            (0.8, 0.15, 1.2, 0.0),
            ik=ik,
            kinematics=kinematics,
            grasp=GRASP,
            approach=config.execution,
        )


def test_the_fingertips_below_the_floor_check_takes_the_floor_under_the_uphill_tip() -> None:
    # A lower box, top at 0.058: the deepest grasp that keeps the tips 0.01 m over the floor
    # under the uphill tip is 0.058 - 0.005249 - 0.01 - 0.04 = 0.002751 m, under the 0.01 m
    # minimum (the cell's median within 1 mm). One floor height (the 5th percentile, -0.0129
    # m) would have let it go 0.0209 m deep, the uphill tip 1.3 cm into the seabed.
    low = seabed_scene(top_z=0.058)
    p1, p2 = _pixel([0.8, 0.09, 0.058]), _pixel([0.8, 0.21, 0.058])
    with pytest.raises(PipelineError, match="fingertips would go below the floor") as info:
        plan_grasp(low, T_WC, K, IMAGE, p1, p2, GRASP)
    deepest = float(info.value.message.split("keeps them clear is ")[1].split(" m")[0])
    assert deepest == pytest.approx(0.058 - SLOPE * 0.06 - 0.05, abs=1e-3)
    # A top 1.5 cm higher plans, 0.073 - 0.005249 - 0.05 = 0.017751 m deep.
    higher = seabed_scene(top_z=0.073)
    p1, p2 = _pixel([0.8, 0.09, 0.073]), _pixel([0.8, 0.21, 0.073])
    plan = plan_grasp(higher, T_WC, K, IMAGE, p1, p2, GRASP)
    assert plan.depth_limit == "floor"
    assert plan.depth_m == pytest.approx(0.073 - SLOPE * 0.06 - 0.05, abs=1e-3)

"""The approach check (`planning.check_approach`) decides which scanned points are an obstacle
surface only for the points the links come near; it must refuse and pass exactly as filtering
the whole cloud first (`remove_outliers`) would, with the same count in its reason."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial import cKDTree

from server.config import load_config
from server.errors import PipelineError
from server.pipeline.grasp import remove_outliers
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import approach_vehicle_poses, check_approach, link_points
from server.pipeline.transforms import make_transform


def _reference(
    points, slab, floor_z, path, arm, jaw, kinematics, floor_clearance, approach
) -> str | None:
    """The check as written before: every obstacle point filtered, then one tree of them."""
    others = np.ones(len(points), dtype=bool)
    others[slab] = False
    others &= points[:, 2] > floor_z + floor_clearance
    obstacles = points[others]
    obstacles = obstacles[
        remove_outliers(obstacles, approach.obstacle_radius_m, approach.obstacle_min_neighbours)
    ]
    tree = cKDTree(obstacles) if len(obstacles) else None
    for q_vehicle in path:
        pts, names = link_points(kinematics, q_vehicle, arm, jaw)
        if tree is not None:
            hits = tree.query_ball_point(pts, approach.link_clearance_m, return_length=True)
            if np.any(hits > 0):
                return f"{names[int(np.flatnonzero(hits > 0)[0])]} through {int(hits.sum())} "
    return None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_lazy_surface_test_refuses_and_passes_as_the_eager_one(seed: int) -> None:
    config = load_config()
    kinematics = RobotKinematics.from_robot(config.robot)
    ik = VehicleArmIK.from_robot(config.robot, config.ik)
    approach = config.execution
    # G 6 cm over the floor, jaw down.
    T_G = make_transform(np.diag([1.0, -1.0, -1.0]), [0.8, 0.12, 0.06])
    result = ik.solve(T_G, 0.0, q_vehicle_seed=(0.0, 0.0, 1.35, 0.0))
    assert result.converged
    jaw = kinematics.jaw_value_for_opening(0.06 + approach.jaw_margin_m)
    path = approach_vehicle_poses(
        T_G, result.q_vehicle, approach.pregrasp_offset_m, approach.approach_steps
    )
    # Around the fingers' way down: a dense patch (a surface), sparse specks (spines, noise),
    # and the floor; the slab is some of the points.
    rng = np.random.default_rng(seed)
    fingers = np.concatenate([link_points(kinematics, q, result.arm_joints, jaw)[0] for q in path])
    centre = fingers[rng.integers(len(fingers))]
    patch = centre + rng.normal(0.0, 0.006, size=(rng.integers(0, 80), 3))
    specks = fingers[rng.integers(len(fingers), size=30)] + rng.normal(0.0, 0.01, size=(30, 3))
    floor = np.column_stack(
        (rng.uniform(0.6, 1.0, 500), rng.uniform(-0.1, 0.3, 500), np.zeros(500))
    )
    points: npt.NDArray[np.float64] = np.vstack((patch, specks, floor))
    slab = np.sort(rng.choice(len(points), size=len(points) // 5, replace=False))
    args = (points, slab, 0.0, path, result.arm_joints, jaw)
    expected = _reference(*args, kinematics, config.grasp.floor_clearance_m, approach)
    if expected is None:
        check_approach(
            *args,
            kinematics=kinematics,
            floor_clearance_m=config.grasp.floor_clearance_m,
            approach=approach,
        )
    else:
        with pytest.raises(PipelineError) as refused:
            check_approach(
                *args,
                kinematics=kinematics,
                floor_clearance_m=config.grasp.floor_clearance_m,
                approach=approach,
            )
        assert expected in refused.value.message, (expected, refused.value.message)

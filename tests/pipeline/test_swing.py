"""The arm's swing to its grasp posture (`planning.swing_configurations`,
`planning.staging_vehicle_pose`): each joint at its own speed, and the vehicle raised over the
pre-grasp by the least step at which the swept forearm and fingers clear the scanned surfaces
(hand-placed obstacles on the swing's own path, checked against a brute-force distance)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from server.config import load_config
from server.errors import PipelineError
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import (
    SWING_RAISE_MAX_M,
    SWING_RAISE_STEP_M,
    approach_vehicle_poses,
    descent_vehicle_poses,
    link_points,
    staging_vehicle_pose,
    swing_configurations,
)
from server.pipeline.transforms import make_transform

CONFIG = load_config()
# The arm at the end of the default sweep (elbow raised), jaw closed: where a plan finds it.
SCAN_END = dict(zip(CONFIG.robot.joint_names, (0.0, 0.2, 2.0, 0.0, 0.0), strict=True))


def test_each_joint_moves_at_its_own_speed_and_stops_at_its_goal() -> None:
    start, goal, speeds = {"a": 0.0, "b": 0.0}, {"a": 1.0, "b": -0.2}, {"a": 1.0, "b": 0.1}
    path = swing_configurations(start, goal, speeds)
    # The longest travel (1 rad) every 0.02 rad: 51 samples over the 2 s that b needs.
    assert len(path) == 51
    assert path[0] == start and path[-1] == goal
    half = path[25]  # t = 1 s: a has just arrived, b is half way
    assert half["a"] == pytest.approx(1.0) and half["b"] == pytest.approx(-0.1)
    assert all(q["a"] == 1.0 for q in path[25:])
    np.testing.assert_allclose([q["b"] for q in path], -0.1 * np.linspace(0.0, 2.0, 51))
    assert swing_configurations(goal, goal, speeds) == [goal]


def _setup():
    kinematics = RobotKinematics.from_robot(CONFIG.robot)
    ik = VehicleArmIK.from_robot(CONFIG.robot, CONFIG.ik)
    approach = CONFIG.execution
    # G 6 cm over the floor, jaw down.
    T_G = make_transform(np.diag([1.0, -1.0, -1.0]), [0.8, 0.12, 0.06])
    result = ik.solve(T_G, 0.0, q_vehicle_seed=(0.0, 0.0, 1.35, 0.0))
    assert result.converged
    jaw_name = CONFIG.robot.jaw_joint
    goal = {**result.arm_joints, jaw_name: kinematics.jaw_value_for_opening(0.07)}
    pre = approach_vehicle_poses(
        T_G, result.q_vehicle, approach.pregrasp_offset_m, approach.approach_steps
    )[0]
    speeds = {n: approach.arm_speed_fraction * CONFIG.robot.max_speed[n] for n in goal}
    swept = np.concatenate(
        [
            link_points(
                kinematics, pre, {n: v for n, v in q.items() if n != jaw_name}, q[jaw_name]
            )[0]
            for q in swing_configurations(SCAN_END, goal, speeds)
        ]
    )
    return kinematics, approach, pre, goal, speeds, swept


def _stage(points: npt.NDArray[np.float64], kinematics, approach, pre, goal, speeds):
    return staging_vehicle_pose(
        points,
        0.0,
        pre,
        SCAN_END,
        goal,
        speeds,
        kinematics=kinematics,
        floor_clearance_m=CONFIG.grasp.floor_clearance_m,
        approach=approach,
    )


def _floor(rng: np.random.Generator) -> npt.NDArray[np.float64]:
    return np.column_stack(
        (rng.uniform(0.5, 1.1, 3000), rng.uniform(-0.2, 0.4, 3000), np.zeros(3000))
    )


def test_a_clear_swing_stays_at_the_pregrasp_height() -> None:
    kinematics, approach, pre, goal, speeds, _ = _setup()
    points = _floor(np.random.default_rng(0))
    assert _stage(points, kinematics, approach, pre, goal, speeds) == pre


def test_the_vehicle_rises_by_the_least_step_that_clears_a_surface_on_the_swing() -> None:
    kinematics, approach, pre, goal, speeds, swept = _setup()
    rng = np.random.default_rng(1)
    # A dense patch (an amphora's belly) 4 cm across, where the swing sweeps the fingers at the
    # pre-grasp height, in the middle of the swing: its lowest link point there.
    middle = swept[len(swept) // 3 : 2 * len(swept) // 3]
    centre = middle[np.argmin(middle[:, 2])]
    assert centre[2] > 0.05  # over the floor: an obstacle, not floor
    patch = centre + rng.uniform(-0.02, 0.02, size=(400, 3))
    staged = _stage(np.vstack((_floor(rng), patch)), kinematics, approach, pre, goal, speeds)
    assert staged[:2] == pre[:2] and staged[3] == pre[3]
    raised = staged[2] - pre[2]
    assert raised > 0.0

    def clear(dz: float) -> bool:
        d = np.linalg.norm(swept[:, None, :] + [0.0, 0.0, dz] - patch[None, :, :], axis=2)
        return bool(d.min() > approach.link_clearance_m)

    # The least multiple of the step that clears it, by brute force.
    assert clear(raised)
    assert not clear(raised - SWING_RAISE_STEP_M)
    assert raised == pytest.approx(round(raised / SWING_RAISE_STEP_M) * SWING_RAISE_STEP_M)


def test_a_swing_that_no_height_clears_is_refused() -> None:
    kinematics, approach, pre, goal, speeds, swept = _setup()
    rng = np.random.default_rng(2)
    # A column (a standing pipe) around the swing's lowest point, taller than the raise.
    centre = swept[np.argmin(swept[:, 2])]
    column = centre + np.column_stack(
        (
            rng.uniform(-0.02, 0.02, 3000),
            rng.uniform(-0.02, 0.02, 3000),
            rng.uniform(0.0, SWING_RAISE_MAX_M + 0.1, 3000),
        )
    )
    with pytest.raises(PipelineError, match="cannot swing to its grasp posture"):
        _stage(np.vstack((_floor(rng), column)), kinematics, approach, pre, goal, speeds)


def test_the_descent_from_the_staging_height_is_checked_every_15_mm() -> None:
    pre = (0.5, -0.2, 1.30, 0.4)
    poses = descent_vehicle_poses((0.5, -0.2, 1.36, 0.4), pre)
    # From the staging pose down to (not including) the pre-grasp, the approach's first pose.
    np.testing.assert_allclose(
        poses, [(0.5, -0.2, z, 0.4) for z in (1.36, 1.345, 1.33, 1.315)], atol=1e-12
    )
    assert descent_vehicle_poses(pre, pre) == []

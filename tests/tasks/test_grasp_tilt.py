"""The execution on a tilting vehicle: the plan's vehicle is level, a floating one trims under
the arm's weight, and at the arm's reach a degree or two of pitch swings H by centimetres.
The arm's correction solves for the level vehicle's equivalent target, the approach shifts the
vehicle by the tilt's swing of H, and the console's own H (`hand_in_world`) takes the
navigation's attitude. Known answers from the forward kinematics of the arm5e-g500."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from server.config import load_config
from server.drivers.base import RobotState
from server.pipeline.kinematics import HAND_FRAME, RobotKinematics
from server.pipeline.pose import Pose
from server.tasks.grasp import GraspTask, hand_in_world, level_equivalent_target

CONFIG = load_config()
ROBOT = CONFIG.robot
TILTED = Pose(0.3, -0.2, 1.4, 0.7, roll=math.radians(1.5), pitch=math.radians(-2.5))
LEVEL = Pose(TILTED.x, TILTED.y, TILTED.z, TILTED.yaw)


@pytest.fixture(scope="module")
def kinematics() -> RobotKinematics:
    return RobotKinematics.from_robot(ROBOT)


def _arm(kinematics: RobotKinematics) -> dict[str, float]:
    """A grasp-like posture: the scan posture with the shoulder and elbow down."""
    q = dict(ROBOT.postures.scan)
    return {n: float(q.get(n, 0.0)) for n in ROBOT.joint_names}


def _T_body_hand(kinematics: RobotKinematics, joints: dict[str, float]) -> np.ndarray:
    return kinematics.frame_poses(kinematics.configuration((0.0, 0.0, 0.0, 0.0), joints))[
        HAND_FRAME
    ]


def _state(vehicle: Pose, joints: dict[str, float]) -> RobotState:
    return RobotState(0.0, vehicle, joints)


def test_the_console_s_hand_takes_the_vehicle_s_roll_and_pitch(kinematics: RobotKinematics) -> None:
    joints = _arm(kinematics)
    T_bh = _T_body_hand(kinematics, joints)
    tilted = hand_in_world(kinematics, _state(TILTED, joints))
    np.testing.assert_allclose(tilted, (TILTED.as_matrix() @ T_bh)[:3, 3], atol=1e-12)
    # A level vehicle's H is the one the kinematic chain gives for (x, y, z, yaw).
    level = hand_in_world(kinematics, _state(LEVEL, joints))
    q = kinematics.configuration((LEVEL.x, LEVEL.y, LEVEL.z, LEVEL.yaw), joints)
    np.testing.assert_array_equal(level, kinematics.frame_poses(q)[HAND_FRAME][:3, 3])
    np.testing.assert_allclose(level, (LEVEL.as_matrix() @ T_bh)[:3, 3], atol=1e-12)
    # Why it matters: these 1.5 and 2.5 degrees move H by centimetres at the arm's reach.
    assert np.linalg.norm(tilted - level) > 0.02


def test_the_level_equivalent_target_is_where_the_same_joints_put_h_on_a_level_vehicle(
    kinematics: RobotKinematics,
) -> None:
    joints = _arm(kinematics)
    T_bh = _T_body_hand(kinematics, joints)
    # G where these joints put H on the tilted vehicle: a level vehicle's arm solving for
    # the equivalent target finds the same joints, so the target must be their level H.
    T_G = TILTED.as_matrix() @ T_bh
    np.testing.assert_allclose(
        level_equivalent_target(T_G, TILTED), LEVEL.as_matrix() @ T_bh, atol=1e-12
    )
    # A level vehicle's target is G itself.
    assert level_equivalent_target(T_G, LEVEL) is T_G


def test_the_approach_shift_is_the_tilt_s_swing_of_h(kinematics: RobotKinematics) -> None:
    joints = _arm(kinematics)
    arm = {n: joints[n] for n in ROBOT.arm_joints}
    task = SimpleNamespace(_navigation_mean=lambda: TILTED, _kinematics=kinematics)
    shift = GraspTask._tilt_shift(task, arm)  # type: ignore[arg-type]
    swing = hand_in_world(kinematics, _state(TILTED, joints)) - hand_in_world(
        kinematics, _state(LEVEL, joints)
    )
    np.testing.assert_allclose(shift, swing, atol=1e-12)
    # The vehicle moved back by it puts the tilted H where the level plan had it.
    moved = Pose(LEVEL.x - shift[0], LEVEL.y - shift[1], LEVEL.z - shift[2], LEVEL.yaw,
                 roll=TILTED.roll, pitch=TILTED.pitch)  # fmt: skip
    np.testing.assert_allclose(
        hand_in_world(kinematics, _state(moved, joints)),
        hand_in_world(kinematics, _state(LEVEL, joints)),
        atol=1e-12,
    )
    level_task = SimpleNamespace(_navigation_mean=lambda: LEVEL, _kinematics=kinematics)
    assert not GraspTask._tilt_shift(level_task, arm).any()  # type: ignore[arg-type]

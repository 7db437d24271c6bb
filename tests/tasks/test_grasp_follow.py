"""The arm's drift correction keeps H on G frame by frame until the jaw has closed: a floating
vehicle's station keeping on a noisy navigation wanders by a centimetre over seconds, and a
single re-solve of the arm from the pose before it leaves the hand off by as much. Known
answers from the forward kinematics of the arm5e-g500: the vehicle is moved along a scripted
wander and H is measured where the joints the correction holds put it."""

from __future__ import annotations

import math
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pytest

from server.config import load_config
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import HAND_FRAME, RobotKinematics
from server.pipeline.pose import Pose
from server.tasks.grasp import CORRECTION_RESOLVE_M, GraspTask, hand_in_world

CONFIG = load_config()
ROBOT = CONFIG.robot
START = Pose(0.3, -0.2, 1.4, 0.7, roll=math.radians(0.4), pitch=math.radians(-0.9))
FRAMES = 90  # 6 s at 15 fps


def _wander(k: int) -> Pose:
    """The vehicle at frame k: about a centimetre around START over a 4 s period, and its
    pitch by 0.3 deg (the trim the arm's moves shift)."""
    phase = 2.0 * math.pi * k / 60.0
    return Pose(
        START.x + 0.008 * math.sin(phase),
        START.y + 0.006 * math.cos(phase) - 0.006,
        START.z + 0.004 * math.sin(2.0 * phase),
        START.yaw + 0.004 * math.sin(phase),
        roll=START.roll,
        pitch=START.pitch + math.radians(0.3) * math.sin(phase),
    )


Setup = tuple[RobotKinematics, VehicleArmIK, dict[str, float], np.ndarray]


@pytest.fixture(scope="module")
def setup() -> Setup:
    kinematics = RobotKinematics.from_robot(ROBOT)
    ik = VehicleArmIK.from_robot(ROBOT, CONFIG.ik)
    # A grasp-like posture, every joint clear of its limits, and G where it puts H from START.
    arm = {"Slew": 0.3, "Shoulder": 0.7, "Elbow": 1.0, "JawRotate": 0.2}
    q = kinematics.configuration((START.x, START.y, START.z, START.yaw), arm)
    T_G = START.as_matrix() @ np.linalg.solve(
        Pose(START.x, START.y, START.z, START.yaw).as_matrix(),
        kinematics.frame_poses(q)[HAND_FRAME],
    )
    return kinematics, ik, arm, T_G


def _hand_error_m(
    kinematics: RobotKinematics, vehicle: Pose, arm: dict[str, float], T_G: np.ndarray
) -> float:
    joints = {n: 0.0 for n in ROBOT.joint_names} | arm
    state = SimpleNamespace(vehicle=vehicle, joints=joints)
    return float(np.linalg.norm(hand_in_world(kinematics, state) - T_G[:3, 3]))  # type: ignore[arg-type]


def _task(
    setup: Setup,
    vehicle_now: Callable[[], Pose],
    send: Callable[[dict[str, float]], dict[str, float]],
) -> SimpleNamespace:
    """What `GraspTask._follow_with_arm` reads of a task, at the plan's joints."""
    kinematics, ik, arm, T_G = setup
    return SimpleNamespace(
        _arm_held=dict(arm),
        _arm_error_m=math.inf,
        T_G=T_G,
        _kinematics=kinematics.copy(),
        ik=ik,
        robot=ROBOT,
        _vehicle_now=vehicle_now,
        _arm_targets=send,
    )


def test_the_arm_follows_the_wandering_vehicle_and_holds_h_on_g(setup: Setup) -> None:
    kinematics, ik, arm, T_G = setup
    now = [START]
    # The arm is quick beside the vehicle: each frame it reaches what it was sent.
    task = _task(
        setup, lambda: now[0], lambda joints: {n: float(joints[n]) for n in ROBOT.arm_joints}
    )
    # The joints START's plan gave put H on G there exactly.
    assert _hand_error_m(kinematics, START, arm, T_G) < 1e-9
    followed, fixed = [], []
    for k in range(FRAMES):
        now[0] = _wander(k)
        GraspTask._follow_with_arm(task)  # type: ignore[arg-type]
        err = _hand_error_m(kinematics, now[0], task._arm_held, T_G)
        # The console's own figure is H's distance with the joints it holds.
        assert task._arm_error_m == pytest.approx(err, abs=2e-4)
        followed.append(err)
        fixed.append(_hand_error_m(kinematics, now[0], arm, T_G))
    # Held at the first frame's joints, the hand wanders with the vehicle by about a
    # centimetre; followed, it keeps within the re-solve threshold of G on every frame.
    assert max(fixed) > 0.009
    assert max(followed) <= CORRECTION_RESOLVE_M + 1e-4
    assert np.median(followed) < 0.5 * CORRECTION_RESOLVE_M


def test_a_hand_already_on_g_is_not_moved(setup: Setup) -> None:
    arm = setup[2]
    sent: list[dict[str, float]] = []

    def send(joints: dict[str, float]) -> dict[str, float]:
        sent.append(dict(joints))
        return dict(joints)

    task = _task(setup, lambda: START, send)
    GraspTask._follow_with_arm(task)  # type: ignore[arg-type]
    assert sent == [] and task._arm_held == arm
    assert task._arm_error_m < 1e-9

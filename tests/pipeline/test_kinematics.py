"""Robot geometry read from the arm5e-g500 package's description: joint limits through
pinocchio, link and finger sizes from the MJCF itself, checked against the numbers written
in that file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.config import load_config
from server.errors import InvalidInputError
from server.pipeline.kinematics import RobotKinematics
from server.robot.model import read_description


@pytest.fixture(scope="module")
def kin() -> RobotKinematics:
    return RobotKinematics.from_robot(load_config().robot)


def test_joint_limits_are_the_mjcf_ranges(kin: RobotKinematics) -> None:
    # <joint name="Elbow" range="0 2.153">, Slew -0.549..1.571, JawOpening -0.35..0.75.
    assert kin.joint_limits("Elbow") == pytest.approx((0.0, 2.153))
    assert kin.joint_limits("Slew") == pytest.approx((-0.549, 1.571))
    assert kin.joint_limits("JawOpening") == pytest.approx((-0.35, 0.75))
    # The parse without a model gives the same ranges as pinocchio's model of the file.
    desc = read_description(kin.robot.description_path)
    for name in ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"):
        j = desc.joints[name]
        assert (j.lower, j.upper) == pytest.approx(kin.joint_limits(name))
        assert j.type == "revolute"
    with pytest.raises(InvalidInputError, match="unknown joint 'Wrist': allowed Slew"):
        kin.joint_limits("Wrist")


def test_link_and_finger_sizes_are_the_mjcf_geoms(kin: RobotKinematics) -> None:
    # The fingers: boxes of half size 0.055 0.02 0.006 at x 0.055 from their hinges (0.11 m
    # long), hinged +/-0.035 m off the wrist axis with the boxes 0.008 m further out: inner
    # faces 2 (0.035 + 0.008 - 0.006) apart. The mimic finger (jaw2) follows JawOpening.
    assert kin.jaw is not None
    assert kin.jaw.finger_length_m == pytest.approx(0.11)
    assert kin.jaw.parallel_gap_m == pytest.approx(0.074)
    assert kin.finger_bodies == ("jaw1", "jaw2")
    # The bodies the Elbow moves: the forearm, the wrist and the fingers.
    assert kin.link_bodies == ("part3", "part4_base", "jaw1", "jaw2")
    # Opening = gap + 2 L sin(q): fully open (0.75 rad) 0.074 + 0.22 sin 0.75 m.
    assert kin.jaw_opening_m(0.75) == pytest.approx(0.074 + 0.22 * math.sin(0.75))
    q = kin.jaw_value_for_opening(0.12)
    assert kin.jaw_opening_m(q) == pytest.approx(0.12)
    # Clipped to parallel below and to the package's `open` above.
    assert kin.jaw_value_for_opening(0.01) == 0.0
    assert kin.jaw_value_for_opening(1.0) == pytest.approx(0.75)


def test_a_copy_shares_model_and_robot_not_scratch_data(kin: RobotKinematics) -> None:
    other = kin.copy()
    assert other.model is kin.model and other.robot is kin.robot and other.data is not kin.data
    joints = {"Slew": 0.1, "Shoulder": 0.3, "Elbow": 1.2, "JawRotate": 0.2, "JawOpening": 0.3}
    segs = kin.link_segments_camera(joints)
    for (a, b, r), (a2, b2, r2) in zip(segs, other.link_segments_camera(joints), strict=True):
        np.testing.assert_array_equal(a, a2)
        np.testing.assert_array_equal(b, b2)
        assert r == r2
    # The capsules are the MJCF geoms plus the silhouette margin: the forearm's capsule
    # (0.03 + 0.03), the laser housing box (half sizes 0.03 0.025 0.04: along z, radius
    # hypot(0.03, 0.025), + 0.03), the wrist's cylinder (0.04 + 0.03), the fingers' boxes
    # (hypot(0.02, 0.006) + 0.025), each finger 0.11 m long.
    radii = [r for _, _, r in segs]
    finger = math.hypot(0.02, 0.006) + 0.025
    assert radii == pytest.approx(
        [0.06, math.hypot(0.03, 0.025) + 0.03, 0.07, finger, finger, 0.07]
    )
    # The palm: the wrist (part4_base) to the hand site, 0.14 m, as thick as the wrist.
    assert np.linalg.norm(segs[5][1] - segs[5][0]) == pytest.approx(0.14)
    assert np.linalg.norm(segs[3][1] - segs[3][0]) == pytest.approx(0.11)
    assert np.linalg.norm(segs[0][1] - segs[0][0]) == pytest.approx(math.hypot(0.32, 0.077))


def test_the_mimic_finger_follows_the_jaw(kin: RobotKinematics) -> None:
    q = kin.configuration((0.0, 0.0, 1.0, 0.0), {"JawOpening": 0.4})
    mimic = kin.model.idx_qs[kin.model.getJointId("JawMimic")]
    assert q[mimic] == pytest.approx(0.4)


@pytest.mark.parametrize("roll, pitch", [(0.0, 0.0), (0.0, 0.05), (-0.04, 0.0), (0.03, -0.02)])
def test_camera_range_from_the_dvl_altitude_is_hand_computed(
    kin: RobotKinematics, roll: float, pitch: float
) -> None:
    # robot.xml: camera at (0.75, 0.15, -0.36) looking along -z of the hull, DVL at
    # (0.55, -0.1, -0.38). Over a level floor the camera is h + R[2] . (cam - dvl) high, and
    # its axis, R (0, 0, -1), meets the floor after that height over -R[2, 2].
    h = 1.0
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    row_z = np.array([-sp, cp * sr, cp * cr])  # the world z row of Ry(pitch) Rx(roll)
    height = h + row_z @ np.array([0.2, 0.25, 0.02])
    expected = height / (cp * cr)
    assert kin.camera_range_m(h, roll, pitch) == pytest.approx(expected, abs=1e-12)


def test_camera_range_needs_an_altitude(kin: RobotKinematics) -> None:
    assert kin.camera_range_m(None, 0.0, 0.0) is None
    assert kin.camera_range_m(math.nan, 0.0, 0.0) is None

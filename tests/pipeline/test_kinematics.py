"""Robot geometry read from config/robot.xml: joint limits through pinocchio, link and finger
sizes from the MJCF itself, checked against the numbers written in that file."""

from __future__ import annotations

import numpy as np
import pytest

from server.config import CONFIG_DIR
from server.errors import InvalidInputError
from server.pipeline.kinematics import RobotKinematics, mjcf_joint_ranges, robot_geometry


@pytest.fixture(scope="module")
def kin() -> RobotKinematics:
    return RobotKinematics.from_mjcf(CONFIG_DIR / "robot.xml")


def test_joint_limits_are_the_mjcf_ranges(kin: RobotKinematics) -> None:
    # <joint name="Elbow" range="0 2.153">, Slew -0.549..1.571, JawOpening -0.35..0.75.
    assert kin.joint_limits_rad("Elbow") == pytest.approx((0.0, 2.153))
    assert kin.joint_limits_rad("Slew") == pytest.approx((-0.549, 1.571))
    assert kin.jaw_open_max_rad == pytest.approx(0.75)
    assert kin.jaw_closed_min_rad == pytest.approx(-0.35)
    # The parse without a model gives the same ranges as pinocchio's model of the file.
    ranges = mjcf_joint_ranges(CONFIG_DIR / "robot.xml")
    for name in ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"):
        assert ranges[name] == pytest.approx(kin.joint_limits_rad(name))
    with pytest.raises(InvalidInputError, match="unknown joint 'Wrist': allowed Slew"):
        kin.joint_limits_rad("Wrist")


def test_link_and_finger_sizes_are_the_mjcf_geoms(kin: RobotKinematics) -> None:
    # part3's capsule size="0.03", part4_base's cylinder size="0.04"; the fingers: boxes of half
    # size 0.055 0.02 0.006 at x 0.055 from their hinges (0.11 m long), hinged +/-0.035 m off the
    # wrist axis with the boxes 0.008 m further out: inner faces 2 (0.035 + 0.008 - 0.006) apart.
    assert kin.link_radius_m("part3") == pytest.approx(0.03)
    assert kin.link_radius_m("part4_base") == pytest.approx(0.04)
    assert kin.finger_length_m == pytest.approx(0.11)
    assert kin.finger_parallel_gap_m == pytest.approx(0.074)
    assert robot_geometry().finger_half_width_m == pytest.approx(0.02)
    assert robot_geometry().housing_half_size_m == pytest.approx(0.04)
    with pytest.raises(InvalidInputError, match="no round link on body 'jaw1'"):
        kin.link_radius_m("jaw1")


def test_a_copy_shares_model_and_geometry_not_scratch_data(kin: RobotKinematics) -> None:
    other = kin.copy()
    assert (
        other.model is kin.model and other.geometry is kin.geometry and other.data is not kin.data
    )
    # Built from the model alone it takes config/robot.xml's geometry: the same capsules.
    joints = {"Slew": 0.1, "Shoulder": 0.3, "Elbow": 1.2, "JawRotate": 0.2, "JawOpening": 0.3}
    plain = RobotKinematics(kin.model).link_segments_camera(joints)
    for (a, b, r), (a2, b2, r2) in zip(kin.link_segments_camera(joints), plain, strict=True):
        np.testing.assert_array_equal(a, a2)
        np.testing.assert_array_equal(b, b2)
        assert r == r2
    # The capsules: the links' radii plus the silhouette margin (0.06 forearm, 0.07 wrist,
    # 0.045 fingers, 0.07 the laser housing), fingers 0.11 m long.
    radii = [r for _, _, r in plain]
    assert radii == pytest.approx([0.06, 0.07, 0.045, 0.045, 0.07])
    assert np.linalg.norm(plain[2][1] - plain[2][0]) == pytest.approx(0.11)

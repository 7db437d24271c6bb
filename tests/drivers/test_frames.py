"""The wire's frames carry the whole attitude: roll and pitch survive ENU and NED round trips,
and a tilted ENU / FLU pose has the NED / FRD angles marine navigation would report."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from server.pipeline.pose import Pose
from server.pipeline.transforms import quat_wxyz_to_xyzw, wrap_angle
from server.ros._frames import pose_from_wire, pose_to_wire


@pytest.mark.parametrize("frames", ["enu", "ned"])
def test_a_tilted_pose_round_trips_through_the_wire(frames: str) -> None:
    rng = np.random.default_rng(11)
    for _ in range(300):
        x, y, z = rng.uniform(-50, 50, 3)
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-1.5, 1.5)
        pose = Pose(x, y, z, yaw, roll=roll, pitch=pitch)
        back = pose_from_wire(*pose_to_wire(pose, frames), frames)  # type: ignore[arg-type]
        np.testing.assert_allclose(back.as_matrix(), pose.as_matrix(), atol=1e-9)
        for u, v in ((back.roll, roll), (back.pitch, pitch), (back.yaw, yaw)):
            assert abs(wrap_angle(u - v)) < 1e-9


def test_ned_angles_of_a_tilted_enu_pose() -> None:
    # ENU / FLU (roll r, pitch p, yaw y) is NED / FRD (r, -p, pi/2 - y): the same roll, the nose
    # up where FLU's pitch turns it down, and headings measured from north, clockwise.
    r, p, y = 0.1, 0.2, 0.7
    _, q_wxyz = pose_to_wire(Pose(0.0, 0.0, 0.0, y, roll=r, pitch=p), "ned")
    yaw_ned, pitch_ned, roll_ned = Rotation.from_quat(quat_wxyz_to_xyzw(q_wxyz)).as_euler("ZYX")
    assert (roll_ned, pitch_ned, yaw_ned) == pytest.approx((r, -p, math.pi / 2 - y), abs=1e-12)
    # And the other way: a NED report of that attitude reads back as the ENU pose.
    q_ned = Rotation.from_euler("ZYX", [math.pi / 2 - y, -p, r]).as_quat()  # xyzw
    back = pose_from_wire([0.0, 0.0, 0.0], np.roll(q_ned, 1), "ned")
    assert (back.roll, back.pitch, back.yaw) == pytest.approx((r, p, y), abs=1e-12)


def test_a_level_pose_stays_level_on_the_wire() -> None:
    # Roll and pitch come back as +0.0 (not -0.0), so a level vehicle reads back equal.
    for frames in ("enu", "ned"):
        pose = Pose(1.0, 2.0, -3.0, 0.4)
        back = pose_from_wire(*pose_to_wire(pose, frames), frames)  # type: ignore[arg-type]
        assert (back.roll, back.pitch) == (0.0, 0.0)
        assert back.distance_to(pose) == pytest.approx((0.0, 0.0), abs=1e-12)

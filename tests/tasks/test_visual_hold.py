"""`VisualHold`: the vehicle held where the reference frame saw it, by the floor tracker's
camera pose, against a navigation that drifts. Hand-computed answers for a downward camera
(optical frame Rx(pi) of the hull's) on a vehicle heading +90 deg."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.pipeline.pose import Pose
from server.tasks.station_keeping import NAV_MEAN_S, RESEND_M
from server.tasks.visual_hold import VisualHold

FRAME_S = 1.0 / 15.0
NAV0 = Pose(2.0, -1.0, -30.0, math.pi / 2)


class _Driver:
    """Records the vehicle setpoints sent (the one part of a driver the hold uses)."""

    def __init__(self) -> None:
        self.sent: list[Pose] = []

    def send_vehicle_setpoint(self, pose: Pose) -> Pose:
        self.sent.append(pose)
        return pose


def _camera_mount() -> np.ndarray:
    """VMC: the camera 0.3 m ahead and 0.2 m under the hull's origin, looking down (its x the
    hull's x, its y the hull's -y, its z the hull's -z)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (0.3, 0.0, -0.2)
    return T


def _camera_moved(dx: float, dy: float, dyaw: float = 0.0) -> np.ndarray:
    """0Mt of a camera moved by (dx, dy) [m] in cam0 and turned by `dyaw` [rad] about its
    optical axis."""
    T = np.eye(4)
    c, s = math.cos(dyaw), math.sin(dyaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (dx, dy)
    return T


def _hold() -> tuple[VisualHold, _Driver]:
    driver = _Driver()
    return VisualHold(driver, _camera_mount(), NAV0, 0.0), driver  # type: ignore[arg-type]


def test_a_still_camera_holds_the_vehicle_where_the_drifted_navigation_says_it_is() -> None:
    hold, driver = _hold()
    drifted = Pose(NAV0.x + 0.04, NAV0.y - 0.03, NAV0.z + 0.01, NAV0.yaw + 0.02)
    for k in range(20):
        hold.update(np.eye(4), k * FRAME_S, drifted)
    # The camera has not moved: the vehicle is where it was, and the navigation reads it
    # `drifted`, so that is the setpoint that keeps it there.
    target = driver.sent[-1]
    np.testing.assert_allclose(
        (target.x, target.y, target.z, target.yaw),
        (drifted.x, drifted.y, drifted.z, drifted.yaw),
        atol=1e-12,
    )
    assert hold.offset is not None
    np.testing.assert_allclose(
        (hold.offset.dx_m, hold.offset.dy_m, hold.offset.dz_m, hold.offset.dyaw_rad),
        (-0.04, 0.03, -0.01, -0.02),
        atol=1e-12,
    )


def test_a_camera_that_moved_sends_the_vehicle_back_by_as_much() -> None:
    hold, driver = _hold()
    # 1 cm along the camera's x and 2 cm along its y: along the hull's x and -y, which at a
    # heading of +90 deg are the world's +y and +x: the vehicle moved (+0.02, +0.01, 0).
    for k in range(20):
        hold.update(_camera_moved(0.01, 0.02), k * FRAME_S, NAV0)
    target = driver.sent[-1]
    np.testing.assert_allclose(
        (target.x, target.y, target.z, target.yaw),
        (NAV0.x - 0.02, NAV0.y - 0.01, NAV0.z, NAV0.yaw),
        atol=1e-12,
    )


def test_a_camera_turned_about_its_axis_turns_the_vehicle_back() -> None:
    hold, driver = _hold()
    # The optical axis points down: a turn of +0.05 rad about it is the hull's -0.05 rad yaw.
    for k in range(20):
        hold.update(_camera_moved(0.0, 0.0, 0.05), k * FRAME_S, NAV0)
    assert driver.sent[-1].yaw == pytest.approx(NAV0.yaw + 0.05, abs=1e-12)


def test_setpoints_are_resent_only_when_the_hold_moves_them() -> None:
    hold, driver = _hold()
    k = 0
    for k in range(20):
        hold.update(np.eye(4), k * FRAME_S, NAV0)
    assert hold.setpoints == len(driver.sent) == 1
    # A 5 mm step of the navigation moves the window's mean by 5 mm / n per frame: resent
    # once the mean has moved more than RESEND_M from the last setpoint, and settled at the
    # step once the window holds only the new fixes.
    step = Pose(NAV0.x + 0.005, NAV0.y, NAV0.z, NAV0.yaw)
    n_window = math.floor(NAV_MEAN_S / FRAME_S) + 1
    for j in range(1, 3 * n_window):
        hold.update(np.eye(4), (k + j) * FRAME_S, step)
    assert 1 < hold.setpoints <= 1 + math.ceil(0.005 / RESEND_M)
    assert abs(driver.sent[-1].x - step.x) <= RESEND_M

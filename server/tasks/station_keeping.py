"""The vehicle's station-keeping setpoint as the tasks drive it: how long the navigation is
averaged for to say where the vehicle is, and when a moved target is worth sending again."""

from __future__ import annotations

from server.drivers.base import RobotDriver
from server.pipeline.pose import Pose

# The navigation's mean over this much robot time is what counts as the vehicle's pose (a real
# INS's white noise would keep single samples from settling) [s].
NAV_MEAN_S = 0.5
# A setpoint that follows an estimate is sent again once the estimate moves it by more than
# these [m, rad].
RESEND_M = 0.001
RESEND_RAD = 0.001


def send_if_moved(driver: RobotDriver, target: Pose, sent: Pose | None) -> Pose | None:
    """Send `target` unless it is within `RESEND_M` / `RESEND_RAD` of the setpoint `sent` last;
    returns what was sent, None when nothing was."""
    if sent is not None:
        d, dyaw = target.distance_to(sent)
        if d <= RESEND_M and dyaw <= RESEND_RAD:
            return None
    return driver.send_vehicle_setpoint(target)

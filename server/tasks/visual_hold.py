"""Station keeping on the camera: the vehicle held where it was at a reference frame by the
floor tracker's camera pose relative to that frame, not by the navigation.

A dive's navigation drifts by centimetres a minute, and station keeping on it carries the
vehicle along, over the laser calibration's sweeps (about 100 s of robot time) further than
the fit can take (`calibration.max_motion_m`). Each tracked frame gives the vehicle's pose in
the reference frame's world (the navigation's pose at that frame); its offset from the
navigation at the same instant, averaged over `NAV_MEAN_S`, is how far the navigation has
drifted since, and the setpoint is the reference pose moved by it. What the hold cannot take
out is the station keeping's own: its lag behind a moving setpoint, the current's gusts, the
arm's reaction on the hull.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from server.drivers.base import RobotDriver
from server.pipeline.pose import Pose
from server.pipeline.relocalisation import FixMean, Relocalisation
from server.tasks.station_keeping import NAV_MEAN_S, send_if_moved


class VisualHold:
    """Holds the vehicle at `navigation0`, the navigation's pose (with the IMU's roll and
    pitch) at the reference frame, whose camera is cam0.

    Args:
        driver: the robot, whose vehicle setpoint this sends.
        T_vehicle_camera: (4, 4) VMC, the camera's mount on the hull.
        navigation0: the navigation's pose at the reference frame (world [m, rad]).
        reference_stamp_s: the reference frame's robot time [s].
    """

    def __init__(
        self,
        driver: RobotDriver,
        T_vehicle_camera: npt.ArrayLike,  # noqa: N803
        navigation0: Pose,
        reference_stamp_s: float,
    ) -> None:
        self.driver = driver
        self.reference_stamp_s = float(reference_stamp_s)
        T_vc = np.asarray(T_vehicle_camera, dtype=np.float64)
        self.T_world_cam0 = navigation0.as_matrix() @ T_vc
        self.T_camera_vehicle = np.linalg.inv(T_vc)
        # Station keeping holds the heading; roll and pitch are the vehicle's own.
        self.goal = Pose(navigation0.x, navigation0.y, navigation0.z, navigation0.yaw)
        self._mean = FixMean(NAV_MEAN_S)
        self.sent: Pose | None = None
        # Setpoints sent, and the latest offset (visual minus navigation) the hold used.
        self.setpoints = 0
        self.offset: Relocalisation | None = None

    def update(
        self,
        T_cam0_camt: npt.ArrayLike,  # noqa: N803
        stamp_s: float,
        navigation: Pose,
    ) -> Pose | None:
        """One tracked frame: the camera at `T_cam0_camt` (4, 4) in cam0 [m] at robot time
        `stamp_s` [s], the navigation's pose then. Sends the setpoint when the hold moved it by
        more than `RESEND_M` / `RESEND_RAD`; returns the setpoint sent, None when none was."""
        T = self.T_world_cam0 @ np.asarray(T_cam0_camt, dtype=np.float64) @ self.T_camera_vehicle
        self.offset = self._mean.add(Relocalisation.fix(Pose.from_matrix(T), navigation, stamp_s))
        sent = send_if_moved(self.driver, self.offset.to_navigation(self.goal), self.sent)
        if sent is None:
            return None
        self.sent = sent
        self.setpoints += 1
        return sent

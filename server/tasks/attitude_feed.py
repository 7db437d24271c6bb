"""The IMU's roll and pitch for a reconstructor, from the driver's state history: the window
before a sweep's first frame, then each frame's new samples (each sample handed over once)."""

from __future__ import annotations

import math

import numpy as np

from server.drivers.base import RobotDriver
from server.pipeline.attitude import ATTITUDE_WINDOW_S, AttitudeSamples

# A vehicle whose roll and pitch stay within this at the first frame is level (a 4-DOF
# vehicle, the ideal sim): its scan keeps the 4-DOF motion [rad].
LEVEL_RAD = 1e-9


class AttitudeFeed:
    """The samples of one driver's IMU, robot time; `until_s` [s] is the newest one given."""

    def __init__(self, driver: RobotDriver) -> None:
        self.driver = driver
        self.until_s = -math.inf

    def between(self, since_s: float, stamp_s: float) -> AttitudeSamples:
        """The roll and pitch [rad] of the driver's states stamped in (since_s, stamp_s]."""
        states = [
            s
            for s in self.driver.states_between(since_s, stamp_s)
            if since_s < s.stamp_s <= stamp_s
        ]
        if states:
            self.until_s = max(self.until_s, states[-1].stamp_s)
        return AttitudeSamples(
            np.array([s.stamp_s for s in states], dtype=np.float64),
            np.array([[s.vehicle.roll, s.vehicle.pitch] for s in states], dtype=np.float64).reshape(
                -1, 2
            ),
        )

    def before(self, stamp_s: float) -> AttitudeSamples | None:
        """The record over the window before a sweep's first frame at `stamp_s`, for its
        reconstructor: None for a level vehicle (a 4-DOF motion), or with no record."""
        samples = self.between(stamp_s - ATTITUDE_WINDOW_S, stamp_s)
        if len(samples.stamps_s) == 0 or np.abs(samples.roll_pitch_rad).max() <= LEVEL_RAD:
            return None
        return samples

    def since_last(self, stamp_s: float) -> AttitudeSamples:
        """The samples after the newest one given, up to `stamp_s`."""
        return self.between(self.until_s, stamp_s)

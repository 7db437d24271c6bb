"""The vehicle's navigation estimate: a DVL-aided INS that is exact at reset and then drifts.

World frame z up, REP 103 angles (`Pose`). The estimate is updated at `rate_hz` on the robot
clock: update k happens at t_k = k / rate_hz [s] after the reset (t_0 = 0, where the error is
zero). At each later update the error is

- white noise, drawn afresh: N(0, white_position_m) on x, y and z (z from a depth sensor has
  nothing else), N(0, white_angle_deg) on yaw;
- a velocity bias b, drawn once per seed, N(0, velocity_bias_mps) along each horizontal body
  axis (a DVL's scale and alignment errors), integrated in the world frame through the true
  heading: about b t after t seconds at a steady heading;
- a random walk on x, y and yaw whose standard deviation reaches `walk_position_m_per_min` and
  `walk_yaw_deg_per_min` after 60 s and grows as sqrt(t).

Roll and pitch are the IMU's: the true angles plus N(0, imu_angle_noise_deg) at each update.
Between updates the estimate is the truth plus the latest update's error (the INS integrates
the motion between the aiding fixes). The draws come from their own stream,
`default_rng([seed, NAVIGATION_STREAM])`, nine normals per update in a fixed order, so the
same seed and the same motion give the same estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.drivers.sim.config import NavigationConfig
from server.pipeline.pose import Pose

NAVIGATION_STREAM = 0x4E41_5649  # "NAVI": this module's random stream
# The random walk's standard deviation is given at this robot time [s].
WALK_REFERENCE_S = 60.0
# Normals drawn per update: white x, y, z, yaw; walk x, y, yaw; IMU roll, pitch.
_DRAWS = 9
# Updates due within this of the robot clock count as reached (d.time sums 2 ms steps) [s].
_CLOCK_SLACK_S = 1e-6


@dataclass(frozen=True)
class NavigationError:
    """The estimate minus the truth: world-frame position [m] and REP 103 angles [rad]."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class Navigation:
    """The driver's estimate of the vehicle's pose (module docstring). Disabled (the ideal
    profile), the estimate is the true pose itself."""

    def __init__(self, config: NavigationConfig, seed: int, *, enabled: bool) -> None:
        self.config = config
        self.enabled = enabled
        self.period_s = 1.0 / config.rate_hz
        self._rng = np.random.default_rng([seed, NAVIGATION_STREAM])
        # Body-frame (forward, left) velocity bias [m/s], the first draw of the stream.
        self.velocity_bias_mps: npt.NDArray[np.float64] = (
            self._rng.standard_normal(2) * config.velocity_bias_mps
        )
        # Per-update standard deviations: white (x, y, z, yaw), walk (x, y, yaw), IMU (r, p).
        walk_step = math.sqrt(self.period_s / WALK_REFERENCE_S)
        white_angle = math.radians(config.white_angle_deg)
        imu = math.radians(config.imu_angle_noise_deg)
        self._sigma = np.array(
            [
                config.white_position_m,
                config.white_position_m,
                config.white_position_m,
                white_angle,
                config.walk_position_m_per_min * walk_step,
                config.walk_position_m_per_min * walk_step,
                math.radians(config.walk_yaw_deg_per_min) * walk_step,
                imu,
                imu,
            ]
        )
        self.updates = 0  # the last update done (0: the reset's)
        # The error's parts at the last update: the bias integrated so far (x, y) [m], the
        # random walk (x, y [m], yaw [rad]) and that update's white and IMU noise.
        self.bias_m = np.zeros(2)
        self.walk = np.zeros(3)
        self._white = np.zeros(4)
        self._imu = np.zeros(2)
        # An injected drift (`inject_drift`): its start [s] and (vx, vy, vz, yaw rate), and
        # the offset it had reached then (x, y, z, yaw).
        self._drift: tuple[float, npt.NDArray[np.float64]] | None = None
        self._drift_base = np.zeros(4)

    @property
    def error(self) -> NavigationError:
        """The error the estimate carries now (that of the last update)."""
        white, walk, bias = self._white, self.walk, self.bias_m
        return NavigationError(
            x=float(white[0] + bias[0] + walk[0]),
            y=float(white[1] + bias[1] + walk[1]),
            z=float(white[2]),
            roll=float(self._imu[0]),
            pitch=float(self._imu[1]),
            yaw=float(white[3] + walk[2]),
        )

    def inject_drift(
        self, t_s: float, velocity_mps: tuple[float, float, float], yaw_rate_rad_s: float
    ) -> None:
        """From robot time `t_s` [s] on, the estimate drifts off the truth at a constant
        world-frame velocity [m/s] and yaw rate [rad/s] (in any profile, on top of the dive's
        error; the truth is untouched): tests and benchmarks give the navigation a known drift.
        A later call starts again from the offset reached."""
        offset = self._injected(t_s)
        self._drift = (float(t_s), np.array([*velocity_mps, yaw_rate_rad_s], dtype=np.float64))
        self._drift_base = offset

    @property
    def drifting(self) -> bool:
        """A drift was injected (`inject_drift`): the estimate is not the truth."""
        return self._drift is not None

    def _injected(self, t_s: float) -> npt.NDArray[np.float64]:
        """The injected drift's (x, y, z, yaw) offset at `t_s` [m, rad]."""
        if self._drift is None:
            return np.zeros(4)
        t0, rate = self._drift
        return self._drift_base + rate * max(0.0, float(t_s) - t0)

    def estimate(self, t_s: float, truth: Pose) -> Pose:
        """The estimate at robot time `t_s` [s since the reset] of a vehicle at `truth`: runs
        the updates due by then (at the truth's heading), then adds their error (and any
        injected drift). Asking twice at the same instant gives the same estimate."""
        if not self.enabled and self._drift is None:
            return truth
        drift = self._injected(t_s)
        if not self.enabled:
            return Pose(
                truth.x + float(drift[0]),
                truth.y + float(drift[1]),
                truth.z + float(drift[2]),
                truth.yaw + float(drift[3]),
                roll=truth.roll,
                pitch=truth.pitch,
            )
        self._advance(t_s, truth.yaw)
        e = self.error
        return Pose(
            truth.x + e.x + float(drift[0]),
            truth.y + e.y + float(drift[1]),
            truth.z + e.z + float(drift[2]),
            truth.yaw + e.yaw + float(drift[3]),
            roll=truth.roll + e.roll,
            pitch=truth.pitch + e.pitch,
        )

    def _advance(self, t_s: float, heading_rad: float) -> None:
        due = math.floor((t_s + _CLOCK_SLACK_S) / self.period_s)
        n = due - self.updates
        if n <= 0:
            return
        # One block of draws for every update due (the same stream as one draw per update).
        draws = self._rng.standard_normal((n, _DRAWS)) * self._sigma
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        bx, by = self.velocity_bias_mps
        self.bias_m += n * self.period_s * np.array([c * bx - s * by, s * bx + c * by])
        self.walk += draws[:, 4:7].sum(axis=0)
        self._white = draws[-1, 0:4].copy()
        self._imu = draws[-1, 7:9].copy()
        self.updates = due

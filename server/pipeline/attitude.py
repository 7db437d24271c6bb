"""The vehicle's roll and pitch from its IMU, smoothed over time, and the camera's tilt from them.

An AHRS reports roll and pitch with white noise at each update (a tenth of a degree is common);
at 1 m that is nearly 2 mm of camera displacement if taken as it comes. The vehicle tilts
slowly (its righting moment and the water's damping make it a slow pendulum), so a local
polynomial fit over about a second of samples averages the noise away:

- live, at a frame's stamp: a straight line through the samples of the last
  `ATTITUDE_WINDOW_S` (causal: later samples do not exist yet);
- once the scan is over: a parabola through the samples within `ATTITUDE_WINDOW_S` on either
  side (the sweep's whole record), about half the live error.

Angles are REP 103 (`Pose`): the vehicle's orientation in the world is
Rz(yaw) Ry(pitch) Rx(roll), world z up. The camera's orientation in a heading-free
gravity frame ("g": z up, x the vehicle's heading) is `tilt_rotation(roll, pitch) @ R_vc`,
R_vc the camera's mount on the hull.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.pose import Pose

__all__ = [
    "ATTITUDE_WINDOW_S",
    "AttitudeSamples",
    "AttitudeSeries",
    "camera_in_world",
    "tilt_rotation",
]

# Half-width of the fits [s]: the live line looks this far back, the final parabola this far
# either side. On a dive (IMU noise 0.1 deg at 20 Hz, the vehicle's tilt period a few
# seconds) the live line has about 0.06 deg of error left, the final parabola 0.04 deg.
ATTITUDE_WINDOW_S = 1.0


class AttitudeSamples(NamedTuple):
    """The IMU's samples: stamps (N,) [s robot time] and their (N, 2) roll, pitch [rad]."""

    stamps_s: npt.NDArray[np.float64]
    roll_pitch_rad: npt.NDArray[np.float64]


def tilt_rotation(roll_rad: float, pitch_rad: float) -> npt.NDArray[np.float64]:
    """(3, 3) Ry(pitch) @ Rx(roll): the vehicle's tilt, its orientation in the world without yaw."""
    return Pose(0.0, 0.0, 0.0, 0.0, roll=float(roll_rad), pitch=float(pitch_rad)).rotation()


def camera_in_world(
    vehicle_xyz_yaw: npt.ArrayLike,
    attitude_rad: tuple[float, float],
    T_vehicle_camera: npt.ArrayLike,  # noqa: N803
) -> npt.NDArray[np.float64]:
    """(4, 4) T_world_camera of a camera on the hull of a vehicle at (x, y, z [m], yaw [rad])
    with (roll, pitch) [rad]: Pose(x, y, z, yaw, roll, pitch) @ VMC."""
    x, y, z, yaw = (float(v) for v in np.asarray(vehicle_xyz_yaw, dtype=np.float64).ravel())
    roll, pitch = attitude_rad
    vehicle = Pose(x, y, z, yaw, roll=float(roll), pitch=float(pitch)).as_matrix()
    return vehicle @ np.asarray(T_vehicle_camera, dtype=np.float64)


class AttitudeSeries:
    """The IMU's (roll, pitch) samples of one scan, in time order, and their smoothed values.

    Samples [s robot time, rad] are appended as they come (`add`); a sample at or before the
    newest one already held is ignored (states overlap from one frame to the next).
    """

    def __init__(self, window_s: float = ATTITUDE_WINDOW_S) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise InvalidInputError(f"window_s must be > 0 s, got {window_s}")
        self.window_s = float(window_s)
        # Growing buffers (doubled when full): the first `_n` entries are the samples.
        self._t = np.empty(256)
        self._v = np.empty((256, 2))
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, stamps_s: npt.ArrayLike, roll_pitch_rad: npt.ArrayLike) -> None:
        """Append samples: stamps (N,) [s] and their (N, 2) roll, pitch [rad]."""
        t = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        v = np.asarray(roll_pitch_rad, dtype=np.float64).reshape(-1, 2)
        if len(t) != len(v) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise InvalidInputError("attitude samples need N finite stamps and N (roll, pitch)")
        if len(t) == 0:
            return
        # Only what is newer than the newest sample held, in time order.
        newest = self._t[self._n - 1] if self._n else -math.inf
        keep = t > np.maximum.accumulate(np.concatenate([[newest], t[:-1]]))
        t, v = t[keep], v[keep]
        if self._n + len(t) > len(self._t):
            size = max(2 * len(self._t), self._n + len(t))
            self._t = np.concatenate([self._t[: self._n], np.empty(size - self._n)])
            self._v = np.concatenate([self._v[: self._n], np.empty((size - self._n, 2))])
        self._t[self._n : self._n + len(t)] = t
        self._v[self._n : self._n + len(t)] = v
        self._n += len(t)

    def causal_at(self, t_s: float) -> tuple[float, float]:
        """(roll, pitch) [rad] at `t_s` from the samples of (t_s - window, t_s]: a straight line."""
        return self._fit(t_s, t_s - self.window_s, t_s, degree=1)

    def smoothed_at(self, t_s: float) -> tuple[float, float]:
        """(roll, pitch) [rad] at `t_s` from the samples within the window either side: a
        parabola (a line where the samples cover only one side)."""
        return self._fit(t_s, t_s - self.window_s, t_s + self.window_s, degree=2)

    def _fit(self, t_s: float, lo_s: float, hi_s: float, degree: int) -> tuple[float, float]:
        # To the nanosecond, as a recording keeps the frames' stamps: a reprocessed frame then
        # takes the very samples, and fit, that it took live.
        t_s, lo_s, hi_s = (round(v * 1e9) / 1e9 for v in (t_s, lo_s, hi_s))
        if not self._n:
            raise InvalidInputError("no attitude sample to estimate the attitude from")
        stamps = self._t[: self._n]
        i0 = int(np.searchsorted(stamps, lo_s, side="right"))
        i1 = int(np.searchsorted(stamps, hi_s, side="right"))
        if i1 - i0 < 2:
            # Too few samples to fit: the nearest one.
            k = int(np.argmin(np.abs(stamps - t_s)))
            return float(self._v[k, 0]), float(self._v[k, 1])
        dt = stamps[i0:i1] - t_s
        values = self._v[i0:i1]
        if degree == 2 and (dt[0] > -0.5 * self.window_s or dt[-1] < 0.5 * self.window_s):
            degree = 1  # one-sided: a parabola would swing at its open end
        if dt[-1] - dt[0] <= 1e-9:
            degree = 0
        degree = min(degree, i1 - i0 - 1)
        # Least squares through the normal equations (columns dt^k ... 1: the last
        # coefficient is the value at t); dt is within a second, so they are well conditioned.
        A = np.vander(dt, degree + 1)
        coef = np.linalg.solve(A.T @ A, A.T @ values)
        return float(coef[-1, 0]), float(coef[-1, 1])

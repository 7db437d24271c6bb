"""Several sweeps of one floor patch in one frame: the floor tracker's template, taken in the
first sweep's first frame, is tracked on through every later sweep, so each frame's camera
pose 0Mt is relative to that first frame (cam0), scaled by the altitude as a scan is
(`ScanReconstructor`: the DVL, or with the vehicle's attitude the fused template depth and
the final pass over all the frames).

Per frame it keeps what a scan would triangulate: the stripe's peaks as pinhole pixels of K
whose points, through the modelled laser, lie in the fan, in front of the camera, off the
robot's own links and not beyond the floor. `frames()` gives them with the modelled laser
pose and 0Mt, for `server.pipeline.laser_calibration`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.pipeline.attitude import AttitudeSamples
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.laser_calibration import SweepFrame
from server.pipeline.reconstruction import in_laser_fan, laser_plane_in_camera
from server.pipeline.scan import (
    FAN_MARGIN_DEG,
    FLOOR_MARGIN_M,
    MIN_DEPTH_M,
    ScanReconstructor,
    reject_isolated_peaks,
    smooth_stripe,
)


@dataclass(frozen=True)
class _Kept:
    sweep: int
    stamp_s: float
    peaks_px: npt.NDArray[np.float64]
    T_camera_laser_model: npt.NDArray[np.float64]
    T_cam0_camt: npt.NDArray[np.float64]


class SweepRegistration:
    """Frames of several sweeps, in order, registered to the first one's first frame.

    Not thread-safe. The frames' laser poses are the model's (`T_camera_laser_model`), which
    the calibration corrects; the scan-like filters use `kinematics` as it is.
    """

    def __init__(
        self,
        first_rgb: npt.NDArray[np.uint8],
        K: npt.NDArray[np.float64],
        roi: tuple[int, int, int, int],
        kinematics: RobotKinematics,
        altitude0_m: float,
        *,
        reference_rgb: tuple[int, int, int] = (0, 255, 0),
        attitude_samples: AttitudeSamples | None = None,
        distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
        stripe_filter: bool = False,
        fan_deg: float | None = None,
    ) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.kinematics = kinematics
        self.altitude0_m = float(altitude0_m)
        self.recon = ScanReconstructor(
            first_rgb,
            self.K,
            roi,
            kinematics,
            altitude0_m,
            reference_rgb=reference_rgb,
            attitude_samples=attitude_samples,
            distortion=distortion,
            stripe_filter=stripe_filter,
            fan_deg=fan_deg,
        )
        self._half_fan_rad = (
            math.radians(fan_deg / 2.0 + FAN_MARGIN_DEG) if fan_deg is not None else None
        )
        self._kept: list[_Kept] = []
        self._latest_T: npt.NDArray[np.float64] | None = None
        self.frames_lost = 0

    def add(
        self,
        sweep: int,
        rgb: npt.NDArray[np.uint8],
        stamp_s: float,
        joints_rad: Mapping[str, float],
        altitude_m: float | None = None,
        *,
        attitude_samples: AttitudeSamples | None = None,
        keep: bool = True,
    ) -> bool:
        """One frame of sweep `sweep` (frames of all sweeps in time order, the first one
        first). Returns whether the floor patch was tracked in it. `keep=False`: tracked only,
        its peaks not kept (a frame between sweeps, the arm on its way to the next posture:
        the tracker follows the floor through it, and a hold goes on)."""
        # The depth change comes from the template's scale, not from each frame's altitude:
        # over a still vehicle the DVL's centimetre noise would be all the motion there is.
        result = self.recon.process(
            rgb, stamp_s, joints_rad, None, attitude_samples=attitude_samples
        )
        if not result.converged:
            self.frames_lost += 1
            return False
        self._latest_T = result.T_cam0_camt
        if not keep:
            return True
        T_model = self.kinematics.T_camera_laser_model(joints_rad)
        peaks = self.recon.lens.undistort_peaks(smooth_stripe(reject_isolated_peaks(result.peaks)))
        lit = self._lit(peaks, T_model, joints_rad, altitude_m)
        self._kept.append(_Kept(sweep, stamp_s, peaks[lit], T_model, result.T_cam0_camt))
        return True

    @property
    def latest_T_cam0_camt(self) -> npt.NDArray[np.float64] | None:  # noqa: N802
        """(4, 4) 0Mt of the latest tracked frame, the live estimate (None before any)."""
        return self._latest_T

    def _lit(
        self,
        peaks: npt.NDArray[np.float64],
        T_model: npt.NDArray[np.float64],
        joints_rad: Mapping[str, float],
        altitude_m: float | None,
    ) -> npt.NDArray[np.bool_]:
        """Which peaks make a point the scan would keep (through the modelled laser)."""
        plane = laser_plane_in_camera(T_model)
        rays = np.stack(
            [
                (peaks[:, 1] - self.K[0, 2]) / self.K[0, 0],
                (peaks[:, 0] - self.K[1, 2]) / self.K[1, 1],
                np.ones(len(peaks)),
            ],
            axis=1,
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = float(plane.point @ plane.normal) / (rays @ plane.normal)
        pts = rays * depth[:, None]
        altitude = self.altitude0_m if altitude_m is None else altitude_m
        keep = np.isfinite(depth) & (depth >= MIN_DEPTH_M) & (depth <= altitude + FLOOR_MARGIN_M)
        if self._half_fan_rad is not None:
            keep &= in_laser_fan(np.where(keep[:, None], pts, 0.0), T_model, self._half_fan_rad)
        for a, b, r in self.kinematics.link_segments_camera(joints_rad):
            ab = b - a
            t = np.clip((pts - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            d2 = np.sum((pts - (a + t[:, None] * ab)) ** 2, axis=1)
            keep &= ~(d2 <= r * r)
        return keep

    def frames(self) -> list[SweepFrame]:
        """Every tracked frame's kept peaks, modelled laser pose and 0Mt: with the vehicle's
        attitude, 0Mt from the final pass over all the frames."""
        refined = self.recon.refined_path()
        poses = {f.stamp_s: f.T_cam0_camt for f in refined} if refined is not None else {}
        return [
            SweepFrame(
                k.sweep, k.peaks_px, k.T_camera_laser_model, poses.get(k.stamp_s, k.T_cam0_camt)
            )
            for k in self._kept
        ]

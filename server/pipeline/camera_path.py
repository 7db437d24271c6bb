"""The camera's path over one scan for a vehicle that rolls and pitches: the tracker's floor
patch, the IMU's attitude and the fused template depth, frame by frame and, once the sweep is
over, again with the whole sweep's attitude record.

Per frame (`CameraPath.step`): the IMU's attitude at the frame's stamp (a line through the last
second of samples, `AttitudeSeries.causal_at`), the motion up to scale over the floor plane
(`TiltedFloor.motion`, as `floor_motion`: the floor taken as level, the gravity's down), the
DVL's and the stripe's readings of the template's depth fused into d0
(`TemplateDepthFusion`), and 0Mt. At the end (`CameraPath.refined`): the same with each
frame's attitude from the samples on both sides of its stamp and one d0 from every frame's
readings, which is the scan's cloud and trajectory.

Frames: `cam0` the camera at the scan's first frame, `camt` at frame t (OpenCV optical frames),
`g` a heading-free gravity frame (z up, see `server.pipeline.attitude`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.altitude import (
    DVL_NOISE_M,
    TemplateDepthFusion,
    dvl_template_depth,
    laser_floor_depth,
)
from server.pipeline.attitude import AttitudeSeries, tilt_rotation
from server.pipeline.motion import FloorMotion, TemplatePose, TiltedFloor
from server.pipeline.reconstruction import transform_points

__all__ = ["CameraPath", "PathFrame", "PathStep"]

_DOWN_G = np.array([0.0, 0.0, -1.0])
# The live d0 takes the readings of every frame of the sweep's first second, then of every
# eighth (the live 0Mt moves by parts in 1e4 with it; the final pass takes them all).
LIVE_EVERY_FRAME = 15
LIVE_READINGS_EVERY = 8


@dataclass(frozen=True)
class PathStep:
    """One frame's motion: 0Mt (4, 4) [m], which of its stripe points are not beyond the floor,
    the fused depth of the floor under the template at t [m] and the attitude used [rad]."""

    T_cam0_camt: npt.NDArray[np.float64]
    not_beyond_floor: npt.NDArray[np.bool_]
    template_depth_m: float
    attitude_rad: tuple[float, float]


@dataclass(frozen=True)
class PathFrame:
    """A frame of the finished path: its stamp [s], 0Mt (4, 4), its points in cam0 [m] and the
    depth of the floor under the template [m]."""

    stamp_s: float
    T_cam0_camt: npt.NDArray[np.float64]
    points_cam0: npt.NDArray[np.float64]
    template_depth_m: float


@dataclass(frozen=True)
class _Track:
    x: float
    y: float
    theta: float
    scale: float


@dataclass(frozen=True)
class _Frame:
    stamp_s: float
    track: _Track
    camera_range_m: float | None
    points_camt: npt.NDArray[np.float64]


class CameraPath:
    """0Mt frame by frame from the tracker, the IMU and the altitude readings (module docstring).

    Args:
        track0: the template's pose in the scan's first frame (pinhole pixels of K).
        camera_matrix: (3, 3) K.
        R_vehicle_camera: (3, 3) the camera's mount on the vehicle's hull.
        floor_margin_m: how far beyond the floor plane a stripe point may lie [m].
        floor_slope: and how much farther per metre from the template's floor point (the
            floor may slope where it is taken as level).
        altitude0_m: the camera's range along its axis at the start [m], when nothing else
            gives the template's depth.
    """

    def __init__(
        self,
        track0: TemplatePose,
        camera_matrix: npt.ArrayLike,
        R_vehicle_camera: npt.ArrayLike,  # noqa: N803
        *,
        floor_margin_m: float,
        floor_slope: float,
        altitude0_m: float,
    ) -> None:
        self.track0 = _Track(track0.x, track0.y, track0.theta, track0.scale)
        self.K = np.asarray(camera_matrix, dtype=np.float64)
        self.R_vc = np.asarray(R_vehicle_camera, dtype=np.float64)
        if self.R_vc.shape != (3, 3):
            raise InvalidInputError("R_vehicle_camera must be (3, 3)")
        self.floor_margin_m = float(floor_margin_m)
        self.floor_slope = float(floor_slope)
        self.altitude0_m = float(altitude0_m)
        self.attitude = AttitudeSeries()
        self._fusion = TemplateDepthFusion()
        self._stamp0_s: float | None = None
        self._R_g_cam0: npt.NDArray[np.float64] | None = None
        self._floor: TiltedFloor | None = None
        self._frames: list[_Frame] = []

    @property
    def started(self) -> bool:
        return self._stamp0_s is not None

    def begin(self, stamp0_s: float) -> None:
        """The scan's first frame is at `stamp0_s` [s] (after its attitude samples are in)."""
        self._stamp0_s = float(stamp0_s)
        self._R_g_cam0 = tilt_rotation(*self.attitude.causal_at(stamp0_s)) @ self.R_vc
        self._floor = TiltedFloor(self.track0, self.K, self._R_g_cam0, self._R_g_cam0.T @ _DOWN_G)

    def add_attitude(self, stamps_s: npt.ArrayLike, roll_pitch_rad: npt.ArrayLike) -> None:
        """The IMU's samples up to the next frame's stamp: (N,) [s] and (N, 2) roll, pitch [rad]."""
        self.attitude.add(stamps_s, roll_pitch_rad)

    def step(
        self,
        stamp_s: float,
        track: TemplatePose,
        camera_range_m: float | None,
        points_camt: npt.NDArray[np.float64],
    ) -> PathStep:
        """One converged frame: 0Mt now, with what is known so far (after `begin`).
        `points_camt` (N, 3) are the frame's stripe points in camt [m]."""
        if self._floor is None:
            raise InvalidInputError("CameraPath.step before begin")
        attitude = self.attitude.causal_at(stamp_s)
        R_gct = tilt_rotation(*attitude) @ self.R_vc
        current = _Track(track.x, track.y, track.theta, track.scale)
        self._frames.append(_Frame(float(stamp_s), current, camera_range_m, points_camt))
        motion = self._floor.motion(current, R_gct)
        n = len(self._frames)
        if n <= LIVE_EVERY_FRAME or n % LIVE_READINGS_EVERY == 0:
            self._read(self._fusion, motion, R_gct, camera_range_m, points_camt)
        depth0 = self._depth0(self._fusion)
        return PathStep(
            motion.transform(depth0),
            self._not_beyond_floor(motion, depth0, points_camt),
            depth0 * motion.depth_ratio,
            attitude,
        )

    def refined_attitude0(self) -> tuple[float, float] | None:
        """(roll, pitch) [rad] at the first frame from the samples either side of it."""
        return None if self._stamp0_s is None else self.attitude.smoothed_at(self._stamp0_s)

    def refined(self, motion_compensation: bool = True) -> list[PathFrame]:
        """Every frame given to `step`, again: each frame's attitude from the samples either
        side of it, and one d0 from all the frames' readings. Without `motion_compensation`
        0Mt is the identity (the points stay where each frame saw them), as live."""
        if not self._frames or self._stamp0_s is None:
            return []
        R_gc = [
            tilt_rotation(*self.attitude.smoothed_at(f.stamp_s)) @ self.R_vc for f in self._frames
        ]
        R_g0 = tilt_rotation(*self.attitude.smoothed_at(self._stamp0_s)) @ self.R_vc
        floor = TiltedFloor(self.track0, self.K, R_g0, R_g0.T @ _DOWN_G)
        fusion = TemplateDepthFusion()
        motions = []
        for frame, R_gct in zip(self._frames, R_gc, strict=True):
            motion = floor.motion(frame.track, R_gct)
            self._read(fusion, motion, R_gct, frame.camera_range_m, frame.points_camt)
            motions.append(motion)
        depth0 = self._depth0(fusion)
        out = []
        for frame, motion in zip(self._frames, motions, strict=True):
            T = motion.transform(depth0) if motion_compensation else np.eye(4)
            keep = self._not_beyond_floor(motion, depth0, frame.points_camt)
            points = transform_points(T, frame.points_camt[keep])
            out.append(PathFrame(frame.stamp_s, T, points, depth0 * motion.depth_ratio))
        return out

    # -- internals -------------------------------------------------------------------------

    @staticmethod
    def _read(
        fusion: TemplateDepthFusion,
        motion: FloorMotion,
        R_gct: npt.NDArray[np.float64],  # noqa: N803
        camera_range_m: float | None,
        points_camt: npt.NDArray[np.float64],
    ) -> None:
        """The frame's DVL and stripe readings of d0 into `fusion`."""
        rho = motion.depth_ratio
        dvl = (
            dvl_template_depth(camera_range_m, R_gct.T @ _DOWN_G, motion.normal_t, motion.ray_t)
            if camera_range_m is not None
            else None
        )
        if dvl is not None:
            fusion.add_dvl(dvl / rho, DVL_NOISE_M / rho)
        laser = laser_floor_depth(points_camt, motion.normal_t, motion.ray_t)
        if laser is not None:
            fusion.add_laser(laser.depth_m / rho, laser.sigma_m / rho, laser.lateral_m)

    def _depth0(self, fusion: TemplateDepthFusion) -> float:
        estimate = fusion.estimate_m
        if estimate is not None:
            return estimate
        # No reading yet: the range along the axis at the start, on a level floor.
        R_g0 = self._R_g_cam0 if self._R_g_cam0 is not None else self.R_vc
        m0 = np.linalg.solve(self.K, (self.track0.x, self.track0.y, 1.0))
        down = R_g0.T @ _DOWN_G
        depth = dvl_template_depth(self.altitude0_m, down, down, m0)
        if depth is None:
            raise InvalidInputError("no altitude reading gives the floor's depth at the start")
        return depth

    def _not_beyond_floor(
        self, motion: FloorMotion, depth0_m: float, points_camt: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.bool_]:
        """Points not farther than the floor plane (plus the margin, more with the distance
        from the template's floor point, where the plane is known best)."""
        if len(points_camt) == 0:
            return np.zeros(0, dtype=bool)
        n = motion.normal_t
        X = depth0_m * motion.depth_ratio * motion.ray_t  # the template's floor point at t
        d = points_camt - X
        beyond = d @ n
        along = np.linalg.norm(d - np.outer(beyond, n), axis=1)
        return beyond <= self.floor_margin_m + self.floor_slope * along

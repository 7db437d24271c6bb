"""Per-frame scan reconstruction (paper section II + IV): peaks, floor tracking, camera motion,
laser plane at the frame's joint angles, triangulation into the scan-start camera frame.

Pure computation on arrays; the orchestration with a robot lives in `server.tasks.scan`.
Frames: `cam0` is the camera's OpenCV optical frame at scan start (the "scan frame"), `camt`
the camera at frame t, `world` the fixed z-up world.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.attitude import AttitudeSamples
from server.pipeline.camera_path import CameraPath, PathFrame
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.laser import StripePeaks, detect_stripe, laser_mask
from server.pipeline.lens import Lens
from server.pipeline.motion import camera_motion
from server.pipeline.reconstruction import (
    in_laser_fan,
    laser_plane_in_camera,
    transform_points,
    triangulate,
)
from server.pipeline.stripe_filter import StripeFilter
from server.pipeline.tracking import TemplateTracker, TrackResult

# A stripe peak needs a neighbour within this many rows and columns [px]: a lone peak is
# noise or a highlight, and its ray meets the plane anywhere (often metres away).
NEIGHBOUR_ROWS = 2
NEIGHBOUR_COLS = 3.0
# Triangulated depths beyond the floor by more than this are impossible for a camera looking
# down at a seabed (nothing is seen through it); the margin allows for a sloping or uneven
# floor around the altitude's point [m].
FLOOR_MARGIN_M = 0.05
# With the vehicle's attitude (`CameraPath`) the floor is a plane through the template's floor
# point, taken as level: the margin grows by this much per metre away from that point, for
# a floor sloping up to 10 deg.
FLOOR_SLOPE_MARGIN = 0.18
MIN_DEPTH_M = 0.1
# A point farther than this beyond a link capsule's bounding box is not measured against it [m].
_CAPSULE_BOX_MARGIN_M = 1e-6
# A finished cloud keeps the points whose neighbours within the radius [m] number more than
# this fraction of the cloud's median.
CLOUD_RADIUS_M = 0.01
CLOUD_DENSITY_FRACTION = 0.15
# Rows either side a stripe peak is smoothed over, and the column step that breaks the
# stripe into separate runs (a depth edge) [px].
STRIPE_SMOOTH_ROWS = 2
STRIPE_CONTINUITY_PX = 1.5
# How far the stripe may move between two frames, at 640 px image width [px]: the tracker
# leaves out the previous frame's stripe widened by this (scaled with the width), so that
# peaks and tracking of one frame can run at once.
STRIPE_MOTION_PX = 12.0
# The laser lights points this much beyond its nominal fan [deg] (the emitter's mount may be
# off by a fraction of a degree).
FAN_MARGIN_DEG = 2.0


@dataclass(frozen=True)
class ScanFrameResult:
    """What one frame adds to a scan."""

    stamp_s: float
    peaks: npt.NDArray[np.float64]  # (N, 2) [row, col] px
    converged: bool  # the floor patch is tracked in this frame
    track_x_px: float
    track_y_px: float
    track_theta_rad: float
    T_cam0_camt: npt.NDArray[np.float64]  # (4, 4) camera at t in the scan frame (0Mt)
    points_cam0: npt.NDArray[np.float64]  # (N, 3) [m] in the scan frame
    # With the vehicle's attitude: the IMU samples this frame brought (the first frame's: all
    # those the reconstructor was made with), the attitude (roll, pitch) [rad] 0Mt used, and
    # the fused depth of the floor under the template [m] (z along the optical axis).
    attitude_samples: AttitudeSamples | None = None
    attitude_rad: tuple[float, float] | None = None
    template_depth_m: float | None = None


def reject_isolated_peaks(
    peaks: npt.NDArray[np.float64], max_rows: int = NEIGHBOUR_ROWS, max_cols: float = NEIGHBOUR_COLS
) -> npt.NDArray[np.float64]:
    """Keep the peaks (N, 2) [row, col], sorted by row, that have a neighbour on the stripe."""
    n = len(peaks)
    if n < 2:
        return peaks[:0]
    keep = np.zeros(n, dtype=bool)
    rows, cols = peaks[:, 0], peaks[:, 1]
    for k in range(1, max_rows + 1):
        if n <= k:
            break
        # At most one peak per row, so the k-th next peak is at least k rows away.
        near = (rows[k:] - rows[:-k] <= max_rows) & (np.abs(cols[k:] - cols[:-k]) <= max_cols)
        keep[k:] |= near
        keep[:-k] |= near
    return peaks[keep]


def smooth_stripe(
    peaks: npt.NDArray[np.float64],
    half_window: int = STRIPE_SMOOTH_ROWS,
    max_step_px: float = STRIPE_CONTINUITY_PX,
) -> npt.NDArray[np.float64]:
    """Median of each peak's column over its neighbours along the stripe (+-`half_window`
    rows), within continuous runs only (consecutive rows, column steps under `max_step_px`), so
    surface texture under the light is averaged out while depth edges stay sharp."""
    n = len(peaks)
    if n < 3:
        return peaks
    rows, cols = peaks[:, 0], peaks[:, 1]
    breaks = (np.diff(rows) != 1) | (np.abs(np.diff(cols)) > max_step_px)
    run = np.concatenate([[0], np.cumsum(breaks)])
    k = 2 * half_window + 1
    idx = np.clip(
        np.arange(n)[:, None] + np.arange(-half_window, half_window + 1)[None, :], 0, n - 1
    )
    if k == 1:
        return np.stack([rows, cols], axis=1)
    same = run[idx] == run[:, None]
    # The median of each row's own run's columns: sorted with the others last (as nanmedian,
    # a fifth of its time).
    window = np.sort(np.where(same, cols[idx], np.inf), axis=1)
    m = same.sum(axis=1)
    at = np.arange(n)
    smoothed = (window[at, (m - 1) // 2] + window[at, m // 2]) / 2.0
    return np.stack([rows, smoothed], axis=1)


def clean_cloud(
    points: npt.NDArray[np.float64],
    radius_m: float = CLOUD_RADIUS_M,
    fraction: float = CLOUD_DENSITY_FRACTION,
) -> npt.NDArray[np.bool_]:
    """Which points (N, 3) of a finished scan lie on a surface: one the stripe swept has many
    points within `radius_m` (how many depends on the resolution and the sweep speed), a
    stray run of wrong peaks a handful. Kept: points with more neighbours than `fraction` of
    the cloud's median count (and at least 2)."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    counts = cKDTree(points).query_ball_point(points, radius_m, return_length=True)
    return counts > max(2.0, fraction * float(np.median(counts)))


def remove_self_points(
    points: npt.NDArray[np.float64],
    segments: Sequence[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]],
) -> npt.NDArray[np.float64]:
    """Drop the points (N, 3) inside any capsule (a, b, radius) of the robot's own links: the
    stripe falls on the forearm and the jaw too, and they are not part of the scene.

    Only the points inside a capsule's bounding box (grown by `_CAPSULE_BOX_MARGIN_M`, and
    any non-finite point) are measured against it; the others are farther from its axis
    than its radius by more than any rounding could make up."""
    keep = np.ones(len(points), dtype=bool)
    if len(points) == 0 or not segments:
        return points[keep]
    ends = np.array([(a, b) for a, b, _ in segments], dtype=np.float64)  # (S, 2, 3)
    reach = np.array([r for _, _, r in segments], dtype=np.float64)[:, None] + _CAPSULE_BOX_MARGIN_M
    lo, hi = ends.min(axis=1) - reach, ends.max(axis=1) + reach
    near = ((points[:, None, :] >= lo) & (points[:, None, :] <= hi)).all(axis=2)  # (N, S)
    near |= ~np.all(np.isfinite(points), axis=1, keepdims=True)
    for k, (a, b, r) in enumerate(segments):
        at = np.flatnonzero(near[:, k])
        if at.size == 0:
            continue
        p = points[at]
        ab = b - a
        t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d2 = np.sum((p - (a + t[:, None] * ab)) ** 2, axis=1)
        keep[at[~(d2 > r * r)]] = False
    return points[keep]


def interpolate_at(
    stamps_s: npt.ArrayLike, values: npt.ArrayLike, t_s: float
) -> npt.NDArray[np.float64]:
    """Linear interpolation of time-stamped rows `values` (N, K) at `t_s` (clamped at the ends)."""
    stamps = np.asarray(stamps_s, dtype=np.float64)
    vals = np.asarray(values, dtype=np.float64)
    if stamps.ndim != 1 or stamps.size == 0 or vals.shape[0] != stamps.size:
        raise InvalidInputError("interpolate_at needs N stamps and N rows of values, N >= 1")
    return np.array([np.interp(t_s, stamps, vals[:, k]) for k in range(vals.shape[1])])


def interpolate_joints(
    stamps_s: Sequence[float], joints: Sequence[Mapping[str, float]], t_s: float
) -> dict[str, float]:
    """Joint angles [rad] at `t_s` from time-stamped joint states."""
    names = list(joints[0])
    table = [[j[n] for n in names] for j in joints]
    return dict(zip(names, interpolate_at(stamps_s, table, t_s).tolist(), strict=True))


def choose_template_roi(
    rgb: npt.NDArray[np.uint8], size_px: int, exclude: npt.NDArray[np.bool_] | None = None
) -> tuple[int, int, int, int]:
    """A well-textured square patch for the floor tracker, (x, y, w, h) [px].

    The operator puts the object near the image centre, and the arm and its shadow must stay
    out of the patch (`exclude`), so the candidates are the eight border positions (corners and
    edge centres, inset by a margin); the one with the strongest texture (mean minimum
    eigenvalue of the structure tensor, as for good features to track) wins.
    """
    h, w = rgb.shape[:2]
    size = int(min(size_px, h - 2, w - 2))
    if size < 16:
        raise InvalidInputError(f"image {w}x{h} is too small for a tracking template")
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    eig = cv2.cornerMinEigenVal(gray, blockSize=5, ksize=3)
    margin = max(2, (min(h, w) - size) // 16)
    xs = (margin, (w - size) // 2, w - size - margin)
    ys = (margin, (h - size) // 2, h - size - margin)
    best, best_score = None, -1.0
    for y in ys:
        for x in xs:
            if x == xs[1] and y == ys[1]:
                continue  # the centre is where the object is
            if exclude is not None and exclude[y : y + size, x : x + size].any():
                continue
            score = float(eig[y : y + size, x : x + size].mean())
            if score > best_score:
                best, best_score = (int(x), int(y), size, size), score
    if best is None:
        raise InvalidInputError("no border patch of the image is free of the arm; give a roi")
    return best


def arm_exclusion_mask(
    kinematics: RobotKinematics,
    K: npt.NDArray[np.float64],
    image_size: tuple[int, int],
    joint_sets: Sequence[Mapping[str, float]],
    margin_px: float,
) -> npt.NDArray[np.bool_]:
    """Pixels the forearm and jaw may cover for any of `joint_sets` (bounding box of their
    frames' projections, grown by `margin_px`), as a bool (H, W) mask."""
    w, h = image_size
    mask = np.zeros((h, w), dtype=bool)
    pts = []
    for joints in joint_sets:
        q = kinematics.configuration(np.zeros(4), joints)
        T_wc = kinematics.frame_poses(q)["camera_optical"]
        for p_w in kinematics.link_points(q):
            p_c = np.linalg.solve(T_wc, np.append(p_w, 1.0))[:3]
            if p_c[2] > 0.05:
                pts.append((K @ (p_c / p_c[2]))[:2])
    if pts:
        uv = np.array(pts)
        lo = np.floor(uv.min(axis=0) - margin_px).astype(int)
        hi = np.ceil(uv.max(axis=0) + margin_px).astype(int)
        x0, y0 = np.clip(lo, 0, [w, h])
        x1, y1 = np.clip(hi, 0, [w, h])
        mask[y0:y1, x0:x1] = True
    return mask


def height_colors(
    z_m: npt.ArrayLike, z_range_m: tuple[float, float] | None = None
) -> npt.NDArray[np.uint8]:
    """RGB uint8 (N, 3) colours of heights [m] on a perceptual colour map (low blue, high red)."""
    z = np.asarray(z_m, dtype=np.float64).ravel()
    if z.size == 0:
        return np.empty((0, 3), dtype=np.uint8)
    lo, hi = (
        z_range_m
        if z_range_m is not None
        else (float(np.percentile(z, 1)), float(np.percentile(z, 99)))
    )
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    idx = np.round(t * 255).astype(np.uint8).reshape(-1, 1)
    # applyColorMap gives uint8 BGR (OpenCV's stubs say only "numeric").
    bgr = cast(npt.NDArray[np.uint8], cv2.applyColorMap(idx, cv2.COLORMAP_TURBO)).reshape(-1, 3)
    return bgr[:, ::-1].copy()


class ScanReconstructor:
    """Turns the frames of one sweep into points in the scan frame (paper eq. 0P = 0Mt tP).

    Not thread-safe: one scan, one caller. `process` may fan the peaks out to `executor`.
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
        executor: Executor | None = None,
        motion_compensation: bool = True,
        attitude_samples: AttitudeSamples | None = None,
        distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
        stripe_filter: bool = False,
        fan_deg: float | None = None,
    ) -> None:
        """`attitude_samples`: the IMU's roll and pitch up to the first frame's stamp; given,
        the camera motion is 6-DOF (`CameraPath`: the tilt, the fused template depth, and a
        final pass over the whole sweep, `refined_path`), and every `process` call may bring
        more. None (a level vehicle) keeps the 4-DOF motion of `camera_motion`.

        `distortion`: the camera's k1 k2 p1 p2 k3 (`CameraInfo.distortion`). Frames are raw;
        peaks are found on them and mapped to pinhole pixels of K before triangulating, and
        the tracker reads the pinhole view of its window (`Lens`), so `roi` and the tracked
        poses are pinhole pixels of K (the scan's view). All 0: no resampling at all.
        `stripe_filter`: only the peaks `StripeFilter` takes for the stripe make points.
        `fan_deg`: the laser's fan; given, points outside it or behind the emitter are
        dropped (`in_laser_fan`, `FAN_MARGIN_DEG` beyond its edges)."""
        self.K = np.asarray(K, dtype=np.float64)
        self.kinematics = kinematics
        self.altitude0_m = float(altitude0_m)
        self.reference_rgb = reference_rgb
        self._executor = executor
        self.motion_compensation = motion_compensation
        h, w = first_rgb.shape[:2]
        self.lens = Lens(self.K, distortion, (w, h))
        self.tracker = TemplateTracker(
            self._tracked(first_rgb),
            roi=roi,
            read_window=None if self.lens.identity else self.lens.gray_window_reader(),
        )
        self.track0 = self.tracker.track(self._tracked(first_rgb))
        self._last_peaks = np.empty((0, 2))  # pinhole pixels, for the tracker's mask
        self._stripe_filter = (
            StripeFilter((w, h), STRIPE_MOTION_PX * w / 640) if stripe_filter else None
        )
        self._half_fan_rad = (
            None if fan_deg is None else math.radians(fan_deg / 2.0 + FAN_MARGIN_DEG)
        )
        self._path: CameraPath | None = None
        self._pending_samples = attitude_samples
        if attitude_samples is not None:
            self._path = CameraPath(
                self.track0,
                self.K,
                kinematics.T_world_camera(np.zeros(4))[:3, :3],  # the camera is on the hull
                floor_margin_m=FLOOR_MARGIN_M,
                floor_slope=FLOOR_SLOPE_MARGIN,
                altitude0_m=self.altitude0_m,
            )
            self._path.add_attitude(*attitude_samples)

    def process(
        self,
        rgb: npt.NDArray[np.uint8],
        stamp_s: float,
        joints_rad: Mapping[str, float],
        altitude_m: float | None = None,
        *,
        attitude_samples: AttitudeSamples | None = None,
    ) -> ScanFrameResult:
        """Peaks, floor tracking and the frame's points in the scan frame. `attitude_samples`:
        the IMU's samples since the last frame (only with a reconstructor made with some)."""
        samples = self._attitude_in(stamp_s, attitude_samples)
        if self._executor is not None:
            peaks_future = self._executor.submit(self._stripe, rgb)
        ignore = laser_mask(
            rgb.shape, self._last_peaks, half_width_px=STRIPE_MOTION_PX * rgb.shape[1] / 640
        )
        track = self.tracker.track(self._tracked(rgb), ignore=ignore)
        stripe, peaks = peaks_future.result() if self._executor is not None else self._stripe(rgb)
        # The tracker's mask hides all the laser's light (specks too), in its geometry.
        self._last_peaks = self.lens.undistort_peaks(stripe.peaks)
        if not track.converged:
            return ScanFrameResult(
                stamp_s,
                peaks,
                False,
                track.x,
                track.y,
                track.theta,
                np.full((4, 4), np.nan),
                np.empty((0, 3)),
                attitude_samples=samples,
            )
        if self._path is None:
            T_cam0_camt = camera_motion(self.track0, track, self.K, self.altitude0_m, altitude_m)
            if not self.motion_compensation:
                T_cam0_camt = np.eye(4)
        T_cam_laser = self.kinematics.T_camera_laser(joints_rad)
        plane = laser_plane_in_camera(T_cam_laser)
        peaks = smooth_stripe(reject_isolated_peaks(peaks))
        points_camt = triangulate(
            self.lens.undistort_peaks(peaks), self.K, plane.point, plane.normal
        )
        if self._half_fan_rad is not None:
            points_camt = points_camt[in_laser_fan(points_camt, T_cam_laser, self._half_fan_rad)]
        if self._path is not None:
            return self._process_6dof(
                stamp_s, peaks, track, points_camt, joints_rad, altitude_m, samples
            )
        altitude = altitude_m if altitude_m is not None else self.altitude0_m
        z = points_camt[:, 2]
        points_camt = points_camt[(z >= MIN_DEPTH_M) & (z <= altitude + FLOOR_MARGIN_M)]
        points_camt = remove_self_points(
            points_camt, self.kinematics.link_segments_camera(joints_rad)
        )
        points_cam0 = transform_points(T_cam0_camt, points_camt)
        return ScanFrameResult(
            stamp_s, peaks, True, track.x, track.y, track.theta, T_cam0_camt, points_cam0
        )

    def _stripe(self, rgb: npt.NDArray[np.uint8]) -> tuple[StripePeaks, npt.NDArray[np.float64]]:
        """A frame's peaks (raw pixels) and those that are the stripe (all, without the
        filter). Frames come in order, one at a time: the filter remembers the last."""
        stripe = detect_stripe(rgb, self.reference_rgb)
        return stripe, stripe.peaks if self._stripe_filter is None else self._stripe_filter(stripe)

    def _tracked(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """What the tracker reads a frame from: the frame itself (with a lens, the tracker's
        reader turns only the raw pixels its window needs gray, `GrayWindows`)."""
        return rgb

    @property
    def six_dof(self) -> bool:
        """The motion is 6-DOF (the reconstructor was given the vehicle's attitude)."""
        return self._path is not None

    def refined_path(self) -> list[PathFrame] | None:
        """Once the sweep is over: every converged frame's 0Mt and points again, from the whole
        sweep's attitude record and one template depth (`CameraPath.refined`); None for the
        4-DOF motion, whose per-frame results are final."""
        if self._path is None:
            return None
        return self._path.refined(self.motion_compensation)

    def refined_attitude0(self) -> tuple[float, float] | None:
        """The vehicle's (roll, pitch) [rad] at the first frame as the final pass has it (the
        samples either side of it); None for the 4-DOF motion."""
        return self._path.refined_attitude0() if self._path is not None else None

    def _attitude_in(self, stamp_s: float, given: AttitudeSamples | None) -> AttitudeSamples | None:
        """Adds the IMU samples to the path (the first frame processed is cam0), and returns
        those this frame brought."""
        if self._path is None:
            if given is not None:
                raise InvalidInputError(
                    "attitude samples for a reconstructor made without: give the first "
                    "frame's to the constructor"
                )
            return None
        if given is not None:
            self._path.add_attitude(*given)
        if not self._path.started:
            self._path.begin(stamp_s)
        pending, self._pending_samples = self._pending_samples, None
        if pending is None:
            return given
        if given is None:
            return pending
        return AttitudeSamples(
            np.concatenate([pending.stamps_s, given.stamps_s]),
            np.concatenate([pending.roll_pitch_rad, given.roll_pitch_rad]),
        )

    def _process_6dof(
        self,
        stamp_s: float,
        peaks: npt.NDArray[np.float64],
        track: TrackResult,
        points_camt: npt.NDArray[np.float64],
        joints_rad: Mapping[str, float],
        altitude_m: float | None,
        samples: AttitudeSamples | None,
    ) -> ScanFrameResult:
        """A converged frame with the vehicle's attitude: the stripe's points off the robot
        and before the floor, 0Mt from `CameraPath`."""
        path = self._path
        assert path is not None
        points_camt = points_camt[points_camt[:, 2] >= MIN_DEPTH_M]
        points_camt = remove_self_points(
            points_camt, self.kinematics.link_segments_camera(joints_rad)
        )
        step = path.step(stamp_s, track, altitude_m, points_camt)
        T_cam0_camt = step.T_cam0_camt if self.motion_compensation else np.eye(4)
        points_cam0 = transform_points(T_cam0_camt, points_camt[step.not_beyond_floor])
        return ScanFrameResult(
            stamp_s,
            peaks,
            True,
            track.x,
            track.y,
            track.theta,
            T_cam0_camt,
            points_cam0,
            attitude_samples=samples,
            attitude_rad=step.attitude_rad,
            template_depth_m=step.template_depth_m,
        )

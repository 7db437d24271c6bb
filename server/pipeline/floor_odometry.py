"""The camera's pose relative to a scan's first camera frame, on live frames, from the floor.

A scan tracks one floor template from its first frame (cam0). Once the vehicle moves away
(to a grasp, to another sweep) that template leaves the image, is hidden by the arm, or
changes too much for a similarity to fit. `FloorOdometry` keeps the estimate going with a
chain of templates ("keyframes"): each is a floor patch cut from a live frame whose camera
pose in cam0 is known at that moment, tracked the way the scan tracks its own
(`TemplateTracker`, in the pinhole view of the lens), and its motion from its keyframe camera
is `TiltedFloor`'s (the IMU's roll and pitch, the floor plane). So

    0Mt = 0Mk kMt,      kMt = TiltedFloor(track_k0, K, R_g_camk, n_k).motion(track_t, R_g_camt)

with a chained template's depth at its keyframe from the scan's own floor points where the
scan has them (`floor_points_cam0`: the median depth of those that show in the template's
middle), else from the scan's floor plane (through the scan template's floor point at the
depth d0 the scan measured). The plane's normal n is the one fitted to the scan's floor
points where given (`floor_normal_cam0`), else level: a seabed slopes by degrees, and a
level plane over a 5 deg slope put the camera 1 cm off in height after a 35 cm move. A wrong
depth costs only a fraction of itself: it scales kMt, which is a small motion (the camera's
position errs by the depth's error times the change of its distance to the floor since the
keyframe, relative to that distance).

A later sweep over the same floor (a multi-sweep scan) gets its camera poses in the first
sweep's cam0 from the same odometry, fed that sweep's frames.

A new template is taken (re-anchored) when the current one nears the image border, is partly
hidden (`occluded`, e.g. by the arm, and whatever `ignore` holds, e.g. the laser), its
correlation drops, or its scale has changed by more than a similarity bears. It is chosen
on the frame's pinhole view: textured, away from the border, the occluded pixels and the
points given as not floor (`not_floor_cam0`, e.g. the scanned object). A lost track (the
tracker does not lock) leaves the estimate lost (`OdometryStep.ok` False) until the current
template is found again.

Each template in the chain adds its own error (a millimetre or so), so the chain drifts. While
a chained template is tracked, or the track is lost, the scan's own template is looked for
every `RETURN_EVERY_FRAMES` frames where the pose puts it (`template_pose`): when it shows
whole, unhidden and at a scale the tracker bears, locks with a high correlation, and gives a
pose within `RETURN_MAX_M` and `RETURN_MAX_RAD` of the chain's (a drift, not another place),
the odometry goes back to it and the chain's drift is gone (`OdometryStep.returned`).

Frames: `cam0` the scan's first camera frame, `camk` a keyframe's camera, `camt` the camera
at the frame (OpenCV optical frames, m); `g` a heading-free gravity frame, z up
(`server.pipeline.attitude`). Pixels are pinhole pixels of K (`server.pipeline.lens`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError, SeagraspError
from server.pipeline.attitude import tilt_rotation
from server.pipeline.lens import Lens
from server.pipeline.motion import TiltedFloor
from server.pipeline.sweep_fusion import template_pose
from server.pipeline.tracking import TemplateTracker, TrackResult

__all__ = [
    "FloorAnchor",
    "FloorOdometry",
    "OdometryStep",
    "choose_floor_template",
    "texture_integral",
]

_DOWN_G = np.array([0.0, 0.0, -1.0])
# Re-anchor when the template's corners come this close to the image border [fraction of the
# image width], less of it than this is visible, its correlation drops under this, or its
# scale leaves this range (relative to its keyframe).
BORDER_FRACTION = 0.03
REANCHOR_VISIBLE = 0.8
REANCHOR_CORRELATION = 0.85
REANCHOR_SCALE = (0.85, 1.18)
# A floor normal given that tilts more than this from level is not taken (the level one is):
# a seabed slopes by a few degrees, a fit that says more saw something else [rad].
MAX_FLOOR_TILT_RAD = math.radians(15.0)
# A chained template's depth comes from the scan's floor points when this many show in it.
MIN_FLOOR_POINTS = 30
# After a frame where no new template could be taken, the next try waits this many frames.
RETRY_FRAMES = 3
# A chained template's side relative to the scan's [1].
TEMPLATE_FRACTION = 0.75
# When no patch of that side is free (the arm across the middle of the view, the object and
# the laser's light beside it), a smaller one of this fraction of it is taken [1]: the
# smaller template tracks less finely, but the pose goes on.
SMALL_TEMPLATE_FRACTION = 0.6
# The scan's own template is looked for this often while another is tracked or the track is
# lost [frames]; it is taken back when it locks at this correlation and puts the camera
# within these of the chain's pose [m, rad] (a chain drifts by millimetres; a lock further
# off is on some other patch of floor).
RETURN_EVERY_FRAMES = 5
RETURN_CORRELATION = 0.9
RETURN_MAX_M = 0.03
RETURN_MAX_RAD = math.radians(2.0)
# Not-floor points are kept out of a new template by this margin [px at 640 px width]: wide,
# since the scan sees an object's top, not its flanks, and a template that takes in some of
# the object measures the object's scale, not the floor's, as the camera heaves.
NOT_FLOOR_MARGIN_PX = 32.0
# The trackers' finest level (`TemplateTracker`): a moving camera's track settles to this [px]
# in this many iterations (a scan's hovering one to 0.005 px in 10).
FINE_TOLERANCE_PX = 0.02
FINE_ITERATIONS = 20


@dataclass(frozen=True)
class FloorAnchor:
    """Where the odometry starts: a scan's floor template and the geometry of its first frame.

    Attributes:
        first_rgb: the scan's first frame, raw (H, W, 3) uint8.
        roi: the template (x, y, w, h) [px] in that frame's pinhole view (the scan's `roi`).
        K: (3, 3) camera matrix [px]; `distortion` its k1 k2 p1 p2 k3.
        depth0_m: the floor's depth under the template at the first frame (z along the
            optical axis) [m].
        R_g_cam0: (3, 3) the camera's orientation at the first frame in the gravity frame
            (`tilt_rotation(roll, pitch) @ R_vehicle_camera`).
        R_vehicle_camera: (3, 3) the camera's mount on the hull.
        last_track: the template's pose (x, y [px], theta [rad], scale) in the scan's last
            tracked frame, where the odometry's search starts; None: where it was cut.
    """

    first_rgb: npt.NDArray[np.uint8]
    roi: tuple[int, int, int, int]
    K: npt.NDArray[np.float64]
    distortion: tuple[float, float, float, float, float]
    depth0_m: float
    R_g_cam0: npt.NDArray[np.float64]
    R_vehicle_camera: npt.NDArray[np.float64]
    last_track: tuple[float, float, float, float] | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        h, w = self.first_rgb.shape[:2]
        return int(w), int(h)


@dataclass(frozen=True)
class OdometryStep:
    """One frame's estimate: `ok` when the current template is tracked; `T_cam0_camt` (4, 4)
    the camera in cam0 [m] (the last good one when not `ok`); `keyframe` the index of the
    template tracked (0: the scan's), `reanchored` whether this frame started a new one,
    `returned` whether it went back to the scan's own template (the chain's drift dropped)."""

    stamp_s: float
    ok: bool
    T_cam0_camt: npt.NDArray[np.float64]
    keyframe: int
    reanchored: bool
    correlation: float
    visible: float
    returned: bool = False


@dataclass
class _Keyframe:
    index: int
    tracker: TemplateTracker
    floor: TiltedFloor
    T_cam0_camk: npt.NDArray[np.float64]
    depth_m: float
    size: tuple[int, int]


def texture_integral(gray: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """The integral image of a gray view's texture (the structure tensor's minimum
    eigenvalue), (H + 1, W + 1): what `choose_floor_template` ranks patches by."""
    eig = cast(npt.NDArray[np.float32], cv2.cornerMinEigenVal(gray, blockSize=5, ksize=3))
    return cast(npt.NDArray[np.float64], cv2.integral(eig.astype(np.float64)))


def choose_floor_template(
    gray: npt.NDArray[np.uint8],
    size_px: int,
    exclude: npt.NDArray[np.bool_] | None,
    margin_px: int,
    *,
    texture: npt.NDArray[np.float64] | None = None,
    support: npt.NDArray[np.int32] | None = None,
    min_support: int = 0,
) -> tuple[int, int, int, int] | None:
    """A textured square patch (x, y, w, h) [px] of a gray pinhole view for a new template:
    inside the image by `margin_px`, clear of `exclude` (bool (H, W)), with the strongest
    texture (mean minimum eigenvalue of the structure tensor) weighed by its distance from the
    border (a patch far from it lasts longer). With `support` (the integral image (H + 1,
    W + 1) of a count per pixel, e.g. of the scan's floor points), only a patch whose middle
    half holds at least `min_support` of them. `texture`: `texture_integral(gray)`, when the
    caller has it. None when no candidate is free."""
    h, w = gray.shape[:2]
    size = int(size_px)
    lo = int(margin_px)
    if size < 16 or w - 2 * lo < size or h - 2 * lo < size:
        return None
    # Sums over any rectangle from the integral images.
    eig_sum = texture_integral(gray) if texture is None else texture
    bad = (
        cv2.integral(exclude.astype(np.uint8)) if exclude is not None else None
    )  # counts of excluded pixels
    step = max(4, size // 6)
    quarter = size // 4
    best, best_score = None, 0.0
    for y in range(lo, h - lo - size + 1, step):
        for x in range(lo, w - lo - size + 1, step):
            if bad is not None:
                n_bad = bad[y + size, x + size] - bad[y, x + size] - bad[y + size, x] + bad[y, x]
                if n_bad > 0:
                    continue
            if support is not None and min_support > 0:
                y0, y1, x0, x1 = y + quarter, y + size - quarter, x + quarter, x + size - quarter
                n = support[y1, x1] - support[y0, x1] - support[y1, x0] + support[y0, x0]
                if n < min_support:
                    continue
            s = eig_sum[y + size, x + size] - eig_sum[y, x + size] - eig_sum[y + size, x]
            s += eig_sum[y, x]
            clearance = min(x, y, w - x - size, h - y - size) - lo
            score = float(s) / (size * size) * math.sqrt(min(1.0, (clearance + 1) / size))
            if score > best_score:
                best, best_score = (int(x), int(y), size, size), score
    return best


class FloorOdometry:
    """0Mt on live frames from a scan's floor (module docstring). Not thread-safe: one caller.

    `update` takes each raw frame with the IMU's (roll, pitch) at its stamp, and optional
    masks in the pinhole view: `ignore` (light to leave out of the fit: the laser),
    `occluded` (what hides the floor: the arm; left out of the fit, and no template is taken
    on it), `occluded_soon` (where the occluder is about to be: the arm's sweep ahead; a
    template it is about to cover is replaced while it is still seen, and no new one is taken
    there), and `not_floor_cam0` (N, 3) points in cam0 [m] that are not floor (no template on
    them). `floor_points_cam0` (N, 3): the scan's floor points in cam0 [m], which give a
    chained template its depth (None: the floor plane does); `floor_normal_cam0` (3,): their
    plane's normal in cam0, toward the floor (None: level, from the IMU's attitude).
    """

    def __init__(
        self,
        anchor: FloorAnchor,
        floor_points_cam0: npt.NDArray[np.float64] | None = None,
        *,
        floor_normal_cam0: npt.ArrayLike | None = None,
    ) -> None:
        self.K = np.asarray(anchor.K, dtype=np.float64)
        self.K_inv = np.linalg.inv(self.K)
        w, h = anchor.image_size
        self.size = (w, h)
        self.lens = Lens(self.K, anchor.distortion, self.size)
        self.R_vc = np.asarray(anchor.R_vehicle_camera, dtype=np.float64)
        R_g0 = np.asarray(anchor.R_g_cam0, dtype=np.float64)
        first = self._tracked(anchor.first_rgb)
        tracker = self._tracker(first, anchor.roi)
        # The template's pose in the first frame, as the scan's reconstructor takes it.
        track0 = tracker.track(first)
        if not track0.converged:
            raise InvalidInputError("the scan's template does not track in its own first frame")
        # The first live frame's search starts where the scan last saw the template.
        self._start = anchor.last_track
        # The floor plane in cam0, n0 . P = h0, through the template's floor point: its normal
        # the one given (the scan's floor points'), level without one or when it tilts more
        # than a seabed does.
        self.n0 = R_g0.T @ _DOWN_G
        if floor_normal_cam0 is not None:
            n = np.asarray(floor_normal_cam0, dtype=np.float64).reshape(3)
            n = n / max(float(np.linalg.norm(n)), 1e-12)
            if np.all(np.isfinite(n)) and float(n @ self.n0) >= math.cos(MAX_FLOOR_TILT_RAD):
                self.n0 = n
        m0 = self.K_inv @ (track0.x, track0.y, 1.0)
        self.h0 = float(anchor.depth0_m) * float(self.n0 @ m0)
        if not (math.isfinite(self.h0) and self.h0 > 0.0):
            raise InvalidInputError("the scan's template does not look at the floor")
        self.template_px = max(16, int(round(anchor.roi[2] * TEMPLATE_FRACTION)))
        self.border_px = max(2.0, BORDER_FRACTION * w)
        self._keyframe = _Keyframe(
            0,
            tracker,
            TiltedFloor(track0, self.K, R_g0, self.n0),
            np.eye(4),
            float(anchor.depth0_m),
            tracker.size,
        )
        self._keyframes = 1
        # The scan's own template: the chain's root, looked for again (module docstring).
        self._scan_keyframe = self._keyframe
        self._scan_roi = anchor.roi
        self._return_in = RETURN_EVERY_FRAMES
        self.floor_points_cam0 = (
            None if floor_points_cam0 is None else np.asarray(floor_points_cam0, np.float64)
        )
        # Frames to wait before trying again after no new template could be taken.
        self._retry_in = 0
        self.T_cam0_camt = np.eye(4)
        self.ok = True

    def _tracker(
        self, frame: npt.NDArray[np.uint8], roi: tuple[int, int, int, int]
    ) -> TemplateTracker:
        return TemplateTracker(
            frame,
            roi=roi,
            read_window=None if self.lens.identity else self.lens.undistort_window,
            fine_tolerance_px=FINE_TOLERANCE_PX,
            fine_iterations=FINE_ITERATIONS,
        )

    @property
    def keyframes(self) -> int:
        """How many templates the odometry has tracked (the scan's included)."""
        return self._keyframes

    def _tracked(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """As the scan's tracker reads a frame: itself, or with a lens its gray image."""
        if self.lens.identity:
            return rgb
        return cast(npt.NDArray[np.uint8], cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))

    def update(
        self,
        rgb: npt.NDArray[np.uint8],
        stamp_s: float,
        roll_pitch_rad: tuple[float, float],
        *,
        ignore: npt.NDArray[np.bool_] | None = None,
        occluded: npt.NDArray[np.bool_] | None = None,
        occluded_soon: npt.NDArray[np.bool_] | None = None,
        not_floor_cam0: npt.NDArray[np.float64] | None = None,
    ) -> OdometryStep:
        """The camera's pose in cam0 at this frame (see the class docstring)."""
        kf = self._keyframe
        frame = self._tracked(rgb)
        hidden = _union(ignore, occluded)
        R_g_camt = tilt_rotation(*roll_pitch_rad) @ self.R_vc
        start, self._start = self._start, None
        try:
            track = kf.tracker.track(frame, ignore=hidden, start=start)
        except SeagraspError:
            track = None
        motion = None
        if track is not None and track.converged:
            try:
                motion = kf.floor.motion(track, R_g_camt)
            except SeagraspError:
                motion = None
        returned = False
        if kf.index != 0:
            self._return_in -= 1
            if self._return_in <= 0:
                self._return_in = RETURN_EVERY_FRAMES
                chain = (
                    kf.T_cam0_camk @ motion.transform(kf.depth_m)
                    if motion is not None
                    else self.T_cam0_camt
                )
                back = self._refind_scan_template(frame, hidden, R_g_camt, chain)
                if back is not None:
                    track, self.T_cam0_camt = back
                    kf = self._keyframe = self._scan_keyframe
                    returned = True
        if not returned:
            if track is None or motion is None:
                self.ok = False
                # A lock the floor's motion refused reports nothing of it; a lost one its fit.
                lost = track is not None and not track.converged
                return OdometryStep(
                    stamp_s,
                    False,
                    self.T_cam0_camt.copy(),
                    kf.index,
                    False,
                    track.correlation if lost and track is not None else 0.0,
                    track.visible if lost and track is not None else 0.0,
                )
            self.T_cam0_camt = kf.T_cam0_camk @ motion.transform(kf.depth_m)
        assert track is not None
        self.ok = True
        reanchored = False
        if self._retry_in > 0:
            self._retry_in -= 1
        else:
            wanted = self._wants_new_template(track, kf, hidden, occluded_soon)
            if wanted is not None:
                reanchored = self._reanchor(
                    frame, rgb, R_g_camt, occluded, ignore, not_floor_cam0, occluded_soon, wanted
                )
            if wanted is not None and not reanchored:
                self._retry_in = RETRY_FRAMES
        return OdometryStep(
            stamp_s,
            True,
            self.T_cam0_camt.copy(),
            self._keyframe.index,
            reanchored,
            track.correlation,
            track.visible,
            returned,
        )

    # -- back to the scan's template ---------------------------------------------------------

    def _refind_scan_template(
        self,
        frame: npt.NDArray[np.uint8],
        hidden: npt.NDArray[np.bool_] | None,
        R_g_camt: npt.NDArray[np.float64],  # noqa: N803
        chain: npt.NDArray[np.float64],
    ) -> tuple[TrackResult, npt.NDArray[np.float64]] | None:
        """The scan's template tracked in this frame from where the chain's pose `chain`
        (0Mt (4, 4)) puts it, and the pose it gives; None when it does not show whole and
        unhidden, does not lock well, or puts the camera too far from `chain` (module
        docstring)."""
        kf0 = self._scan_keyframe
        predicted = template_pose(self._scan_roi, self.K, self.n0, self.h0, chain)
        if predicted is None:
            return None
        scale = predicted[3]
        if not (REANCHOR_SCALE[0] <= scale / kf0.floor.track0.scale <= REANCHOR_SCALE[1]):
            return None
        uv = _corners(predicted, kf0.size)
        w, h = self.size
        b = self.border_px
        if (uv < b).any() or (uv[:, 0] > w - 1 - b).any() or (uv[:, 1] > h - 1 - b).any():
            return None
        if hidden is not None and _covered(hidden, uv) > 1.0 - REANCHOR_VISIBLE:
            return None
        try:
            track = kf0.tracker.track(frame, ignore=hidden, start=predicted)
            if not track.converged or track.correlation < RETURN_CORRELATION:
                return None
            T = kf0.floor.motion(track, R_g_camt).transform(kf0.depth_m)
        except SeagraspError:
            return None
        moved = float(np.linalg.norm(T[:3, 3] - chain[:3, 3]))
        cos_turn = (float(np.trace(T[:3, :3].T @ chain[:3, :3])) - 1.0) / 2.0
        if moved > RETURN_MAX_M or math.acos(max(-1.0, min(1.0, cos_turn))) > RETURN_MAX_RAD:
            return None
        return track, T

    # -- re-anchoring ----------------------------------------------------------------------

    def _wants_new_template(
        self,
        track: TrackResult,
        kf: _Keyframe,
        hidden: npt.NDArray[np.bool_] | None,
        occluded_soon: npt.NDArray[np.bool_] | None,
    ) -> str | None:
        """Whether the template must go: "now" when it nears the border, is partly hidden,
        correlates less, or has scaled; "soon" when only the occluder's sweep ahead is about
        to hide it; None to keep it."""
        w, h = self.size
        uv = _corners((track.x, track.y, track.theta, track.scale), kf.size)
        b = self.border_px
        near_border = bool(
            (uv[:, 0] < b).any()
            or (uv[:, 0] > w - 1 - b).any()
            or (uv[:, 1] < b).any()
            or (uv[:, 1] > h - 1 - b).any()
        )
        if (
            near_border
            or track.visible < REANCHOR_VISIBLE
            or track.correlation < REANCHOR_CORRELATION
            or not (REANCHOR_SCALE[0] <= track.scale <= REANCHOR_SCALE[1])
        ):
            return "now"
        if occluded_soon is not None and occluded_soon.any():
            if _covered(occluded_soon, uv) > 1.0 - REANCHOR_VISIBLE:
                return "soon"
        return None

    def _reanchor(
        self,
        frame: npt.NDArray[np.uint8],
        rgb: npt.NDArray[np.uint8],
        R_g_camt: npt.NDArray[np.float64],  # noqa: N803
        occluded: npt.NDArray[np.bool_] | None,
        ignore: npt.NDArray[np.bool_] | None,
        not_floor_cam0: npt.NDArray[np.float64] | None,
        occluded_soon: npt.NDArray[np.bool_] | None = None,
        wanted: str = "now",
    ) -> bool:
        """A new template on this frame, its keyframe the current pose; False (the current one
        goes on) when no patch is free or textured enough.

        The patch keeps clear of the occluder's sweep ahead (`occluded_soon`), of the
        template's side or else a smaller one (`SMALL_TEMPLATE_FRACTION`); a template that
        must go `now` takes a patch in that sweep rather than none."""
        view = self.lens.undistort_image(rgb)
        gray = cast(npt.NDArray[np.uint8], cv2.cvtColor(view, cv2.COLOR_RGB2GRAY))
        exclude = _union(occluded, ignore)
        if not_floor_cam0 is not None and len(not_floor_cam0):
            exclude = _union(exclude, self._not_floor_mask(not_floor_cam0))
        excludes = [_union(exclude, occluded_soon)]
        if wanted == "now" and occluded_soon is not None:
            excludes.append(exclude)
        small_px = max(16, int(round(self.template_px * SMALL_TEMPLATE_FRACTION)))
        texture = texture_integral(gray)
        # Floor the scan measured first: a patch the scan has no points on may be the
        # object's unlit side (a template on the amphora's foot, 5 cm over the floor, put
        # the camera 8 cm off within two seconds).
        support = self._floor_support()
        needs = (MIN_FLOOR_POINTS, 0) if support is not None else (0,)
        # In that order of preference: measured floor, clear of the sweep ahead, full side.
        tries = (
            choose_floor_template(
                gray,
                size_px,
                excluded,
                int(math.ceil(self.border_px)) + max(2, size_px // 8),
                texture=texture,
                support=support,
                min_support=need,
            )
            for need, excluded, size_px in itertools.product(
                needs, excludes, (self.template_px, small_px)
            )
        )
        roi = next((r for r in tries if r is not None), None)
        if roi is None:
            return False
        T = self.T_cam0_camt
        x, y, tw, th = roi
        centre = np.array([x + (tw - 1) / 2.0, y + (th - 1) / 2.0, 1.0])
        m = self.K_inv @ centre
        R, c = T[:3, :3], T[:3, 3]
        along = float(self.n0 @ (R @ m))
        depth = (self.h0 - float(self.n0 @ c)) / along if along > 1e-6 else -1.0
        measured = self._floor_depth(roi)
        if measured is not None:
            depth = measured
        if not (math.isfinite(depth) and depth > 0.05):
            return False
        try:
            tracker = self._tracker(frame, roi)
            track0 = tracker.track(frame, ignore=ignore)
        except SeagraspError:
            return False
        if not track0.converged:
            return False
        floor = TiltedFloor(track0, self.K, R_g_camt, R.T @ self.n0)
        self._keyframe = _Keyframe(self._keyframes, tracker, floor, T.copy(), depth, (tw, th))
        self._keyframes += 1
        return True

    def _shown(
        self, points_cam0: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Where points (N, 3) in cam0 show at the current pose: pinhole pixels (M, 2) and
        depths [m] (M,) of those in front of the camera."""
        T_t0 = np.linalg.inv(self.T_cam0_camt)
        p = np.asarray(points_cam0, dtype=np.float64) @ T_t0[:3, :3].T + T_t0[:3, 3]
        p = p[p[:, 2] > 0.05]
        uv = (p[:, :2] / p[:, 2:3]) @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, p[:, 2]

    def _pixels(self, uv: npt.NDArray[np.float64]) -> npt.NDArray[np.intp]:
        """The image pixels (M, 2) (column, row) that pinhole points `uv` (N, 2) fall on."""
        w, h = self.size
        inside = (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5)
        inside &= uv[:, 1] < h - 0.5
        return np.rint(uv[inside]).astype(np.intp)

    def _floor_depth(self, roi: tuple[int, int, int, int]) -> float | None:
        """The median depth [m] at the current pose of the floor points that show in `roi`
        (the middle half of it), None with fewer than `MIN_FLOOR_POINTS`."""
        if self.floor_points_cam0 is None or not len(self.floor_points_cam0):
            return None
        uv, depth = self._shown(self.floor_points_cam0)
        x, y, w, h = roi
        inside = (np.abs(uv[:, 0] - (x + (w - 1) / 2)) <= w / 4) & (
            np.abs(uv[:, 1] - (y + (h - 1) / 2)) <= h / 4
        )
        if int(inside.sum()) < MIN_FLOOR_POINTS:
            return None
        return float(np.median(depth[inside]))

    def _floor_support(self) -> npt.NDArray[np.int32] | None:
        """The integral image (H + 1, W + 1) of how many of the scan's floor points show at
        each pixel at the current pose; None without them."""
        if self.floor_points_cam0 is None or not len(self.floor_points_cam0):
            return None
        w, h = self.size
        counts = np.zeros((h, w), np.int32)
        ij = self._pixels(self._shown(self.floor_points_cam0)[0])
        np.add.at(counts, (ij[:, 1], ij[:, 0]), 1)
        integral = np.zeros((h + 1, w + 1), np.int32)
        integral[1:, 1:] = counts.cumsum(axis=0).cumsum(axis=1)
        return integral

    def _not_floor_mask(self, points_cam0: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Pixels where the points (N, 3) in cam0 show at the current pose, grown by a margin."""
        w, h = self.size
        mask = np.zeros((h, w), np.uint8)
        ij = self._pixels(self._shown(points_cam0)[0])
        if len(ij):
            mask[ij[:, 1], ij[:, 0]] = 1
            r = max(1, int(round(NOT_FLOOR_MARGIN_PX * w / 640)))
            mask = cast(
                npt.NDArray[np.uint8],
                cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)),
            )
        return mask.astype(bool)


def _corners(
    pose: tuple[float, float, float, float], size: tuple[int, int]
) -> npt.NDArray[np.float64]:
    """The frame pixels (4, 2) of the corners of a template of `size` (w, h) [px] at `pose`
    (x, y [px], theta [rad], scale), as `TrackResult` gives one."""
    x, y, theta, scale = pose
    c, s = scale * math.cos(theta), scale * math.sin(theta)
    half = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    half *= ((size[0] - 1) / 2.0, (size[1] - 1) / 2.0)
    return cast(npt.NDArray[np.float64], half @ np.array([[c, s], [-s, c]]) + (x, y))


def _covered(mask: npt.NDArray[np.bool_], corners_uv: npt.NDArray[np.float64]) -> float:
    """The fraction of the quadrilateral `corners_uv` (4, 2) [px] that `mask` (H, W) holds
    (drawn within its bounding box only: this runs on every frame while the arm moves)."""
    h, w = mask.shape
    pts = np.rint(corners_uv).astype(np.int32)
    x0, y0 = np.clip(pts.min(axis=0), 0, (w, h))
    x1, y1 = np.clip(pts.max(axis=0) + 1, 0, (w, h))
    if x1 <= x0 or y1 <= y0:
        return 0.0
    footprint = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(footprint, pts - (x0, y0), 1)
    inside = footprint.astype(bool)
    return float(mask[y0:y1, x0:x1][inside].mean()) if inside.any() else 0.0


def _union(*masks: npt.NDArray[np.bool_] | None) -> npt.NDArray[np.bool_] | None:
    given: Sequence[npt.NDArray[np.bool_]] = [m for m in masks if m is not None]
    if not given:
        return None
    out = given[0].copy()
    for m in given[1:]:
        out |= m
    return out

"""The vehicle's pose in a scan's world frame from the camera, and its offset from the navigation.

A scan's cloud and every plan on it live in the scan's world frame: the navigation's estimate
at the scan's first frame (WMC0, the scan's `T_world_camera`). The navigation drifts after
it; the floor does not. `Relocaliser` follows the scan's floor on live frames
(`FloorOdometry`, from the scan's end state), so the vehicle's pose in the scan's frame is

    WMV_visual(t) = WMC0 0Mt VMC^-1

and the relocalisation is that minus the navigation's estimate at the same stamp, in the
world frame: `Relocalisation` (dx, dy, dz [m], dyaw [rad]; `ok` while the floor is tracked;
the age of the last good fix). A target the plan gives in the scan's frame is reached by
commanding it minus that offset (the navigation's frame, where station keeping runs).

Per frame, the arm's silhouette (its capsules projected at the frame's joints) is what hides
the floor, the laser's light (its colour well above the water's) is left out, and the scan's
points above the floor
(the object) are no place for a new template.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from server.pipeline.attitude import AttitudeSamples, AttitudeSeries
from server.pipeline.floor_odometry import FloorAnchor, FloorOdometry, OdometryStep
from server.pipeline.kinematics import CAMERA_FRAME, RobotKinematics
from server.pipeline.pose import Pose
from server.pipeline.transforms import wrap_angle, yaw_from_rotation

__all__ = ["Relocalisation", "Relocaliser", "arm_silhouette", "floor_heights"]

log = logging.getLogger(__name__)

# The arm's silhouette is grown by this for its shading and the tracker's window [px at 640].
ARM_MARGIN_PX = 10.0
# The arm's links are drawn from this far in front of the camera on [m].
NEAR_M = 0.02
# Where the arm is about to be: its silhouette at the joints it reaches at its present speeds
# in this much robot time, drawn at ARM_LOOKAHEAD_STEPS postures along the way [s]. A
# template taken in its path was covered within 2 s as the arm swung to its pre-grasp
# posture, too fast to replace while it was still seen, and the pose was lost with the arm
# held over it.
ARM_LOOKAHEAD_S = 1.5
ARM_LOOKAHEAD_STEPS = 3
# Joints slower than this are taken as still for the look-ahead [rad/s or m/s].
ARM_STILL_SPEED = 0.01
# The laser's light is masked this far either side [px at 640].
STRIPE_HALF_WIDTH_PX = 10.0
# A pixel is the laser's where the laser colour's channel leads the others by this [8-bit].
LASER_LEAD = 40
# Scan points this far above the floor plane are not floor (the object) [m].
NOT_FLOOR_HEIGHT_M = 0.015
# How far the navigation may drift from the floor [m, m/s] (the defaults of the console's
# `execution.navigation_drift_m` and `navigation_drift_mps`): a fix whose offset from the
# navigation has moved more than DRIFT_M + DRIFT_RATE_MPS * t from the first fix's, t the
# robot time since it, or more than DRIFT_M from the median of the fixes of the last
# JUMP_WINDOW_S, is refused (the fix counts as lost). A template on something that moves
# with the camera (the robot itself) tracks perfectly and says the camera stands still while
# the navigation says it moves: trusted, the execution chased that offset and drove the
# vehicle over a metre away. The dive sim's navigation drifts by 0.2 mm/s of bias and a
# 3 cm/min random walk, a DVL-aided INS by 0.1-1 % of the distance it travels. DRIFT_M also
# bears the navigation's white noise: with the dive sim's (5 mm per axis and sample) the
# offset moved 3.0-3.5 cm from the oldest fix of the last 2 s three or four times in a 50 s
# mission.
DRIFT_M = 0.05
DRIFT_RATE_MPS = 0.002
DRIFT_RAD = 0.035
DRIFT_RATE_RAD_S = 0.0005
JUMP_WINDOW_S = 2.0
# Refused fixes are logged at most once per this much robot time [s].
REFUSED_LOG_S = 10.0
# The live attitude's line fit looks back this far [s]: a tilt error of e rad moves the
# visual position by e times the altitude, so the fit trades the IMU's noise for its lag.
ATTITUDE_WINDOW_S = 0.3


@dataclass(frozen=True)
class Relocalisation:
    """Visual minus navigation, world frame: position [m] and heading [rad] of the vehicle, at
    the last good fix (robot time `fix_stamp_s` [s]); `ok` when the latest frame gave one."""

    ok: bool
    dx_m: float
    dy_m: float
    dz_m: float
    dyaw_rad: float
    fix_stamp_s: float
    stamp_s: float

    @classmethod
    def fix(cls, visual: Pose, navigation: Pose, stamp_s: float) -> Relocalisation:
        """A good fix at robot time `stamp_s` [s]: the vehicle at `visual` by the camera and
        at `navigation` by the navigation then (world)."""
        return cls(
            True,
            visual.x - navigation.x,
            visual.y - navigation.y,
            visual.z - navigation.z,
            float(wrap_angle(visual.yaw - navigation.yaw)),
            float(stamp_s),
            float(stamp_s),
        )

    def age_s(self, now_s: float) -> float:
        """Robot seconds since the last good fix."""
        return max(0.0, float(now_s) - self.fix_stamp_s)

    def as_dict(self, now_s: float) -> dict[str, float | bool]:
        """The `/api/state` `relocalisation` object at robot time `now_s`."""
        return {
            "ok": self.ok,
            "dx_m": self.dx_m,
            "dy_m": self.dy_m,
            "dz_m": self.dz_m,
            "dyaw_rad": self.dyaw_rad,
            "age_s": self.age_s(now_s),
        }

    def to_navigation(self, goal: Pose) -> Pose:
        """The navigation-frame pose that puts the vehicle at `goal` of the scan's frame."""
        return Pose(
            goal.x - self.dx_m,
            goal.y - self.dy_m,
            goal.z - self.dz_m,
            wrap_angle(goal.yaw - self.dyaw_rad),
            roll=goal.roll,
            pitch=goal.pitch,
        )

    def to_scan(self, navigation: Pose) -> Pose:
        """The scan-frame pose of a vehicle the navigation puts at `navigation`."""
        return Pose(
            navigation.x + self.dx_m,
            navigation.y + self.dy_m,
            navigation.z + self.dz_m,
            wrap_angle(navigation.yaw + self.dyaw_rad),
            roll=navigation.roll,
            pitch=navigation.pitch,
        )


class FixMean:
    """The mean of the fixes of the last `window_s` of robot time [s]. Each fix is the camera's
    pose minus one navigation sample, so it carries that sample's white noise (a dive's 5 mm
    per axis): a setpoint following single fixes, and a check of the navigation's mean against
    it, would chase that noise frame by frame and never settle within a tolerance."""

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._fixes: deque[Relocalisation] = deque()

    def add(self, estimate: Relocalisation) -> Relocalisation:
        """`estimate` with the mean offsets of its fix and those of the window before it (a
        fix already held, the latest one again, is not counted twice)."""
        fixes = self._fixes
        if not fixes or estimate.fix_stamp_s > fixes[-1].fix_stamp_s:
            fixes.append(estimate)
        while fixes[0].fix_stamp_s < estimate.fix_stamp_s - self.window_s:
            fixes.popleft()
        yaw = math.atan2(
            sum(math.sin(f.dyaw_rad) for f in fixes), sum(math.cos(f.dyaw_rad) for f in fixes)
        )
        return replace(
            estimate,
            dx_m=float(np.mean([f.dx_m for f in fixes])),
            dy_m=float(np.mean([f.dy_m for f in fixes])),
            dz_m=float(np.mean([f.dz_m for f in fixes])),
            dyaw_rad=yaw,
        )


def arm_silhouette(
    kinematics: RobotKinematics,
    K: npt.NDArray[np.float64],  # noqa: N803
    image_size: tuple[int, int],
    joints: Mapping[str, float],
    margin_px: float,
) -> npt.NDArray[np.bool_]:
    """Where the arm's capsules, the whole arm's from its first joint on, show in the pinhole
    view at `joints` (bool (H, W)), each grown by `margin_px`. The camera is on the hull: the
    vehicle's pose does not matter. A link that reaches behind the camera is drawn up to
    `NEAR_M` in front of it (the upper arm passes beside the lens when the arm reaches down:
    dropping it left a template on the arm, which moves with the camera)."""
    w, h = image_size
    mask = np.zeros((h, w), np.uint8)
    q = kinematics.configuration(np.zeros(4), joints)
    capsules = kinematics.link_capsules_world(q, whole_arm=True)
    T_cw = np.linalg.inv(kinematics.frame_poses(q)[CAMERA_FRAME])
    fx, fy = float(K[0, 0]), float(K[1, 1])
    # Pixel coordinates drawn are kept within this of the image (OpenCV draws in int32).
    reach = 4.0 * (w + h)
    for capsule, a_w, b_w in capsules:
        a, b = np.array([a_w, b_w]) @ T_cw[:3, :3].T + T_cw[:3, 3]
        if a[2] < NEAR_M and b[2] < NEAR_M:
            continue  # wholly behind the camera
        # The part in front of the near plane.
        if a[2] < NEAR_M:
            a = a + (NEAR_M - a[2]) / (b[2] - a[2]) * (b - a)
        elif b[2] < NEAR_M:
            b = b + (NEAR_M - b[2]) / (a[2] - b[2]) * (a - b)
        # Samples along the axis, each a disc of the capsule's radius at its depth, and the
        # segments between them at the nearer sample's radius.
        ps = a + np.linspace(0.0, 1.0, 9)[:, None] * (b - a)
        uv = np.column_stack(
            [fx * ps[:, 0] / ps[:, 2] + K[0, 2], fy * ps[:, 1] / ps[:, 2] + K[1, 2]]
        )
        uv = np.clip(uv, -reach, reach)
        r = fx * capsule.radius_m / ps[:, 2] + margin_px
        for i in range(len(ps)):
            if -r[i] < uv[i, 0] < w + r[i] and -r[i] < uv[i, 1] < h + r[i]:
                centre = (int(round(uv[i, 0])), int(round(uv[i, 1])))
                cv2.circle(mask, centre, int(math.ceil(min(r[i], reach))), 1, -1)
            if i:
                thick = int(math.ceil(2.0 * min(max(r[i - 1], r[i]), reach)))
                start = (int(round(uv[i - 1, 0])), int(round(uv[i - 1, 1])))
                end = (int(round(uv[i, 0])), int(round(uv[i, 1])))
                cv2.line(mask, start, end, 1, max(1, thick))
    return mask.astype(bool)


def fit_floor_plane(
    points: npt.NDArray[np.float64], down: npt.NDArray[np.float64], iterations: int = 4
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The floor plane under points (N, 3) and each point's height over it: a plane fitted to
    the points (`down` (3,) the gravity's direction in their frame), refitted to those within
    `NOT_FLOOR_HEIGHT_M` of it, so that the object above and a sloping floor do not bias it.

    Returns:
        The plane's unit normal toward the floor (n . P = h > 0 on it, for points in front of
        a camera above it; `down` itself with fewer than 3 points), and the heights (N,) [m].
    """
    d = np.asarray(down, dtype=np.float64) / float(np.linalg.norm(down))
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    up = -(points @ d)  # height along the vertical, up
    A = np.column_stack([points @ a, points @ b, np.ones(len(points))])
    keep = np.ones(len(points), dtype=bool)
    residual = up - float(np.median(up)) if len(points) else up
    normal = d
    for _ in range(iterations):
        if int(keep.sum()) < 3:
            break
        coef, *_ = np.linalg.lstsq(A[keep], up[keep], rcond=None)
        residual = up - A @ coef
        keep = np.abs(residual) <= NOT_FLOOR_HEIGHT_M
        # up = ca (P . a) + cb (P . b) + c0 on the plane: P . (d + ca a + cb b) = -c0.
        n = d + coef[0] * a + coef[1] * b
        normal = n / float(np.linalg.norm(n))
    # Heights along the vertical over the plane (what `NOT_FLOOR_HEIGHT_M` is measured in).
    return normal, residual


def floor_heights(
    points: npt.NDArray[np.float64], down: npt.NDArray[np.float64], iterations: int = 4
) -> npt.NDArray[np.float64]:
    """Each point's height [m] above the floor under it (`fit_floor_plane`'s)."""
    return fit_floor_plane(points, down, iterations)[1]


class Relocaliser:
    """The vehicle's visual pose in a scan's world frame, frame by frame (module docstring).
    Not thread-safe: one caller.

    Args:
        anchor: the scan's end state (`FloorAnchor`).
        T_world_cam0: (4, 4) WMC0, the scan's `T_world_camera`.
        T_vehicle_camera: (4, 4) VMC, the camera's mount on the hull.
        kinematics: the robot's model (its own copy: not thread-safe).
        points_world: (N, 3) the scan's cloud [m], world frame (its points above the floor
            are kept out of new templates), or None.
        laser_rgb: the laser's colour, for its stripe's mask.
        drift_m, drift_rate_mps: how far the navigation may drift from the floor (see
            `DRIFT_M`): a fix that puts it further is refused.
    """

    def __init__(
        self,
        anchor: FloorAnchor,
        T_world_cam0: npt.ArrayLike,  # noqa: N803
        T_vehicle_camera: npt.ArrayLike,  # noqa: N803
        kinematics: RobotKinematics,
        *,
        points_world: npt.NDArray[np.float64] | None = None,
        laser_rgb: tuple[int, int, int] = (0, 255, 0),
        drift_m: float = DRIFT_M,
        drift_rate_mps: float = DRIFT_RATE_MPS,
    ) -> None:
        self.T_world_cam0 = np.asarray(T_world_cam0, dtype=np.float64)
        self.not_floor_cam0: npt.NDArray[np.float64] | None = None
        floor_cam0: npt.NDArray[np.float64] | None = None
        normal_cam0: npt.NDArray[np.float64] | None = None
        if points_world is not None and len(points_world):
            T_0w = np.linalg.inv(self.T_world_cam0)
            p = np.asarray(points_world, dtype=np.float64) @ T_0w[:3, :3].T + T_0w[:3, 3]
            down = np.asarray(anchor.R_g_cam0, dtype=np.float64).T @ (0.0, 0.0, -1.0)
            normal_cam0, height = fit_floor_plane(p, down)
            self.not_floor_cam0 = p[height > NOT_FLOOR_HEIGHT_M]
            # The floor's own points give a chained template its depth, their plane the
            # odometry's floor (a seabed slopes by degrees: a level one bends long moves).
            floor_cam0 = p[np.abs(height) <= NOT_FLOOR_HEIGHT_M]
        self.odometry = FloorOdometry(anchor, floor_cam0, floor_normal_cam0=normal_cam0)
        self.drift_m = float(drift_m)
        self.drift_rate_mps = float(drift_rate_mps)
        # The first fix (stamp, offset (dx, dy, dz, dyaw)) and the recent accepted ones.
        self._first_fix: tuple[float, npt.NDArray[np.float64]] | None = None
        self._recent: list[tuple[float, npt.NDArray[np.float64]]] = []
        # Fixes refused as implausible (`refused_reason` says why the last one was).
        self.refused = 0
        self.refused_reason: str | None = None
        # The last warning of a refusal: (its stamp [s], `refused` then).
        self._logged: tuple[float, int] | None = None
        self.T_camera_vehicle = np.linalg.inv(np.asarray(T_vehicle_camera, dtype=np.float64))
        self.kinematics = kinematics
        self.K = np.asarray(anchor.K, dtype=np.float64)
        self.image_size = anchor.image_size
        self.laser_rgb = laser_rgb
        scale = anchor.image_size[0] / 640.0
        self._arm_margin_px = ARM_MARGIN_PX * scale
        self._stripe_px = STRIPE_HALF_WIDTH_PX * scale
        self.latest: Relocalisation | None = None
        self.last_step: OdometryStep | None = None
        # The arm's silhouette for the joints it was last drawn at (the arm is often still).
        self._arm: tuple[tuple[float, ...], npt.NDArray[np.bool_]] | None = None
        self._limits = {
            name: kinematics.joint_limits(name) for name in kinematics.robot.joint_names
        }
        self._laser_channel = int(np.argmax(laser_rgb))
        self._stripe_kernel = cv2.getStructuringElement(
            cv2.MORPH_RECT, (2 * max(1, round(self._stripe_px)) + 1, 3)
        )
        # The IMU's roll and pitch, smoothed by a line through the last `ATTITUDE_WINDOW_S`:
        # shorter than a scan's second, since a vehicle under way tilts by degrees in one.
        self.attitude = AttitudeSeries(ATTITUDE_WINDOW_S)

    def _arm_mask(self, joints: Mapping[str, float]) -> npt.NDArray[np.bool_]:
        """The arm's silhouette at `joints`, drawn again once a joint has moved."""
        key = tuple(round(float(joints[n]), 3) for n in sorted(joints))
        if self._arm is None or self._arm[0] != key:
            mask = arm_silhouette(
                self.kinematics, self.K, self.image_size, joints, self._arm_margin_px
            )
            self._arm = (key, mask)
        return self._arm[1]

    def _arm_ahead(
        self, joints: Mapping[str, float], velocities: Mapping[str, float] | None
    ) -> npt.NDArray[np.bool_] | None:
        """The arm's silhouettes along its motion over the next `ARM_LOOKAHEAD_S` at its present
        joint speeds (each joint held within its limits), None while it is still."""
        if not velocities:
            return None
        moving = {
            n: float(v)
            for n, v in velocities.items()
            if n in joints and abs(float(v)) > ARM_STILL_SPEED
        }
        if not moving:
            return None
        ahead: npt.NDArray[np.bool_] | None = None
        for k in range(1, ARM_LOOKAHEAD_STEPS + 1):
            t = ARM_LOOKAHEAD_S * k / ARM_LOOKAHEAD_STEPS
            posture = dict(joints)
            for n, v in moving.items():
                lo, hi = self._limits.get(n, (-math.inf, math.inf))
                posture[n] = min(hi, max(lo, float(joints[n]) + v * t))
            mask = arm_silhouette(
                self.kinematics, self.K, self.image_size, posture, self._arm_margin_px
            )
            ahead = mask if ahead is None else ahead | mask
        return ahead

    def _laser_light(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
        """Pixels the laser lights (its colour's channel well above the others: the stripe
        and the snow it lights), widened, in the pinhole view."""
        c = self._laser_channel
        others = [k for k in range(3) if k != c]
        lead = rgb[:, :, c].astype(np.int16) - np.maximum(
            rgb[:, :, others[0]], rgb[:, :, others[1]]
        )
        mask = cast(
            npt.NDArray[np.uint8],
            cv2.dilate((lead > LASER_LEAD).astype(np.uint8), self._stripe_kernel),
        )
        lens = self.odometry.lens
        if not lens.identity:
            mask = lens.undistort_image(mask)
        return mask.astype(bool)

    def vehicle_pose(self, T_cam0_camt: npt.NDArray[np.float64]) -> Pose:  # noqa: N803
        """The vehicle's pose in the scan's world frame for the camera at `T_cam0_camt`."""
        T = self.T_world_cam0 @ T_cam0_camt @ self.T_camera_vehicle
        R = T[:3, :3]
        pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
        roll = math.atan2(R[2, 1], R[2, 2])
        return Pose(
            float(T[0, 3]),
            float(T[1, 3]),
            float(T[2, 3]),
            float(yaw_from_rotation(R)),
            roll=roll,
            pitch=pitch,
        )

    def update(
        self,
        rgb: npt.NDArray[np.uint8],
        stamp_s: float,
        navigation: Pose,
        joints: Mapping[str, float],
        attitude_samples: AttitudeSamples | None = None,
        joint_velocities: Mapping[str, float] | None = None,
    ) -> Relocalisation:
        """One raw frame stamped `stamp_s` [s], with the navigation's estimate (x, y, z, yaw
        and the IMU's roll and pitch) and the joints at that stamp, the IMU's samples since
        the last frame (`attitude_samples`; without, the navigation's roll and pitch alone),
        and the joints' speeds then [rad/s or m/s] (`joint_velocities`: no new template is
        taken where the arm is about to be; without, only where it is)."""
        if attitude_samples is not None:
            self.attitude.add(*attitude_samples)
        self.attitude.add([stamp_s], [[navigation.roll, navigation.pitch]])
        roll_pitch = self.attitude.causal_at(stamp_s)
        occluded = self._arm_mask(joints)
        ignore = self._laser_light(rgb)
        step = self.odometry.update(
            rgb,
            stamp_s,
            roll_pitch,
            ignore=ignore,
            occluded=occluded,
            occluded_soon=self._arm_ahead(joints, joint_velocities),
            not_floor_cam0=self.not_floor_cam0,
        )
        self.last_step = step
        previous = self.latest
        offset: npt.NDArray[np.float64] | None = None
        if step.ok:
            fix = Relocalisation.fix(self.vehicle_pose(step.T_cam0_camt), navigation, stamp_s)
            offset = np.array([fix.dx_m, fix.dy_m, fix.dz_m, fix.dyaw_rad])
            reason = self._implausible(float(stamp_s), offset)
            if reason is not None:
                self.refused += 1
                # At most once per `REFUSED_LOG_S`: a template that stays off refuses frame
                # after frame, between the odd fix that passes.
                if self._logged is None or stamp_s - self._logged[0] >= REFUSED_LOG_S:
                    since = self.refused - (self._logged[1] if self._logged else 0)
                    log.warning(
                        "relocalisation: fix refused at %.2f s (%d since the last warning): %s",
                        stamp_s,
                        since,
                        reason,
                    )
                    self._logged = (float(stamp_s), self.refused)
                offset = None
            self.refused_reason = reason
        if offset is not None:
            self._accept(float(stamp_s), offset)
            dx, dy, dz, dyaw = (float(v) for v in offset)
            self.latest = Relocalisation(True, dx, dy, dz, dyaw, float(stamp_s), float(stamp_s))
        elif previous is not None:
            self.latest = Relocalisation(
                False,
                previous.dx_m,
                previous.dy_m,
                previous.dz_m,
                previous.dyaw_rad,
                previous.fix_stamp_s,
                float(stamp_s),
            )
        else:
            self.latest = Relocalisation(False, 0.0, 0.0, 0.0, 0.0, float(stamp_s), float(stamp_s))
        return self.latest

    def _implausible(self, stamp_s: float, offset: npt.NDArray[np.float64]) -> str | None:
        """Why a fix's offset from the navigation (dx, dy, dz [m], dyaw [rad]) cannot be the
        navigation's drift (see `DRIFT_M`), None when it can."""
        if self._first_fix is None:
            return None
        checks = [(self._first_fix, self.drift_rate_mps, DRIFT_RATE_RAD_S, "since the first fix")]
        window = [o for t, o in self._recent if stamp_s - t <= JUMP_WINDOW_S]
        if window:
            median = np.median(np.array(window), axis=0)
            checks.append(((stamp_s, median), 0.0, 0.0, f"against the last {JUMP_WINDOW_S:g} s"))
        for (t0, o0), rate_m, rate_rad, since in checks:
            dt = max(0.0, stamp_s - t0)
            moved = float(np.linalg.norm(offset[:3] - o0[:3]))
            turned = abs(float(wrap_angle(offset[3] - o0[3])))
            if moved > self.drift_m + rate_m * dt:
                return (
                    f"the camera's fix moved {moved:.3f} m from the navigation {since}, "
                    f"more than it can drift ({self.drift_m + rate_m * dt:.3f} m)"
                )
            if turned > DRIFT_RAD + rate_rad * dt:
                return (
                    f"the camera's fix turned {math.degrees(turned):.1f} deg from the "
                    f"navigation {since}, more than it can drift"
                )
        return None

    def _accept(self, stamp_s: float, offset: npt.NDArray[np.float64]) -> None:
        if self._first_fix is None:
            self._first_fix = (stamp_s, offset.copy())
        self._recent = [f for f in self._recent if stamp_s - f[0] <= JUMP_WINDOW_S]
        self._recent.append((stamp_s, offset.copy()))

"""Plan the sweep that puts the laser stripe over a box the operator marks on the image.

`plan_sweep_over_box` turns a marked box (pinhole pixels of K) into the sweep joint's range
and speed; `PlannedSweep` is what a scan runs (and what the API reports as `planned_sweeps`).

The geometry is the paper's (sec. IV): the laser plane in the camera frame at a sweep joint
value is n = CRL (1 0 0)^T through P0 = CtL (`laser_plane_in_camera`); where it meets a level
surface is a line in 3D, lit only inside the fan (`in_laser_fan`'s wedge) and seen only in
front of the camera; its projection through K, clipped to the image, is the stripe.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.pose import Pose
from server.pipeline.reconstruction import laser_plane_in_camera

if TYPE_CHECKING:
    from server.pipeline.kinematics import RobotKinematics
    from server.tasks.config import ScanConfig
    from server.tasks.scan import SweepJoint

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VehicleOffset:
    """The vehicle's pose relative to its pose at the scan's first frame, in that body frame
    (x forward, y left, z up, REP 103) [m, m, rad]."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The API's form: {"x": m, "y": m, "yaw": rad}."""
        return {"x": float(self.x_m), "y": float(self.y_m), "yaw": float(self.yaw_rad)}

    @property
    def is_zero(self) -> bool:
        """True for the scan's start pose (no move)."""
        return self.x_m == 0.0 and self.y_m == 0.0 and self.yaw_rad == 0.0


@dataclass(frozen=True)
class PlannedSweep:
    """One sweep of a scan: where the vehicle is, the sweep joint's range and speed (the
    joint's unit: rad and rad/s, or m and m/s), and why it was planned so (None: not planned,
    the request's or the config's)."""

    vehicle_offset: VehicleOffset
    sweep_from: float
    sweep_to: float
    speed: float
    reason: str | None = None

    def as_dict(self) -> dict[str, object]:
        """The API's PlannedSweep JSON."""
        return {
            "vehicle_offset": self.vehicle_offset.as_dict(),
            "sweep_from": float(self.sweep_from),
            "sweep_to": float(self.sweep_to),
            "speed": float(self.speed),
            "reason": self.reason,
        }


# The smallest box the plan takes [px] (as `roi_object` at the API).
MIN_BOX_PX = 16
# Sweep joint values tried over its limits, then each end of the range refined by bisection
# to this fraction of the grid's step.
_GRID_SAMPLES = 240
_BISECTIONS = 12
# Level surfaces the stripe is followed on, from the floor up to the height bound.
_HEIGHT_SAMPLES = 7
# A surface the camera sees is at least this far in front of it along the optical axis, and
# the height bound leaves at least this much between the camera and the surface [m].
_MIN_DEPTH_M = 0.05
_MIN_CLEARANCE_M = 0.15
# A line of the laser plane longer than this is cut here [m] (a fan's edge nearly along it).
_MAX_LINE_M = 20.0


@dataclass(frozen=True)
class _Level:
    """A level surface in the camera frame: the points p with up . p = offset [m]."""

    height_m: float
    up: Array  # (3,) unit, the world's up in the camera frame
    offset_m: float


def _levels(
    kinematics: RobotKinematics,
    camera_range_m: float,
    roll_rad: float,
    pitch_rad: float,
    height_bound_m: float,
) -> tuple[list[_Level], float]:
    """The floor and level surfaces above it up to the height bound, in the camera frame,
    and the camera's height above the floor [m].

    The camera is on the hull: its orientation in the body frame is the model's at the
    vehicle's zero pose; the body's roll and pitch [rad] turn the world's up into it. The
    floor passes through the point `camera_range_m` along the optical axis."""
    T_body_camera = kinematics.T_world_camera(np.zeros(4))
    R_world_body = Pose(0.0, 0.0, 0.0, 0.0, roll=roll_rad, pitch=pitch_rad).rotation()
    up = (R_world_body @ T_body_camera[:3, :3]).T @ np.array([0.0, 0.0, 1.0])
    floor_offset = float(up[2]) * camera_range_m  # up . (0, 0, range)
    camera_height_m = -floor_offset
    if camera_height_m <= _MIN_DEPTH_M:
        off_down_deg = math.degrees(math.acos(max(-1.0, min(1.0, -float(up[2])))))
        raise InvalidInputError(
            f"roi_object: the camera does not look down at the floor (its axis is "
            f"{off_down_deg:.0f} deg from down), so no sweep can be planned over the box"
        )
    top = max(0.0, min(height_bound_m, camera_height_m - _MIN_CLEARANCE_M))
    heights = np.linspace(0.0, top, _HEIGHT_SAMPLES) if top > 0.0 else np.zeros(1)
    return [_Level(float(h), up, floor_offset + float(h)) for h in heights], camera_height_m


def _clip_segment(
    a: Array, b: Array, lo: tuple[float, float], hi: tuple[float, float]
) -> tuple[Array, Array] | None:
    """The part of the 2D segment a-b inside the rectangle lo..hi (Liang-Barsky), or None."""
    d = b - a
    t0, t1 = 0.0, 1.0
    for axis in (0, 1):
        for p, q in ((-d[axis], a[axis] - lo[axis]), (d[axis], hi[axis] - a[axis])):
            if abs(p) < 1e-12:
                if q < 0.0:
                    return None
                continue
            r = q / p
            if p < 0.0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return None
    return a + t0 * d, a + t1 * d


def stripe_segment_px(
    T_camera_laser: npt.ArrayLike,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    half_fan_rad: float,
    up: npt.ArrayLike,
    offset_m: float,
) -> tuple[Array, Array] | None:
    """Where the laser stripe shows on a level surface: the laser plane (from the laser pose
    in the camera frame, `T_camera_laser` (4, 4) [m]) cut with the plane up . p = offset_m
    (camera frame, `up` unit (3,), [m]), kept inside the fan (half angle [rad]) and at least
    `_MIN_DEPTH_M` in front of the camera, projected through K and clipped to the image
    ((width, height) [px], pixel centres 0..width-1). Returns its two ends (u, v) [px] or
    None when the stripe misses the surface or the image."""
    T = np.asarray(T_camera_laser, dtype=np.float64)
    plane = laser_plane_in_camera(T)
    n_l, n_up = plane.normal, np.asarray(up, dtype=np.float64)
    # (Small fixed-size algebra written out: this runs thousands of times per plan.)
    direction = np.array(
        [
            n_l[1] * n_up[2] - n_l[2] * n_up[1],
            n_l[2] * n_up[0] - n_l[0] * n_up[2],
            n_l[0] * n_up[1] - n_l[1] * n_up[0],
        ]
    )
    norm = math.sqrt(float(direction @ direction))
    if norm < 1e-9:
        return None  # the laser plane is level: it lights no line of the surface
    direction /= norm
    # The line's point nearest the camera: the least-norm solution of the two plane
    # equations, origin = a n_l + b n_up with the 2x2 Gram system.
    d_l = float(n_l @ plane.point)
    g = float(n_l @ n_up)
    det = 1.0 - g * g
    a_coef = (d_l - g * offset_m) / det
    b_coef = (offset_m - g * d_l) / det
    origin = a_coef * n_l + b_coef * n_up
    # Each condition is linear in the line's parameter t: c0 + c1 t >= 0.
    R, p0 = T[:3, :3], T[:3, 3]
    rel = origin - p0
    along0, along1 = float(R[:, 2] @ rel), float(R[:, 2] @ direction)
    across0, across1 = float(R[:, 1] @ rel), float(R[:, 1] @ direction)
    tan_half = math.tan(half_fan_rad)
    conditions = (
        (along0, along1),
        (tan_half * along0 - across0, tan_half * along1 - across1),
        (tan_half * along0 + across0, tan_half * along1 + across1),
        (float(origin[2]) - _MIN_DEPTH_M, float(direction[2])),
    )
    t_lo, t_hi = -_MAX_LINE_M, _MAX_LINE_M
    for c0, c1 in conditions:
        if abs(c1) < 1e-12:
            if c0 < 0.0:
                return None
        elif c1 > 0.0:
            t_lo = max(t_lo, -c0 / c1)
        else:
            t_hi = min(t_hi, -c0 / c1)
    if t_lo >= t_hi:
        return None
    Km = np.asarray(K, dtype=np.float64)
    ends = origin + np.outer([t_lo, t_hi], direction)
    px = (Km @ ends.T).T
    uv = px[:, :2] / px[:, 2:3]
    width, height = image_size
    return _clip_segment(uv[0], uv[1], (0.0, 0.0), (width - 1.0, height - 1.0))


def _distance_to_line(points: Array, a: Array, b: Array) -> float:
    """The largest distance [px] of `points` (N, 2) from the line through a and b."""
    d = b - a
    n = float(np.hypot(d[0], d[1]))
    if n < 1e-9:
        return float(np.max(np.hypot(*(points - a).T)))
    return float(np.max(np.abs((points - a) @ np.array([-d[1], d[0]]) / n)))


class _Stripes:
    """The stripe segments on the level surfaces at sweep joint values, cached per value."""

    def __init__(
        self,
        kinematics: RobotKinematics,
        K: Array,
        image_size: tuple[int, int],
        posture: Mapping[str, float],
        joint: SweepJoint,
        half_fan_rad: float,
        levels: Sequence[_Level],
    ) -> None:
        self._kin, self._K, self._size = kinematics, K, image_size
        self._posture, self._joint = dict(posture), joint.name
        self._half_fan, self.levels = half_fan_rad, levels
        self._cache: dict[float, list[tuple[Array, Array] | None]] = {}

    def at(self, value: float) -> list[tuple[Array, Array] | None]:
        """One stripe (or None) per level at the sweep joint's `value`."""
        if value not in self._cache:
            T = self._kin.T_camera_laser({**self._posture, self._joint: value})
            self._cache[value] = [
                stripe_segment_px(T, self._K, self._size, self._half_fan, lv.up, lv.offset_m)
                for lv in self.levels
            ]
        return self._cache[value]

    def hits(self, value: float, lo: tuple[float, float], hi: tuple[float, float]) -> bool:
        """Whether the stripe on any level crosses the rectangle lo..hi [px] at `value`."""
        return any(s is not None and _clip_segment(*s, lo, hi) is not None for s in self.at(value))

    def in_box(
        self, value: float, lo: tuple[float, float], hi: tuple[float, float], level: int
    ) -> tuple[Array, Array] | None:
        """The stripe on one level clipped to the rectangle lo..hi [px], or None."""
        s = self.at(value)[level]
        return None if s is None else _clip_segment(*s, lo, hi)


def _edge(
    stripes: _Stripes,
    miss: float,
    hit: float,
    lo: tuple[float, float],
    hi: tuple[float, float],
) -> float:
    """Bisect between a joint value whose stripe misses the rectangle and one whose stripe
    crosses it; returns the crossing side's end (the stripe touches the rectangle)."""
    for _ in range(_BISECTIONS):
        mid = 0.5 * (miss + hit)
        if stripes.hits(mid, lo, hi):
            hit = mid
        else:
            miss = mid
    return hit


def plan_sweep_over_box(
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    roi_object: Sequence[int],
    camera_range_m: float,
    posture: Mapping[str, float],
    joint: SweepJoint,
    *,
    frame_rate_hz: float,
    cfg: ScanConfig,
    fan_deg: float | None = None,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
) -> PlannedSweep:
    """The sweep joint's range and speed whose stripe covers the marked box.

    Assumes a level floor `camera_range_m` [m] away along the camera's optical axis (the
    pipeline's altitude, `RobotKinematics.camera_range_m`), the vehicle at roll and pitch
    `roll_rad`, `pitch_rad` [rad] (0: level) and the arm in `posture` (the scan posture's
    joints [rad or m] without the sweep joint). The object in the box stands on that floor
    and is at most `cfg.plan_object_height_m` tall (cut to leave `_MIN_CLEARANCE_M` below
    the camera): the stripe is followed on level surfaces from the floor up to that height,
    since on an object's top it shows displaced from where it meets the floor. Nothing of the
    object's shape is known: a surface of the object hidden from the laser by the object
    itself stays dark whatever the range.

    The range runs from the first to the last joint value (in the config's sweep direction)
    at which the stripe on any of those surfaces, inside the fan (`fan_deg` [deg]: pass the
    config's `[laser] fan_deg`; None takes the laser settings' default) and the image,
    crosses the box widened by `cfg.plan_margin_px` on each side: the sweep's first and last
    stripes lie that margin outside the box (or the range ends at the joint's limit, which
    the reason then says). The speed [the joint's unit per s] moves the stripe at most
    `cfg.plan_px_per_frame` px (across the stripe) on the widened box from one frame to the
    next at `frame_rate_hz`, within the scan's speed range and the joint's speed limit.

    Args:
        kinematics: the robot's (its laser calibration in use, `T_camera_laser`).
        K: (3, 3) pinhole camera matrix; `roi_object` [x, y, w, h] is in its pixels of an
            image of `image_size` (width, height) [px].
        joint: the sweep joint (name, unit, position limits).

    Raises:
        InvalidInputError: the box is not inside the image or smaller than 16x16 px, or no
            value of the sweep joint puts the stripe on it.
    """
    from server.tasks.scan import MIN_SWEEP, SPEED_RANGE  # the scan's rules (no import cycle)

    width, height = image_size
    x, y, w, h = (int(v) for v in roi_object)
    if w < MIN_BOX_PX or h < MIN_BOX_PX or x < 0 or y < 0 or x + w > width or y + h > height:
        raise InvalidInputError(
            f"roi_object {[x, y, w, h]} must be at least {MIN_BOX_PX}x{MIN_BOX_PX} px inside "
            f"the {width}x{height} image"
        )
    if not (math.isfinite(camera_range_m) and camera_range_m > 0.0):
        raise InvalidInputError(
            f"roi_object: the camera's range to the floor is {camera_range_m} m; the sweep "
            "over the marked box needs a positive one"
        )
    if fan_deg is None:
        from server.pipeline.laser import LaserConfig

        fan_deg = LaserConfig().fan_deg
    margin = float(cfg.plan_margin_px)
    levels, _camera_height_m = _levels(
        kinematics, camera_range_m, roll_rad, pitch_rad, cfg.plan_object_height_m
    )
    stripes = _Stripes(
        kinematics,
        np.asarray(K, dtype=np.float64),
        (width, height),
        posture,
        joint,
        math.radians(fan_deg) / 2.0,
        levels,
    )
    box_lo, box_hi = (float(x), float(y)), (float(x + w - 1), float(y + h - 1))
    wide_lo, wide_hi = (
        (box_lo[0] - margin, box_lo[1] - margin),
        (
            box_hi[0] + margin,
            box_hi[1] + margin,
        ),
    )
    lo_limit, hi_limit = joint.limits
    grid = np.linspace(lo_limit, hi_limit, _GRID_SAMPLES)
    hit = np.array([stripes.hits(float(v), wide_lo, wide_hi) for v in grid])
    unit = joint.unit
    if not hit.any():
        raise InvalidInputError(
            f"roi_object {[x, y, w, h]}: no position of the sweep joint '{joint.name}' "
            f"({lo_limit:g}..{hi_limit:g} {unit}) puts the laser stripe on the marked box "
            f"with the floor {camera_range_m:.2f} m away; mark a box the stripe can reach, "
            "or move the vehicle"
        )
    first, last = int(np.argmax(hit)), int(len(hit) - 1 - np.argmax(hit[::-1]))
    low = (
        _edge(stripes, float(grid[first - 1]), float(grid[first]), wide_lo, wide_hi)
        if first > 0
        else lo_limit
    )
    high = (
        _edge(stripes, float(grid[last + 1]), float(grid[last]), wide_lo, wide_hi)
        if last < len(grid) - 1
        else hi_limit
    )
    # Short of the scan's shortest sweep: widened about its middle, within the limits.
    if high - low < MIN_SWEEP:
        mid = min(max(0.5 * (low + high), lo_limit + MIN_SWEEP / 2), hi_limit - MIN_SWEEP / 2)
        low, high = mid - MIN_SWEEP / 2, mid + MIN_SWEEP / 2
    # Where the box is still swept at a limit, part of it is beyond the joint's reach.
    short = [
        lim for lim in (low, high) if lim in joint.limits and stripes.hits(lim, box_lo, box_hi)
    ]

    # The stripe's largest step across the box per unit of the joint, over the range.
    values = np.linspace(low, high, 81)
    step = float(values[1] - values[0])
    worst_px = 0.0
    rows: list[float] = []
    for v0, v1 in zip(values[:-1], values[1:], strict=True):
        for i in range(len(levels)):
            seg0 = stripes.in_box(float(v0), wide_lo, wide_hi, i)
            seg1 = stripes.at(float(v1))[i]
            if seg0 is None:
                continue
            inside = stripes.in_box(float(v0), box_lo, box_hi, i)
            if inside is not None:
                rows += [float(inside[0][1]), float(inside[1][1])]
            if seg1 is not None:
                worst_px = max(worst_px, _distance_to_line(np.stack(seg0), *seg1))
    px_per_unit = worst_px / step if step > 0.0 else 0.0
    max_speed = min(SPEED_RANGE[1], float(kinematics.robot.max_speed.get(joint.name, math.inf)))
    wanted = cfg.plan_px_per_frame * frame_rate_hz / px_per_unit if px_per_unit > 0.0 else max_speed
    speed = float(min(max(wanted, SPEED_RANGE[0]), max_speed))
    px_per_frame = px_per_unit * speed / frame_rate_hz

    # The config's direction of sweep.
    sweep_from, sweep_to = (low, high) if cfg.sweep_from <= cfg.sweep_to else (high, low)
    start, end = _stripe_middle(stripes, sweep_from), _stripe_middle(stripes, sweep_to)
    # The stripe's motion across the image: the floor's between the ends (where it shows at
    # both), else the sweep's local step at the range's middle.
    moved = end - start
    if not np.all(np.isfinite(moved)):
        mid = 0.5 * (low + high)
        moved = _stripe_middle(stripes, mid + 0.01 * (high - low)) - _stripe_middle(stripes, mid)
    across = "columns" if not abs(moved[1]) > abs(moved[0]) else "rows"
    axis = 0 if across == "columns" else 1
    span = (x, x + w - 1) if across == "columns" else (y, y + h - 1)
    top_m = levels[-1].height_m
    top_m = levels[-1].height_m
    surfaces = (
        f"on the floor {camera_range_m:.2f} m away and on surfaces up to {top_m:.2f} m above it"
        if top_m > 0.0
        else f"on the floor {camera_range_m:.2f} m away"
    )
    reason = (
        f"{joint.name} {sweep_from:.3f} -> {sweep_to:.3f} {unit}: the stripe ({surfaces}) "
        f"starts and ends {margin:g} px outside {across} {span[0]}-{span[1]} of the marked "
        f"box; on the floor it moves across {across} {_at(start[axis])} -> {_at(end[axis])}"
    )
    if rows:
        reason += f"; it lights rows {min(rows):.0f}-{max(rows):.0f} of the box's {y}-{y + h - 1}"
    if short:
        limits = " and ".join(f"{v:g} {unit}" for v in short)
        reason += f"; the joint's limit ({limits}) leaves part of the box unswept"
    elif cut := [v for v in (low, high) if v in joint.limits]:
        limits = " and ".join(f"{v:g} {unit}" for v in cut)
        reason += f" (at the joint's limit, {limits}, the stripe is still within the margin)"
    reason += (
        f"; {speed:.3g} {unit}/s moves it at most {px_per_frame:.1f} px a frame at "
        f"{frame_rate_hz:g} fps"
    )
    if wanted < SPEED_RANGE[0]:
        reason += f" (the slowest sweep, {SPEED_RANGE[0]:g} {unit}/s)"
    elif wanted > max_speed:
        reason += f" (the fastest the joint takes, {max_speed:g} {unit}/s)"
    return PlannedSweep(VehicleOffset(), float(sweep_from), float(sweep_to), speed, reason)


def _at(px: float) -> str:
    """A stripe position [px] in words."""
    return f"{px:.0f}" if math.isfinite(px) else "off the image"


def _stripe_middle(stripes: _Stripes, value: float) -> Array:
    """The middle [px] of the floor's stripe at the joint's `value` (NaNs when it does not
    show in the image)."""
    s = stripes.at(value)[0]
    return np.full(2, np.nan) if s is None else 0.5 * (s[0] + s[1])

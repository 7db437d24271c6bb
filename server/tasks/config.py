"""Settings of the robot tasks: the laser sweep (`[scan]`, server/tasks/scan.py) and the execution
of an approved grasp (`[execution]`, server/tasks/grasp.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from server.settings import Settings, setting

# How the vehicle sits over the calibration sweeps (`CalibrationConfig.vehicle`).
CalibrationVehicle = Literal["hovering", "landed"]
CALIBRATION_VEHICLES: tuple[str, ...] = get_args(CalibrationVehicle)


@dataclass(frozen=True)
class ScanConfig(Settings):
    """The laser sweep: the robot's sweep joint moves at constant speed while the stripe crosses
    the image, the rest of the arm held in the package's scan posture.

    The sweep's range and speed are the robot's (its package's `[scan]`): they are checked
    against the sweep joint's limits once the package is known (`server.robot.model`).
    """

    SECTION = "scan"

    # The sweep joint's value at the sweep's start and end, and its speed [rad or m, per s].
    sweep_from: float = setting(0.0, unit="rad or m", finite=True)
    sweep_to: float = setting(0.0, unit="rad or m", finite=True)
    speed: float = setting(0.0, unit="rad/s or m/s", ge=0.0, le=1.0)
    # Side of the square floor template at 640 px image width (scaled with the width) [px].
    template_px: int = setting(200, unit="px", ge=32, le=400)
    # Consecutive frames without a converged track before the scan fails.
    max_lost_frames: int = setting(3, ge=1, le=100)
    # Wall time without a camera frame before the scan fails for a lost driver [s].
    frame_timeout_s: float = setting(2.0, unit="s", ge=0.1, le=60.0)
    # How often a running scan is written to disk [s, wall time].
    persist_interval_s: float = setting(1.0, unit="s", ge=0.1, le=60.0)
    # How often the live cloud is pushed to viewers [s, wall time].
    publish_interval_s: float = setting(0.25, unit="s", ge=0.05, le=10.0)
    # Transform each frame's points by the estimated camera motion (0Mt). Off only to measure
    # what the compensation is worth.
    motion_compensation: bool = True
    # Only the peaks that behave like the stripe (width, continuity along the rows and from
    # frame to frame: `server.pipeline.stripe_filter`) make points, so that marine snow and
    # algae do not. Off only to measure what it is worth.
    stripe_filter: bool = True
    # A scan over a marked box (`roi_object`, `server.pipeline.sweep_plan`): the sweep's first
    # and last stripes lie this far outside the box [px]; the stripe steps at most this far
    # across the box from frame to frame, which sets the sweep's speed [px]; the object in
    # the box is at most this tall over the floor, so its top is swept too [m].
    plan_margin_px: int = setting(12, unit="px", ge=0, le=200)
    plan_px_per_frame: float = setting(3.0, unit="px", gt=0.0, le=50.0)
    plan_object_height_m: float = setting(0.3, unit="m", ge=0.0, le=2.0)
    # Coverage "auto": at most this many sweeps in all, the first included.
    coverage_max_sweeps: int = setting(4, ge=1, le=4)
    # Coverage "auto": no further sweep once less than this share of the box is in shadow
    # (`server.pipeline.coverage.choose_viewpoint`).
    coverage_min_shadow: float = setting(0.02, ge=0.0, le=1.0)
    # A multi-sweep scan's vehicle offsets: each of x, y within this [m] (a yaw about an
    # object ahead of the vehicle's origin moves the origin by up to twice its distance).
    max_vehicle_offset_m: float = setting(1.6, unit="m", gt=0.0, le=5.0)
    # A multi-sweep scan's vehicle moves: the longest one may take [s, robot time].
    vehicle_move_timeout_s: float = setting(120.0, unit="s", gt=0.0, le=1200.0)


@dataclass(frozen=True)
class CalibrationConfig(Settings):
    """Laser self-calibration (`server.pipeline.laser_calibration`): sweeps of the floor under
    a still vehicle from arm configurations that differ, and what the fit may conclude."""

    SECTION = "calibration"

    # Sweep k's shoulder (the joint before the sweep joint) and slew (the first arm joint)
    # as offsets from the scan posture's [rad], the two lists of one length: at least two
    # configurations that differ. Turning the slew turns the stripe on the floor, which the
    # plane's tilt about the laser's z needs to be seen; the shoulder alone sees it poorly.
    shoulder_offsets_rad: tuple[float, ...] = setting((-0.15, 0.15, -0.15, 0.15, 0.0), unit="rad")
    slew_offsets_rad: tuple[float, ...] = setting((-0.25, -0.25, 0.25, 0.25, 0.0), unit="rad")
    # The sweep joint's speed in the calibration sweeps [rad/s or m/s]: slower than a scan's,
    # for more stripes on the floor (the offset along the plane's normal is seen weakly).
    speed: float = setting(0.05, unit="rad/s or m/s", gt=0.0, le=1.0)
    # The largest correction that is plausible: beyond it the calibration fails [deg, m].
    max_rotation_deg: float = setting(2.0, unit="deg", gt=0.0, le=10.0)
    max_offset_m: float = setting(0.005, unit="m", gt=0.0, le=0.05)
    # The farthest the camera may move over the sweeps: the fit needs a still vehicle [m].
    max_motion_m: float = setting(0.01, unit="m", gt=0.0, le=1.0)
    # "hovering": the vehicle is held over the sweeps by the floor tracker
    # (`server.tasks.visual_hold`), not by the navigation, which drifts by centimetres over
    # them, and the sweeps are registered in 6 DOF with the IMU's roll and pitch (a tilt of
    # 0.5 deg moves the floor 13 mm at 1.5 m); "landed": no hold, and the 4-DOF registration,
    # which the IMU's noise would only blur.
    vehicle: CalibrationVehicle = setting("hovering", choices=CALIBRATION_VEHICLES)
    # A parameter whose standard deviation is over these is unobservable [deg, m].
    max_sigma_deg: float = setting(0.05, unit="deg", gt=0.0)
    max_sigma_m: float = setting(0.0005, unit="m", gt=0.0)


@dataclass(frozen=True)
class ExecutionConfig(Settings):
    """Executing an approved grasp: vehicle move, pre-grasp, approach along G's Z, close, lift."""

    SECTION = "execution"

    # The vehicle counts as at the planned pose within these, held for `settle_s` [m, rad, s].
    vehicle_tolerance_m: float = setting(0.01, unit="m", gt=0.0)
    vehicle_yaw_tolerance_rad: float = setting(0.02, unit="rad", gt=0.0)
    settle_s: float = setting(1.0, unit="s", gt=0.0)
    # Longest wait for the vehicle or the arm to get somewhere [s, wall time].
    move_timeout_s: float = setting(120.0, unit="s", gt=0.0)
    # Pre-grasp: this far back from G along its Z (above the object) [m].
    pregrasp_offset_m: float = setting(0.12, unit="m", gt=0.0)
    # Points on the approach from pre-grasp to G where the vehicle's drift off it is checked.
    approach_steps: int = setting(8, ge=1, le=100)
    # The approach's setpoint moves down the line at this speed [m/s, robot time]: a vehicle
    # sent a waypoint at a time heaves at 6-8 cm/s and overshoots G by millimetres, and
    # fingers that brush the object at that speed kick it off the floor where the scan saw it.
    approach_speed_mps: float = setting(0.02, unit="m/s", gt=0.0)
    # The arm moves at this fraction of each joint's speed limit (the package's max_speed).
    arm_speed_fraction: float = setting(0.6, gt=0.0, le=1.0)
    # Drift of the vehicle from the planned pose beyond which the execution stops [m, rad].
    correction_tolerance_m: float = setting(0.05, unit="m", gt=0.0)
    correction_tolerance_rad: float = setting(0.1, unit="rad", gt=0.0)
    # The pre-grasp and the approach go by the camera's estimate of the vehicle's pose in the
    # scan's frame (the scan's floor, followed since); while it is lost they hold the robot
    # where it is, and after this long the execution fails rather than trust the drifting
    # navigation [s, robot time].
    visual_lost_timeout_s: float = setting(10.0, unit="s", gt=0.0)
    # How far the navigation may drift from the scan's floor: a camera fix that puts it
    # further (more than navigation_drift_m + navigation_drift_mps times the time since the
    # first fix, or navigation_drift_m within 2 s) is refused as lost
    # (`server.pipeline.relocalisation`) [m, m/s].
    navigation_drift_m: float = setting(0.05, unit="m", gt=0.0)
    navigation_drift_mps: float = setting(0.002, unit="m/s", ge=0.0)
    # The jaw: opening for the approach beyond the object's width, and the grip-force limit at
    # the fingertips (for fragile finds) [m, N]. Its closed command and effort per newton are
    # the robot's (`robot.jaw`).
    jaw_margin_m: float = setting(0.08, unit="m", gt=0.0)
    grip_force_N: float = setting(40.0, unit="N", gt=0.0)
    # A held object stops the jaw short of closed by at least this [rad or m: the jaw joint's].
    holding_margin: float = setting(0.05, unit="rad or m", gt=0.0)
    # Lift after closing, along -G's Z [m]. A lift still short of it after `lift_timeout_s`
    # [s, robot time] (a heavy load) ends there, held, if the hand rose at least `min_lift_m`.
    lift_m: float = setting(0.15, unit="m", gt=0.0)
    lift_timeout_s: float = setting(30.0, unit="s", gt=0.0)
    min_lift_m: float = setting(0.02, unit="m", gt=0.0)
    # A plan is stale when the vehicle moved this far since planning [m, rad].
    stale_m: float = setting(0.05, unit="m", gt=0.0)
    stale_rad: float = setting(0.1, unit="rad", gt=0.0)
    # Arm link radius for the approach path check against the cloud [m].
    link_clearance_m: float = setting(0.015, unit="m", gt=0.0)
    # Cloud points count as an obstacle to the approach where they form a surface: at least
    # `obstacle_min_neighbours` others within `obstacle_radius_m` [m].
    obstacle_radius_m: float = setting(0.01, unit="m", gt=0.0, le=0.1)
    obstacle_min_neighbours: int = setting(10, ge=0, le=1000)

    def check(self) -> None:
        if self.min_lift_m > self.lift_m:
            self.invalid("min_lift_m", f"must be at most lift_m ({self.lift_m})")

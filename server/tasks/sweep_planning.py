"""A scan's first sweep over the object the operator marked (`ScanParams.roi_object`): the
robot's state when the scan is created, handed to `server.pipeline.sweep_plan`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from server.config import Config
from server.drivers.base import RobotDriver
from server.errors import ConflictError, InvalidInputError
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.sweep_plan import PlannedSweep, VehicleOffset, plan_sweep_over_box

if TYPE_CHECKING:
    from server.tasks.scan import ScanParams, SweepJoint


def plan_over_box(
    driver: RobotDriver,
    kinematics: RobotKinematics,
    config: Config,
    roi_object: tuple[int, int, int, int],
    joint: SweepJoint,
) -> PlannedSweep:
    """The sweep over `roi_object` (pixels of the camera's K) from where the vehicle is now:
    the camera's range to the floor along its axis (`RobotKinematics.camera_range_m` from
    the altitude, roll and pitch of `driver.read_state()`), the scan posture, the camera's
    rate (`[camera] fps`) and the laser's fan (`[laser] fan_deg`).

    Raises ConflictError without an altitude (nothing to plan from yet), InvalidInputError
    when the stripe cannot reach the box."""
    state = driver.read_state()
    roll, pitch = state.vehicle.roll, state.vehicle.pitch
    range_m = kinematics.camera_range_m(state.altitude_m, roll, pitch)
    if range_m is None:
        raise ConflictError(
            "roi_object: the camera's range to the floor is not known (no altitude, or the "
            "camera does not look down), so no sweep can be planned over the marked box"
        )
    info = driver.camera_info
    posture = {n: v for n, v in config.robot.postures.scan.items() if n != joint.name}
    return plan_sweep_over_box(
        kinematics,
        info.K,
        (info.width, info.height),
        roi_object,
        range_m,
        posture,
        joint,
        frame_rate_hz=config.camera.fps,
        cfg=config.scan,
        fan_deg=config.laser.fan_deg,
        roll_rad=roll,
        pitch_rad=pitch,
    )


def first_planned_sweep(
    driver: RobotDriver,
    kinematics: RobotKinematics,
    config: Config,
    params: ScanParams,
    joint: SweepJoint,
    resolved: tuple[float, float, float],
) -> PlannedSweep:
    """The scan's first sweep: `resolved` (the params' range and speed with the config's
    filled in, `ScanParams.resolve`) with reason None, unless `params.roi_object` is given;
    then the plan over it (`plan_over_box`) sets what the request left out. An end of the
    range the request gives (either name, or the first of `sweeps`) stays, the other end is
    the plan's farther from it; a given speed stays."""
    sweep_from, sweep_to, speed = resolved
    if params.roi_object is None:
        return PlannedSweep(VehicleOffset(), sweep_from, sweep_to, speed)
    plan = plan_over_box(driver, kinematics, config, params.roi_object, joint)
    sweeps = getattr(params, "sweeps", None)
    if sweeps:
        given_from, given_to = sweeps[0].sweep_from, sweeps[0].sweep_to
    else:
        given_from = params.sweep_from if params.sweep_from is not None else params.elbow_from
        given_to = params.sweep_to if params.sweep_to is not None else params.elbow_to
    a, b = plan.sweep_from, plan.sweep_to
    reason = plan.reason
    if given_from is not None and given_to is not None:
        a, b = given_from, given_to
        reason = "the range as given; the speed planned: " + (plan.reason or "")
    elif given_from is not None:
        a, b = given_from, max((a, b), key=lambda v: abs(v - given_from))
        reason = f"sweep_from as given, sweep_to {b:.3f} planned: " + (plan.reason or "")
    elif given_to is not None:
        a, b = max((a, b), key=lambda v: abs(v - given_to)), given_to
        reason = f"sweep_to as given, sweep_from {a:.3f} planned: " + (plan.reason or "")
    from server.tasks.scan import MIN_SWEEP  # (scan.py imports this module)

    if abs(b - a) < MIN_SWEEP:
        raise InvalidInputError(
            f"roi_object: the given end of the sweep and the planned one, {a:g} and {b:g} "
            f"{joint.unit}, are closer than the shortest sweep, {MIN_SWEEP:g} {joint.unit}"
        )
    if params.speed is not None:
        speed = params.speed
        reason = f"{reason}; the speed as given, {speed:g} {joint.unit}/s"
    else:
        speed = plan.speed
    return PlannedSweep(VehicleOffset(), a, b, speed, reason)

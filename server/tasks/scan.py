"""One laser scan against a robot driver (paper section II), as a robot task.

The arm takes the robot's scan posture with its sweep joint (`robot.sweep_joint`) at the
sweep's start, the first frame becomes the scan's 2D view and the floor template
(`server.pipeline.sweep.choose_template`), then the sweep joint moves at constant speed
while every frame is reconstructed (peaks on a worker thread, tracking on this one).
The sweep's end is the `SweepMonitor`'s (the sweep joint at the end of the range, the stripe
gone, or the track lost), the rules `seagrasp reprocess` applies too; a lost driver, an abort
or an e-stop end it early, keeping what it has. Whatever ends it, the arm is commanded to
hold where it is.

On a stepped sim (`SimDriver.set_stepped`, as headless scans use) every frame is asked for
with `wait_frame` and the sim holds in between, so the scan's commands land at the same robot
time and the same frames are processed on every run: the same seed gives the same cloud.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.base import (
    CameraFrame,
    Playback,
    RobotDriver,
    RobotState,
    Steppable,
    WaitsForConsumers,
)
from server.errors import InvalidInputError
from server.pipeline.attitude import (
    AttitudeSeries,
    camera_in_world,
    tilt_rotation,
)
from server.pipeline.camera_path import PathFrame
from server.pipeline.floor_odometry import FloorAnchor
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.lens import Lens
from server.pipeline.motion import TrajectorySample
from server.pipeline.scan import (
    ScanFrameResult,
    ScanReconstructor,
    clean_cloud,
    height_colors,
    interpolate_at,
    interpolate_joints,
)
from server.pipeline.sweep import SweepEnd, SweepMonitor, choose_template
from server.pipeline.sweep_plan import VehicleOffset
from server.robot.model import read_description
from server.scans.store import (
    ScanRecord,
    ScanStore,
    StorageError,
    SweepParams,
    matrix4x4,
    new_scan_id,
)
from server.tasks.attitude_feed import AttitudeFeed
from server.tasks.base import EndCallback, RobotTask, TaskStopped
from server.tasks.config import ScanConfig
from server.tasks.frames import FrameQueue
from server.tasks.multi_sweep import (
    fuse_later_sweeps,
    later_planned_sweeps,
    later_sweeps,
    planned_stages,
    replay_later_sweeps,
    sweep_entry,
)
from server.tasks.sweep_planning import first_planned_sweep

if TYPE_CHECKING:
    from server.recording import ScanRecorder
    from server.tasks.multi_sweep import LaterSweep

log = logging.getLogger(__name__)

# Frames waiting for the pipeline; beyond this the oldest is dropped (and counted).
FRAME_QUEUE = 64
# Joint within this of the sweep start counts as there [rad; m for a prismatic joint], and
# still below this speed [rad/s; m/s]; and the wait for it [s of the robot's clock]
# (`wait_at_posture`).
AT_START_RAD = 0.004
AT_START_M = 0.001
STILL_RAD_S = 0.01
STILL_M_S = 0.0025
START_TIMEOUT_S = 60.0
# The shortest sweep [the sweep joint's unit], and the speeds a sweep may take [its unit per s].
MIN_SWEEP = 0.05
SPEED_RANGE = (0.005, 1.0)
# A multi-sweep scan: at most this many sweeps; the coverage modes.
MAX_SWEEPS = 4
COVERAGES = ("single", "auto")


@dataclass(frozen=True)
class SweepJoint:
    """The joint a scan sweeps (`robot.sweep_joint`): its name, its unit ("rad" or "m") and
    its position limits [that unit]."""

    name: str
    unit: str
    limits: tuple[float, float]


def sweep_joint(kinematics: RobotKinematics) -> SweepJoint:
    """The robot's sweep joint, its unit from the description and its limits from the model."""
    robot = kinematics.robot
    kind = read_description(robot.description_path).joints[robot.sweep_joint].type
    unit = "rad" if kind == "revolute" else "m"
    return SweepJoint(robot.sweep_joint, unit, kinematics.joint_limits(robot.sweep_joint))


@dataclass(frozen=True)
class SweepSpec:
    """One sweep of a multi-sweep scan: the vehicle at `vehicle_offset` (from its navigation
    pose at the scan's first frame, in that body frame), the sweep joint from `sweep_from` to
    `sweep_to` [its unit] (None: planned from `roi_object` when given, else the config's)."""

    vehicle_offset: VehicleOffset
    sweep_from: float | None = None
    sweep_to: float | None = None


def check_sweeps(
    sweeps: tuple[SweepSpec, ...] | None,
    coverage: str,
    given_range: tuple[str, ...],
    max_offset_m: float = 0.5,
) -> None:
    """The rules of `ScanParams.sweeps` and `coverage` (InvalidInputError naming the bad value):
    1..`MAX_SWEEPS` sweeps, the first at the zero offset, each offset's x, y within
    `max_offset_m` [m] and its yaw within pi; `sweeps` alone (without a top-level range, the
    names given in `given_range`, and without "auto" coverage)."""
    if coverage not in COVERAGES:
        raise InvalidInputError(f"coverage '{coverage}' is unknown: allowed {', '.join(COVERAGES)}")
    if sweeps is None:
        return
    if given_range:
        raise InvalidInputError(
            f"sweeps and {', '.join(given_range)} do not go together: give each sweep's range in "
            "its own sweep_from, sweep_to"
        )
    if coverage != "single":
        raise InvalidInputError(
            "sweeps and coverage do not go together: coverage 'auto' chooses the sweeps itself"
        )
    if not 1 <= len(sweeps) <= MAX_SWEEPS:
        raise InvalidInputError(f"sweeps must hold 1 to {MAX_SWEEPS} sweeps, got {len(sweeps)}")
    for i, spec in enumerate(sweeps):
        o = spec.vehicle_offset
        values = (o.x_m, o.y_m, o.yaw_rad)
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"sweeps[{i}].vehicle_offset must be finite, got {o.as_dict()}")
        if abs(o.x_m) > max_offset_m or abs(o.y_m) > max_offset_m:
            raise InvalidInputError(
                f"sweeps[{i}].vehicle_offset x, y = {o.x_m:g}, {o.y_m:g} m: each must be within "
                f"+/-{max_offset_m:g} m (scan.max_vehicle_offset_m)"
            )
        if abs(o.yaw_rad) > math.pi:
            raise InvalidInputError(
                f"sweeps[{i}].vehicle_offset yaw = {o.yaw_rad:g} rad must be within +/-pi"
            )
    if not sweeps[0].vehicle_offset.is_zero:
        raise InvalidInputError(
            "sweeps[0].vehicle_offset must be zero: the first sweep is taken from where the scan "
            f"starts, got {sweeps[0].vehicle_offset.as_dict()}"
        )


@dataclass(frozen=True)
class ScanParams:
    """Per-scan overrides of the sweep (None: the config's value), in the sweep joint's unit
    (`robot.sweep_joint`: rad and rad/s for a revolute joint, m and m/s for a prismatic one).

    `elbow_from` and `elbow_to` are the first names of `sweep_from` and `sweep_to`, still
    taken (the API's aliases): either name may be given, both only if they agree.
    """

    sweep_from: float | None = None
    sweep_to: float | None = None
    speed: float | None = None
    roi: tuple[int, int, int, int] | None = None
    # The object's box [x, y, w, h] on the camera's current frame, in pixels of K: the sweep
    # (its range and speed where not given) is planned to put the stripe over it.
    roi_object: tuple[int, int, int, int] | None = None
    elbow_from: float | None = None
    elbow_to: float | None = None
    # Sweeps from several places (None: one, from here) and "auto" coverage (see `SweepSpec`).
    sweeps: tuple[SweepSpec, ...] | None = None
    coverage: str = "single"

    def _given(self, name: str, alias: str) -> tuple[str, float | None]:
        """(the name it was given as, the value) of `name` or its `alias`."""
        value, other = getattr(self, name), getattr(self, alias)
        if value is not None and other is not None and value != other:
            raise InvalidInputError(
                f"{name} = {value} and {alias} = {other} disagree: {alias} is another name "
                f"for {name}, give one of them"
            )
        if value is None and other is not None:
            return alias, other
        return name, value

    def resolve(
        self, cfg: ScanConfig, image_size: tuple[int, int], joint: SweepJoint
    ) -> tuple[float, float, float]:
        """(sweep_from, sweep_to [the joint's unit], speed [its unit per s]) for this scan,
        checked against the sweep joint's limits. Raises InvalidInputError naming the bad
        value as it was given."""
        given = ("sweep_from", "sweep_to", "elbow_from", "elbow_to")
        check_sweeps(
            self.sweeps,
            self.coverage,
            tuple(n for n in given if getattr(self, n) is not None),
            cfg.max_vehicle_offset_m,
        )
        from_name, a = self._given("sweep_from", "elbow_from")
        to_name, b = self._given("sweep_to", "elbow_to")
        if self.sweeps is not None:
            from_name, a = "sweeps[0].sweep_from", self.sweeps[0].sweep_from
            to_name, b = "sweeps[0].sweep_to", self.sweeps[0].sweep_to
        a, b = _check_range(from_name, a, to_name, b, cfg, joint)
        speed = cfg.speed if self.speed is None else self.speed
        unit = joint.unit
        if not (math.isfinite(speed) and SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]):
            raise InvalidInputError(
                f"speed = {speed} {unit}/s is outside {SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g} "
                f"(the sweep joint '{joint.name}')"
            )
        if self.roi is not None:
            x, y, w, h = self.roi
            W, H = image_size
            if w < 16 or h < 16 or x < 0 or y < 0 or x + w > W or y + h > H:
                raise InvalidInputError(
                    f"roi {list(self.roi)} must be at least 16x16 px inside the {W}x{H} image"
                )
        if self.roi_object is not None:
            x, y, w, h = self.roi_object
            W, H = image_size
            if w < 16 or h < 16 or x < 0 or y < 0 or x + w > W or y + h > H:
                raise InvalidInputError(
                    f"roi_object {list(self.roi_object)} must be at least 16x16 px inside the "
                    f"{W}x{H} image"
                )
        return a, b, speed

    def sweep_range(self, i: int, cfg: ScanConfig, joint: SweepJoint) -> tuple[float, float] | None:
        """`sweeps[i]`'s range [the joint's unit], checked (the config's where it gives none);
        None when it gives none and `roi_object` is there to plan it from."""
        assert self.sweeps is not None
        spec = self.sweeps[i]
        planned = getattr(self, "roi_object", None) is not None
        if (spec.sweep_from is None or spec.sweep_to is None) and planned:
            return None
        return _check_range(
            f"sweeps[{i}].sweep_from",
            spec.sweep_from,
            f"sweeps[{i}].sweep_to",
            spec.sweep_to,
            cfg,
            joint,
        )


def _check_range(
    from_name: str,
    a: float | None,
    to_name: str,
    b: float | None,
    cfg: ScanConfig,
    joint: SweepJoint,
) -> tuple[float, float]:
    """(a, b), the config's range where None, checked against the sweep joint's limits and
    `MIN_SWEEP` (InvalidInputError naming the bad value as it was given)."""
    a = cfg.sweep_from if a is None else a
    b = cfg.sweep_to if b is None else b
    unit, (lo, hi) = joint.unit, joint.limits
    for name, v in ((from_name, a), (to_name, b)):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InvalidInputError(
                f"{name} = {v} {unit} is outside the range of the sweep joint "
                f"'{joint.name}', {lo:g}..{hi:g} {unit}"
            )
    if abs(b - a) < MIN_SWEEP:
        raise InvalidInputError(
            f"{to_name} must be at least {MIN_SWEEP:g} {unit} away from {from_name} "
            f"(the sweep joint '{joint.name}')"
        )
    return a, b


def wait_at_posture(
    next_frame: Callable[[], CameraFrame],
    read_state: Callable[[], RobotState],
    sent: Mapping[str, float],
    description_path: Path,
    is_still: Callable[[RobotState], bool],
    what: str,
) -> None:
    """Return once the joints are within AT_START_RAD (AT_START_M) of their targets `sent`
    [rad; m] and `is_still` holds, three camera frames in a row (`next_frame` gives the next,
    or raises). TaskStopped("failed") naming the joint furthest off when START_TIMEOUT_S of
    the robot's clock (the frames' stamps) pass first: a sim slowed by a busy machine gets the
    same time to move, and a robot whose frames stop is `next_frame`'s to catch."""
    joints = read_description(description_path).joints
    near = {n: AT_START_RAD if joints[n].type == "revolute" else AT_START_M for n in sent}
    deadline_s: float | None = None
    settled = 0
    while settled < 3:
        frame = next_frame()
        if deadline_s is None:
            deadline_s = frame.stamp_s + START_TIMEOUT_S
        state = read_state()
        errors = {n: abs(state.joints[n] - sent[n]) for n in sent}
        there = all(errors[n] < near[n] for n in sent)
        settled = settled + 1 if there and is_still(state) else 0
        if settled < 3 and frame.stamp_s > deadline_s:
            worst = max(errors, key=lambda n: errors[n] / near[n])
            unit = "rad" if joints[worst].type == "revolute" else "m"
            raise TaskStopped(
                "failed",
                f"the arm did not reach {what} ({worst} {errors[worst]:.3f} {unit} off after "
                f"{START_TIMEOUT_S:g} s)",
            )


class ScanTask(RobotTask):
    """Runs one scan in a background thread; its `record` is updated as it goes.

    `recorder` (optional) gets the scan's set-up, every processed frame with the joints and
    altitude it was processed with, and the end. `replay`: the driver plays a recorded scan
    back, so nothing is commanded (the recorded arm moves: no move to the sweep start, where
    the recording begins, no sweep, no hold) and the first frame, like every other, comes
    through the frame listener, which the driver waits for. `sweep_end` says how the sweep
    ended (None when something else ended the scan: a stop, a lost link, an error).
    """

    kind = "scan"

    def __init__(
        self,
        driver: RobotDriver,
        kinematics: RobotKinematics,
        config: Config,
        store: ScanStore,
        params: ScanParams | None = None,
        *,
        on_progress: Callable[[ScanRecord], None] | None = None,
        on_cloud: Callable[[str, npt.NDArray[np.float64], npt.NDArray[np.uint8]], None]
        | None = None,
        on_frame: Callable[[ScanRecord, CameraFrame, ScanFrameResult], None] | None = None,
        on_end: EndCallback | None = None,
        recorder: ScanRecorder | None = None,
        replay: bool = False,
    ) -> None:
        super().__init__(driver, on_end=on_end)
        self.recorder = recorder
        self.replay = replay
        self.kinematics = kinematics
        self.config = config
        self.cfg = config.scan
        self.store = store
        info = driver.camera_info
        self.params = params or ScanParams()
        self.robot = config.robot
        self.sweep_joint = sweep_joint(kinematics)
        # The sweep's range [the sweep joint's unit] and speed [its unit per s].
        self.sweep_from, self.sweep_to, self.speed = self.params.resolve(
            self.cfg, (info.width, info.height), self.sweep_joint
        )
        # Over a marked object, what the request leaves out is planned from the robot's state
        # now (`server.tasks.sweep_planning`); else the sweep as resolved, with no reason.
        self.planned_sweep = first_planned_sweep(
            driver,
            kinematics,
            config,
            self.params,
            self.sweep_joint,
            (self.sweep_from, self.sweep_to, self.speed),
        )
        planned = self.planned_sweep
        self.sweep_from, self.sweep_to = planned.sweep_from, planned.sweep_to
        self.speed = planned.speed
        self.record = ScanRecord(
            id=new_scan_id(),
            created_utc=datetime.now(UTC).isoformat(),
            params=SweepParams(self.sweep_from, self.sweep_to, self.speed, self.sweep_joint.name),
            roi_object=list(self.params.roi_object) if self.params.roi_object else None,
            planned_sweeps=[planned.as_dict()],
        )
        # The later sweeps asked for, planned now (`server.tasks.multi_sweep`).
        self.record.planned_sweeps.extend(p.as_dict() for p in later_planned_sweeps(self))
        self._on_progress = on_progress
        self._on_cloud = on_cloud
        # Each swept frame's result, for live overlays (called on the scan thread: keep it short).
        self._on_frame = on_frame
        self._points: list[npt.NDArray[np.float64]] = []
        self._frames = FrameQueue(driver, maxsize=FRAME_QUEUE, hold_s=1.0, accept=self._takes)
        self._remove_listener: Callable[[], None] | None = None
        # A stepped sim: the next frame is asked for (wait_frame after `_last_seq`), not listened to.
        self._stepped = isinstance(driver, Steppable) and driver.stepped and not replay
        self._last_seq = 0
        self._sweep_over = False
        self._started = False
        self.sweep_end: SweepEnd | None = None
        # Wall time spent in the per-frame pipeline [s] (for benchmarks).
        self.pipeline_s = 0.0
        # The reconstructor, and the stamps of the frames the cloud took (the final pass of a
        # 6-DOF motion redoes those), and the IMU's samples it is handed.
        self._recon: ScanReconstructor | None = None
        self._taken_s: list[float] = []
        self.attitude = AttitudeFeed(driver)
        # The navigation (x, y, z, yaw) at the first frame and the camera's mount VMC.
        self._camera0: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None
        # What the floor odometry goes on from once the scan is over (`floor_anchor`): the
        # first frame, the template's last tracked pose and the final pass's template depth.
        self._frame0_rgb: npt.NDArray[np.uint8] | None = None
        self._last_track: tuple[float, float, float, float] | None = None
        self._refined_depth0_m: float | None = None
        # The final pass runs once: before a multi-sweep scan's later sweeps, else at the end.
        self._refined = False
        # A multi-sweep scan (`server.tasks.multi_sweep`): the sweeps after the first, what
        # they added, and the progress of the stages before the current one over all of them.
        self.record.coverage = self.params.coverage
        self._later: list[LaterSweep] = []
        self._vehicle_commanded = False
        # A replayed multi-sweep scan: its later sweeps' frames are played (the listener
        # takes every frame from the first of them on).
        self._replay_gate = False
        # Each vehicle move's robot time, first setpoint to arrived and settled [s].
        self.vehicle_moves_s: list[float] = []
        self._stage_done = 0.0
        self._stage_weight = 1.0
        self._stages_total = planned_stages(self.params, self.cfg)

    @property
    def id(self) -> str:
        return self.record.id

    def cloud(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8]]:
        """Points so far (N, 3) in the world [m] and their height colours."""
        parts = self._points + [s.points_world for s in self._later if s.points_world is not None]
        pts = np.concatenate(parts) if parts else np.empty((0, 3))
        return pts, height_colors(pts[:, 2]) if len(pts) else np.empty((0, 3), np.uint8)

    def refined_path(self) -> list[PathFrame] | None:
        """The first sweep's 6-DOF final pass over every converged frame, the cloud's clean-up
        not applied (`ScanReconstructor.refined_path`); None for a 4-DOF motion or before the
        sweep began."""
        return self._recon.refined_path() if self._recon is not None else None

    # -- the task's life -------------------------------------------------------------------

    def _prepare(self) -> None:
        # A disk too full for the scan's record (StorageError): nothing has moved yet. The scan
        # ends failed before it begins, its recording closed, so that the console is not left
        # 'scanning' for good; the caller gets the error (507).
        self.store.create(self.record)
        self._started = True

    def _body(self) -> str:
        if self.replay:
            self._remove_listener = self._listen()
            frame0 = self._next_frame()
            state0 = self.driver.read_state()
        else:
            self._move_to_start()
            frame0, state0 = self._first_frame()
            self.record.frames_received = 1
            self._last_seq = frame0.seq
            if not self._stepped:
                self._remove_listener = self._listen()
        self.record.sweeps.append(sweep_entry(VehicleOffset()))
        self._sweep(frame0, state0)
        self.record.sweeps[0]["frames"] = self.record.frames
        if self.replay:
            self._refine()
            replay_later_sweeps(self)
        elif self._stages_total > 1.0:
            # A 6-DOF first sweep's final pass comes first: the floor odometry that registers
            # the later sweeps starts from its depth and attitude (`floor_anchor`), and their
            # points map into the world through its WMC0.
            self._refine()
            later_sweeps(self)
        return "done"

    def _release(self) -> None:
        if self._remove_listener is not None:
            self._remove_listener()
            self._remove_listener = None

    def _hold(self, status: str) -> None:
        if self.replay:
            return  # nothing was commanded: the recorded arm moves
        try:
            state = self.driver.read_state()
            self.driver.send_joint_targets({n: state.joints[n] for n in self.robot.arm_joints})
            if self._vehicle_commanded and status != "done":
                # A multi-sweep scan stopped during a move or a later sweep: the vehicle too.
                self.driver.send_vehicle_setpoint(replace(state.vehicle, roll=0.0, pitch=0.0))
        except Exception as exc:  # the scan must end whatever the driver does
            log.warning("scan %s: could not command the arm to hold: %s", self.record.id, exc)

    def _before_settle(self) -> None:
        # The cloud is final and on disk before the status says so: whoever sees "done"
        # gets the finished cloud.
        self._clean_cloud()
        # So does what the recording already knows went wrong (no recording on a full disk):
        # the record's error is written with it, not after the status says "done".
        if self.recorder is not None and self.recorder.error is not None:
            self.record.error = self.record.error or self.recorder.error
        self._persist(final=False)

    def _settle(self, status: str, error: str | None) -> None:
        rec = self.record
        # A "done" keeps what `_before_settle` found (the disk, the recording): no moment shows
        # the scan done without it.
        rec.status = status  # type: ignore[assignment]
        rec.error = error if error is not None else rec.error
        if status == "done":
            rec.progress = 1.0

    def _wrap_up(self) -> None:
        if self._started:
            self._persist(final=True)
        self._finish_recording()
        if self._on_progress is not None:
            self._on_progress(self.record)

    # -- the sweep -------------------------------------------------------------------------

    def _move_to_start(self) -> None:
        """The arm to the scan posture (`robot.postures.scan`) with the sweep joint at the
        sweep's start, each joint at its speed limit; returns once it is there and still."""
        robot, sweep = self.robot, self.sweep_joint.name
        start = {**robot.postures.scan, sweep: self.sweep_from}
        speeds = {n: robot.max_speed[n] for n in start}
        sent = self.driver.send_joint_targets(start, speeds)
        still_below = STILL_RAD_S if self.sweep_joint.unit == "rad" else STILL_M_S
        latest = self.driver.latest_frame()
        seq = latest.seq if latest else 0

        def next_frame() -> CameraFrame:
            nonlocal seq
            self._check_stop()
            frame = self.driver.wait_frame(seq, self.cfg.frame_timeout_s)
            if frame is None:
                raise TaskStopped("failed", f"no camera frame for {self.cfg.frame_timeout_s:.1f} s")
            seq = frame.seq
            return frame

        wait_at_posture(
            next_frame,
            self.driver.read_state,
            sent,
            robot.description_path,
            lambda state: abs(state.joint_velocities.get(sweep, 0.0)) < still_below,
            "the sweep start",
        )

    def _state_at(
        self, stamp_s: float
    ) -> tuple[dict[str, float], float | None, npt.NDArray[np.float64]]:
        """Joints [rad], altitude [m] and vehicle (x, y, z, yaw) at `stamp_s`, interpolated.

        The altitude is the pipeline's: the camera's range along its optical axis to the
        floor, from the robot's (the DVL's vertical distance to the floor) and its attitude."""
        states: list[RobotState] = self.driver.states_between(stamp_s - 0.05, stamp_s + 0.05)
        if not states:
            state = self.driver.read_state()
            states = [state]
        stamps = [s.stamp_s for s in states]
        joints = interpolate_joints(stamps, [s.joints for s in states], stamp_s)
        alts = [
            self.kinematics.camera_range_m(s.altitude_m, s.vehicle.roll, s.vehicle.pitch)
            for s in states
        ]
        known = [a for a in alts if a is not None]
        altitude = (
            float(interpolate_at(stamps, [[a] for a in known], stamp_s)[0])
            if len(known) == len(alts)
            else None
        )
        nav = interpolate_at(
            stamps,
            [[s.vehicle.x, s.vehicle.y, s.vehicle.z, s.vehicle.yaw] for s in states],
            stamp_s,
        )
        return joints, altitude, nav

    def _first_frame(self) -> tuple[CameraFrame, RobotState]:
        frame = self.driver.latest_frame()
        frame = self.driver.wait_frame(frame.seq if frame else 0, self.cfg.frame_timeout_s)
        if frame is None:
            raise TaskStopped("failed", "no camera frame at the sweep start")
        return frame, self.driver.read_state()

    @property
    def dropped_frames(self) -> int:
        """Frames a live robot sent while the pipeline was behind: dropped, oldest first."""
        return self._frames.dropped

    def _listen(self) -> Callable[[], None]:
        return self._frames.listen()

    def _takes(self, frame: CameraFrame) -> bool:
        """Whether a frame from the listener is the scan's (from the driver's thread)."""
        if self._sweep_over and not self._replay_gate and not self._replayed_sweep_starts(frame):
            return False  # frames after the sweep's end are not the scan's
        self.record.frames_received += 1
        return True

    def _replayed_sweep_starts(self, frame: CameraFrame) -> bool:
        """Replaying a multi-sweep scan: `frame` starts one of its later sweeps, so it and
        every frame after it are the scan's again, its sweeps' (the recording holds no other):
        `server.tasks.multi_sweep.replay_later_sweeps` takes them."""
        if not self.replay or not getattr(self.driver, "has_later_sweeps", False):
            return False
        docs = self.driver.sweep_documents()  # type: ignore[attr-defined]
        if any(
            "registered" not in d and abs(d["started_robot_s"] - frame.stamp_s) < 1e-9 for d in docs
        ):
            self._replay_gate = True
            return True
        return False

    @property
    def lockstep(self) -> bool:
        """The robot waits for the pipeline: a sim not paced to the wall clock (no frame is lost
        and its clock just runs slower) or a replay. A real robot, or a paced sim, never waits."""
        return self.replay or (
            isinstance(self.driver, WaitsForConsumers) and self.driver.waits_for_consumers
        )

    def _sweep(self, frame0: CameraFrame, state0: RobotState) -> None:
        rec, cfg, info = self.record, self.cfg, self.driver.camera_info
        K = info.K
        joints0, altitude0, nav0 = self._state_at(frame0.stamp_s)
        if altitude0 is None:
            raise TaskStopped(
                "failed", "the robot reports no altitude, which the motion estimate needs"
            )
        T_world_cam0 = self.kinematics.T_world_camera(nav0, joints0)
        # The IMU's record up to the first frame: a vehicle that rolls or pitches gets the
        # 6-DOF motion, and the world sees its camera tilted.
        samples0 = self.attitude.before(frame0.stamp_s)
        self._camera0 = (nav0, self.kinematics.T_world_camera(np.zeros(4), joints0))
        if samples0 is not None:
            series = AttitudeSeries()
            series.add(*samples0)
            attitude0 = series.causal_at(frame0.stamp_s)
            T_world_cam0 = camera_in_world(nav0, attitude0, self._camera0[1])
        rec.T_world_camera = matrix4x4(T_world_cam0)
        rec.started_robot_s = frame0.stamp_s
        self._frame0_rgb = frame0.rgb
        # The scan's view: its first frame in the pinhole geometry of K, where every pixel of
        # the API lies (roi, p1, p2); the frames themselves stay raw.
        h, w = frame0.rgb.shape[:2]
        view = Lens(K, info.distortion, (w, h)).undistort_image(frame0.rgb)
        self.store.save_view(rec.id, view)
        if self.params.roi is not None:
            roi = self.params.roi
        else:
            roi = choose_template(view, self.kinematics, K, joints0, self.sweep_to, cfg.template_px)
        rec.roi = list(roi)
        rec.frames = 1
        rec.trajectory = [TrajectorySample(0.0, 0.0, 0.0, 0.0, 0.0)]
        self._persist(final=False)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="peaks") as pool:
            recon = ScanReconstructor(
                frame0.rgb,
                K,
                roi,
                self.kinematics,
                altitude0,
                reference_rgb=self._reference_rgb(),
                executor=pool,
                motion_compensation=cfg.motion_compensation,
                attitude_samples=samples0,
                distortion=info.distortion,
                stripe_filter=cfg.stripe_filter,
                fan_deg=self.config.laser.fan_deg,
            )
            self._recon = recon
            result0 = recon.process(frame0.rgb, frame0.stamp_s, joints0, altitude0)
            self._add(result0, T_world_cam0, frame0.stamp_s)
            if self.recorder is not None:
                self.recorder.begin(
                    scan_id=rec.id,
                    created_utc=rec.created_utc,
                    params=rec.params.as_dict() if rec.params is not None else {},
                    roi=roi,
                    roi_given=self.params.roi is not None,
                    frame0=frame0,
                    joints0=joints0,
                    altitude0_m=altitude0,
                    vehicle0=nav0,
                    T_world_cam0=T_world_cam0,
                    reference_rgb=recon.reference_rgb,
                    motion_compensation=cfg.motion_compensation,
                    may_wait=self.lockstep,
                    laser_calibration=rec.laser_calibration,
                )
                self.recorder.frame(frame0, joints0, altitude0, result0)
            sweep = self.sweep_joint.name
            if not self.replay:
                self.driver.send_joint_targets({sweep: self.sweep_to}, {sweep: self.speed})
            monitor = SweepMonitor(self.sweep_from, self.sweep_to, cfg.max_lost_frames)
            last_persist = last_publish = time.monotonic()
            while True:
                frame = self._next_frame()
                joints, altitude, _ = self._state_at(frame.stamp_s)
                samples = self.attitude.since_last(frame.stamp_s) if recon.six_dof else None
                t0 = time.perf_counter()
                result = recon.process(
                    frame.rgb, frame.stamp_s, joints, altitude, attitude_samples=samples
                )
                self.pipeline_s += time.perf_counter() - t0
                if self.recorder is not None:
                    self.recorder.frame(frame, joints, altitude, result)
                rec.frames += 1
                if self._on_frame is not None:
                    self._on_frame(rec, frame, result)
                end = monitor.update(joints[sweep], result.converged, len(result.peaks))
                if end is not None and end.status == "failed":
                    self.sweep_end = end
                    raise TaskStopped("failed", end.message or end.reason)
                if result.converged:
                    self._add(result, T_world_cam0, frame.stamp_s)
                    self._last_track = (
                        result.track_x_px,
                        result.track_y_px,
                        result.track_theta_rad,
                        1.0,
                    )
                rec.progress = self._progress(monitor.progress)
                now = time.monotonic()
                if now - last_publish >= cfg.publish_interval_s:
                    last_publish = now
                    self._publish()
                if now - last_persist >= cfg.persist_interval_s:
                    last_persist = now
                    self._persist(final=False)
                if end is not None:
                    self.sweep_end = end
                    self._sweep_over = True
                    return

    def _next_frame(self) -> CameraFrame:
        """The next frame, checking for stop and link loss at least four times a second.

        A robot that sends none for `frame_timeout_s` is lost. A recording is not: it plays as
        fast as the machine decodes it (a multi-sweep scan's vehicle move, which the scan does
        not take, plays through first), so it has no frame rate to miss; only its end before
        the scan's frames came is."""
        if self._stepped:
            return self._step_frame()
        replay = self.driver if isinstance(self.driver, Playback) else None
        frame = self._frames.next(
            self.cfg.frame_timeout_s,
            self._check_stop,
            keep_waiting=None if replay is None else (lambda: not replay.playback.ended),
        )
        if frame is not None:
            return frame
        if replay is not None:
            raise TaskStopped("failed", "the recording ended before the scan's frames did")
        raise TaskStopped(
            "failed", f"no camera frame for {self.cfg.frame_timeout_s:.1f} s: lost the robot"
        )

    def _step_frame(self) -> CameraFrame:
        """A stepped sim's next frame: it steps on to it only now, so none is missed."""
        self._check_stop()
        frame = self.driver.wait_frame(self._last_seq, self.cfg.frame_timeout_s)
        if frame is None:
            self._check_stop()
            raise TaskStopped(
                "failed", f"no camera frame for {self.cfg.frame_timeout_s:.1f} s: lost the robot"
            )
        self._last_seq = frame.seq
        self.record.frames_received += 1
        return frame

    def _reference_rgb(self) -> tuple[int, int, int]:
        r, g, b = self.config.laser.color_rgb
        return int(r), int(g), int(b)

    def _add(
        self, result: ScanFrameResult, T_world_cam0: npt.NDArray[np.float64], stamp_s: float
    ) -> None:
        rec = self.record
        self._taken_s.append(stamp_s)
        if len(result.points_cam0):
            pts = result.points_cam0 @ T_world_cam0[:3, :3].T + T_world_cam0[:3, 3]
            self._points.append(pts)
            rec.points += len(pts)
        T = result.T_cam0_camt
        if stamp_s > (rec.started_robot_s or 0.0) and np.all(np.isfinite(T)):
            rec.trajectory.append(
                TrajectorySample.from_transform(stamp_s - (rec.started_robot_s or 0.0), T)
            )

    def _progress(self, fraction: float) -> float:
        """The scan's progress with the current stage (a sweep, a vehicle move) `fraction` done:
        a single sweep's is the sweep's own."""
        return (self._stage_done + fraction * self._stage_weight) / self._stages_total

    def _publish(self) -> None:
        if self._on_progress is not None:
            self._on_progress(self.record)
        if self._on_cloud is not None:
            pts, colors = self.cloud()
            self._on_cloud(self.record.id, pts, colors)

    def _refine(self) -> None:
        """A 6-DOF motion's final pass (`ScanReconstructor.refined_path`): WMC0 with the
        attitude from both sides of the first frame, and the cloud and the trajectory again,
        for the frames the cloud took."""
        if self._refined or self._recon is None:
            return
        self._refined = True
        if (refined := self.refined_path()) is None:
            return
        rec = self.record
        taken = set(self._taken_s)
        attitude0 = self._recon.refined_attitude0()
        if attitude0 is not None and self._camera0 is not None:
            nav0, T_vehicle_camera = self._camera0
            rec.T_world_camera = matrix4x4(camera_in_world(nav0, attitude0, T_vehicle_camera))
        T_world_cam0 = np.asarray(rec.T_world_camera, dtype=np.float64)
        t_start = rec.started_robot_s or 0.0
        frames = [f for f in refined if f.stamp_s in taken]
        if refined:  # the first frame's template depth is the final pass's d0
            self._refined_depth0_m = refined[0].template_depth_m
        pts = [f.points_cam0 @ T_world_cam0[:3, :3].T + T_world_cam0[:3, 3] for f in frames]
        self._points = [p for p in pts if len(p)]
        rec.points = sum(len(p) for p in self._points)
        rec.trajectory = [rec.trajectory[0]] + [
            TrajectorySample.from_transform(f.stamp_s - t_start, f.T_cam0_camt)
            for f in frames
            if f.stamp_s > t_start
        ]

    def floor_anchor(self) -> FloorAnchor | None:
        """Where the floor odometry goes on from after the scan (`server.pipeline.floor_odometry`):
        its first frame and template, the template's floor depth and the camera's tilt at the
        first frame as the scan's motion took them (a 6-DOF motion's final pass); None for a
        scan that never tracked its template."""
        recon, rec = self._recon, self.record
        if recon is None or self._frame0_rgb is None or rec.roi is None or self._camera0 is None:
            return None
        info = self.driver.camera_info
        R_vc = self._camera0[1][:3, :3]
        if recon.six_dof:
            attitude0 = recon.refined_attitude0() or (0.0, 0.0)
            R_g_cam0 = tilt_rotation(*attitude0) @ R_vc
            depth0 = self._refined_depth0_m
        else:
            R_g_cam0, depth0 = R_vc, recon.altitude0_m
        if depth0 is None:
            return None
        x, y, w, h = rec.roi
        return FloorAnchor(
            self._frame0_rgb,
            (int(x), int(y), int(w), int(h)),
            info.K,
            info.distortion,
            float(depth0),
            R_g_cam0,
            R_vc,
            self._last_track,
        )

    def _clean_cloud(self) -> None:
        """The finished cloud keeps what lies on surfaces (see `clean_cloud`)."""
        self._refine()
        if self._later:
            fuse_later_sweeps(self)
        elif self._points:
            pts = np.concatenate(self._points)
            self._points = [pts[clean_cloud(pts)]]
            self.record.points = len(self._points[0])
        if len(self.record.sweeps) == 1:
            self.record.sweeps[0]["points"] = self.record.points

    def _persist(self, final: bool) -> None:
        try:
            pts, colors = self.cloud()
            self.store.save_cloud(self.record.id, pts, colors)
            self.store.save_meta(self.record)
        except StorageError as exc:
            # Disk trouble must not stop the sweep or the robot; it is reported in the scan.
            log.error("scan %s: %s", self.record.id, exc)
            if final and self.record.error is None:
                self.record.error = exc.message
        if final:
            self._publish()

    def _finish_recording(self) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.finish(self.record.as_dict(), points_world=self.cloud()[0])
        except Exception:  # a recording must never keep a scan from ending
            log.exception("scan %s: could not finish its recording", self.record.id)
        # A recording that failed is reported like a storage error: the scan itself stands.
        if self.recorder.error is not None and self.record.error is None:
            self.record.error = self.recorder.error
            try:
                self.store.save_meta(self.record)
            except StorageError as exc:
                log.error("scan %s: %s", self.record.id, exc)

"""Laser self-calibration where the vehicle is, as a robot task: elbow sweeps of the floor
under it from the shoulder angles `calibration.shoulder_offsets_rad` (offsets from the scan
posture's), registered to the first sweep's first frame by the floor tracker
(`server.pipeline.sweep_registration`), then the fit (`server.pipeline.laser_calibration`).
The fit needs a still camera: a hovering vehicle (`calibration.vehicle`) is held where the
first sweep began by that same tracker (`server.tasks.visual_hold`), as a dive's navigation
drifts by centimetres over the sweeps, and its sweeps are registered in 6 DOF with the IMU's
roll and pitch.

Calibration sweeps are not scans: nothing is stored as a scan and no plan goes stale. A stop,
a lost link or a fit that refuses ends the task "failed" (or "aborted") with the reason, and
the result is then None: nothing changes.
"""

from __future__ import annotations

import bisect
import json
import logging
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.base import CameraFrame, RobotDriver, Steppable
from server.errors import InvalidInputError, SeagraspError
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.laser_calibration import (
    CalibrationLimits,
    LaserCalibration,
    SweepFrame,
    calibrate_laser,
    correction_transform,
)
from server.pipeline.lens import Lens
from server.pipeline.pose import Pose, interpolate_pose
from server.pipeline.scan import interpolate_at, interpolate_joints
from server.pipeline.sweep import SweepMonitor, arm_exclusion_mask, choose_template_roi
from server.pipeline.sweep_registration import SweepRegistration
from server.robot.model import read_description
from server.tasks.attitude_feed import AttitudeFeed
from server.tasks.base import EndCallback, RobotTask, TaskStopped
from server.tasks.frames import FrameQueue
from server.tasks.scan import FRAME_QUEUE, STILL_M_S, STILL_RAD_S, wait_at_posture
from server.tasks.visual_hold import VisualHold

log = logging.getLogger(__name__)

CalibrationStatus = str  # "running" | "done" | "failed"


def calibration_limits(config: Config) -> CalibrationLimits:
    """What the fit may conclude, from `[calibration]`."""
    c = config.calibration
    return CalibrationLimits(
        max_rotation_deg=c.max_rotation_deg,
        max_offset_m=c.max_offset_m,
        max_sigma_deg=c.max_sigma_deg,
        max_sigma_m=c.max_sigma_m,
        max_motion_m=c.max_motion_m,
    )


@dataclass
class CalibrationRecord:
    """One calibration attempt, as `GET /api/calibration/laser` gives it (`as_dict`; `in_use`
    is the console's to say)."""

    id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])
    status: CalibrationStatus = "running"
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma: dict[str, float] = field(default_factory=dict)
    residual_mm: float | None = None
    points: int = 0
    error: str | None = None
    finished_utc: str | None = None
    source: list[str] = field(default_factory=list)  # the scans it came from ([]: new sweeps)

    def as_dict(self, in_use: bool = False) -> dict[str, object]:
        return {
            "id": self.id,
            "status": self.status,
            "rotation_deg": list(self.rotation_deg),
            "offset_m": list(self.offset_m),
            "sigma": dict(self.sigma),
            "residual_mm": self.residual_mm,
            "points": self.points,
            "error": self.error,
            "finished_utc": self.finished_utc,
            "in_use": in_use,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> CalibrationRecord:
        rot = [float(v) for v in d.get("rotation_deg", (0.0, 0.0, 0.0))]  # type: ignore[attr-defined]
        off = [float(v) for v in d.get("offset_m", (0.0, 0.0, 0.0))]  # type: ignore[attr-defined]
        residual = d.get("residual_mm")
        return cls(
            id=str(d["id"]),
            status=str(d.get("status", "done")),
            rotation_deg=(rot[0], rot[1], rot[2]),
            offset_m=(off[0], off[1], off[2]),
            sigma={str(k): float(v) for k, v in dict(d.get("sigma") or {}).items()},  # type: ignore[call-overload]
            residual_mm=None if residual is None else float(residual),  # type: ignore[arg-type]
            points=int(d.get("points", 0)),  # type: ignore[call-overload]
            error=None if d.get("error") is None else str(d["error"]),
            finished_utc=None if d.get("finished_utc") is None else str(d["finished_utc"]),
        )

    def done(self, cal: LaserCalibration) -> None:
        """Fill in a successful fit's result."""
        self.rotation_deg = cal.rotation_deg
        self.offset_m = cal.offset_m
        self.sigma = {
            "ry_deg": cal.sigma_ry_deg,
            "rz_deg": cal.sigma_rz_deg,
            "dx_m": cal.sigma_dx_m,
        }
        self.residual_mm = cal.residual_mm
        self.points = cal.points


def shoulder_joint(kinematics: RobotKinematics) -> str:
    """The arm joint before the sweep joint in the chain: the one whose angle the calibration
    sweeps differ by."""
    robot = kinematics.robot
    i = robot.arm_joints.index(robot.sweep_joint)
    if i == 0:
        raise InvalidInputError(
            f"robot '{robot.name}': the sweep joint '{robot.sweep_joint}' is the first arm joint; "
            "the laser calibration needs the joint before it"
        )
    return robot.arm_joints[i - 1]


def calibration_postures(kinematics: RobotKinematics, config: Config) -> list[dict[str, float]]:
    """Each calibration sweep's start posture [rad]: the scan posture with the shoulder and the
    slew (the first arm joint) at `[calibration]`'s offsets and the sweep joint at the sweep's
    start. InvalidInputError naming the key for lists of two lengths, fewer than two
    configurations that differ, or a joint outside its range."""
    cal, robot = config.calibration, config.robot
    shoulder, slew = shoulder_joint(kinematics), robot.arm_joints[0]
    if len(cal.shoulder_offsets_rad) != len(cal.slew_offsets_rad):
        raise InvalidInputError(
            f"calibration.shoulder_offsets_rad ({len(cal.shoulder_offsets_rad)} values) and "
            f"calibration.slew_offsets_rad ({len(cal.slew_offsets_rad)}) must be as long: one "
            "pair per sweep"
        )
    pairs = list(zip(cal.shoulder_offsets_rad, cal.slew_offsets_rad, strict=True))
    if len({(round(a, 6), round(b, 6)) for a, b in pairs}) < 2:
        raise InvalidInputError(
            f"calibration.shoulder_offsets_rad = {list(cal.shoulder_offsets_rad)}, "
            f"slew_offsets_rad = {list(cal.slew_offsets_rad)}: the sweeps need at least two "
            "configurations that differ"
        )
    postures = []
    for d_shoulder, d_slew in pairs:
        posture = {**robot.postures.scan, robot.sweep_joint: config.scan.sweep_from}
        for joint, key, off in (
            (shoulder, "shoulder_offsets_rad", d_shoulder),
            (slew, "slew_offsets_rad", d_slew),
        ):
            if joint == shoulder and key == "slew_offsets_rad":
                continue  # an arm whose sweep joint is its second: the shoulder is the slew
            value = robot.postures.scan.get(joint, 0.0) + off
            lo, hi = kinematics.joint_limits(joint)
            if not lo <= value <= hi:
                raise InvalidInputError(
                    f"calibration.{key}: {joint} at {value:.3f} rad is outside its range "
                    f"{lo:g}..{hi:g} rad"
                )
            posture[joint] = value
        postures.append(posture)
    return postures


@dataclass
class _SweepFrames:
    """A calibration sweep's frames, every one: a stepped sim is asked for each in turn
    (`next(after)`: the frame after `after`, None for the latest's next); any other robot's
    come through a `FrameQueue` (one that waits for its consumers waits for the
    registration, so a sweep gives the same frames whatever the machine's load)."""

    next: Callable[[CameraFrame | None], CameraFrame]
    stop_listening: Callable[[], None] | None

    def close(self) -> None:
        if self.stop_listening is not None:
            self.stop_listening()


class CalibrationTask(RobotTask):
    """Runs the calibration sweeps where the vehicle is, then the fit. `result`: the fit's
    (None unless it ended "done")."""

    kind = "calibration"

    def __init__(
        self,
        driver: RobotDriver,
        kinematics: RobotKinematics,
        config: Config,
        *,
        on_end: EndCallback | None = None,
    ) -> None:
        super().__init__(driver, on_end=on_end)
        self.kinematics = kinematics
        self.config = config
        self.record = CalibrationRecord()
        self.result: LaserCalibration | None = None
        self.shoulder = shoulder_joint(kinematics)
        self.postures = calibration_postures(kinematics, config)
        self.frames_processed = 0
        # The registered frames the fit was given (once the sweeps are over).
        self.sweep_frames: list[SweepFrame] = []
        # A hovering vehicle's hold on the floor tracker, from the first sweep's first frame
        # on, and the IMU's samples its registration takes.
        self.hovering = config.calibration.vehicle == "hovering"
        self.hold: VisualHold | None = None
        self.attitude = AttitudeFeed(driver)

    @property
    def id(self) -> str:
        return self.record.id

    def _body(self) -> str:
        cfg, robot = self.config.scan, self.config.robot
        registration: SweepRegistration | None = None
        sweep = robot.sweep_joint
        for s, posture in enumerate(self.postures):
            self._move_to(posture, registration if self.hold is not None else None)
            frames = self._sweep_frames()
            try:
                frame = frames.next(None)
                joints, altitude, nav = self._state_at(frame.stamp_s)
                if registration is None:
                    registration = self._registration(frame, joints, altitude)
                    if self.hovering:
                        T_vc = self.kinematics.T_world_camera(np.zeros(4), joints)
                        self.hold = VisualHold(self.driver, T_vc, nav, frame.stamp_s)
                else:
                    tracked = self._add(registration, s, frame, joints, altitude)
                    self._hold_on(registration, tracked, frame.stamp_s, nav)
                speed = self.config.calibration.speed
                self.driver.send_joint_targets({sweep: cfg.sweep_to}, {sweep: speed})
                monitor = SweepMonitor(cfg.sweep_from, cfg.sweep_to, cfg.max_lost_frames)
                while True:
                    frame = frames.next(frame)
                    joints, altitude, nav = self._state_at(frame.stamp_s)
                    tracked = self._add(registration, s, frame, joints, altitude)
                    self._hold_on(registration, tracked, frame.stamp_s, nav)
                    self.frames_processed += 1
                    end = monitor.update(joints[sweep], tracked, 1)
                    if end is not None and end.status == "failed":
                        raise TaskStopped("failed", f"sweep {s + 1}: {end.message or end.reason}")
                    if end is not None:
                        break
            finally:
                frames.close()
        assert registration is not None
        self.sweep_frames = registration.frames()
        try:
            cal = calibrate_laser(
                self.sweep_frames, self.driver.camera_info.K, calibration_limits(self.config)
            )
        except SeagraspError as exc:
            raise TaskStopped("failed", exc.message) from None
        self.result = cal
        self.record.done(cal)
        return "done"

    def _add(
        self,
        registration: SweepRegistration,
        sweep: int,
        frame: CameraFrame,
        joints: dict[str, float],
        altitude: float | None,
        *,
        keep: bool = True,
    ) -> bool:
        """One frame of sweep `sweep` registered (`keep=False`: tracked only), with the IMU's
        new samples for a tilting vehicle; whether it was tracked."""
        samples = self.attitude.since_last(frame.stamp_s) if registration.recon.six_dof else None
        return registration.add(
            sweep, frame.rgb, frame.stamp_s, joints, altitude, attitude_samples=samples, keep=keep
        )

    def _hold_on(
        self, registration: SweepRegistration, tracked: bool, stamp_s: float, nav: Pose
    ) -> None:
        """The vehicle held by the frame just registered, when it was tracked."""
        T = registration.latest_T_cam0_camt
        if self.hold is not None and tracked and T is not None:
            self.hold.update(T, stamp_s, nav)

    def _registration(
        self, frame: CameraFrame, joints: dict[str, float], altitude: float | None
    ) -> SweepRegistration:
        """The floor template in the first frame, away from the arm in every sweep."""
        if altitude is None:
            raise TaskStopped(
                "failed", "the robot reports no altitude, which the registration needs"
            )
        info, robot = self.driver.camera_info, self.config.robot
        h, w = frame.rgb.shape[:2]
        view = Lens(info.K, info.distortion, (w, h)).undistort_image(frame.rgb)
        ends = [
            p
            for posture in self.postures
            for p in (posture, {**posture, robot.sweep_joint: self.config.scan.sweep_to})
        ]
        exclude = arm_exclusion_mask(self.kinematics, info.K, (w, h), ends, margin_px=0.06 * w)
        size = round(self.config.scan.template_px * w / 640)
        roi = choose_template_roi(view, size, exclude)
        r, g, b = self.config.laser.color_rgb
        registration = SweepRegistration(
            frame.rgb,
            info.K,
            roi,
            self.kinematics,
            altitude,
            reference_rgb=(int(r), int(g), int(b)),
            # A hovering vehicle tilts: its sweeps get the 6-DOF motion, as a scan's do.
            attitude_samples=self.attitude.before(frame.stamp_s) if self.hovering else None,
            distortion=info.distortion,
            stripe_filter=self.config.scan.stripe_filter,
            fan_deg=self.config.laser.fan_deg,
        )
        registration.add(0, frame.rgb, frame.stamp_s, joints, altitude)
        return registration

    def _sweep_frames(self) -> _SweepFrames:
        """Every frame of a sweep from now on (see `_SweepFrames`)."""
        if isinstance(self.driver, Steppable) and self.driver.stepped:
            return _SweepFrames(self._frame, None)
        frames = FrameQueue(self.driver, maxsize=FRAME_QUEUE, hold_s=1.0)
        timeout = self.config.scan.frame_timeout_s

        def queued(_after: CameraFrame | None) -> CameraFrame:
            frame = frames.next(timeout, self._check_stop)
            if frame is None:
                raise TaskStopped("failed", f"no camera frame for {timeout:.1f} s: lost the robot")
            return frame

        return _SweepFrames(queued, frames.listen())

    def _frame(self, after: CameraFrame | None) -> CameraFrame:
        """The next camera frame after `after` (or the latest's next)."""
        self._check_stop()
        timeout = self.config.scan.frame_timeout_s
        if after is None:
            latest = self.driver.latest_frame()
            seq = latest.seq if latest else 0
        else:
            seq = after.seq
        frame = self.driver.wait_frame(seq, timeout)
        if frame is None:
            self._check_stop()
            raise TaskStopped("failed", f"no camera frame for {timeout:.1f} s: lost the robot")
        return frame

    def _move_to(
        self, posture: Mapping[str, float], registration: SweepRegistration | None
    ) -> None:
        """The arm to `posture`, each joint at its speed limit; returns once there and still.
        With `registration` (a held vehicle's, once the sweeps have begun) the floor is tracked
        on meanwhile and the hold goes on: the navigation drifts while the arm moves too."""
        robot = self.config.robot
        speeds = {n: robot.max_speed[n] for n in posture}
        sent = self.driver.send_joint_targets(dict(posture), speeds)
        sweep_unit = read_description(robot.description_path).joints[robot.sweep_joint].type
        still_below = STILL_RAD_S if sweep_unit == "revolute" else STILL_M_S
        frame: CameraFrame | None = None

        def next_frame() -> CameraFrame:
            nonlocal frame
            frame = self._frame(frame)
            if registration is not None:
                joints, altitude, nav = self._state_at(frame.stamp_s)
                tracked = self._add(registration, -1, frame, joints, altitude, keep=False)
                self._hold_on(registration, tracked, frame.stamp_s, nav)
            return frame

        wait_at_posture(
            next_frame,
            self.driver.read_state,
            sent,
            robot.description_path,
            lambda state: all(abs(state.joint_velocities.get(n, 0.0)) < still_below for n in sent),
            "the calibration posture",
        )

    def _state_at(self, stamp_s: float) -> tuple[dict[str, float], float | None, Pose]:
        """Joints [rad], the camera's range to the floor [m] and the navigation's vehicle pose
        (with the IMU's roll and pitch) at `stamp_s`, interpolated (as `ScanTask` does)."""
        states = self.driver.states_between(stamp_s - 0.05, stamp_s + 0.05) or [
            self.driver.read_state()
        ]
        stamps = [s.stamp_s for s in states]
        joints = interpolate_joints(stamps, [s.joints for s in states], stamp_s)
        alts = [
            self.kinematics.camera_range_m(s.altitude_m, s.vehicle.roll, s.vehicle.pitch)
            for s in states
        ]
        known = [a for a in alts if a is not None]
        altitude = (
            float(interpolate_at(stamps, [[a] for a in known], stamp_s)[0])
            if len(known) == len(alts) and known
            else None
        )
        i = bisect.bisect_left(stamps, stamp_s)
        before, after = states[max(i - 1, 0)], states[min(i, len(states) - 1)]
        span = after.stamp_s - before.stamp_s
        s = (stamp_s - before.stamp_s) / span if span > 0.0 else 0.0
        nav = interpolate_pose(before.vehicle, after.vehicle, s)
        return joints, altitude, nav

    def _hold(self, status: str) -> None:
        try:
            state = self.driver.read_state()
            arm = self.config.robot.arm_joints
            self.driver.send_joint_targets({n: state.joints[n] for n in arm})
        except Exception as exc:  # the task must end whatever the driver does
            log.warning("calibration %s: could not command the arm to hold: %s", self.id, exc)

    def _settle(self, status: str, error: str | None) -> None:
        self.record.status = "done" if status == "done" else "failed"
        self.record.error = error if status != "done" else None
        self.record.finished_utc = datetime.now(UTC).isoformat()
        if status != "done":
            self.result = None

    def _wrap_up(self) -> None:
        pass


LASER_FILE = "laser.json"
LATEST_FILE = "latest.json"


class CalibrationStore:
    """A robot's laser calibration under the data dir, `<data_dir>/calibration/<robot>/`:
    `laser.json` the one in use (absent: the kinematic model alone), `latest.json` the latest
    attempt (done or failed). Written atomically (a temporary file renamed)."""

    def __init__(self, data_dir: str | Path, robot_name: str) -> None:
        self.dir = Path(data_dir) / "calibration" / robot_name

    def _read(self, name: str) -> CalibrationRecord | None:
        path = self.dir / name
        if not path.exists():
            return None
        try:
            return CalibrationRecord.from_dict(json.loads(path.read_text()))
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("calibration: ignoring unreadable %s: %s", path, exc)
            return None

    def _write(self, name: str, record: CalibrationRecord) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.dir / f".{name}.tmp"
        body = record.as_dict()
        body.pop("in_use")
        tmp.write_text(json.dumps(body, indent=2))
        tmp.replace(self.dir / name)

    def in_use(self) -> CalibrationRecord | None:
        return self._read(LASER_FILE)

    def latest(self) -> CalibrationRecord | None:
        return self._read(LATEST_FILE)

    def save_latest(self, record: CalibrationRecord) -> None:
        self._write(LATEST_FILE, record)

    def use(self, record: CalibrationRecord) -> None:
        self._write(LASER_FILE, record)

    def clear(self) -> None:
        (self.dir / LASER_FILE).unlink(missing_ok=True)


def record_transform(
    record: Mapping[str, object] | CalibrationRecord | None,
) -> npt.NDArray[np.float64]:
    """The 4x4 laser correction of a calibration (a record or its GET body); the identity for
    None."""
    if record is None:
        return np.eye(4)
    rec = record if isinstance(record, CalibrationRecord) else CalibrationRecord.from_dict(record)
    return correction_transform(rec.rotation_deg, rec.offset_m)


def calibrate_from_recordings(
    paths: Sequence[str | Path], kinematics: RobotKinematics, config: Config
) -> tuple[LaserCalibration, list[SweepFrame]]:
    """The calibration from recorded sweeps (scan recordings of the same floor patch from a
    still vehicle, in the order given): each recording is one sweep, all registered to the
    first one's first frame by its floor template.

    Raises:
        InvalidInputError: fewer than two recordings, or one is not a scan recording.
        CalibrationError: the fit refuses (see `calibrate_laser`).
    """
    from server.drivers.base import CameraInfo
    from server.recording.reprocess import read_meta, recorded_frames

    if len(paths) < 2:
        raise InvalidInputError(
            f"calibration needs at least 2 recorded sweeps of the same floor, got {len(paths)}"
        )
    registration: SweepRegistration | None = None
    K = None
    for s, path in enumerate(paths):
        meta = read_meta(path)
        camera: dict[str, Any] = {
            k: (tuple(v) if k == "distortion" else v) for k, v in meta["camera"].items()
        }
        info = CameraInfo(**camera)
        if K is None:
            K = info.K
        elif not np.allclose(K, info.K):
            raise InvalidInputError(
                f"recording '{path}' has another camera than the first one's: calibrate from "
                "sweeps of one camera"
            )
        for frame in recorded_frames(path):
            if registration is None:
                roi: tuple[int, int, int, int] = tuple(meta["roi"])
                r, g, b = config.laser.color_rgb
                registration = SweepRegistration(
                    frame.rgb,
                    info.K,
                    roi,
                    kinematics,
                    float(meta["altitude0_m"]),
                    reference_rgb=(int(r), int(g), int(b)),
                    distortion=info.distortion,
                    stripe_filter=config.scan.stripe_filter,
                    fan_deg=config.laser.fan_deg,
                )
            registration.add(s, frame.rgb, frame.stamp_s, frame.joints, frame.altitude_m)
    if registration is None or K is None:
        raise InvalidInputError("the recordings hold no processed frame")
    frames = registration.frames()
    return calibrate_laser(frames, K, calibration_limits(config)), frames

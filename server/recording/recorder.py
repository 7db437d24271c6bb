"""Recorders of one scan and of one grasp execution, as the scan and execution threads call them.

A recorder never raises into its caller and never blocks it for long: everything is queued
to the file's own writer thread (`_log.McapLog`), and trouble (an unwritable data dir, a full
disk) ends up in `error`, which the task (server.tasks) reports in its record when it ends.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server import __version__
from server.config import Config
from server.drivers.base import CameraFrame, KeepsEncodedFrame, RobotDriver, RobotState
from server.errors import SeagraspError
from server.pipeline.scan import ScanFrameResult, height_colors
from server.recording import _messages as msg
from server.recording._log import ESSENTIAL_WAIT_S, Encoded, McapLog, RecordingWatch

log = logging.getLogger(__name__)

SENSOR_TOPICS = (
    "/camera/image_raw/compressed",
    "/camera/camera_info",
    "/joint_states",
    "/odometry",
    "/altitude",
)
SCAN_TOPICS = (
    *SENSOR_TOPICS,
    "/tf_static",
    "/seagrasp/scan/meta",
    "/seagrasp/scan/attitude",
    "/seagrasp/scan/joints",
    "/seagrasp/scan/altitude",
    "/seagrasp/scan/altitude_fused",
    "/seagrasp/scan/track",
    "/seagrasp/scan/camera_motion",
    "/seagrasp/scan/peaks",
    "/seagrasp/scan/points",
    "/seagrasp/scan/cloud",
    "/seagrasp/scan/status",
    "/seagrasp/scan/sweep",
)
EXECUTION_TOPICS = (
    *SENSOR_TOPICS,
    "/seagrasp/grasp/plan",
    "/seagrasp/grasp/step",
    "/seagrasp/grasp/status",
)
# Driver states recorded before a scan's first frame, for interpolation around it [s].
STATES_BEFORE_S = 0.5
RECORDING_FILE = "recording.mcap"


def _encoded_frame(driver: RobotDriver, frame: CameraFrame) -> tuple[str, bytes] | None:
    """The compressed bytes the driver decoded `frame` from, where it keeps them (replay)."""
    return driver.encoded_frame(frame.seq) if isinstance(driver, KeepsEncodedFrame) else None


class _Sensors:
    """Camera frames and the driver states between them, for one recording."""

    def __init__(self, driver: RobotDriver, config: Config, image_format: str) -> None:
        self.driver = driver
        self.joint_names = config.robot.joint_names
        self.info = driver.camera_info
        self.png_level = config.recording.png_compression
        self.jpeg_quality = config.camera.jpeg_quality
        self.image_format = image_format
        self.last_state_s = -np.inf

    def states_until(self, t_s: float) -> list[RobotState]:
        """The driver's states after the last recorded one, up to `t_s` [s] (thread: any)."""
        t0 = self.last_state_s if np.isfinite(self.last_state_s) else t_s - STATES_BEFORE_S
        try:
            states = [
                s
                for s in self.driver.states_between(t0, t_s)
                if self.last_state_s < s.stamp_s <= t_s
            ]
        except SeagraspError as exc:
            log.warning("recording: no driver states: %s", exc)
            return []
        if states:
            self.last_state_s = states[-1].stamp_s
        return states

    def frame_item(self, frame: CameraFrame, states: list[RobotState]) -> Callable[[], Encoded]:
        encoded = _encoded_frame(self.driver, frame)
        info, png_level, jpeg_quality, fmt, names = (
            self.info,
            self.png_level,
            self.jpeg_quality,
            self.image_format,
            self.joint_names,
        )

        def item() -> Encoded:
            out: list[tuple[str, float, bytes]] = []
            for state in states:
                out += [
                    (topic, state.stamp_s, data) for topic, data in msg.robot_state(state, names)
                ]
            if encoded is not None:
                image_format, data = encoded
            elif fmt == "jpeg":
                image_format, data = msg.JPEG_FORMAT, msg.encode_jpeg(frame.rgb, jpeg_quality)
            else:
                image_format, data = msg.PNG_FORMAT, msg.encode_png(frame.rgb, png_level)
            t = frame.stamp_s
            out.append(("/camera/camera_info", t, msg.camera_info(t, info)))
            out.append(
                ("/camera/image_raw/compressed", t, msg.compressed_image(t, image_format, data))
            )
            return out

        return item


def _states_item(states: list[RobotState], joint_names: Sequence[str]) -> Callable[[], Encoded]:
    def item() -> Encoded:
        return [
            (topic, s.stamp_s, data)
            for s in states
            for topic, data in msg.robot_state(s, joint_names)
        ]

    return item


def _config_dict(config: Config) -> dict[str, Any]:
    """The whole config, its `robot` section included (the package's name and hash)."""
    return dataclasses.asdict(config)


def _file_metadata(kind: str, config: Config) -> dict[str, dict[str, str]]:
    """The MCAP metadata of a recording: what it is, and the robot it was made with (a replay
    or a reprocess on another robot package is refused, see `server.recording.robot`)."""
    return {
        "seagrasp": {
            "kind": kind,
            "version": __version__,
            "robot": config.robot.name,
            "robot_package_hash": config.robot.package_hash,
        }
    }


class ScanRecorder:
    """Records one scan to `path`: what `ScanTask` calls at its first frame (`begin`), at
    every processed frame (`frame`) and at its end (`finish`), all from the scan thread.

    Frames are stored as the pipeline got them (lossless PNG, or the driver's own compressed
    bytes); with them, the joints, altitude and IMU samples the pipeline used at each frame,
    so that `server.recording.reprocess` gets the live cloud back. `watch`: the data disk,
    which may refuse the recording (or stop it) when free space runs low.
    """

    def __init__(
        self,
        path: str | Path,
        config: Config,
        driver: RobotDriver,
        *,
        watch: RecordingWatch | None = None,
    ) -> None:
        self.path = Path(path)
        self.config = config
        self._sensors = _Sensors(driver, config, "png")
        self._log = McapLog(
            self.path,
            config.recording,
            SCAN_TOPICS,
            metadata=_file_metadata("scan", config),
            watch=watch,
        )
        self._T_world_cam0 = np.eye(4)
        self._points: list[npt.NDArray[np.float64]] = []
        self._last_cloud = 0.0
        self._frame_wait_s = 0.0
        self.frames = 0

    @property
    def error(self) -> str | None:
        return self._log.error if self._log.error is not None else self._dropped_error()

    def _dropped_error(self) -> str | None:
        n = self._log.dropped
        return (
            (
                f"recording incomplete: the writer fell behind and left out {n} frames or clouds (the data "
                "disk is too slow)"
            )
            if n
            else None
        )

    def begin(
        self,
        *,
        scan_id: str,
        created_utc: str,
        params: Mapping[str, Any],
        roi: tuple[int, int, int, int],
        roi_given: bool,
        frame0: CameraFrame,
        joints0: Mapping[str, float],
        altitude0_m: float,
        vehicle0: npt.ArrayLike,
        T_world_cam0: npt.NDArray[np.float64],  # noqa: N803
        reference_rgb: tuple[int, int, int],
        motion_compensation: bool,
        may_wait: bool = False,
        laser_calibration: Mapping[str, Any] | None = None,
    ) -> None:
        """The scan's set-up, at its first frame (before `frame` is called with that frame).

        Args:
            vehicle0: navigation (x, y, z, yaw) [m, rad] at the first frame's stamp.
            T_world_cam0: WMC0, the camera's optical frame at the first frame, in the world.
            may_wait: the robot waits for the pipeline (an unpaced sim, a replay), so `frame`
                may wait for the writer rather than drop a frame when the disk is behind.
            laser_calibration: the laser calibration the scan uses (its GET body), None for
                the kinematic model alone; `seagrasp reprocess` applies it again.
        """
        self._frame_wait_s = ESSENTIAL_WAIT_S if may_wait else 0.0
        self._T_world_cam0 = np.asarray(T_world_cam0, dtype=np.float64)
        info = self._sensors.info
        meta = {
            "kind": "scan",
            "version": __version__,
            "scan_id": scan_id,
            "created_utc": created_utc,
            "params": dict(params),
            "roi": list(roi),
            "roi_given": roi_given,
            "camera": info.as_dict(),
            "started_robot_s": frame0.stamp_s,
            "first_frame_seq": frame0.seq,
            "altitude0_m": altitude0_m,
            "joints0": dict(joints0),
            "vehicle0": [float(v) for v in np.asarray(vehicle0).ravel()],
            "T_world_camera": self._T_world_cam0.tolist(),
            "reference_rgb": list(reference_rgb),
            "motion_compensation": motion_compensation,
            "laser_calibration": dict(laser_calibration) if laser_calibration else None,
            "robot": {
                "name": self.config.robot.name,
                "package_hash": self.config.robot.package_hash,
            },
            "config": _config_dict(self.config),
            "topics": {
                t.name: {"type": t.msgtype, "doc": t.doc}
                for t in msg.TOPICS
                if t.name in SCAN_TOPICS
            },
        }
        t0 = frame0.stamp_s
        T = self._T_world_cam0

        def item() -> Encoded:
            return [
                ("/seagrasp/scan/meta", t0, msg.json_string(meta)),
                ("/tf_static", t0, msg.static_transform(t0, msg.WORLD_FRAME, msg.SCAN_FRAME, T)),
            ]

        self._log.submit(item, wait_s=ESSENTIAL_WAIT_S)
        self._last_cloud = time.monotonic()

    def frame(
        self,
        frame: CameraFrame,
        joints: Mapping[str, float],
        altitude_m: float | None,
        result: ScanFrameResult,
        T_world_camk: npt.NDArray[np.float64] | None = None,  # noqa: N803
    ) -> None:
        """A frame the pipeline processed: the image, the driver states up to its stamp, the
        joints and altitude it was processed with (and the IMU samples it brought, in
        `result`), and what the pipeline made of it (the fused altitude too). A later sweep's
        frame (`sweep`) gives its points in its own first camera, at `T_world_camk`."""
        s = self._sensors
        sensors = s.frame_item(frame, s.states_until(frame.stamp_s))
        joints = dict(joints)
        T_wc0 = self._T_world_cam0 if T_world_camk is None else T_world_camk
        points_world = (
            result.points_cam0 @ T_wc0[:3, :3].T + T_wc0[:3, 3]
            if result.converged and len(result.points_cam0)
            else np.empty((0, 3))
        )
        if len(points_world):
            self._points.append(points_world)
        t = frame.stamp_s

        samples = result.attitude_samples
        depth_m = result.template_depth_m

        def item() -> Encoded:
            out = list(sensors())
            names = self.config.robot.joint_names
            if samples is not None:
                # Before the joints: reprocess has a frame's inputs once its joints and
                # altitude are in, so the samples must be there by then.
                data = msg.attitude_samples(samples.stamps_s.tolist(), samples.roll_pitch_rad)
                out.append(("/seagrasp/scan/attitude", t, data))
            out.append(("/seagrasp/scan/joints", t, msg.joints_at(t, joints, names)))
            out.append(("/seagrasp/scan/altitude", t, msg.altitude_at(t, altitude_m)))
            if depth_m is not None:
                out.append(("/seagrasp/scan/altitude_fused", t, msg.altitude_at(t, depth_m)))
            out.append(
                (
                    "/seagrasp/scan/track",
                    t,
                    msg.template_pose(
                        t, result.track_x_px, result.track_y_px, result.track_theta_rad
                    ),
                )
            )
            if result.converged:
                out.append(
                    (
                        "/seagrasp/scan/camera_motion",
                        t,
                        msg.pose_stamped(t, msg.SCAN_FRAME, result.T_cam0_camt),
                    )
                )
            peaks = np.asarray(result.peaks, dtype=np.float64).reshape(-1, 2)
            out.append(
                (
                    "/seagrasp/scan/peaks",
                    t,
                    msg.point_cloud(t, msg.CAMERA_FRAME, {"u": peaks[:, 1], "v": peaks[:, 0]}),
                )
            )
            if len(points_world):
                out.append(
                    (
                        "/seagrasp/scan/points",
                        t,
                        msg.point_cloud(
                            t,
                            msg.WORLD_FRAME,
                            {
                                "x": points_world[:, 0],
                                "y": points_world[:, 1],
                                "z": points_world[:, 2],
                            },
                        ),
                    )
                )
            return out

        self._log.submit(item, wait_s=self._frame_wait_s)
        self.frames += 1
        now = time.monotonic()
        if now - self._last_cloud >= self.config.recording.cloud_interval_s:
            self._last_cloud = now
            self._log.submit(self._cloud_item(t), wait_s=self._frame_wait_s)

    def sweep(self, stamp_s: float, info: Mapping[str, Any]) -> None:
        """A later sweep of a multi-sweep scan (`/seagrasp/scan/sweep`): at its first frame,
        before `frame` is called with it, and once it is registered."""
        text = msg.json_string(dict(info))
        self._log.submit(lambda: [("/seagrasp/scan/sweep", stamp_s, text)], wait_s=ESSENTIAL_WAIT_S)

    def _cloud_item(
        self, stamp_s: float, points_world: npt.NDArray[np.float64] | None = None
    ) -> Callable[[], Encoded]:
        parts = tuple(self._points) if points_world is None else (points_world,)

        def item() -> Encoded:
            pts = np.concatenate(parts) if parts else np.empty((0, 3))
            rgb = msg.packed_rgb(height_colors(pts[:, 2])) if len(pts) else np.empty(0, np.uint32)
            p32 = pts.astype(np.float32)
            return [
                (
                    "/seagrasp/scan/cloud",
                    stamp_s,
                    msg.point_cloud(
                        stamp_s,
                        msg.WORLD_FRAME,
                        {"x": p32[:, 0], "y": p32[:, 1], "z": p32[:, 2], "rgb": rgb},
                    ),
                )
            ]

        return item

    def finish(
        self,
        record: Mapping[str, Any],
        points_world: npt.NDArray[np.float64] | None = None,
        end_stamp_s: float | None = None,
    ) -> None:
        """The scan ended (`record`: its final JSON; `points_world`: its final cloud (N, 3),
        default the frames' points): the last states, the cloud, the status; then the file is
        finished and closed (blocks until written)."""
        try:
            t = (
                end_stamp_s
                if end_stamp_s is not None
                else self._sensors.driver.read_state().stamp_s
            )
        except SeagraspError:
            t = self._sensors.last_state_s if np.isfinite(self._sensors.last_state_s) else 0.0
        states = self._sensors.states_until(t)
        if states:
            self._log.submit(
                _states_item(states, self._sensors.joint_names), wait_s=ESSENTIAL_WAIT_S
            )
        self._log.submit(self._cloud_item(t, points_world), wait_s=ESSENTIAL_WAIT_S)
        status = {
            **record,
            "recording": {"frames": self.frames, "dropped_messages": self._log.dropped},
        }
        self._log.submit(
            lambda: [("/seagrasp/scan/status", t, msg.json_string(status))], wait_s=ESSENTIAL_WAIT_S
        )
        self._log.close()


class ExecutionRecorder:
    """Records one grasp execution to `path`: every camera frame (from a frame listener, so
    the execution thread does nothing for them) with the driver states, the plan, each step
    and the outcome. `watch`: as for `ScanRecorder`."""

    def __init__(
        self,
        path: str | Path,
        config: Config,
        driver: RobotDriver,
        *,
        watch: RecordingWatch | None = None,
    ) -> None:
        self.path = Path(path)
        self.driver = driver
        self._sensors = _Sensors(driver, config, config.recording.execution_image_format)
        self._log = McapLog(
            self.path,
            config.recording,
            EXECUTION_TOPICS,
            metadata=_file_metadata("grasp_execution", config),
            watch=watch,
        )
        self._remove_listener: Callable[[], None] | None = None

    @property
    def error(self) -> str | None:
        return self._log.error

    def _now(self) -> float:
        try:
            return self.driver.read_state().stamp_s
        except SeagraspError:
            return 0.0

    def begin(self, plan: Mapping[str, Any]) -> None:
        """The execution starts on `plan` (the grasp record's JSON)."""
        t = self._now()
        plan = dict(plan)
        self._log.submit(
            lambda: [("/seagrasp/grasp/plan", t, msg.json_string(plan))], wait_s=ESSENTIAL_WAIT_S
        )
        if self._log.ok:
            self._remove_listener = self.driver.add_frame_listener(self._on_frame)

    def _on_frame(self, frame: CameraFrame) -> None:
        # Called on the driver's thread: queue only; states are read on the writer thread.
        s = self._sensors

        def item() -> Encoded:
            return s.frame_item(frame, s.states_until(frame.stamp_s))()

        self._log.submit(item)

    def step(self, step: Mapping[str, Any]) -> None:
        t = step.get("robot_time_s") or self._now()
        step = dict(step)
        self._log.submit(
            lambda: [("/seagrasp/grasp/step", t, msg.json_string(step))], wait_s=ESSENTIAL_WAIT_S
        )

    def finish(self, record: Mapping[str, Any]) -> None:
        """The execution ended (`record`: the grasp's final JSON); finishes the file."""
        if self._remove_listener is not None:
            self._remove_listener()
            self._remove_listener = None
        t = self._now()
        s = self._sensors
        self._log.submit(
            lambda: _states_item(s.states_until(t), s.joint_names)(), wait_s=ESSENTIAL_WAIT_S
        )
        status = dict(record)
        self._log.submit(
            lambda: [("/seagrasp/grasp/status", t, msg.json_string(status))],
            wait_s=ESSENTIAL_WAIT_S,
        )
        self._log.close()

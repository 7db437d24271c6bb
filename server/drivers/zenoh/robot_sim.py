"""The robot's side of the Zenoh link, around a simulated robot: `seagrasp robot-sim`.

It publishes what a ROS 2 robot behind zenoh-bridge-ros2dds would: JointState, Odometry and
Range at the sim's control rate, CompressedImage (JPEG) and CameraInfo at the camera's frame
rate, all stamped with sim time; and it applies the console's JointState commands (position
targets, `velocity` as each joint's speed limit, `effort` as its effort limit) and
PoseStamped setpoints.

Dead-man: while no console heartbeat arrived for `zenoh.deadman_timeout_s` the robot holds
still (arm at its current joint positions, station keeping at its current pose) and ignores
commands; it takes them again when the heartbeat is back.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence

import cv2
import numpy as np
import zenoh
from scipy.spatial.transform import Rotation

from server.config import Config
from server.drivers.base import CameraFrame, RobotDriver, RobotState
from server.drivers.zenoh._session import LinkSession, joint_name_maps, topic_keys
from server.errors import DriverError
from server.pipeline.transforms import wrap_angle
from server.ros import _codec as codec

log = logging.getLogger(__name__)

# How often new sim states are looked for [s]; the sim makes one per 10 ms control tick.
STATE_POLL_S = 0.002
# Frames waiting for JPEG encoding; beyond this the oldest is dropped.
FRAME_QUEUE = 4
_DEADMAN_PERIOD_S = 0.02


class RobotSimNode:
    """Publishes `sim`'s sensors and applies commands over Zenoh; a context manager.

    Args:
        sim: the simulated robot, connected.
        config: topics, frames and dead-man timeout (`config.zenoh`), JPEG quality, and the
            robot (`config.robot`: its joints are the ones published and commanded).
        listen / connect: the Zenoh endpoints of this side.
    """

    def __init__(
        self,
        sim: RobotDriver,
        config: Config,
        *,
        listen: Sequence[str],
        connect: Sequence[str] = (),
    ) -> None:
        self.sim = sim
        self.config = config
        self.cfg = cfg = config.zenoh
        self.listen, self.connect = tuple(listen), tuple(connect)
        self.keys = topic_keys(cfg)
        self.joint_names: tuple[str, ...] = config.robot.joint_names
        self._to_robot, self._from_robot = joint_name_maps(cfg, self.joint_names)
        self._jpeg_params = [cv2.IMWRITE_JPEG_QUALITY, config.camera.jpeg_quality]
        self._link: LinkSession | None = None
        self._threads: list[threading.Thread] = []
        self._frames: queue.Queue[CameraFrame] = queue.Queue(maxsize=FRAME_QUEUE)
        self._remove_listener: Callable[[], None] | None = None
        self._running = False
        self._lock = threading.Lock()
        self._last_heartbeat: float | None = None  # monotonic
        self._commanding = False
        self.commands_ignored = 0
        self.holds = 0

    def __enter__(self) -> RobotSimNode:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self._running = True
        self._link = link = LinkSession(self.cfg, connect=self.connect, listen=self.listen)
        try:
            for name in ("camera", "camera_info", "joint_states", "odometry", "altitude"):
                if name in self.keys:
                    # Sensor streams: the newest matters, a congested link drops rather than queues.
                    express = name != "camera"
                    link.publish(
                        name,
                        express=express,
                        congestion_control=zenoh.CongestionControl.DROP,
                        priority=zenoh.Priority.DATA
                        if name == "camera"
                        else zenoh.Priority.INTERACTIVE_HIGH,
                    )
            for name, handler in (
                ("joint_commands", self._on_joint_command),
                ("pose_setpoint", self._on_pose_setpoint),
                ("heartbeat", self._on_heartbeat),
            ):
                link.subscribe(name, handler)
            self._remove_listener = self.sim.add_frame_listener(self._enqueue_frame)
            for target, tname in (
                (self._publish_states, "robot-states"),
                (self._publish_frames, "robot-camera"),
                (self._deadman, "robot-deadman"),
            ):
                thread = threading.Thread(target=target, name=tname, daemon=True)
                thread.start()
                self._threads.append(thread)
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        self._running = False
        if self._remove_listener is not None:
            self._remove_listener()
            self._remove_listener = None
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._threads.clear()
        link, self._link = self._link, None
        if link is not None:
            link.close()

    # -- robot -> console ------------------------------------------------------------------

    def _publish_states(self) -> None:
        last_stamp = -math.inf
        previous: RobotState | None = None
        while self._running:
            try:
                state = self.sim.read_state()
            except DriverError:  # before the sim's first control tick
                time.sleep(0.01)
                continue
            if state.stamp_s < last_stamp - 1e-9:  # the sim was reset: its clock restarts
                last_stamp, previous = -math.inf, None
            if state.stamp_s > last_stamp:
                new = [state]
                if previous is not None and state.stamp_s - last_stamp > 0.015:
                    # This thread was late: send the states in between too, oldest first.
                    new = [
                        s
                        for s in self.sim.states_between(last_stamp, state.stamp_s)
                        if s.stamp_s > last_stamp
                    ]
                for s in new:
                    self._publish_state(s, previous)
                    previous = s
                last_stamp = state.stamp_s
            time.sleep(STATE_POLL_S)

    def _publish_state(self, state: RobotState, previous: RobotState | None) -> None:
        cfg = self.cfg
        v_body, w_body = np.zeros(3), np.zeros(3)
        if previous is not None and state.stamp_s > previous.stamp_s:
            dt = state.stamp_s - previous.stamp_s
            a, b = previous.vehicle, state.vehicle
            v_world = np.array([b.x - a.x, b.y - a.y, b.z - a.z]) / dt
            if (a.roll, a.pitch, b.roll, b.pitch) == (0.0, 0.0, 0.0, 0.0):
                c, s = math.cos(b.yaw), math.sin(b.yaw)
                v_body = np.array(
                    [c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1], v_world[2]]
                )
                w_body[2] = wrap_angle(b.yaw - a.yaw) / dt
            else:
                # A tilted vehicle (the dive's): the world velocity in the body axes, and the
                # body rate of the turn from the previous attitude to this one.
                R_a, R_b = a.rotation(), b.rotation()
                v_body = R_b.T @ v_world
                w_body = Rotation.from_matrix(R_a.T @ R_b).as_rotvec() / dt
        # Navigation first, so the console pairs each joint state with odometry of its stamp.
        self._put(
            "odometry",
            codec.encode_odometry(
                state.stamp_s,
                state.vehicle,
                v_body,
                w_body,
                cfg.frames,
                cfg.world_frame_id,
                cfg.body_frame_id,
            ),
        )
        if "altitude" in self.keys:
            self._put(
                "altitude", codec.encode_range(state.stamp_s, state.altitude_m, cfg.body_frame_id)
            )
        names = self.joint_names
        self._put(
            "joint_states",
            codec.encode_joint_state(
                state.stamp_s,
                [self._to_robot[n] for n in names],
                [state.joints[n] for n in names],
                [state.joint_velocities.get(n, 0.0) for n in names],
                [state.joint_efforts.get(n, 0.0) for n in names],
            ),
        )

    def _enqueue_frame(self, frame: CameraFrame) -> None:
        # From the sim thread: hand over and return (encoding happens on our own thread).
        try:
            self._frames.put_nowait(frame)
        except queue.Full:
            try:
                self._frames.get_nowait()
            except queue.Empty:
                pass
            self._frames.put_nowait(frame)

    def _publish_frames(self) -> None:
        while self._running:
            try:
                frame = self._frames.get(timeout=0.2)
            except queue.Empty:
                continue
            ok, jpeg = cv2.imencode(
                ".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), self._jpeg_params
            )
            if not ok:
                log.warning("could not encode frame %d", frame.seq)
                continue
            frame_id = self.cfg.camera_frame_id
            if "camera_info" in self.keys:
                self._put(
                    "camera_info",
                    codec.encode_camera_info(frame.stamp_s, self.sim.camera_info, frame_id),
                )
            self._put(
                "camera", codec.encode_compressed_image(frame.stamp_s, jpeg.tobytes(), frame_id)
            )

    def _put(self, name: str, payload: bytes) -> None:
        link = self._link
        if link is not None:
            link.put(name, payload)

    # -- console -> robot ------------------------------------------------------------------

    def _accepting(self, what: str) -> bool:
        with self._lock:
            ok = self._commanding
            if not ok:
                self.commands_ignored += 1
        if not ok:
            log.warning("ignored a %s: no console heartbeat (dead-man holds the robot)", what)
        return ok

    def _on_joint_command(self, sample: zenoh.Sample) -> None:
        msg = codec.decode_joint_state(sample.payload.to_bytes())
        if not self._accepting("joint command"):
            return
        targets: dict[str, float] = {}
        speeds: dict[str, float] = {}
        efforts: dict[str, float] = {}
        for i, robot_name in enumerate(msg.names):
            name = self._from_robot.get(robot_name)
            if name is None:
                log.warning("joint command for unknown joint '%s' ignored", robot_name)
                continue
            targets[name] = msg.position[i]
            # Empty or non-positive: the robot's own default speed; NaN effort: no limit.
            if (
                len(msg.velocity) == len(msg.names)
                and math.isfinite(msg.velocity[i])
                and msg.velocity[i] > 0
            ):
                speeds[name] = msg.velocity[i]
            if (
                len(msg.effort) == len(msg.names)
                and math.isfinite(msg.effort[i])
                and msg.effort[i] >= 0
            ):
                efforts[name] = msg.effort[i]
        if targets:
            self.sim.send_joint_targets(targets, speeds or None, efforts or None)

    def _on_pose_setpoint(self, sample: zenoh.Sample) -> None:
        _, frame_id, pose = codec.decode_pose_stamped(sample.payload.to_bytes(), self.cfg.frames)
        if frame_id and frame_id != self.cfg.world_frame_id:
            log.warning(
                "setpoint in frame '%s' ignored: allowed '%s'", frame_id, self.cfg.world_frame_id
            )
            return
        if self._accepting("vehicle setpoint"):
            self.sim.send_vehicle_setpoint(pose)

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        codec.decode_heartbeat(sample.payload.to_bytes())
        with self._lock:
            self._last_heartbeat = time.monotonic()
            back = not self._commanding
            self._commanding = True
        if back:
            log.info("console heartbeat: taking commands")

    def _deadman(self) -> None:
        while self._running:
            now = time.monotonic()
            with self._lock:
                last = self._last_heartbeat
                expired = (
                    self._commanding
                    and last is not None
                    and now - last > self.cfg.deadman_timeout_s
                )
                if expired:
                    self._commanding = False
            if expired and last is not None:  # expired implies a heartbeat was seen
                self._hold(now - last)
            time.sleep(_DEADMAN_PERIOD_S)

    def _hold(self, silent_s: float) -> None:
        """Hold the arm where it is and keep station at the current pose."""
        log.warning("no console heartbeat for %.1f s: holding still", silent_s)
        self.holds += 1
        try:
            state = self.sim.read_state()
            self.sim.send_joint_targets({n: state.joints[n] for n in self.joint_names})
            self.sim.send_vehicle_setpoint(state.vehicle)
        except Exception as exc:
            log.error("could not hold the robot: %s", exc)

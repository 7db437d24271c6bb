"""A recording played back as the robot (`driver.type = "replay"`).

One thread reads the MCAP file in order and publishes its camera frames and driver states
as a live driver would, paced by their stamps at `replay.speed` (robot seconds per wall
second; "max" for no pacing). When the robot clock falls behind (the pipeline is slower)
it slows down instead of rushing to catch up, as the sim does.

Recorded scans. When playback reaches a scan's meta message it calls the scan handler (the
console), which starts a scan entry on the replayed frames. While it runs, each frame waits
for the scan's frame listener to take it (the pipeline sets the pace, nothing is dropped);
the first frame is the recorded scan's first frame, which the scan takes through the
listener too. Such a scan (`ScanTask(replay=True)`) commands nothing: the recorded arm is
what moves, so there is no move to the sweep start (the recording begins there), no sweep
command and no hold.

The robot: a recording replays only on the robot package it was made with (its name and
hash, see `server.recording.robot`); `connect` refuses another with a ConfigError.

Every command that would move a robot raises ConflictError. Playback starts at `play()`
(the console calls it once it listens for scans); `pause` / `resume` hold and continue it
(the console's stop and clear-stop). `playback` says where it is and whether it has reached
the end of the recording; the end handler is called once it has.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from server.config import Config
from server.drivers.base import (
    BufferedReads,
    CameraFrame,
    CameraInfo,
    PlaybackState,
    RobotState,
    ScanHandler,
)
from server.errors import ConflictError, DriverError, InvalidInputError
from server.pipeline.pose import Pose
from server.recording import _messages as msg
from server.recording.reader import RecordedMessage, Recording, is_complete
from server.recording.robot import RecordedRobot, check_robot, robot_of_recording

log = logging.getLogger(__name__)

# Robot time of state history kept for interpolation at frame stamps [s].
STATE_HISTORY_S = 20.0
# A multi-sweep scan's: its vehicle moves between sweeps play as states alone, which playback
# runs through ahead of the frames the scan has yet to take [s].
LATER_SWEEPS_HISTORY_S = 300.0
# How long a recorded scan's first frame waits for the scan to listen [s, wall time].
LISTENER_WAIT_S = 10.0
# Compressed bytes kept for the newest frames (for `encoded_frame`).
ENCODED_FRAMES_KEPT = 256
# Behind the recorded clock by more than this, the replay slows down instead [s, wall].
MAX_LAG_S = 0.25


class ReplayDriver(BufferedReads):
    """Plays `path` (default `config.replay.recording`) back; see the module docstring.

    Args:
        config: the console's config ([replay] speed, [camera] as a fallback, and the robot,
            which must be the recording's).
        path: the MCAP recording to play.
        speed: robot seconds per wall second, None for as fast as possible (default:
            `config.replay.speed`).
    """

    kind = "replay"

    def __init__(
        self,
        config: Config,
        path: str | Path | None = None,
        *,
        speed: float | None | str = "config",
    ) -> None:
        self.config = config
        recording = path if path is not None else config.replay.recording
        if not recording:
            raise DriverError("the replay driver needs a recording: pass --recording FILE.mcap")
        self.path = Path(recording)
        self.speed: float | None = config.replay.speed_factor if speed == "config" else speed  # type: ignore[assignment]
        if self.speed is not None and not self.speed > 0:
            raise InvalidInputError(
                f"replay speed must be > 0 or None (as fast as possible), got {self.speed}"
            )
        self._lock = threading.Lock()
        self._frame_cond = threading.Condition(self._lock)
        self._pause_cond = threading.Condition(threading.Lock())
        self._paused = False
        self._go = threading.Event()
        self._running = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.finished = threading.Event()
        self._frame: CameraFrame | None = None
        self._state: RobotState | None = None
        self._history: collections.deque[RobotState] = collections.deque()
        self._camera_info: CameraInfo | None = None
        self._encoded: collections.OrderedDict[int, tuple[str, bytes]] = collections.OrderedDict()
        self._frame_listeners: list[Callable[[CameraFrame], None]] = []
        self._scan_handler: ScanHandler | None = None
        self._scan_consumed = False
        self._listener_seen = False
        # The current recorded scan's later sweeps (`/seagrasp/scan/sweep`) played so far,
        # and whether the recording holds any.
        self._sweep_documents: list[dict[str, Any]] = []
        self.has_later_sweeps = False
        self._seq = 0
        self._rtf = 1.0 if self.speed is None else self.speed
        # (wall, robot) times of the latest frames, for the real-time factor.
        self._rtf_window: collections.deque[tuple[float, float]] = collections.deque(maxlen=32)
        self.frames_played = 0
        self.scans_played = 0
        self._ended = False
        self._end_handler: Callable[[PlaybackState], None] | None = None
        # The recording's first and last message times [ns, robot time], and the latest played.
        self._span_ns = _recorded_span_ns(self.path)
        self._first_ns: int | None = None
        self._position_ns: int | None = None
        # The robot package the recording was made with (read at `connect`).
        self.recorded_robot: RecordedRobot | None = None

    # -- RobotDriver -----------------------------------------------------------------------

    def __enter__(self) -> ReplayDriver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def connect(self) -> None:
        """Open the recording, check it was made with this robot package (ConfigError naming
        both if not), and read its first state and intrinsics; `play()` starts it."""
        if self._thread is not None:
            return
        recording = Recording(self.path)
        self.recorded_robot = robot_of_recording(recording)
        check_robot(
            self.recorded_robot, self.config.robot, f"recording '{self.path.name}'", "replay"
        )
        self._prime(recording)
        # A multi-sweep scan's later sweeps are in it: its replayed scan waits for them.
        self.has_later_sweeps = (
            next(iter(recording.messages(["/seagrasp/scan/sweep"])), None) is not None
        )
        self._running = True
        self._thread = threading.Thread(
            target=self._play, args=(recording,), name="replay", daemon=True
        )
        self._thread.start()

    def disconnect(self) -> None:
        self._running = False
        self._go.set()
        with self._pause_cond:
            self._pause_cond.notify_all()
        with self._frame_cond:
            self._frame_cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    @property
    def is_connected(self) -> bool:
        return self._running and self._error is None

    @property
    def camera_info(self) -> CameraInfo:
        if self._camera_info is None:
            cam = self.config.camera
            return CameraInfo(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.distortion)
        return self._camera_info

    @property
    def real_time_factor(self) -> float:
        """Robot time played per wall time (0 while paused or once ended), over the last frames."""
        return 0.0 if self._paused or self._ended else self._rtf

    def read_state(self) -> RobotState:
        with self._lock:
            if self._state is None:
                raise DriverError("the replay has not started: call connect() first")
            return self._state

    def add_frame_listener(self, callback: Callable[[CameraFrame], None]) -> Callable[[], None]:
        """Call `callback(frame)` from the replay thread for every frame; inside a recorded
        scan that the console runs, playback waits for it (so adding or removing one wakes
        the playback thread, unlike the shared `BufferedReads` version). Returns the remover."""
        with self._frame_cond:
            self._frame_listeners.append(callback)
            self._frame_cond.notify_all()

        def remove() -> None:
            with self._frame_cond:
                if callback in self._frame_listeners:
                    self._frame_listeners.remove(callback)
                self._frame_cond.notify_all()

        return remove

    def send_joint_targets(
        self,
        targets: Mapping[str, float],
        max_velocity_rad_s: Mapping[str, float] | None = None,
        max_effort: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """Refused (ConflictError): a recording has no robot to move."""
        names = self.config.robot.joint_names
        unknown = sorted(set(targets) - set(names))
        if unknown:
            raise InvalidInputError(f"unknown joint '{unknown[0]}': allowed {', '.join(names)}")
        raise self._refusal("move the arm")

    def send_vehicle_setpoint(self, pose: Pose) -> Pose:
        raise self._refusal("move the vehicle")

    def _refusal(self, what: str) -> ConflictError:
        return ConflictError(
            f"cannot {what}: the console is replaying the recording '{self.path.name}', "
            "there is no robot to command (serve with --driver sim or zenoh to drive one)"
        )

    # -- replay-only -----------------------------------------------------------------------

    def sweep_documents(self) -> list[dict[str, Any]]:
        """The later sweeps of the recorded scan playing, as far as played: each
        `/seagrasp/scan/sweep` document (a sweep's start, then its registration)."""
        with self._lock:
            return list(self._sweep_documents)

    @property
    def scan_playing(self) -> bool:
        """A recorded scan the console took is playing (its end, the status, not yet)."""
        return self._scan_consumed and not self.finished.is_set()

    def set_scan_handler(self, handler: ScanHandler | None) -> None:
        """`handler(meta)` is called from the replay thread when playback reaches a recorded
        scan (`meta`: its /seagrasp/scan/meta document); it returns True when it runs a scan
        on the frames that follow (they then wait for its frame listener)."""
        self._scan_handler = handler

    def encoded_frame(self, seq: int) -> tuple[str, bytes] | None:
        """(format, bytes) of the recorded CompressedImage frame `seq` was decoded from."""
        with self._lock:
            return self._encoded.get(seq)

    @property
    def waits_for_consumers(self) -> bool:
        """Always: inside a recorded scan each frame waits for the scan's listener, and a
        recording's writer may hold playback (there is no robot to fall behind)."""
        return True

    def play(self) -> None:
        """Start playback (once; later calls do nothing)."""
        self._go.set()

    @property
    def paused(self) -> bool:
        return self._paused

    def pause(self) -> None:
        with self._pause_cond:
            self._paused = True

    def resume(self) -> None:
        with self._pause_cond:
            self._paused = False
            self._rtf_window.clear()
            self._pause_cond.notify_all()

    @property
    def playback(self) -> PlaybackState:
        """Where playback is in the recording, and whether it has reached its end."""
        start_ns = self._span_ns[0] if self._span_ns else self._first_ns
        # At the end, the end: the last message in file order may be stamped a hair early.
        position_ns = self._span_ns[1] if self._ended and self._span_ns else self._position_ns
        return PlaybackState(
            recording=self.path.name,
            ended=self._ended,
            paused=self._paused,
            position_s=0.0
            if position_ns is None or start_ns is None
            else (position_ns - start_ns) * 1e-9,
            duration_s=(self._span_ns[1] - self._span_ns[0]) * 1e-9 if self._span_ns else None,
        )

    def set_end_handler(self, handler: Callable[[PlaybackState], None] | None) -> None:
        """`handler(playback)` is called from the replay thread once the last message has played."""
        self._end_handler = handler

    # -- the replay thread -----------------------------------------------------------------

    def _prime(self, recording: Recording) -> None:
        """The first state and intrinsics, read before playback so that the console can start."""
        odom: dict[int, Pose] = {}
        alt: dict[int, float | None] = {}
        for m in recording.messages(
            [
                "/camera/camera_info",
                "/odometry",
                "/altitude",
                "/joint_states",
                "/camera/image_raw/compressed",
            ]
        ):
            if m.topic == "/camera/camera_info" and self._camera_info is None:
                self._camera_info = msg.decode_camera_info(m.data)
            elif m.topic == "/camera/image_raw/compressed":
                break
            elif self._state is None:
                state = self._state_from(m, odom, alt)
                if state is not None:
                    self._state = state
            if self._state is not None and self._camera_info is not None:
                break
        if self._state is None:
            raise DriverError(
                f"recording '{self.path}' holds no robot state before its first frame: "
                "it is not a seagrasp scan or grasp recording"
            )

    def _state_from(
        self, m: RecordedMessage, odom: dict[int, Pose], alt: dict[int, float | None]
    ) -> RobotState | None:
        """Odometry and altitude wait for the JointState of the same stamp, which completes them."""
        if m.topic == "/odometry":
            odom.clear()
            odom[m.log_time_ns] = msg.decode_odometry(m.data).value
        elif m.topic == "/altitude":
            alt.clear()
            alt[m.log_time_ns] = msg.decode_range(m.data).value
        elif m.topic == "/joint_states":
            js = msg.decode_joint_state(m.data)
            vehicle = odom.get(m.log_time_ns) or (next(iter(odom.values())) if odom else None)
            if vehicle is None:
                return None
            return RobotState(
                stamp_s=js.stamp_s,
                vehicle=vehicle,
                joints=dict(zip(js.names, js.position, strict=True)),
                joint_velocities=dict(zip(js.names, js.velocity, strict=False))
                if js.velocity
                else {},
                joint_efforts=dict(zip(js.names, js.effort, strict=False)) if js.effort else {},
                altitude_m=alt.get(m.log_time_ns),
            )
        return None

    def _play(self, recording: Recording) -> None:
        odom: dict[int, Pose] = {}
        alt: dict[int, float | None] = {}
        clock: tuple[float, float] | None = None  # (robot stamp, wall time) it is due at
        window = self._rtf_window
        self._go.wait()
        try:
            for m in recording.messages():
                if not self._wait_unpaused():
                    return
                if self.speed is not None:
                    clock = self._pace(m.stamp_s, clock)
                if m.topic == "/camera/image_raw/compressed":
                    self._play_frame(m)
                    window.append((time.monotonic(), m.stamp_s))
                    if len(window) > 1 and window[-1][0] > window[0][0]:
                        self._rtf = (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
                elif m.topic == "/camera/camera_info":
                    self._camera_info = msg.decode_camera_info(m.data)
                elif m.topic == "/seagrasp/scan/meta":
                    self._begin_scan(msg.decode_json(m.data))
                elif m.topic == "/seagrasp/scan/sweep":
                    with self._lock:
                        self._sweep_documents.append(msg.decode_json(m.data))
                elif m.topic == "/seagrasp/scan/status":
                    self._scan_consumed = False
                else:
                    state = self._state_from(m, odom, alt)
                    if state is not None:
                        self._add_state(state)
                if self._first_ns is None:
                    self._first_ns = m.log_time_ns
                self._position_ns = m.log_time_ns
            # (A disconnect while the last message waited for its time is no end of the recording.)
            self._ended = self._running
            log.info(
                "replay of %s finished: %d frames, %d scans",
                self.path.name,
                self.frames_played,
                self.scans_played,
            )
        except Exception as exc:  # reported through is_connected, as a lost link would be
            log.exception("replay of %s failed", self.path)
            self._error = DriverError(f"replay of '{self.path.name}' failed: {exc}")
        finally:
            self._scan_consumed = False
            self.finished.set()
            with self._frame_cond:
                self._frame_cond.notify_all()
        handler = self._end_handler
        if self._ended and handler is not None:
            try:
                handler(self.playback)
            except Exception:  # the console's trouble: playback has ended all the same
                log.exception("replay: the end handler failed")

    def _wait_unpaused(self) -> bool:
        with self._pause_cond:
            while self._paused and self._running:
                self._pause_cond.wait(0.25)
        return self._running

    def _pace(self, stamp_s: float, clock: tuple[float, float] | None) -> tuple[float, float]:
        """Sleep until `stamp_s` is due; returns the (stamp, wall) the next one is timed from."""
        assert self.speed is not None
        now = time.monotonic()
        if clock is None:
            return stamp_s, now
        t_ref, wall_ref = clock
        due = wall_ref + (stamp_s - t_ref) / self.speed
        if due > now:
            while self._running and not self._paused and time.monotonic() < due:
                time.sleep(min(due - time.monotonic(), 0.05))
            if self._paused:  # paused mid-wait: this message is due when playback resumes
                self._wait_unpaused()
                return stamp_s, time.monotonic()
            return clock
        if now - due > MAX_LAG_S:
            return (
                stamp_s,
                now,
            )  # behind (or after a pause): the robot clock slows down instead of rushing
        return clock

    def _add_state(self, state: RobotState) -> None:
        with self._lock:
            if self._history and state.stamp_s < self._history[-1].stamp_s:
                return  # out of order by a hair (writer order): the history stays sorted
            self._history.append(state)
            keep_s = LATER_SWEEPS_HISTORY_S if self.has_later_sweeps else STATE_HISTORY_S
            while self._history and self._history[0].stamp_s < state.stamp_s - keep_s:
                self._history.popleft()
            self._state = state

    def _begin_scan(self, meta: dict[str, Any]) -> None:
        self._listener_seen = False
        with self._lock:
            self._sweep_documents = []
        self.scans_played += 1
        handler = self._scan_handler
        accepted = False
        if handler is not None:
            try:
                accepted = bool(handler(meta))
            except Exception:  # the console's trouble must not end the replay
                log.exception("replay: the scan handler failed on scan %s", meta.get("scan_id"))
        self._scan_consumed = accepted

    def _play_frame(self, m: RecordedMessage) -> None:
        stamp_s, fmt, raw, rgb = msg.decode_image(m.data)
        with self._frame_cond:
            self._seq += 1
            frame = CameraFrame(seq=self._seq, stamp_s=stamp_s, rgb=rgb)
            self._encoded[frame.seq] = (fmt, raw)
            while len(self._encoded) > ENCODED_FRAMES_KEPT:
                self._encoded.popitem(last=False)
            if self._scan_consumed:
                self._await_listener_locked()
            self._frame = frame
            listeners = list(self._frame_listeners)
            self._frame_cond.notify_all()
        self.frames_played += 1
        for cb in listeners:
            cb(frame)

    def _await_listener_locked(self) -> None:
        """A scan the console runs takes every frame: wait for its listener, unless it has
        come and gone (the scan ended early) or never comes."""
        deadline = time.monotonic() + LISTENER_WAIT_S
        while self._running:
            if self._frame_listeners:
                self._listener_seen = True
                return
            if self._listener_seen or time.monotonic() > deadline:
                if not self._listener_seen:
                    log.warning("replay: no scan took the recorded scan's frames; playing on")
                self._scan_consumed = False
                return
            self._frame_cond.wait(0.1)


def _recorded_span_ns(path: Path) -> tuple[int, int] | None:
    """(first, last) message log time [ns, robot time] from a complete recording's summary;
    None for a file cut short (it has none; the replay then counts from its first message)."""
    try:
        if not is_complete(path):
            return None
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except (OSError, McapError):
        return None  # a missing or unreadable file is reported by `connect`
    stats = summary.statistics if summary is not None else None
    if stats is None or stats.message_count == 0:
        return None
    return stats.message_start_time, stats.message_end_time

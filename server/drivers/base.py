"""The one robot-driver interface (sim, remote robot, replay) and its time-stamped state types.

All stamps are robot time in seconds (sim time for the sim). Angles in radians, lengths in
metres; the world frame is z up with yaw measured about +z from +x (REP 103, see `Pose`).

Capabilities: `RobotDriver` is what every task needs. What only some drivers can do is a
small runtime-checkable protocol, asked with `isinstance(driver, X)` (never with `kind` or
`getattr`): `Playback` (a recording played back), `RemoteLink` (a robot over a link),
`KeepsEncodedFrame` (the compressed bytes of each frame), `WaitsForConsumers` (the robot clock
holds for the pipeline), `Steppable` (frame by frame on demand) and `SimControl` (the sim's
reset, truth, pushes and station keeping).
"""

from __future__ import annotations

import bisect
import collections
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from server.pipeline.pose import Pose

if TYPE_CHECKING:
    from server.drivers.sim.assets import ObjectAsset


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics in pixels (OpenCV convention) plus OpenCV's k1 k2 p1 p2 k3."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> npt.NDArray[np.float64]:  # noqa: N802 - the usual name of the matrix
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_dict(self) -> dict[str, object]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),
        }


@dataclass(frozen=True)
class CameraFrame:
    """One camera image: RGB uint8 (H, W, 3), stamped at exposure in robot time [s]."""

    seq: int
    stamp_s: float
    rgb: npt.NDArray[np.uint8]


@dataclass(frozen=True)
class RobotState:
    """Sensor snapshot of the robot at `stamp_s` [s, robot time].

    `vehicle` is the driver's navigation estimate (world frame), `joints` the robot's joint
    positions [rad or m] by name, exactly its package's `config.robot.joint_names` in that
    order, `joint_efforts` the actuator efforts [N m or N].
    """

    stamp_s: float
    vehicle: Pose
    joints: Mapping[str, float]
    joint_velocities: Mapping[str, float] = field(default_factory=dict)
    joint_efforts: Mapping[str, float] = field(default_factory=dict)
    altitude_m: float | None = None


@dataclass(frozen=True)
class LinkStatus:
    """Health of a remote robot's link, on the console's wall clock.

    `alive` while joint states keep arriving; `last_message_age_s` is the time since the
    last one [s] (None before the first); `rates_hz` and `ages_s` are per stream (camera,
    camera_info, joint_states, odometry, altitude) [Hz, s].
    """

    alive: bool
    last_message_age_s: float | None
    rates_hz: Mapping[str, float]
    ages_s: Mapping[str, float | None]


@runtime_checkable
class RobotDriver(Protocol):
    """What the console needs from a robot. Usable as a context manager.

    Thread-safety: every method may be called from any thread.
    """

    kind: str

    def connect(self) -> None:
        """Open the link / start the simulation loop."""

    def disconnect(self) -> None:
        """Stop commanding, close the link, join threads."""

    @property
    def is_connected(self) -> bool: ...

    @property
    def camera_info(self) -> CameraInfo: ...

    def read_state(self) -> RobotState:
        """The latest robot state."""

    def states_between(self, t0_s: float, t1_s: float) -> list[RobotState]:
        """Recent states with t0_s <= stamp_s <= t1_s, oldest first, plus the last state before
        t0_s and the first after t1_s when known (so a stamp in range can be interpolated).
        The driver keeps at least the last 10 s of robot time."""

    def latest_frame(self) -> CameraFrame | None:
        """The newest camera frame, or None before the first."""

    def wait_frame(self, after_seq: int, timeout_s: float) -> CameraFrame | None:
        """Block until a frame newer than `after_seq` exists (wall-clock timeout) and return it."""

    def send_joint_targets(
        self,
        targets: Mapping[str, float],
        max_velocity_rad_s: Mapping[str, float] | None = None,
        max_effort: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """Command arm joint positions [rad], reached at most at `max_velocity_rad_s` [rad/s]
        and with at most `max_effort` [N m] (e.g. the jaw's grip); returns what was sent after
        clipping to limits."""

    def send_vehicle_setpoint(self, pose: Pose) -> Pose:
        """Command the station-keeping setpoint (world frame); returns what was sent."""

    @property
    def real_time_factor(self) -> float:
        """Robot time elapsed per wall time elapsed (1.0 for a real robot)."""

    def add_frame_listener(self, callback: Callable[[CameraFrame], None]) -> Callable[[], None]:
        """Call `callback(frame)` for every frame, from the driver's producing thread (keep it
        short: enqueue). Returns the function that removes the listener."""


@dataclass(frozen=True)
class PlaybackState:
    """Where a replay is: `position_s` [s of robot time] since the recording's first message,
    of `duration_s` (None for a file cut short, which has no summary to tell); `ended` once
    the last message has played (not when playback was stopped or failed before it)."""

    recording: str
    ended: bool
    paused: bool
    position_s: float
    duration_s: float | None


# A recorded scan reached in playback: `handler(meta)` (its /seagrasp/scan/meta document)
# returns True when it runs a scan on the frames that follow.
ScanHandler = Callable[[dict[str, Any]], bool]


@runtime_checkable
class Playback(Protocol):
    """A recording played back as the robot (the replay driver): it commands nothing."""

    def play(self) -> None:
        """Start playback (once; later calls do nothing)."""

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    @property
    def paused(self) -> bool: ...

    @property
    def playback(self) -> PlaybackState:
        """Where playback is in the recording, and whether it has reached its end."""

    def set_scan_handler(self, handler: ScanHandler | None) -> None:
        """Called from the playback thread when playback reaches a recorded scan."""

    def set_end_handler(self, handler: Callable[[PlaybackState], None] | None) -> None:
        """Called from the playback thread once the last message has played."""


@runtime_checkable
class RemoteLink(Protocol):
    """A robot on the other end of a link that can be lost (the Zenoh driver)."""

    @property
    def link_status(self) -> LinkStatus: ...


@runtime_checkable
class KeepsEncodedFrame(Protocol):
    """A driver that keeps the compressed bytes its frames were decoded from (replay's JPEG or
    PNG), so that a recording can store them again instead of re-encoding."""

    def encoded_frame(self, seq: int) -> tuple[str, bytes] | None:
        """(image_transport format, bytes) of frame `seq`, None once it is no longer kept."""


@runtime_checkable
class WaitsForConsumers(Protocol):
    """A robot whose clock can hold for its consumers (an unpaced or stepped sim, a replay):
    a scan on it runs in lockstep, taking every frame, and a recording may wait for its
    writer. A real robot never waits."""

    @property
    def waits_for_consumers(self) -> bool:
        """True while the robot clock holds for the pipeline (no frame is lost)."""


@runtime_checkable
class Steppable(Protocol):
    """A robot that can run frame by frame: after each frame it holds until a newer one is
    asked for (`wait_frame`), so every command lands at the same robot time (the sim)."""

    @property
    def stepped(self) -> bool: ...

    def set_stepped(self, stepped: bool) -> None: ...


class SimTruthView(Protocol):
    def as_dict(self) -> dict[str, object]:
        """Vehicle pose, floor_z and objects with their meshes, as JSON-ready values."""


@runtime_checkable
class SimControl(Protocol):
    """The sim's own controls (structural, so that the API never imports the sim backend)."""

    scene: str
    seed: int

    def reset(
        self,
        seed: int,
        scene: str,
        *,
        realism: str | None = None,
        mesh: ObjectAsset | None = None,
    ) -> CameraFrame:
        """Rebuild the scene deterministically from `seed`; blocks, returns its first frame.
        `realism` switches the profile (None keeps it); scene "mesh" lays `mesh`."""

    def truth(self) -> SimTruthView:
        """What the sim knows and a real robot would not (tests and benchmarks only)."""

    @property
    def reset_utc(self) -> str:
        """Wall-clock UTC (ISO 8601) of the latest rebuild of the world."""

    def frame_truth(self, stamp_s: float) -> SimTruthView:
        """The truth at the frame stamped `stamp_s` [s robot time] (tests and benchmarks only)."""

    def disturb(
        self,
        force_world_N: tuple[float, float, float],
        torque_z_Nm: float,  # noqa: N803
        duration_s: float,
    ) -> None:
        """Push the vehicle: force [N] in the world frame and yaw torque [N m] for `duration_s`."""

    def set_station_keeping(self, enabled: bool) -> None: ...


class BufferedReads:
    """The read side every driver shares: newest frame, state history, frame listeners.

    A driver that mixes this in keeps, under `self._lock` (a `threading.Lock`):
    `_frame` (newest `CameraFrame` or None), `_frame_cond` (a `threading.Condition` on that
    lock, notified for each new frame), `_history` (a deque of `RobotState`, oldest first),
    `_frame_listeners` (callables), and `_running` (False once it stops producing).
    """

    _lock: threading.Lock
    _frame_cond: threading.Condition
    _frame: CameraFrame | None
    _history: collections.deque[RobotState]
    _frame_listeners: list[Callable[[CameraFrame], None]]
    _running: bool

    def states_between(self, t0_s: float, t1_s: float) -> list[RobotState]:
        with self._lock:
            history = list(self._history)
        stamps = [s.stamp_s for s in history]
        lo = max(bisect.bisect_left(stamps, t0_s) - 1, 0)
        hi = min(bisect.bisect_right(stamps, t1_s) + 1, len(history))
        return history[lo:hi]

    def latest_frame(self) -> CameraFrame | None:
        with self._lock:
            return self._frame

    def wait_frame(self, after_seq: int, timeout_s: float) -> CameraFrame | None:
        deadline = time.monotonic() + timeout_s
        with self._frame_cond:
            while self._frame is None or self._frame.seq <= after_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._running:
                    return None
                self._frame_cond.wait(remaining)
            return self._frame

    def add_frame_listener(self, callback: Callable[[CameraFrame], None]) -> Callable[[], None]:
        """Call `callback(frame)` for every frame, from the driver's producing thread (keep it
        short: enqueue). Returns the function that removes the listener."""
        with self._lock:
            self._frame_listeners.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._frame_listeners:
                    self._frame_listeners.remove(callback)

        return remove

"""Live camera and telemetry fan-out to websocket clients.

One thread waits for the driver's frames, encodes each one to JPEG once and snapshots the
telemetry at `telemetry_hz`; it hands both to the event loop, which drops them into every
client's `Outbox`. An outbox keeps only the newest message of each kind, so a slow or
stalled client loses old frames instead of holding up the robot, the thread or other clients.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

import cv2

from server.api.models import FrameEvent, Phase, TelemetryEvent
from server.drivers.base import CameraFrame, RobotDriver
from server.errors import DriverError
from server.events import Event

if TYPE_CHECKING:
    from server.recording.disk import DiskUsage

logger = logging.getLogger(__name__)

# A text event, then the binary message it describes (the JPEG of a frame event) or None.
Message = tuple[str, bytes | None]

# Longest the streamer blocks in the driver, so that it notices `stop()` [s, wall time].
_WAIT_S = 0.5


class Outbox:
    """One client's pending messages: the newest of each kind only. Event-loop side only."""

    def __init__(self) -> None:
        self._latest: dict[str, Message] = {}
        self._ready = asyncio.Event()
        # Messages replaced before the client took them (its frames dropped for being slow).
        self.dropped = 0

    def put(self, kind: str, message: Message) -> None:
        if kind in self._latest:
            self.dropped += 1
        self._latest[kind] = message
        self._ready.set()

    async def take(self) -> list[Message]:
        """Wait for at least one message, then hand over all pending ones."""
        await self._ready.wait()
        self._ready.clear()
        messages = list(self._latest.values())
        self._latest.clear()
        return messages


class JpegEncoder:
    """JPEG of the newest frame asked for, encoded once however many callers ask (thread-safe)."""

    def __init__(self, quality: int) -> None:
        self._params = [cv2.IMWRITE_JPEG_QUALITY, quality]
        self._lock = threading.Lock()
        self._frame: CameraFrame | None = None
        self._jpeg = b""

    def encode(self, frame: CameraFrame) -> bytes:
        """The JPEG bytes of `frame` (blocks for the encoding: call it off the event loop)."""
        with self._lock:
            # By identity, not seq: a driver may restart its numbering when it resets.
            if frame is not self._frame:
                ok, buf = cv2.imencode(
                    ".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), self._params
                )
                if not ok:
                    raise DriverError(f"could not encode camera frame {frame.seq} as JPEG")
                self._frame, self._jpeg = frame, buf.tobytes()
            return self._jpeg


class LiveStream:
    """The streamer thread plus the set of client outboxes it feeds."""

    def __init__(
        self,
        driver: RobotDriver,
        *,
        telemetry_hz: float,
        jpeg_quality: int,
        joint_names: Sequence[str] = (),
        phase: Callable[[], Phase] = lambda: "idle",
        holder: Callable[[], str | None] = lambda: None,
        holder_name: Callable[[], str | None] = lambda: None,
        disk: Callable[[], DiskUsage | None] = lambda: None,
        holding: Callable[[], bool] = lambda: False,
        relocalisation: Callable[[], Mapping[str, float | bool] | None] = lambda: None,
    ) -> None:
        self._driver = driver
        # The telemetry's joints, in this order (the robot's chain; empty: the driver's order).
        self._joint_names = tuple(joint_names)
        self._phase = phase
        self._holder = holder
        self._holder_name = holder_name
        # The data disk's cached figures (`DataDisk.usage`: never a directory walk per tick).
        self._disk = disk
        self._holding = holding
        self._relocalisation = relocalisation
        self._telemetry_period_s = 1.0 / telemetry_hz
        self.jpeg = JpegEncoder(jpeg_quality)
        self._outboxes: set[Outbox] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start streaming; results are delivered on `loop`."""
        self._loop = loop
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="seagrasp-stream", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and wait for it (at most one driver wait, ~0.5 s)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2 * _WAIT_S + 1.0)
            self._thread = None

    @property
    def outboxes(self) -> tuple[Outbox, ...]:
        """The connected clients' outboxes (their `dropped` counts show who is slow)."""
        return tuple(self._outboxes)

    def subscribe(self) -> Outbox:
        outbox = Outbox()
        self._outboxes.add(outbox)
        return outbox

    def unsubscribe(self, outbox: Outbox) -> None:
        self._outboxes.discard(outbox)

    def publish_event(self, event: Event) -> None:
        """Send an event to every client as JSON (serialised here, once), from any thread.
        Like frames, only the newest event of each type waits for a slow client."""
        if self._loop is not None and not self._loop.is_closed():
            self._post(event.type, (event.to_json(), None))

    def _publish(self, kind: str, message: Message) -> None:
        for outbox in self._outboxes:
            outbox.put(kind, message)

    def _post(self, kind: str, message: Message) -> None:
        assert self._loop is not None
        self._loop.call_soon_threadsafe(self._publish, kind, message)

    def _run(self) -> None:
        last_seq = -1
        next_telemetry_s = time.monotonic()
        while not self._stop.is_set():
            try:
                waited_s = time.monotonic()
                timeout_s = min(max(next_telemetry_s - waited_s, 0.0), _WAIT_S)
                frame = self._driver.wait_frame(last_seq, timeout_s=timeout_s)
                wall_s = time.time()
                # Work is skipped, not just unsent, while nobody watches. Reading the set's
                # size from this thread is safe: it only changes on the loop, atomically.
                watched = bool(self._outboxes)
                if frame is None:  # a stopped driver returns at once: wait out the timeout
                    self._stop.wait(max(0.0, waited_s + timeout_s - time.monotonic()))
                else:
                    last_seq = frame.seq
                    if watched:
                        self._post("frame", self._frame_message(frame, wall_s))
                now_s = time.monotonic()
                if now_s >= next_telemetry_s:
                    next_telemetry_s += self._telemetry_period_s
                    if next_telemetry_s < now_s:  # fell behind: no burst to catch up
                        next_telemetry_s = now_s + self._telemetry_period_s
                    if watched:
                        event = TelemetryEvent.of(
                            self._driver,
                            self._phase(),
                            self._holder(),
                            self._disk(),
                            holder_name=self._holder_name(),
                            holding=self._holding(),
                            joint_names=self._joint_names,
                            relocalisation=self._relocalisation(),
                        )
                        self._post("telemetry", (event.model_dump_json(), None))
            except Exception:  # a driver hiccup must not end the stream for good
                logger.exception("live stream: driver read failed; retrying")
                self._stop.wait(_WAIT_S)

    def _frame_message(self, frame: CameraFrame, wall_s: float) -> Message:
        height, width = frame.rgb.shape[:2]
        event = FrameEvent(
            seq=frame.seq, stamp_s=frame.stamp_s, width=width, height=height, wall_s=wall_s
        )
        return event.model_dump_json(), self.jpeg.encode(frame)

"""A task's queue of camera frames, fed from the driver's frame listener.

A robot that waits for its consumers (an unpaced sim, a replay: `WaitsForConsumers`) is held
on a full queue until the task has taken a frame (up to `hold_s`), so that the task sees every
frame and the robot clock runs at the pipeline's pace; whatever the machine's load, a sweep
then gives the same frames. Any other robot never waits: a full queue drops its oldest frame
(counted in `dropped`), as a task that falls behind a live camera must.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

from server.drivers.base import CameraFrame, RobotDriver, WaitsForConsumers

__all__ = ["FrameQueue"]

# How often a waiting task looks for a stop request or a lost link [s].
POLL_S = 0.25


class FrameQueue:
    """Frames from `listen()` on, oldest first.

    Args:
        driver: the robot.
        maxsize: frames held for the task; then the robot waits or the oldest is dropped.
        hold_s: the longest a waiting robot is held on a full queue before its oldest frame is
            dropped all the same [s, wall time].
        accept: which frames are the task's (the others are not queued); called from the
            driver's thread.
    """

    def __init__(
        self,
        driver: RobotDriver,
        *,
        maxsize: int,
        hold_s: float,
        accept: Callable[[CameraFrame], bool] | None = None,
    ) -> None:
        self.driver = driver
        self.hold_s = float(hold_s)
        self.dropped = 0
        self._accept = accept
        self._queue: queue.Queue[CameraFrame] = queue.Queue(maxsize=maxsize)

    def listen(self) -> Callable[[], None]:
        """Start taking the driver's frames; returns the function that stops it."""
        return self.driver.add_frame_listener(self._put)

    def _put(self, frame: CameraFrame) -> None:
        if self._accept is not None and not self._accept(frame):
            return
        waits = isinstance(self.driver, WaitsForConsumers) and self.driver.waits_for_consumers
        try:
            if waits:
                self._queue.put(frame, timeout=self.hold_s)
            else:
                self._queue.put_nowait(frame)
            return
        except queue.Full:
            pass
        try:
            self._queue.get_nowait()
            self.dropped += 1
        except queue.Empty:
            pass
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def get(self, timeout_s: float) -> CameraFrame | None:
        """The oldest frame, waiting up to `timeout_s` [s]; None if none came."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def empty(self) -> bool:
        return self._queue.empty()

    def next(
        self,
        timeout_s: float,
        check_stop: Callable[[], None],
        keep_waiting: Callable[[], bool] | None = None,
    ) -> CameraFrame | None:
        """The oldest frame, calling `check_stop` (which raises to stop the task) every
        `POLL_S` while waiting; None once `timeout_s` [s, wall time] passed without one, or,
        given `keep_waiting`, once it says False with nothing queued (it replaces the
        deadline: a replay plays as fast as the machine decodes it, so it has no frame rate to
        miss, only its end)."""
        deadline = time.monotonic() + timeout_s
        while True:
            check_stop()
            frame = self.get(POLL_S)
            if frame is not None:
                return frame
            if keep_waiting is None:
                if time.monotonic() > deadline:
                    return None
            elif not keep_waiting() and self.empty():
                return None

"""A camera stream read with OpenCV in its own thread, keeping only the newest frame.

The source is what `cv2.VideoCapture` opens: an RTSP or HTTP URL, a GStreamer pipeline (a
string with '!', where OpenCV is built with GStreamer), a V4L2 device (`/dev/video0` or `0`)
or a video file. The thread reads frames as fast as the source gives them, so OpenCV's and
the network's buffers never fill up: a late reader sees the newest frame, not an old one. A
video file is played at its own frame rate, looping, like a live camera. Frames carry no
exposure time of their own: each is stamped on arrival, minus the configured latency.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from server.drivers.base import CameraFrame
from server.errors import DriverError

log = logging.getLogger(__name__)

# A live source that stops delivering is reopened after this long [s, wall time].
REOPEN_DELAY_S = 1.0
# Frame rate assumed for a file that does not say its own [Hz].
DEFAULT_FILE_FPS = 15.0


def open_capture(source: str) -> cv2.VideoCapture:
    """`cv2.VideoCapture` on the backend the source's form names (V4L2, GStreamer, any)."""
    if source.isdigit():
        cap = cv2.VideoCapture(int(source), cv2.CAP_V4L2)
    elif source.startswith("/dev/video"):
        cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
    elif "!" in source:
        cap = cv2.VideoCapture(source, cv2.CAP_GSTREAMER)
    else:
        cap = cv2.VideoCapture(source)
    # Where the backend honours it, no queue of old frames inside OpenCV either.
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return cap


class StreamCamera:
    """Newest frame of a `cv2.VideoCapture` source, read by a background thread.

    Args:
        source: what OpenCV opens (see the module docstring).
        latency_s: exposure-to-arrival delay taken off each arrival stamp [s].
        clock: the time each frame is stamped in [s] (the robot's clock, for a robot link).
        on_frame: called from the reader thread with every new frame (keep it short).
    """

    def __init__(
        self,
        source: str,
        *,
        latency_s: float = 0.0,
        clock: Callable[[], float] = time.time,
        on_frame: Callable[[CameraFrame], None] | None = None,
    ) -> None:
        if not source:
            raise DriverError(
                "camera.source is empty: give a URL, GStreamer pipeline, device or file"
            )
        self.source = source
        self.latency_s = latency_s
        self._clock = clock
        self._on_frame = on_frame
        self.is_file = os.path.isfile(source)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._frame: CameraFrame | None = None
        self._seq = 0
        self._running = False
        self._thread: threading.Thread | None = None
        self.last_arrival_monotonic_s: float | None = None

    def open(self, timeout_s: float = 10.0) -> None:
        """Start reading; returns once the first frame arrived (DriverError if none in time)."""
        if self._thread is not None:
            return
        cap = open_capture(self.source)
        if not cap.isOpened():
            cap.release()
            raise DriverError(
                f"cannot open camera source '{self.source}' with OpenCV: check the URL, "
                "pipeline, device or file"
            )
        self._running = True
        self._thread = threading.Thread(
            target=self._run, args=(cap,), name="stream-camera", daemon=True
        )
        self._thread.start()
        if self.wait(0, timeout_s) is None:
            self.close()
            raise DriverError(
                f"camera source '{self.source}' gave no frame within {timeout_s:.0f} s"
            )

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> StreamCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def latest(self) -> CameraFrame | None:
        with self._lock:
            return self._frame

    def wait(self, after_seq: int, timeout_s: float) -> CameraFrame | None:
        """Block until a frame newer than `after_seq` exists (wall-clock timeout)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._frame is None or self._frame.seq <= after_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._running:
                    return None
                self._cond.wait(remaining)
            return self._frame

    def _run(self, cap: cv2.VideoCapture) -> None:
        period_s = 1.0 / (cap.get(cv2.CAP_PROP_FPS) or DEFAULT_FILE_FPS) if self.is_file else 0.0
        next_due = time.monotonic()
        try:
            while self._running:
                ok, bgr = cap.read()
                if not ok:
                    cap = self._recover(cap)
                    next_due = time.monotonic()
                    continue
                if self.is_file:
                    # Released at the file's own rate, as a camera would deliver it.
                    next_due += period_s
                    delay = next_due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    else:
                        next_due = time.monotonic()
                # A decoded video frame is uint8 BGR (OpenCV's stubs say only "numeric").
                self._publish(cast(npt.NDArray[np.uint8], cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        finally:
            cap.release()

    def _recover(self, cap: cv2.VideoCapture) -> cv2.VideoCapture:
        """Rewind a file, or reopen a live source that stopped, and return the capture to use."""
        if self.is_file and cap.get(cv2.CAP_PROP_FRAME_COUNT) > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            return cap
        log.warning("camera source '%s' stopped delivering frames: reopening", self.source)
        cap.release()
        deadline = time.monotonic() + REOPEN_DELAY_S
        while self._running and time.monotonic() < deadline:
            time.sleep(0.05)
        return open_capture(self.source)

    def _publish(self, rgb: npt.NDArray[np.uint8]) -> None:
        stamp_s = self._clock() - self.latency_s
        with self._cond:
            self._seq += 1
            frame = CameraFrame(seq=self._seq, stamp_s=stamp_s, rgb=rgb)
            self._frame = frame
            self.last_arrival_monotonic_s = time.monotonic()
            self._cond.notify_all()
        if self._on_frame is not None:
            self._on_frame(frame)

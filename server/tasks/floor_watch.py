"""Following a finished scan's floor on the live frames, in its own thread.

From the end of a scan until the next one (or a sim reset), the console keeps estimating the
vehicle's pose in the scan's world frame from the camera (`Relocaliser`): while the operator
plans and approves, and during the execution, which corrects its targets by it. Frames come
from the driver's frame listener; the worker takes the newest (a robot whose clock holds for
its consumers, the unpaced sim or a replay, waits for it: every frame is taken). A frame the
worker fails on leaves the estimate lost, never the console broken.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

from server.drivers.base import RobotDriver, RobotState
from server.pipeline.attitude import AttitudeSamples
from server.pipeline.relocalisation import Relocalisation, Relocaliser
from server.tasks.attitude_feed import AttitudeFeed
from server.tasks.frames import FrameQueue

log = logging.getLogger(__name__)

# A frame listener of a robot that waits for its consumers holds it at most this long [s, wall].
_HOLD_S = 0.5
# The worker looks for a stop this often [s, wall].
_POLL_S = 0.25


class FloorWatch:
    """Runs `relocaliser` on every frame of `driver` (the newest, when it falls behind) until
    `stop`. `latest` is the newest estimate (None before the first frame); `on_update` (optional)
    is called with each, from the worker thread."""

    def __init__(
        self,
        driver: RobotDriver,
        relocaliser: Relocaliser,
        scan_id: str,
        *,
        on_update: Callable[[Relocalisation], None] | None = None,
    ) -> None:
        self.driver = driver
        self.relocaliser = relocaliser
        self.scan_id = scan_id
        self._on_update = on_update
        self._frames = FrameQueue(
            driver, maxsize=1, hold_s=_HOLD_S, accept=lambda _: not self._stop.is_set()
        )
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: Relocalisation | None = None
        self._remove: Callable[[], None] | None = None
        self._thread = threading.Thread(target=self._run, name="floor-watch", daemon=True)
        # The IMU samples handed to the relocaliser.
        self._attitude = AttitudeFeed(driver)
        # Frames processed.
        self.frames = 0

    @property
    def latest(self) -> Relocalisation | None:
        with self._lock:
            return self._latest

    def start(self) -> None:
        self._thread.start()
        self._remove = self._frames.listen()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._remove is not None:
            self._remove()
            self._remove = None
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def _state_at(self, stamp_s: float) -> RobotState:
        """The driver's state stamped nearest to `stamp_s` [s]."""
        states = self.driver.states_between(stamp_s - 0.05, stamp_s + 0.05)
        if not states:
            return self.driver.read_state()
        return min(states, key=lambda s: abs(s.stamp_s - stamp_s))

    def _attitude_until(self, stamp_s: float) -> AttitudeSamples:
        """The IMU's (roll, pitch) in the states since the last frame's (the first frame: the
        second before it), up to `stamp_s`."""
        if math.isinf(self._attitude.until_s):
            return self._attitude.between(stamp_s - 1.0, stamp_s)
        return self._attitude.since_last(stamp_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self._frames.get(_POLL_S)
            if frame is None:
                continue
            try:
                state = self._state_at(frame.stamp_s)
                estimate = self.relocaliser.update(
                    frame.rgb,
                    frame.stamp_s,
                    state.vehicle,
                    state.joints,
                    self._attitude_until(frame.stamp_s),
                    state.joint_velocities,
                )
            except Exception:  # the estimate is lost, the console goes on
                log.exception("scan %s: the floor watch failed on a frame", self.scan_id)
                previous = self.latest
                estimate = (
                    Relocalisation(
                        False,
                        previous.dx_m,
                        previous.dy_m,
                        previous.dz_m,
                        previous.dyaw_rad,
                        previous.fix_stamp_s,
                        frame.stamp_s,
                    )
                    if previous is not None
                    else Relocalisation(False, 0.0, 0.0, 0.0, 0.0, frame.stamp_s, frame.stamp_s)
                )
            self.frames += 1
            with self._lock:
                self._latest = estimate
            if self._on_update is not None:
                self._on_update(estimate)

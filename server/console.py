"""The console's state machine: what the robot is doing (phase) and the scan that runs.

One `Console` per app. Commands that move the robot go through it, so that a scan cannot
start while another runs (409) and the phase is always the robot's real state.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.config import CONFIG_DIR, Config
from server.drivers.base import RobotDriver
from server.errors import ConflictError
from server.pipeline.kinematics import RobotKinematics
from server.scans import ScanParams, ScanRecord, ScanRunner, ScanStore

log = logging.getLogger(__name__)

Phase = Literal["idle", "scanning", "scanned", "planned", "executing", "succeeded", "failed",
                "aborted", "stopped"]
PHASES: tuple[str, ...] = ("idle", "scanning", "scanned", "planned", "executing", "succeeded",
                           "failed", "aborted", "stopped")
_SCAN_OUTCOME: dict[str, Phase] = {"done": "scanned", "failed": "failed", "aborted": "aborted"}

EventSink = Callable[[dict[str, Any]], None]
CloudSink = Callable[[str, npt.NDArray[np.float64], npt.NDArray[np.uint8]], None]


class Console:
    """Phase, scans and (later) grasps of one robot. Thread-safe."""

    def __init__(self, config: Config, driver: RobotDriver, *, events: EventSink | None = None,
                 cloud: CloudSink | None = None) -> None:
        self.config = config
        self.driver = driver
        self.kinematics = RobotKinematics.from_mjcf(CONFIG_DIR / "robot.xml")
        self.scans = ScanStore(config.server.data_dir)
        self._events = events
        self._cloud = cloud
        self._lock = threading.Lock()
        self._phase: Phase = "idle"
        self._scan: ScanRunner | None = None

    @property
    def phase(self) -> Phase:
        return self._phase

    def set_sinks(self, events: EventSink | None, cloud: CloudSink | None) -> None:
        self._events, self._cloud = events, cloud

    # -- scans -----------------------------------------------------------------------------

    def start_scan(self, params: ScanParams) -> ScanRecord:
        with self._lock:
            if self._phase in ("scanning", "executing", "stopped"):
                raise ConflictError(f"cannot start a scan while the console is {self._phase}")
            # Kinematics is not thread-safe: each scan gets its own scratch data.
            runner = ScanRunner(self.driver, RobotKinematics(self.kinematics.model), self.config,
                                self.scans, params, on_progress=self._scan_progress, on_cloud=self._cloud)
            self._scan = runner
            self._phase = "scanning"
        return runner.start()

    def abort_scan(self, scan_id: str) -> ScanRecord:
        record = self.scans.get(scan_id)
        runner = self._scan
        if runner is None or runner.record.id != scan_id or not runner.running:
            raise ConflictError(f"scan '{scan_id}' is not running (status {record.status})")
        runner.stop("aborted", "aborted by the operator")
        runner.join(10.0)
        return runner.record

    def running_scan(self) -> ScanRunner | None:
        runner = self._scan
        return runner if runner is not None and runner.running else None

    def stop_all(self, reason: str) -> None:
        """End whatever moves the robot (e-stop, link loss, shutdown)."""
        runner = self.running_scan()
        if runner is not None:
            runner.stop("aborted" if reason.startswith("aborted") else "failed", reason)
            runner.join(10.0)

    def _scan_progress(self, record: ScanRecord) -> None:
        if not self._scan or record.id != self._scan.record.id:
            return
        if record.status != "running":
            with self._lock:
                if self._phase == "scanning":
                    self._phase = _SCAN_OUTCOME[record.status]
        if self._events is not None:
            self._events({"type": "scan_progress", "id": record.id, "status": record.status,
                          "progress": record.progress, "frames": record.frames,
                          "frames_received": record.frames_received, "points": record.points,
                          "error": record.error})

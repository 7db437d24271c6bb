"""One scan on the sim without the server: for `seagrasp scan`, scripts and benchmarks.

Deterministic: the same config, scene and seed give the same cloud, bit for bit. The sim is
stepped (it holds after each frame until the scan asks for the next, see `SimDriver`), so
the scan's commands land at the same robot time whatever the machine's load, and OpenCV runs
on one thread meanwhile (its parallel sums add up in an order that varies from run to run).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import cv2

from server.config import Config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.scans.store import ScanRecord, ScanStore
from server.tasks.calibration import CalibrationRecord, record_transform
from server.tasks.scan import ScanParams, ScanTask

# Longest wait for an interrupted scan to save its cloud and finish its recording [s, wall].
INTERRUPT_JOIN_S = 60.0


class ScanInterrupted(KeyboardInterrupt):
    """Ctrl-C during a headless scan: the scan was stopped (aborted, keeping its points),
    saved, and the sim stopped; `runner` holds the scan task."""

    def __init__(self, runner: ScanTask) -> None:
        super().__init__("interrupted")
        self.runner = runner


def run_sim_scan(
    config: Config,
    scene: str,
    seed: int,
    data_dir: str | Path,
    params: ScanParams | None = None,
    *,
    driver: SimDriver | None = None,
    on_frame: Callable[[SimDriver], None] | None = None,
    progress: Callable[[ScanRecord], None] | None = None,
    record: bool = False,
    calibration: CalibrationRecord | None = None,
    timeout_s: float = 600.0,
) -> ScanTask:
    """Reset the sim to (scene, seed), run one scan to its end and return the finished task.

    The scan is stored under `<data_dir>/scans/<id>/` (meta.json, cloud.ply, view.jpg, and
    with `record` its recording.mcap, as the console stores it).

    `calibration`: a done laser calibration to scan with (as the console's in use: applied to
    the laser plane and kept in the scan's meta); None scans with the kinematic model.

    `driver`: an already connected sim to reuse (else one is made and closed here).
    `on_frame(driver)`: called from the sim thread after every frame (tests record truth).
    `progress(record)`: called about ten times a second from this thread.
    `timeout_s`: wall time after which the scan is stopped as failed.

    Raises:
        ScanInterrupted: on Ctrl-C once the scan has started (it is aborted and saved first).
    """
    own = driver is None
    drv = driver or SimDriver(config)
    was_stepped = drv.stepped
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # process-wide: see the module docstring
    remove = None
    try:
        if own:
            drv.connect()
        # Stepped before the reset, so that the new world holds at its first frame.
        drv.set_stepped(True)
        drv.reset(seed, scene)
        if on_frame is not None:
            remove = drv.add_frame_listener(lambda _frame: on_frame(drv))
        kin = RobotKinematics.from_robot(config.robot)
        kin.laser_correction = record_transform(calibration)
        # Only this scan is added: a console may be running a scan in the same folder.
        store = ScanStore(data_dir, load=False)
        runner = ScanTask(drv, kin, config, store, params)
        if calibration is not None:
            runner.record.laser_calibration = calibration.as_dict(in_use=True)
        if record:
            from server.recording import RECORDING_FILE, ScanRecorder

            runner.recorder = ScanRecorder(
                store.dir(runner.record.id) / RECORDING_FILE, config, drv
            )
        runner.start()
        try:
            deadline = time.monotonic() + timeout_s
            while not runner.join(0.1):
                if progress is not None:
                    progress(runner.record)
                if time.monotonic() > deadline:
                    runner.stop("failed", f"the scan took longer than {timeout_s:.0f} s")
        except KeyboardInterrupt:
            runner.stop("aborted", "interrupted (Ctrl-C)")
            with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C: stop waiting
                runner.join(INTERRUPT_JOIN_S)
            raise ScanInterrupted(runner) from None
        if progress is not None:
            progress(runner.record)
        return runner
    finally:
        if remove is not None:
            remove()
        cv2.setNumThreads(threads)
        if own:
            drv.disconnect()
        else:
            drv.set_stepped(was_stepped)

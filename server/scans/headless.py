"""One scan on the sim without the server: for `seagrasp scan`, scripts and benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from server.config import CONFIG_DIR, Config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.scans.runner import ScanParams, ScanRunner
from server.scans.store import ScanRecord, ScanStore


def run_sim_scan(config: Config, scene: str, seed: int, data_dir: str | Path,
                 params: ScanParams | None = None, *, driver: SimDriver | None = None,
                 on_frame: Callable[[SimDriver], None] | None = None,
                 progress: Callable[[ScanRecord], None] | None = None,
                 timeout_s: float = 600.0) -> ScanRunner:
    """Reset the sim to (scene, seed), run one scan to its end and return the finished runner.

    `driver`: an already connected sim to reuse (else one is made and closed here).
    `on_frame(driver)`: called from the sim thread after every frame (tests record truth).
    `progress(record)`: called about ten times a second from this thread.
    """
    own = driver is None
    drv = driver or SimDriver(config)
    if own:
        drv.connect()
    remove = None
    try:
        drv.reset(seed, scene)
        if on_frame is not None:
            remove = drv.add_frame_listener(lambda _frame: on_frame(drv))
        kin = RobotKinematics.from_mjcf(CONFIG_DIR / "robot.xml")
        runner = ScanRunner(drv, kin, config, ScanStore(data_dir), params)
        runner.start()
        deadline = time.monotonic() + timeout_s
        while not runner.join(0.1):
            if progress is not None:
                progress(runner.record)
            if time.monotonic() > deadline:
                runner.stop("failed", f"the scan took longer than {timeout_s:.0f} s")
        if progress is not None:
            progress(runner.record)
        return runner
    finally:
        if remove is not None:
            remove()
        if own:
            drv.disconnect()

"""Helpers of the recording tests: a recorder that keeps what it was handed, one recorded scan."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from server.config import CONFIG_DIR, Config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.sweep import SweepEnd
from server.recording import RECORDING_FILE, ScanRecorder
from server.scans import ScanRecord, ScanStore
from server.tasks import ScanTask

FAST = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "scan.speed_rad_s": 0.3,
    "server.viser_port": 0,
}


class SpyRecorder(ScanRecorder):
    """A ScanRecorder that also keeps what it was given (the frames as the pipeline got them)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.given: list[tuple[float, np.ndarray, dict[str, float], float | None]] = []

    def frame(self, frame, joints, altitude_m, result) -> None:  # type: ignore[no-untyped-def]
        self.given.append((frame.stamp_s, frame.rgb, dict(joints), altitude_m))
        super().frame(frame, joints, altitude_m, result)


@dataclass
class RecordedScan:
    config: Config
    record: ScanRecord
    path: Path  # the recording
    points_world: np.ndarray  # the live cloud (float64, as the runner holds it)
    given: list[tuple[float, np.ndarray, dict[str, float], float | None]] = field(
        default_factory=list
    )
    sweep_end: SweepEnd | None = None  # how the live sweep ended


def record_scan(
    config: Config,
    driver: SimDriver,
    data_dir: Path,
    *,
    seed: int = 3,
    recorder_cls: type[ScanRecorder] = SpyRecorder,
) -> tuple[ScanTask, ScanRecorder]:
    """One scan of the amphora on the sim with a recorder, run to its end."""
    driver.reset(seed, "amphora")
    store = ScanStore(data_dir)
    runner = ScanTask(driver, RobotKinematics.from_mjcf(CONFIG_DIR / "robot.xml"), config, store)
    recorder = recorder_cls(store.dir(runner.record.id) / RECORDING_FILE, config, driver)
    runner.recorder = recorder
    runner.start()
    assert runner.join(300), "the scan did not end"
    return runner, recorder

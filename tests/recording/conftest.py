"""One recorded sim scan shared by the recording tests (320x240, fast unpaced sweep), with the
frames and the joints the pipeline got, as the recorder was handed them."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

from collections.abc import Iterator

import pytest

from server.config import Config, load_config
from server.drivers.sim import SimDriver

from .scans import FAST, RecordedScan, record_scan


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config().replace(**FAST)


@pytest.fixture(scope="session")
def sim(config: Config) -> Iterator[SimDriver]:
    with SimDriver(config) as drv:
        yield drv


@pytest.fixture(scope="session")
def recorded(
    config: Config, sim: SimDriver, tmp_path_factory: pytest.TempPathFactory
) -> RecordedScan:
    runner, recorder = record_scan(config, sim, tmp_path_factory.mktemp("recorded"))
    assert runner.record.status == "done", runner.record.error
    assert runner.record.error is None
    points, _ = runner.cloud()
    return RecordedScan(
        config,
        runner.record,
        recorder.path,
        points,
        recorder.given,  # type: ignore[attr-defined]
        sweep_end=runner.sweep_end,
    )

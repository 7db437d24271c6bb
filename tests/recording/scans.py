"""Helpers of the recording tests: a recorder that keeps what it was handed, one recorded scan."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import Writer

from server.config import Config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.sweep import SweepEnd
from server.recording import RECORDING_FILE, Recording, ScanRecorder
from server.recording import _messages as msg
from server.scans import ScanRecord, ScanStore
from server.tasks import ScanTask

FAST = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "ideal",  # the method's exact world: the tests check known answers
    "scan.speed": 0.3,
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
    runner = ScanTask(driver, RobotKinematics.from_robot(config.robot), config, store)
    recorder = recorder_cls(store.dir(runner.record.id) / RECORDING_FILE, config, driver)
    runner.recorder = recorder
    runner.start()
    assert runner.join(300), "the scan did not end"
    return runner, recorder


def rewritten(
    src: Path,
    dst: Path,
    seagrasp: Mapping[str, str],
    scan_meta: Mapping[str, object] | None = None,
) -> Path:
    """A copy of recording `src` at `dst` whose `seagrasp` MCAP metadata is `seagrasp`, and
    whose /seagrasp/scan/meta is `scan_meta` if given (e.g. as recordings made before robot
    packages were: no robot, the old config keys)."""
    with dst.open("wb") as fh:
        writer = Writer(fh)
        writer.start(profile="ros2", library="tests")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        topics: dict[int, str] = {}
        for record in Recording(src).records():
            if isinstance(record, Schema):
                schemas[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
                channels[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schemas[record.schema_id]
                )
            elif isinstance(record, Metadata):
                values = dict(seagrasp) if record.name == "seagrasp" else dict(record.metadata)
                writer.add_metadata(record.name, values)
            elif isinstance(record, Message):
                data = record.data
                if scan_meta is not None and topics[record.channel_id] == "/seagrasp/scan/meta":
                    data = msg.json_string(dict(scan_meta))
                writer.add_message(
                    channels[record.channel_id], record.log_time, data, record.publish_time
                )
        writer.finish()
    return dst


def pre_package_meta(meta: Mapping[str, object]) -> dict[str, object]:
    """A scan's /seagrasp/scan/meta as it was written before robot packages: no robot, and the
    config keys of then (the sweep as the elbow's, the arm's posture and speeds in [scan],
    the jaw's numbers in [execution], the station keeping's gains in [sim], the IK posture)."""
    old: dict[str, Any] = copy.deepcopy(dict(meta))
    old.pop("robot")
    config = old["config"]
    robot = config.pop("robot")
    scan = config["scan"]
    scan["elbow_from"] = scan.pop("sweep_from")
    scan["elbow_to"] = scan.pop("sweep_to")
    scan["speed_rad_s"] = scan.pop("speed")
    scan |= {"slew": 0.0, "shoulder": 0.2, "jaw_rotate": 0.0, "approach_speed_rad_s": 0.5}
    execution = config["execution"]
    execution["holding_margin_rad"] = execution.pop("holding_margin")
    execution.pop("arm_speed_fraction")
    execution |= {
        "arm_speed_rad_s": 0.3,
        "jaw_closed_rad": robot["jaw"]["closed"],
        "finger_lever_m": robot["jaw"]["effort_per_newton"],
    }
    config["sim"]["station_keeping"] |= {
        k: robot["vehicle"][k] for k in ("kp", "ki", "kd", "max_effort", "max_speed")
    }
    config["ik"]["equilibrium_rad"] = list(robot["postures"]["equilibrium"].values())
    config["zenoh"] |= {
        "joint_names": ["Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"],
        "default_joint_speed_rad_s": 0.3,
    }
    return old


def pre_package_recording(src: Path, dst: Path) -> Path:
    """A copy of scan recording `src` as it would have been written before robot packages."""
    meta = next(iter(Recording(src).messages(["/seagrasp/scan/meta"])))
    return rewritten(
        src,
        dst,
        {"kind": "scan", "version": "0.9.0"},
        pre_package_meta(msg.decode_json(meta.data)),
    )

"""Recordings a crash cut short, repaired at start-up in the background: the console answers
at once, and a cut file's download is refused (503, `Retry-After`) until it is whole again,
so the `mcap` library's standard reader never gets a file it cannot read. The repair is held
by an injected hook, so the window is observed deterministically."""

from __future__ import annotations

import threading
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from server.api import create_app
from server.config import Config
from server.drivers.sim import SimDriver
from server.errors import UnavailableError
from server.recording import RECORDING_FILE, Recording, is_complete, repair
from server.recording.repair_service import RecordingRepairs, cut_recordings
from server.ros import codec, msgdef
from server.scans import ScanRecord, ScanStore
from tests.api.live import serve

TOKEN = "repair-test"
JOINTS = ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening")
MESSAGES = 3000


def _cut_recording(path: Path) -> int:
    """An MCAP of JointStates cut in the middle of a chunk, as kill -9 leaves one; returns how
    many messages seagrasp's own reader still finds in it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        writer = Writer(fh, chunk_size=8192, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(codec.JOINT_STATE, "ros2msg", msgdef(codec.JOINT_STATE))
        channel = writer.register_channel("/joint_states", "cdr", schema)
        for i in range(MESSAGES):
            t_ns = i * 10_000_000
            data = codec.encode_joint_state(i * 0.01, JOINTS, [0.001 * i] * len(JOINTS))
            writer.add_message(channel, log_time=t_ns, data=data, publish_time=t_ns)
        writer.finish()
    whole = path.read_bytes()
    path.write_bytes(whole[: int(len(whole) * 0.6)])
    assert not is_complete(path)
    return sum(1 for _ in Recording(path).messages())


def _standard_read(path: Path) -> int:
    with open(path, "rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages())


@pytest.fixture
def cut_scan(tmp_path: Path) -> tuple[Path, str, int]:
    """A data dir with one scan that a crash interrupted, its recording cut short."""
    data_dir = tmp_path / "data"
    store = ScanStore(data_dir)
    record = ScanRecord(
        id="20250101T120000-cut1", created_utc="2025-01-01T12:00:00Z", status="running"
    )
    store.create(record)
    kept = _cut_recording(store.dir(record.id) / RECORDING_FILE)
    return data_dir, record.id, kept


def test_the_standard_reader_rejects_a_cut_file_and_reads_the_repaired_one(cut_scan) -> None:
    data_dir, scan_id, kept = cut_scan
    path = data_dir / "scans" / scan_id / RECORDING_FILE
    assert cut_recordings(data_dir) == [path.resolve()]
    with pytest.raises(Exception):  # noqa: B017 - which error the torn tail gives is the library's
        _standard_read(path)
    assert repair(path) == kept
    assert _standard_read(path) == kept and cut_recordings(data_dir) == []


def test_a_restarted_console_answers_at_once_and_serves_the_recording_only_once_repaired(
    cut_scan, config: Config, sim: SimDriver
) -> None:
    data_dir, scan_id, kept = cut_scan
    path = data_dir / "scans" / scan_id / RECORDING_FILE
    release, started = threading.Event(), threading.Event()

    def held_repair(p: Path) -> int | None:
        started.set()
        assert release.wait(120), "the test never released the repair"
        return repair(p)

    app = create_app(config.replace(**{"server.data_dir": str(data_dir)}), driver=sim, token=TOKEN)
    repairs = RecordingRepairs(data_dir, repair_one=held_repair)
    app.state.recording_repairs = repairs
    try:
        with (
            serve(app) as url,
            httpx.Client(
                base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0
            ) as api,
        ):
            assert started.wait(60), "the repair did not start"
            assert api.get("/api/health").status_code == 200  # the repair holds nothing up
            scan = api.get(f"/api/scans/{scan_id}").json()
            assert scan["status"] == "failed" and scan["error"].startswith("interrupted"), scan
            assert scan["recording"] == f"/api/scans/{scan_id}/recording.mcap"

            r = api.get(scan["recording"])
            assert r.status_code == 503, r.text
            assert int(r.headers["Retry-After"]) >= 1
            error = r.json()["error"]
            assert error["code"] == "recording_repairing"
            assert (
                f"scans/{scan_id}/{RECORDING_FILE}" in error["message"]
                and "being repaired" in error["message"]
            )
            assert not is_complete(path)  # still cut: it was not served

            release.set()
            assert repairs.wait(120), "the repair did not finish"
            r = api.get(scan["recording"])
            assert r.status_code == 200, r.text
    finally:
        release.set()
    download = data_dir.parent / "download.mcap"
    download.write_bytes(r.content)
    assert _standard_read(download) == kept


def test_a_recording_that_cannot_be_repaired_is_not_served(cut_scan) -> None:
    data_dir, scan_id, _ = cut_scan
    path = data_dir / "scans" / scan_id / RECORDING_FILE

    def broken(p: Path) -> int | None:
        raise OSError("disk full")

    repairs = RecordingRepairs(data_dir, repair_one=broken)
    repairs.start()
    assert repairs.wait(60)

    with pytest.raises(UnavailableError, match="could not be repaired") as caught:
        repairs.check(path)
    assert caught.value.code == "recording_unreadable" and caught.value.http_status == 503

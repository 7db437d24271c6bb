"""The data disk through the API, on a console whose data dir holds files of known size: the
retention rule at start-up, `disk` in `/api/state` and in telemetry, and a free-space floor
set absurdly high, below which a scan still runs, without a recording, and says why."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from server.config import Config
from server.recording.reader import MAGIC
from server.scans.store import ScanRecord, ply_bytes

from .live import AUTH, TOKEN, Console, running_console

MB = 1_000_000
OLD, NEW = "20200101T000000-0001", "20200102T000000-0002"
BUDGET_MB = 2.5
FLOOR_MB = 1e9  # a petabyte: no disk has that much free


def _write(path: Path, data: bytes, mtime_s: float | None = None) -> int:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    if mtime_s is not None:
        os.utime(path, (mtime_s, mtime_s))
    return len(data)


def _old_scan(root: Path, scan_id: str, recording_mb: int, mtime_s: float) -> int:
    """A finished scan from an earlier dive, with a recording of `recording_mb` (complete as far
    as the console can tell: it ends with MCAP's magic). Returns the bytes of all but the recording."""
    folder = root / "scans" / scan_id
    record = ScanRecord(
        id=scan_id, created_utc="2020-01-01T00:00:00+00:00", status="done", progress=1.0
    )
    points = np.random.default_rng(0).normal(size=(100, 3))
    n = _write(folder / "meta.json", json.dumps(record.as_dict()).encode())
    n += _write(folder / "cloud.ply", ply_bytes(points, np.zeros((100, 3), np.uint8)))
    n += _write(folder / "view.jpg", b"\xff\xd8" + bytes(998))
    _write(folder / "recording.mcap", bytes(recording_mb * MB - len(MAGIC)) + MAGIC, mtime_s)
    return n


@pytest.fixture(scope="module")
def disk_console(
    config: Config, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Console, Path, int]]:
    data = tmp_path_factory.mktemp("disk")
    results = _old_scan(data, OLD, 3, 1_577_836_800) + _old_scan(data, NEW, 2, 1_577_923_200)
    results += _write(data / "audit.jsonl", b'{"command": "stop"}\n')
    cfg = config.replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "server.data_dir": str(data),
            "recording.max_total_mb": BUDGET_MB,
            "recording.min_free_mb": FLOOR_MB,
        }
    )
    with running_console(cfg) as console:
        yield console, data, results


@pytest.fixture
def client(disk_console: tuple[Console, Path, int]) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=disk_console[0].base_url, headers=AUTH, timeout=60.0) as c:
        yield c


def _disk_once(client: httpx.Client, recordings_bytes: int) -> dict:
    """`disk` from /api/state once its recordings add up to `recordings_bytes`."""
    deadline = time.monotonic() + 60
    while (disk := client.get("/api/state").json()["disk"])["recordings_bytes"] != recordings_bytes:
        assert time.monotonic() < deadline, (
            f"recordings still take {disk['recordings_bytes']} bytes"
        )
        time.sleep(0.1)
    return disk


def test_retention_at_start_up_removes_the_oldest_recording_and_keeps_its_scan(
    client, disk_console
) -> None:
    _, data, _ = disk_console
    # 5 MB of recordings against a 2.5 MB budget: the older (3 MB) goes, the newer stays.
    _disk_once(client, 2 * MB)
    assert not (data / "scans" / OLD / "recording.mcap").exists()
    scans = {s["id"]: s for s in client.get("/api/scans").json()}
    assert scans[OLD]["recording"] is None
    assert scans[NEW]["recording"] == f"/api/scans/{NEW}/recording.mcap"
    r = client.get(f"/api/scans/{OLD}/recording.mcap")
    assert r.status_code == 404
    message = r.json()["error"]["message"]
    assert "removed by the retention rule" in message and "recording.max_total_mb = 2.5" in message
    assert (
        client.get(f"/api/scans/{OLD}/cloud.ply").content
        == (data / "scans" / OLD / "cloud.ply").read_bytes()
    )
    assert client.get(f"/api/scans/{OLD}/view.jpg").status_code == 200
    r = client.get(f"/api/scans/{NEW}/recording.mcap")
    assert r.status_code == 200 and len(r.content) == 2 * MB


def test_state_gives_the_data_dirs_size_and_free_space(client, disk_console) -> None:
    _, data, results = disk_console
    disk = _disk_once(client, 2 * MB)
    note = (data / "scans" / OLD / "recording.removed.json").stat().st_size
    assert disk["data_dir"] == str(data)
    assert disk["used_bytes"] == results + 2 * MB + note
    assert disk["budget_bytes"] == BUDGET_MB * MB and disk["min_free_bytes"] == FLOOR_MB * MB
    # Others share the disk: its free space moves a little meanwhile.
    assert disk["free_bytes"] == pytest.approx(shutil.disk_usage(data).free, abs=500 * MB)
    assert disk["low"] is True


def test_telemetry_carries_the_disk(disk_console) -> None:
    console, data, _ = disk_console
    with connect(f"{console.ws_url}?token={TOKEN}") as ws:
        deadline = time.monotonic() + 30
        while True:
            message = ws.recv(timeout=30)
            if isinstance(message, str) and (event := json.loads(message))["type"] == "telemetry":
                break
            assert time.monotonic() < deadline, "no telemetry"
    assert event["disk"]["data_dir"] == str(data) and event["disk"]["low"] is True
    assert event["disk"]["budget_bytes"] == BUDGET_MB * MB


def test_below_the_free_space_floor_a_scan_runs_without_a_recording_and_says_why(
    client, disk_console
) -> None:
    _, data, _ = disk_console
    assert client.post("/api/sim/reset", json={"seed": 5, "scene": "amphora"}).status_code == 200
    r = client.post("/api/scans", json={"speed": 0.2})
    assert r.status_code == 202, r.text
    scan_id = r.json()["id"]
    deadline = time.monotonic() + 300
    while (scan := client.get(f"/api/scans/{scan_id}").json())["status"] == "running":
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.2)
    assert scan["status"] == "done", scan["error"]
    assert scan["points"] > 100
    assert scan["recording"] is None
    assert (
        scan["error"].startswith("recording off: only ")
        and "recording.min_free_mb = 1000000000" in scan["error"]
    )
    assert not (data / "scans" / scan_id / "recording.mcap").exists()
    assert (data / "scans" / scan_id / "cloud.ply").is_file()
    r = client.get(f"/api/scans/{scan_id}/recording.mcap")
    assert r.status_code == 404 and "recording.min_free_mb" in r.json()["error"]["message"]

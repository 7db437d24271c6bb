"""kill -9 mid-scan: `python -m server serve` (sim, 320x240, unpaced) as a child process, a scan
started through the REST API, the process killed, then restarted on the same data dir: the
scan is listed as failed (interrupted), and its recording holds what was recorded up to a
second before the kill, every message decoding as its ROS 2 type."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
from mcap.reader import make_reader

from server.drivers.zenoh.launch import ChildProcess
from server.recording import TOPICS, Recording, is_complete
from server.recording import _messages as msg

TOKEN = "kill-test"
CONFIG_TOML = """
[server]
viser_port = 0
[camera]
width = 320
height = 240
[sim]
realtime = false
"""
TYPES = {t.name: t.msgtype for t in TOPICS}


def _console(tmp: Path) -> ChildProcess:
    return ChildProcess(
        [
            "serve",
            "--config",
            str(tmp / "config.toml"),
            "--port",
            "0",
            "--data-dir",
            str(tmp / "data"),
        ],
        r"console at (?P<url>http://[^/\s]+)/",
        log_path=tmp / "console.log",
        env={"SEAGRASP_TOKEN": TOKEN},
    )


def _client(url: str) -> httpx.Client:
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0)


def _get(api: httpx.Client, path: str) -> Any:
    r = api.get(path)
    assert r.status_code == 200, r.text
    return r.json()


def _processed_frames(path: Path) -> int:
    return sum(1 for _ in Recording(path).messages(["/seagrasp/scan/joints"]))


def test_kill_9_mid_scan_keeps_the_scan_and_its_recording(tmp_path) -> None:
    (tmp_path / "config.toml").write_text(CONFIG_TOML)
    console = _console(tmp_path)
    try:
        with _client(console.start().group("url")) as api:
            r = api.post("/api/scans", json={"speed": 0.1})
            assert r.status_code == 202, r.text
            scan_id = r.json()["id"]
            deadline = time.monotonic() + 120
            while (scan := _get(api, f"/api/scans/{scan_id}"))["frames"] < 15:
                assert scan["status"] == "running", (
                    f"{scan['status']}: {scan['error']}\n{console.log_tail()}"
                )
                assert time.monotonic() < deadline, console.log_tail()
                time.sleep(0.1)
            frames_before = scan["frames"]
            time.sleep(1.2)  # what was processed more than a second before the kill is on disk
            scan = _get(api, f"/api/scans/{scan_id}")
            assert scan["status"] == "running" and scan["progress"] < 0.9, (
                "the scan ended before the kill"
            )
        console.kill()
    finally:
        console.stop()
    path = tmp_path / "data" / "scans" / scan_id / "recording.mcap"
    assert not is_complete(path)
    cut = Recording(path)
    kept = sum(1 for _ in cut.messages(["/seagrasp/scan/joints"]))
    assert cut.truncated  # read up to where the kill left it, without an error
    assert kept >= frames_before, (
        f"{kept} frames on disk, {frames_before} processed 1.2 s before the kill"
    )

    # Restarted on the same data dir: listed, failed, interrupted, with its recording.
    console = _console(tmp_path)
    try:
        with _client(console.start().group("url")) as api:
            scans = {s["id"]: s for s in _get(api, "/api/scans")}
            scan = scans[scan_id]
            assert scan["status"] == "failed" and scan["error"].startswith("interrupted"), scan
            assert scan["recording"] == f"/api/scans/{scan_id}/recording.mcap"
            deadline = time.monotonic() + 60
            while not is_complete(path):  # repaired at start-up, in the background
                assert time.monotonic() < deadline, "the recording was not repaired"
                time.sleep(0.1)
            r = api.get(scan["recording"])
            assert r.status_code == 200
    finally:
        console.stop()
    download = tmp_path / "download.mcap"
    download.write_bytes(r.content)
    assert _processed_frames(download) == kept
    with open(download, "rb") as fh:
        reader = make_reader(fh)
        topics = set()
        for schema, channel, message in reader.iter_messages():
            decoded = msg.TYPESTORE.deserialize_cdr(message.data, schema.name)
            assert decoded.__msgtype__ == TYPES[channel.topic]
            topics.add(channel.topic)
    assert {
        "/camera/image_raw/compressed",
        "/joint_states",
        "/odometry",
        "/seagrasp/scan/meta",
        "/seagrasp/scan/peaks",
    } <= topics
    assert "/seagrasp/scan/status" not in topics  # it never ended
    first = next(Recording(download).messages(["/camera/image_raw/compressed"]))
    assert msg.decode_image(first.data)[3].shape == (240, 320, 3)

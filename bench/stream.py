"""Streaming latency on loopback: a frame ready on the server -> its JPEG at a websocket client.

Starts `python -m server serve` (sim driver, default config: 640x480 at 15 fps, real time) on
a free loopback port, connects a websocket client and, for every frame, takes the client's
receive time of the JPEG minus the frame event's `wall_s` (the server's wall clock when its
streamer got the frame from the driver, before JPEG encoding; the driver stamps frames in
robot time only, so the render itself is not in the figure). The same measure is then taken
again with a second client connected that never reads (stalled), as the peer. Also printed:
the sim's real-time factor, frames delivered vs rendered, JPEG size and encoding time.

The figures go to bench/RESULTS.md, section "## Streaming (bench/stream.py)".

    .venv/bin/python bench/stream.py [--seconds 15] [--no-write]
"""

from __future__ import annotations

import argparse
import base64
import datetime
import json
import os
import secrets
import socket
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import httpx
import numpy as np
from results import machine, start_console, write_section  # noqa: E402  (bench/ is on sys.path)
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "RESULTS.md"
SECTION = "## Streaming (bench/stream.py)"
GOAL_P95_MS = 100.0


@dataclass(frozen=True)
class Run:
    latencies_ms: list[float]
    seqs: list[int]
    jpeg_bytes: list[int]
    wall_s: float
    robot_s: float

    @property
    def p50(self) -> float:
        return statistics.median(self.latencies_ms)

    @property
    def p95(self) -> float:
        return float(np.percentile(self.latencies_ms, 95))

    @property
    def fps(self) -> float:
        return len(self.seqs) / self.wall_s

    @property
    def delivered(self) -> float:
        """Frames received / frames the sim rendered in the same span."""
        return len(self.seqs) / (self.seqs[-1] - self.seqs[0] + 1)

    @property
    def rtf(self) -> float:
        return self.robot_s / self.wall_s


def robot_time(base: str, token: str) -> float:
    r = httpx.get(f"{base}/api/state", headers={"Authorization": f"Bearer {token}"}, timeout=10)
    return float(r.json()["robot_time_s"])


def measure(base: str, token: str, seconds: float) -> Run:
    latencies, seqs, sizes = [], [], []
    ws_url = base.replace("http://", "ws://") + f"/ws?token={token}"
    with connect(ws_url, max_size=None, open_timeout=10) as ws:
        t0_robot, t0 = robot_time(base, token), time.monotonic()
        event: dict | None = None
        while time.monotonic() - t0 < seconds:
            message = ws.recv(timeout=5)
            if isinstance(message, bytes):
                received_s = time.time()
                assert event is not None
                latencies.append(1000.0 * (received_s - event["wall_s"]))
                seqs.append(event["seq"])
                sizes.append(len(message))
                event = None
            elif (parsed := json.loads(message))["type"] == "frame":
                event = parsed
        wall_s = time.monotonic() - t0
        robot_s = robot_time(base, token) - t0_robot
    return Run(latencies, seqs, sizes, wall_s, robot_s)


def stalled_client(base: str, token: str) -> socket.socket:
    """Upgrade to a websocket, then never read (with a tiny receive window)."""
    host, port = base.removeprefix("http://").rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws?token={token} HTTP/1.1\r\nHost: {host}:{port}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


def encode_ms(base: str, token: str, quality: int, repeats: int = 50) -> float:
    """Median time to encode the console's current frame once, as the streamer does."""
    jpeg = httpx.get(
        f"{base}/api/camera/frame.jpg", headers={"Authorization": f"Bearer {token}"}, timeout=10
    ).content
    rgb = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        cv2.imencode(
            ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        times.append(1000.0 * (time.perf_counter() - t))
    return statistics.median(times)


def report(alone: Run, stalled: Run, enc_ms: float, width: int, height: int, seconds: float) -> str:
    rows = [("one client", alone), ("one client + one stalled client", stalled)]
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today().isoformat()}.",
        f"Sim at {width}x{height}, real time; {seconds:.0f} s per case, loopback, "
        "server in its own process (`python -m server serve`).",
        "Latency: from the frame being ready on the server (the streamer's `wall_s`, before JPEG "
        "encoding) to the JPEG received by the client; the render itself is not included.",
        "",
        "| case | frames | p50 latency [ms] | p95 latency [ms] | max [ms] | fps received "
        "| delivered / rendered | real-time factor |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, run in rows:
        lines.append(
            f"| {name} | {len(run.seqs)} | {run.p50:.1f} | {run.p95:.1f} | "
            f"{max(run.latencies_ms):.1f} | {run.fps:.1f} | {run.delivered:.3f} | {run.rtf:.2f} |"
        )
    lines += [
        "",
        f"JPEG: {statistics.mean(alone.jpeg_bytes) / 1024:.1f} KiB per frame on average; "
        f"encoding one {width}x{height} frame takes {enc_ms:.1f} ms (median, once per frame "
        "for all clients).",
        f"Goal p95 <= {GOAL_P95_MS:.0f} ms: {'met' if alone.p95 <= GOAL_P95_MS else 'NOT met'} "
        f"(with a stalled client: {'met' if stalled.p95 <= GOAL_P95_MS else 'NOT met'}).",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="measuring time per case [s]")
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    args = parser.parse_args()

    sys.path.insert(0, str(ROOT))
    from server.config import load_config

    config = load_config()
    token = secrets.token_urlsafe(16)
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = start_console(token, Path(tmp) / "console.log")
        try:
            measure(base, token, 3.0)  # warm-up: first frames, caches, RTF window
            alone = measure(base, token, args.seconds)
            stall = stalled_client(base, token)
            try:
                time.sleep(3.0)  # let its socket buffers fill up
                stalled = measure(base, token, args.seconds)
            finally:
                stall.close()
            enc_ms = encode_ms(base, token, config.camera.jpeg_quality)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    text = report(alone, stalled, enc_ms, config.camera.width, config.camera.height, args.seconds)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
        print(f"written to {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

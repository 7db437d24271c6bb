"""The live websocket: JPEG frames after their `frame` events, telemetry, and slow clients."""

from __future__ import annotations

import base64
import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from urllib.parse import urlsplit

import cv2
import httpx
import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from server.config import Config

from .live import AUTH, TOKEN, Console, running_console


@dataclass
class Received:
    frames: list[tuple[dict, bytes]]  # (frame event, JPEG) in arrival order
    telemetry: list[dict]
    others: list[dict]


def receive(ws: ClientConnection, duration_s: float) -> Received:
    """Everything the console sends in `duration_s` of wall time, paired up."""
    out = Received([], [], [])
    pending: dict | None = None
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            message = ws.recv(timeout=left)
        except TimeoutError:
            break
        if isinstance(message, bytes):
            assert pending is not None, "a binary message without its frame event"
            out.frames.append((pending, message))
            pending = None
            continue
        assert pending is None, "a text event between a frame event and its JPEG"
        event = json.loads(message)
        if event["type"] == "frame":
            pending = event
        elif event["type"] == "telemetry":
            out.telemetry.append(event)
        else:
            out.others.append(event)
    return out


@contextmanager
def live_socket(console: Console) -> Iterator[ClientConnection]:
    with connect(f"{console.ws_url}?token={TOKEN}", open_timeout=10, max_size=None) as ws:
        yield ws


@contextmanager
def stalled_client(console: Console) -> Iterator[socket.socket]:
    """A websocket client that upgrades, then never reads (and offers a tiny receive window)."""
    url = urlsplit(console.base_url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((url.hostname, url.port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws?token={TOKEN} HTTP/1.1\r\nHost: {url.netloc}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    try:
        yield sock
    finally:
        sock.close()


def test_frames_follow_their_events_with_increasing_seq(console: Console) -> None:
    with live_socket(console) as ws:
        got = receive(ws, 2.0)
    assert len(got.frames) >= 5, "fewer than 5 frames in 2 s"
    seqs = [event["seq"] for event, _ in got.frames]
    stamps = [event["stamp_s"] for event, _ in got.frames]
    assert seqs == sorted(set(seqs))
    assert stamps == sorted(stamps)
    for event, jpeg in got.frames:
        assert set(event) == {"type", "seq", "stamp_s", "width", "height", "wall_s"}
        assert (event["width"], event["height"]) == (160, 120)
        assert jpeg.startswith(b"\xff\xd8"), "not a JPEG"
    image = cv2.imdecode(np.frombuffer(got.frames[-1][1], np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape == (120, 160, 3)


def test_telemetry_at_10_hz_or_more(console: Console, api: httpx.Client) -> None:
    with live_socket(console) as ws:
        got = receive(ws, 2.0)
    # Configured at 20 Hz: half of that is the contract's floor.
    assert len(got.telemetry) >= 20, f"{len(got.telemetry)} telemetry events in 2 s"
    state_keys = set(api.get("/api/state").json())
    assert all(set(t) == state_keys | {"type"} for t in got.telemetry)
    times = [t["robot_time_s"] for t in got.telemetry]
    assert times == sorted(times) and times[-1] > times[0]


# Messages (frames and telemetry) replaced unsent that show a client is stuck, not just slow once.
STALLED_DROPS = 10


@pytest.fixture(scope="module")
def busy_console(config: Config) -> Iterator[Console]:
    """A console at 320x240: big enough frames that a stalled client's socket buffers fill up
    in seconds (at 160x120 that takes some 25 s)."""
    with running_console(config.replace(**{"camera.width": 320, "camera.height": 240})) as console:
        yield console


def test_a_stalled_client_slows_neither_the_robot_nor_other_clients(busy_console: Console) -> None:
    stream = busy_console.app.state.stream
    with (
        stalled_client(busy_console),
        httpx.Client(base_url=busy_console.base_url, headers=AUTH, timeout=30) as api,
    ):
        (stalled,) = stream.outboxes
        # Its kernel buffers grow for a while (~10 s here); a stall is drops that keep coming,
        # not one send that waited once.
        deadline = time.monotonic() + 40.0
        while stalled.dropped < STALLED_DROPS:
            assert time.monotonic() < deadline, "the stalled client never stalled: nothing tested"
            time.sleep(0.2)
        dropped_before = stalled.dropped
        with live_socket(busy_console) as ws:
            t0, wall0 = api.get("/api/state").json()["robot_time_s"], time.monotonic()
            got = receive(ws, 3.0)
            robot_s = api.get("/api/state").json()["robot_time_s"] - t0
            wall_s = time.monotonic() - wall0
        assert stalled.dropped - dropped_before >= STALLED_DROPS, "the stalled client got unstuck"
    # The sim kept its pace (real time when alone) ...
    assert robot_s > 0.7 * wall_s, f"robot time {robot_s:.2f} s in {wall_s:.2f} s of wall time"
    # ... and the client that reads got the frames it rendered, and telemetry.
    seqs = [event["seq"] for event, _ in got.frames]
    assert len(seqs) >= 0.9 * (seqs[-1] - seqs[0] + 1), (
        f"frames missing for a reading client: {seqs}"
    )
    fps = busy_console.app.state.config.camera.fps
    assert len(seqs) >= 0.7 * fps * robot_s, f"{len(seqs)} frames in {robot_s:.2f} s of robot time"
    assert len(got.telemetry) >= 30

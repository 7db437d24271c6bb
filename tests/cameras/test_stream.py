"""The OpenCV stream camera on a video file the test writes: paced, newest frame only,
stamped on arrival minus the latency offset, looping, and clear errors."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from server.cameras import StreamCamera
from server.errors import DriverError

FPS = 20.0
N_FRAMES = 20


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 s of 160x120 MJPG: frame i is uniformly grey at 10 * i."""
    path = tmp_path_factory.mktemp("video") / "dive.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (160, 120))
    assert writer.isOpened()
    for i in range(N_FRAMES):
        writer.write(np.full((120, 160, 3), 10 * i, np.uint8))
    writer.release()
    return path


def _index(rgb: np.ndarray) -> int:
    return round(float(rgb.mean()) / 10.0)


def test_frames_arrive_at_the_file_rate_stamped_on_arrival(video: Path) -> None:
    arrivals: list[tuple[float, float, int]] = []
    cam = StreamCamera(
        str(video),
        latency_s=0.15,
        on_frame=lambda f: arrivals.append((time.time(), f.stamp_s, _index(f.rgb))),
    )
    with cam:
        time.sleep(1.0)
    assert cam.is_file
    # Played like a live camera: about FPS frames in 1 s, not the whole file at once.
    assert 0.6 * FPS <= len(arrivals) <= 1.4 * FPS
    for wall_s, stamp_s, _ in arrivals:
        assert stamp_s == pytest.approx(wall_s - 0.15, abs=0.02)
    indices = [i for _, _, i in arrivals]
    assert indices[:5] == [0, 1, 2, 3, 4]


def test_a_late_reader_gets_the_newest_frame_not_a_backlog(video: Path) -> None:
    with StreamCamera(str(video)) as cam:
        time.sleep(0.6)  # nobody reads for a while
        frame = cam.latest()
        assert frame is not None
        # The newest frame is recent, and the next one is the file's next (no old backlog).
        assert time.time() - frame.stamp_s < 2.0 / FPS
        nxt = cam.wait(frame.seq, 1.0)
        assert nxt is not None and nxt.seq == frame.seq + 1
        assert _index(nxt.rgb) == (_index(frame.rgb) + 1) % N_FRAMES


def test_a_file_loops_like_a_live_camera(video: Path) -> None:
    with StreamCamera(str(video)) as cam:
        time.sleep(N_FRAMES / FPS + 0.4)
        frame = cam.latest()
        assert frame is not None and frame.seq > N_FRAMES
        assert _index(frame.rgb) < N_FRAMES // 2


def test_a_source_that_cannot_open_is_a_driver_error(tmp_path: Path) -> None:
    with pytest.raises(DriverError, match="cannot open camera source"):
        StreamCamera(str(tmp_path / "missing.avi")).open(timeout_s=1.0)
    with pytest.raises(DriverError, match="camera.source is empty"):
        StreamCamera("")

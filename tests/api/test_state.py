"""State, camera intrinsics and the latest frame, against the running sim."""

from __future__ import annotations

import math
import time
from typing import get_args

import cv2
import httpx
import numpy as np

from server.config import Config
from server.events import Phase


def test_state_has_the_contract_fields(api: httpx.Client) -> None:
    s = api.get("/api/state").json()
    # The session's console is shared: an earlier module may have left a scan or a plan.
    assert s["phase"] in get_args(Phase)
    assert s["driver"] == {"kind": "sim", "connected": True}
    assert set(s["vehicle"]) == {"x", "y", "z", "roll", "pitch", "yaw"}
    # The robot package's joints, in its chain order (the ARM 5E's, without its mimic finger).
    assert list(s["joints"]) == ["Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"]
    assert all(math.isfinite(v) for v in [*s["vehicle"].values(), *s["joints"].values()])
    assert s["real_time_factor"] > 0


def test_robot_time_advances(api: httpx.Client) -> None:
    t0 = api.get("/api/state").json()["robot_time_s"]
    deadline = time.monotonic() + 30.0
    while api.get("/api/state").json()["robot_time_s"] <= t0:
        assert time.monotonic() < deadline, "the robot's clock stands still"
        time.sleep(0.05)


def test_camera_intrinsics_match_the_config(api: httpx.Client, config: Config) -> None:
    cam = api.get("/api/camera").json()
    c = config.camera
    assert (cam["width"], cam["height"]) == (160, 120)
    assert cam["fx"] == c.fx and cam["fy"] == c.fy and cam["cx"] == c.cx and cam["cy"] == c.cy
    assert cam["distortion"] == [0.0] * 5


def test_frame_jpg_decodes_to_the_configured_size(api: httpx.Client) -> None:
    r = api.get("/api/camera/frame.jpg")
    assert r.status_code == 200
    assert r.headers["content-type"] == "image/jpeg"
    image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape == (120, 160, 3)
    assert image.std() > 1.0, "a blank frame"
    assert int(r.headers["x-frame-seq"]) >= 1

"""The sim-only routes: deterministic reset, truth, pushes and station keeping."""

from __future__ import annotations

import time

import httpx

from .live import after_robot_time


def frames_after_reset(
    api: httpx.Client, seed: int, scene: str, window_s: float = 2.0
) -> dict[float, bytes]:
    """JPEG by robot time [s] of the frames seen in the first `window_s` of robot time after a
    reset, via frame.jpg."""
    r = api.post("/api/sim/reset", json={"seed": seed, "scene": scene})
    assert r.status_code == 200, r.text
    assert r.json() == {"seed": seed, "scene": scene}
    frames: dict[float, bytes] = {}
    deadline = time.monotonic() + 60.0
    while not frames or max(frames) < window_s:
        assert time.monotonic() < deadline, "the sim's clock did not run after the reset"
        f = api.get("/api/camera/frame.jpg")
        frames[float(f.headers["x-frame-stamp-s"])] = f.content
        time.sleep(0.01)
    return frames


def test_reset_with_the_same_seed_gives_the_same_frames(api: httpx.Client) -> None:
    a = frames_after_reset(api, 7, "urchin")
    b = frames_after_reset(api, 7, "urchin")
    other = frames_after_reset(api, 8, "urchin")
    common = sorted(set(a) & set(b) & set(other))
    assert len(common) >= 3, f"too few frames at common robot times: {common}"
    assert min(common) < 1.0, "the frames are not from just after the reset"
    for t in common:
        assert a[t] == b[t], f"frame at robot time {t} s differs between equal resets"
    assert any(a[t] != other[t] for t in common), "a different seed gave the same frames"


def test_truth_lists_the_scene_object(api: httpx.Client) -> None:
    api.post("/api/sim/reset", json={"seed": 3, "scene": "amphora"})
    truth = api.get("/api/sim/truth").json()
    assert set(truth["vehicle"]) == {"x", "y", "z", "roll", "pitch", "yaw"}
    assert isinstance(truth["floor_z"], float)
    (obj,) = truth["objects"]
    assert obj["name"] == "amphora"
    assert len(obj["position"]) == 3 and len(obj["quaternion_wxyz"]) == 4
    vertices, faces = obj["mesh"]["vertices"], obj["mesh"]["faces"]
    assert len(vertices) > 100 and all(len(v) == 3 for v in vertices)
    assert max(i for face in faces for i in face) < len(vertices)


def test_disturb_pushes_the_vehicle(api: httpx.Client) -> None:
    api.post("/api/sim/reset", json={"seed": 3, "scene": "amphora"})
    assert api.post("/api/sim/station_keeping", json={"enabled": False}).json() == {
        "enabled": False
    }
    x0 = api.get("/api/sim/truth").json()["vehicle"]["x"]
    body = {"force_N": [200.0, 0.0, 0.0], "torque_z_Nm": 0.0, "duration_s": 1.0}
    assert api.post("/api/sim/disturb", json=body).json() == body
    after_robot_time(api, 1.5)
    x1 = api.get("/api/sim/truth").json()["vehicle"]["x"]
    assert api.post("/api/sim/station_keeping", json={"enabled": True}).json() == {"enabled": True}
    assert x1 - x0 > 0.02, f"a 200 N push along +x moved the vehicle {x1 - x0:+.3f} m"

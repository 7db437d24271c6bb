"""The scan status's `trajectory` and `trajectory_world` entries carry roll and pitch: those of
the dive's rolling and pitching vehicle (against the sim's truth at the scan's first frame),
exactly 0 for the ideal world's level one."""

from __future__ import annotations

import math
import time

import httpx
import numpy as np

KEYS = {"t", "x", "y", "z", "roll", "pitch", "yaw"}


def _scan(api: httpx.Client) -> dict:
    r = api.post("/api/scans", json={"speed": 0.3})
    assert r.status_code == 202, r.text
    path = f"/api/scans/{r.json()['id']}"
    deadline = time.monotonic() + 300
    while (scan := api.get(path).json())["status"] == "running":
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.1)
    assert scan["status"] == "done", scan["error"]
    return scan


def test_a_dive_scans_trajectory_rolls_and_pitches_and_a_level_ones_does_not(
    api: httpx.Client,
) -> None:
    try:
        reset = {"seed": 1, "scene": "amphora", "realism": "dive"}
        assert api.post("/api/sim/reset", json=reset).status_code == 200
        scan = _scan(api)
        assert len(scan["trajectory"]) == len(scan["trajectory_world"]) > 10
        assert all(set(e) == KEYS for e in scan["trajectory"] + scan["trajectory_world"])
        tilt = [math.hypot(e["roll"], e["pitch"]) for e in scan["trajectory"]]
        assert max(tilt) > math.radians(0.2)  # the camera's own swing since the start
        # The vehicle at the first frame, as the IMU has it, against the truth there.
        truth = api.get(f"/api/sim/truth/scans/{scan['id']}").json()["vehicle"]
        first = scan["trajectory_world"][0]
        assert first["t"] == scan["started_robot_s"]
        for key in ("roll", "pitch"):
            assert abs(first[key] - truth[key]) < math.radians(0.2), key
        # And the rotation of WMC0 is a tilted camera's, as the truth's is.
        T = np.array(scan["T_world_camera"])
        T_true = np.array(api.get(f"/api/sim/truth/scans/{scan['id']}").json()["T_world_camera"])
        axis_error = math.degrees(math.acos(min(1.0, float(T[:3, 2] @ T_true[:3, 2]))))
        assert axis_error < 0.2
    finally:
        assert (
            api.post(
                "/api/sim/reset", json={"seed": 1, "scene": "amphora", "realism": "ideal"}
            ).status_code
            == 200
        )
    scan = _scan(api)
    assert all(set(e) == KEYS for e in scan["trajectory"] + scan["trajectory_world"])
    assert all(e["roll"] == 0.0 and e["pitch"] == 0.0 for e in scan["trajectory"])

"""`POST /api/scans` with `roi_object`: the 202 reply and the status carry the planned sweep,
the scan runs it, and its cloud reaches every column of the marked box; a bad box is a 422
naming it."""

from __future__ import annotations

import io
import time

import httpx
import numpy as np
import pytest
from plyfile import PlyData

# Around the amphora at seed 3 on the 160x120 console (pixels of K).
BOX = [55, 30, 70, 60]


def _wait_ended(api: httpx.Client, scan_id: str, timeout_s: float = 300.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (scan := api.get(f"/api/scans/{scan_id}").json())["status"] == "running":
        assert time.monotonic() < deadline, f"scan {scan_id} still running"
        time.sleep(0.1)
    return scan


def test_a_scan_over_a_marked_box_reports_and_runs_its_planned_sweep(api: httpx.Client) -> None:
    assert api.post("/api/sim/reset", json={"seed": 3, "scene": "amphora"}).status_code == 200
    r = api.post("/api/scans", json={"roi_object": BOX, "speed": 0.3})
    assert r.status_code == 202, r.text
    reply = r.json()
    [planned] = reply["planned_sweeps"]
    assert set(planned) == {"vehicle_offset", "sweep_from", "sweep_to", "speed", "reason"}
    assert planned["vehicle_offset"] == {"x": 0.0, "y": 0.0, "yaw": 0.0}
    assert planned["speed"] == 0.3  # as given
    assert "12 px outside columns 55-124 of the marked box" in planned["reason"]
    assert "the speed as given" in planned["reason"]
    # Not the config's range: the box's.
    assert (planned["sweep_from"], planned["sweep_to"]) != (0.95, 2.0)
    scan = _wait_ended(api, reply["id"])
    assert scan["status"] == "done", scan["error"]
    assert scan["roi_object"] == BOX
    assert scan["planned_sweeps"] == reply["planned_sweeps"]
    assert scan["params"]["sweep_from"] == planned["sweep_from"]
    assert scan["params"]["sweep_to"] == planned["sweep_to"]
    # The cloud, projected into the scan's view, fills the box.
    K = np.array(api.get("/api/robot").json()["camera"]["K"])
    cloud = api.get(f"/api/scans/{reply['id']}/cloud.ply")
    assert cloud.status_code == 200
    v = PlyData.read(io.BytesIO(cloud.content))["vertex"]
    world = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
    T = np.linalg.inv(np.array(scan["T_world_camera"]))
    cam = world @ T[:3, :3].T + T[:3, 3]
    uv = (cam @ K.T)[:, :2] / cam[:, 2:3]
    x, y, w, h = BOX
    cells = {
        (int((u - x) // 10), int((r - y) // 10)) for u, r in uv if x <= u < x + w and y <= r < y + h
    }
    # Every 10-px band of its columns has points, and most of its 10x10 cells: those left
    # empty are the amphora's shadow from the laser (its far side, left in the view).
    assert {c for c, _ in cells} == set(range(w // 10))
    assert len(cells) >= 0.8 * (w // 10) * (h // 10)


def test_a_scan_without_a_box_reports_its_sweep_unplanned(api: httpx.Client) -> None:
    r = api.post("/api/scans", json={"speed": 0.3})
    assert r.status_code == 202, r.text
    sweep = {
        "vehicle_offset": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        "sweep_from": 0.95,
        "sweep_to": 2.0,
        "speed": 0.3,
        "reason": None,
    }
    assert r.json()["planned_sweeps"] == [sweep]
    scan_id = r.json()["id"]
    status = api.get(f"/api/scans/{scan_id}").json()
    assert status["roi_object"] is None and status["planned_sweeps"] == [sweep]
    assert api.post(f"/api/scans/{scan_id}/abort").status_code in (200, 202, 409)
    assert _wait_ended(api, scan_id)["status"] in ("aborted", "done")


@pytest.mark.parametrize(
    "box",
    [[150, 100, 20, 20], [0, 0, 10, 40], [-1, 0, 20, 20]],
)
def test_a_marked_box_not_inside_the_image_is_a_422_naming_it(
    api: httpx.Client, box: list[int]
) -> None:
    r = api.post("/api/scans", json={"roi_object": box})
    assert r.status_code == 422, r.text
    assert "roi_object" in r.text and "16x16" in r.text


def test_a_malformed_marked_box_is_a_422(api: httpx.Client) -> None:
    for bad in ([1, 2, 3], [1.5, 2, 30, 30], "box"):
        r = api.post("/api/scans", json={"roi_object": bad})
        assert r.status_code == 422, r.text
        assert "roi_object" in r.text

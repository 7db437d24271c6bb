"""`POST /api/abort` (whatever task runs) and the scan status's `trajectory_world`."""

from __future__ import annotations

import time

import httpx
import numpy as np

from .live import Console

CLIENT = {"X-Seagrasp-Client": "abort-test"}


def test_abort_with_nothing_running_is_409_and_audited(api: httpx.Client, console: Console) -> None:
    assert api.get("/api/state").json()["phase"] not in ("scanning", "executing")
    r = api.post("/api/abort", headers=CLIENT)
    assert r.status_code == 409, r.text
    assert "nothing to abort" in r.json()["error"]["message"]
    last = console.app.state.console.audit.entries()[-1]
    assert (
        last["command"] == "abort"
        and last["client"] == "abort-test"
        and last["result"].startswith("refused")
    )


def test_abort_ends_the_running_scan_and_names_it(api: httpx.Client, console: Console) -> None:
    r = api.post("/api/scans", json={"speed": 0.05})
    assert r.status_code == 202, r.text
    scan_id = r.json()["id"]
    # Abort once the sweep is under way (its first frames processed), not before it moved.
    deadline = time.monotonic() + 120
    while api.get(f"/api/scans/{scan_id}").json()["frames"] < 3:
        assert time.monotonic() < deadline, "the scan processed no frames"
        time.sleep(0.05)
    r = api.post("/api/abort", headers=CLIENT)
    assert r.status_code == 200, r.text
    assert r.json() == {"aborted": {"kind": "scan", "id": scan_id}}
    scan = api.get(f"/api/scans/{scan_id}").json()
    assert scan["status"] == "aborted"
    assert api.get("/api/state").json()["phase"] == "aborted"
    last = console.app.state.console.audit.entries()[-1]
    assert last == last | {
        "command": "abort",
        "client": "abort-test",
        "result": "aborted",
        "scan_id": scan_id,
    }
    # Nothing runs any more.
    assert api.post("/api/abort", headers=CLIENT).status_code == 409


def test_abort_needs_control(api: httpx.Client) -> None:
    other = {"X-Seagrasp-Client": "holder"}
    assert api.post("/api/control/take", headers=other).status_code == 200
    try:
        r = api.post("/api/abort", headers=CLIENT)
        assert r.status_code == 409 and "control" in r.json()["error"]["message"], r.text
    finally:
        api.post("/api/control/release", headers=other)


def test_trajectory_world_follows_the_navigation(api: httpx.Client) -> None:
    """The tracker's vehicle path in the world, against the navigation sampled meanwhile, while
    a push moves the vehicle by centimetres."""
    api.post("/api/sim/reset", json={"seed": 1, "scene": "amphora"})
    r = api.post("/api/scans", json={"speed": 0.15})
    assert r.status_code == 202, r.text
    path = f"/api/scans/{r.json()['id']}"
    body = {"force_N": [0.0, 10.0, 0.0], "torque_z_Nm": 0.0, "duration_s": 1.0}
    navigation: list[tuple[float, float, float, float]] = []
    pushed = False
    deadline = time.monotonic() + 300
    while (scan := api.get(path).json())["status"] == "running":
        state = api.get("/api/state").json()
        v = state["vehicle"]
        navigation.append((state["robot_time_s"], v["x"], v["y"], v["yaw"]))
        if not pushed and scan["frames"] > 5:
            assert api.post("/api/sim/disturb", json=body).status_code == 200
            pushed = True
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.05)
    assert scan["status"] == "done", scan["error"]
    world = scan["trajectory_world"]
    assert len(world) == len(scan["trajectory"]) > 10
    assert world[0]["t"] == scan["started_robot_s"]
    t = np.array([p["t"] for p in world])
    nav = np.array([n for n in navigation if t[0] <= n[0] <= t[-1]])
    assert len(nav) > 10
    moved = float(np.ptp(nav[:, 2]))
    assert moved > 0.01, f"the push moved the vehicle only {1e3 * moved:.1f} mm"
    for k, key in ((1, "x"), (2, "y")):
        err = np.interp(nav[:, 0], t, [p[key] for p in world]) - nav[:, k]
        assert float(np.sqrt(np.mean(err**2))) < 0.005, (
            f"{key}: rms {1e3 * np.sqrt(np.mean(err**2)):.1f} mm"
        )
    yaw_err = np.interp(nav[:, 0], t, [p["yaw"] for p in world]) - nav[:, 3]
    assert float(np.max(np.abs(yaw_err))) < 0.02
    # The list of scans carries it too.
    listed = next(s for s in api.get("/api/scans").json() if s["id"] == scan["id"])
    assert listed["trajectory_world"] == world

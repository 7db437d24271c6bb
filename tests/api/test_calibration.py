"""`/api/calibration/laser`: the laser's self-calibration as the API runs it (404 before any
attempt, 409 while a task runs, the phase `calibrating` entered and left, `POST /api/abort`
ending it, a failed attempt changing nothing, `DELETE` back to the kinematic model)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from server.config import load_config
from server.pipeline.laser_calibration import correction_transform

from .live import AUTH, Console, running_console

CLIENT = {"X-Seagrasp-Client": "calibration-test"}


def _wait_status(api: httpx.Client, deadline_s: float = 120.0) -> dict:
    deadline = time.monotonic() + deadline_s
    while (body := api.get("/api/calibration/laser").json())["status"] == "running":
        assert time.monotonic() < deadline, "the calibration never ended"
        time.sleep(0.05)
    return body


def test_no_calibration_is_404_and_delete_goes_back_to_the_model(
    api: httpx.Client, console: Console
) -> None:
    r = api.get("/api/calibration/laser")
    assert r.status_code == 404, r.text
    assert "no laser calibration yet" in r.json()["error"]["message"]
    assert api.delete("/api/calibration/laser", headers=CLIENT).status_code == 204
    kin = console.app.state.console.kinematics
    assert (kin.laser_correction == np.eye(4)).all()


def test_calibrating_is_a_phase_that_abort_ends_where_it_began(
    api: httpx.Client, console: Console
) -> None:
    before = api.get("/api/state").json()["phase"]
    r = api.post("/api/calibration/laser", headers=CLIENT)
    assert r.status_code == 202, r.text
    cal_id = r.json()["id"]
    assert api.get("/api/state").json()["phase"] == "calibrating"
    body = api.get("/api/calibration/laser").json()
    assert body["id"] == cal_id and body["status"] == "running" and body["in_use"] is False
    # One task at a time: no second calibration, no scan, no delete meanwhile.
    r = api.post("/api/calibration/laser", headers=CLIENT)
    assert r.status_code == 409 and "calibrating" in r.json()["error"]["message"], r.text
    assert api.post("/api/scans", json={}).status_code == 409
    r = api.delete("/api/calibration/laser", headers=CLIENT)
    assert r.status_code == 409 and "calibration runs" in r.json()["error"]["message"], r.text
    # Abort once the sweeps are under way (the robot's clock has moved on), not before.
    task = console.app.state.console._calibration
    deadline = time.monotonic() + 120
    while task.frames_processed < 3:
        assert time.monotonic() < deadline, "the calibration processed no frames"
        time.sleep(0.05)
    r = api.post("/api/abort", headers=CLIENT)
    assert r.status_code == 200, r.text
    assert r.json() == {"aborted": {"kind": "calibration", "id": cal_id}}
    body = _wait_status(api)
    assert body["status"] == "failed" and body["error"] == "aborted by the operator", body
    assert body["in_use"] is False and body["finished_utc"]
    assert set(body) == {
        "id",
        "status",
        "rotation_deg",
        "offset_m",
        "sigma",
        "residual_mm",
        "points",
        "error",
        "finished_utc",
        "in_use",
        "current",
    }
    assert body["current"] is None  # none was in use before: the kinematic model
    assert api.get("/api/state").json()["phase"] == before
    # A failed attempt changes nothing: the kinematic model is still the one in use.
    assert (console.app.state.console.kinematics.laser_correction == np.eye(4)).all()
    assert api.post("/api/abort", headers=CLIENT).status_code == 409


def test_calibrating_from_scans_names_what_is_wrong(api: httpx.Client) -> None:
    r = api.post("/api/calibration/laser", json={"scan_ids": ["nosuchscan"]}, headers=CLIENT)
    assert r.status_code == 404 and "nosuchscan" in r.json()["error"]["message"], r.text
    r = api.post("/api/calibration/laser", json={"scan_ids": "x"}, headers=CLIENT)
    assert r.status_code == 422, r.text
    r = api.post("/api/calibration/laser", json={"scans": []}, headers=CLIENT)
    assert r.status_code == 422 and "scans" in r.text, r.text


def test_a_calibration_from_scans_that_cannot_see_the_error_fails_and_changes_nothing(
    api: httpx.Client, console: Console
) -> None:
    """Two scans from the scan posture: one configuration, so the fit refuses them (or, as
    this console's vehicle drifts under the current, the sweeps' motion does first)."""
    ids = []
    for _ in range(2):
        r = api.post("/api/scans", json={"speed": 0.3})
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
        deadline = time.monotonic() + 300
        while (scan := api.get(f"/api/scans/{ids[-1]}").json())["status"] == "running":
            assert time.monotonic() < deadline, "the scan never ended"
            time.sleep(0.05)
        assert scan["status"] == "done", scan
        assert scan["laser_calibration"] is None  # none in use: the kinematic model
    r = api.post("/api/calibration/laser", json={"scan_ids": ids[:1]}, headers=CLIENT)
    assert r.status_code == 422 and "at least 2 scans" in r.json()["error"]["message"], r.text
    r = api.post("/api/calibration/laser", json={"scan_ids": ids}, headers=CLIENT)
    assert r.status_code == 202, r.text
    body = _wait_status(api, deadline_s=300.0)
    assert body["id"] == r.json()["id"] and body["status"] == "failed", body
    assert any(why in body["error"] for why in ("unobservable", "overlap", "camera moved")), body
    assert body["in_use"] is False
    assert np.array_equal(console.app.state.console.kinematics.laser_correction, np.eye(4))
    assert api.get("/api/state").json()["phase"] == "scanned"  # no phase of its own


def test_calibrating_needs_an_operator(anon: httpx.Client) -> None:
    assert anon.post("/api/calibration/laser").status_code == 401
    assert anon.delete("/api/calibration/laser").status_code == 401


@pytest.fixture(scope="module")
def dive(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    """A console of its own on the dive sim: a laser mounted off its model, a still vehicle."""
    config = load_config().replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realism": "dive",
            "sim.lock_vehicle": True,
            # The lock is a landed vehicle: a hold's setpoints would move it.
            "calibration.vehicle": "landed",
            "sim.seed": 3,
            # Unpaced: the sim waits for the console, so the sweeps' frames do not depend on
            # how busy the machine is.
            "sim.realtime": False,
            # The default configurations, twice as fast: a shorter test. At this image size
            # the sweeps see dx to 0.4-0.75 mm (the served sim's frames vary with the
            # machine's load), about the default limit: this test is about the route and the
            # calibration going in use, so its limit is wider; the accuracy is the pipeline
            # test's and bench/calibration.py's.
            "calibration.speed": 0.1,
            "calibration.max_sigma_m": 0.0015,
            "server.viser_port": 0,
            "server.data_dir": str(tmp_path_factory.mktemp("calibration")),
        }
    )
    with running_console(config) as console:
        yield console


def test_a_calibration_on_the_dive_finds_the_mount_error_and_goes_in_use(dive: Console) -> None:
    with httpx.Client(base_url=dive.base_url, headers=AUTH, timeout=30.0) as api:
        assert api.get("/api/calibration/laser").status_code == 404
        truth = api.get("/api/sim/truth").json()["laser_mount_error"]
        r = api.post("/api/calibration/laser", headers=CLIENT)
        assert r.status_code == 202, r.text
        cal_id = r.json()["id"]
        assert api.get("/api/state").json()["phase"] == "calibrating"
        body = _wait_status(api, deadline_s=900.0)
        assert body["id"] == cal_id and body["status"] == "done", body["error"]
        assert body["error"] is None and body["in_use"] is True and body["finished_utc"]
        assert api.get("/api/state").json()["phase"] == "idle"
        # The observable part of the truth: the plane's tilts and its offset along its normal.
        E = correction_transform(truth["rotation_deg"], truth["offset_m"])
        n = E[:3, 0]
        rx, ry, rz = body["rotation_deg"]
        dx, dy, dz = body["offset_m"]
        assert rx == dy == dz == 0.0
        assert abs(ry - math.degrees(-math.asin(n[2]))) < 0.1, (body, truth)
        assert abs(rz - math.degrees(math.atan2(n[1], n[0]))) < 0.1, (body, truth)
        # dx is the weakly seen one (the plane's distance from the camera changes by a few per
        # cent across the arm's configurations): its standard deviation, which takes in how
        # far leaving each sweep out moves it, covers its noise but not a bias of about 1 mm
        # that these 320x240 sweeps leave (over eight runs: errors 0.1-1.7 mm, standard
        # deviations 0.23-0.86 mm), hence the 1.2 mm added; its accuracy goal is
        # bench/calibration.py's.
        dx_error_m = abs(dx - float(n @ E[:3, 3]) / float(n[0]))
        assert dx_error_m < 3.0 * body["sigma"]["dx_m"] + 0.0012, (dx_error_m, body, truth)
        assert set(body["sigma"]) == {"ry_deg", "rz_deg", "dx_m"}
        assert 0 < body["sigma"]["ry_deg"] < 0.05 and 0 < body["sigma"]["dx_m"] < 0.0015
        assert body["residual_mm"] > 0 and body["points"] > 1000
        # In use: stored for the robot, applied to the scans' kinematics.
        console = dive.app.state.console
        stored = console.calibrations.dir / "laser.json"
        assert json.loads(stored.read_text())["id"] == cal_id
        assert np.allclose(
            console.kinematics.laser_correction,
            correction_transform(body["rotation_deg"], body["offset_m"]),
        )
        assert body["current"] is None  # this one is in use
        assert console.laser_calibration_in_use() == {
            k: v for k, v in body.items() if k != "current"
        }
        # A failed attempt after it (aborted) leaves it in use, and says so as `current`.
        r = api.post("/api/calibration/laser", headers=CLIENT)
        assert r.status_code == 202, r.text
        assert api.post("/api/abort", headers=CLIENT).status_code == 200
        failed = _wait_status(api)
        assert failed["id"] == r.json()["id"] and failed["status"] == "failed", failed
        assert failed["in_use"] is False and failed["current"]["id"] == cal_id
        assert failed["current"]["in_use"] is True
        assert np.allclose(
            console.kinematics.laser_correction,
            correction_transform(body["rotation_deg"], body["offset_m"]),
        )
        # Back to the kinematic model.
        assert api.delete("/api/calibration/laser", headers=CLIENT).status_code == 204
        after = api.get("/api/calibration/laser").json()
        assert after["id"] == failed["id"] and after["in_use"] is False
        assert after["current"] is None
        assert not stored.exists()
        assert np.array_equal(console.kinematics.laser_correction, np.eye(4))

"""`POST /api/scans/{id}/suggestions` on a served console (the API tests' config, ideal sim, at
320x240 unpaced as the mission tests: 160x120 leaves too few points on an object to plan on):
every suggestion's clicks plan through `POST /api/grasps` into its grasp frame, 409 while its
scan runs, an aborted scan with points is planned on as the grasp route plans on it, viewers
may ask, and bad bodies name the field."""

from __future__ import annotations

import math
import secrets
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from server.config import Config
from server.operators import add_operator, operators_path, revoke_operator
from server.pipeline.transforms import quat_wxyz_to_matrix

from .live import AUTH, Console, running_console


@pytest.fixture(scope="module")
def console(config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    cfg = config.replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "server.data_dir": str(tmp_path_factory.mktemp("suggestions")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture
def api(console: Console) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=60.0) as client:
        yield client


def _wait(api: httpx.Client, scan_id: str, timeout_s: float = 240.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (scan := api.get(f"/api/scans/{scan_id}").json())["status"] == "running":
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.1)
    return scan


@pytest.fixture(scope="module")
def urchin_scan(console: Console) -> dict:
    """A finished scan of the urchin (seed 3), the console in `scanned`."""
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=60.0) as api:
        assert api.post("/api/sim/reset", json={"seed": 3, "scene": "urchin"}).status_code == 200
        # The default sweep speed: at 0.15 rad/s the urchin (dark, 25 px across at 320x240)
        # keeps about 40 points over the floor, too few for any candidate to plan.
        r = api.post("/api/scans", json={"speed": 0.1})
        assert r.status_code == 202, r.text
        scan = _wait(api, r.json()["id"])
        assert scan["status"] == "done", scan["error"]
        return scan


def _angle_deg(q1: list[float], q2: list[float]) -> float:
    R = quat_wxyz_to_matrix(q1).T @ quat_wxyz_to_matrix(q2)
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def test_each_suggestion_plans_into_its_grasp_through_the_grasp_route(
    api: httpx.Client, urchin_scan: dict
) -> None:
    sid = urchin_scan["id"]
    r = api.post(f"/api/scans/{sid}/suggestions", json={"k": 3})
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body) == {"suggestions", "reason"}
    got = body["suggestions"]
    assert body["reason"] is None and 1 <= len(got) <= 3, body
    fields = {"p1", "p2", "slab_width_m", "object_width_m", "score", "grasp", "why"}
    assert all(set(s) == fields for s in got)
    scores = [s["score"] for s in got]
    assert scores == sorted(scores, reverse=True) and all(0.0 <= x <= 1.0 for x in scores)
    for s in got:
        plan = api.post(
            "/api/grasps",
            json={"scan_id": sid, "p1": s["p1"], "p2": s["p2"], "width_m": s["slab_width_m"]},
        )
        assert plan.status_code == 201, plan.text
        g = plan.json()
        d = np.linalg.norm(np.subtract(g["grasp"]["position"], s["grasp"]["position"]))
        assert d < 1e-3, (g["grasp"], s["grasp"])
        assert _angle_deg(g["grasp"]["quaternion_wxyz"], s["grasp"]["quaternion_wxyz"]) < 1.0
        assert abs(g["object_width_m"] - s["object_width_m"]) < 1e-3
        assert len(s["why"]) > 20
    # Without a body: the default k, 5 at most, no fewer than were found for 3.
    again = api.post(f"/api/scans/{sid}/suggestions").json()["suggestions"]
    assert len(got) <= len(again) <= 5


def test_bad_requests_name_the_field_and_an_unknown_scan_is_404(
    api: httpx.Client, urchin_scan: dict
) -> None:
    sid = urchin_scan["id"]
    for body in ({"k": 0}, {"k": 21}, {"k": "5"}, {"k": 2.5}):
        r = api.post(f"/api/scans/{sid}/suggestions", json=body)
        assert r.status_code == 422 and "k" in r.json()["error"]["message"], (body, r.text)
    r = api.post(f"/api/scans/{sid}/suggestions", json={"kk": 3})
    assert r.status_code == 422 and "kk" in r.json()["error"]["message"]
    r = api.post("/api/scans/nope/suggestions", json={})
    assert r.status_code == 404 and "nope" in r.json()["error"]["message"]


@pytest.fixture
def viewer(console: Console) -> Iterator[str]:
    path = operators_path(console.app.state.config.server.data_dir)
    name = f"vic-{secrets.token_hex(3)}"
    token = add_operator(path, name, "viewer")
    try:
        yield token
    finally:
        revoke_operator(path, name)


def test_a_viewer_may_ask_for_suggestions(console: Console, viewer: str, urchin_scan: dict) -> None:
    # The operators file is re-read within a second.
    with httpx.Client(
        base_url=console.base_url, headers={"Authorization": f"Bearer {viewer}"}, timeout=60.0
    ) as v:
        deadline = time.monotonic() + 5.0
        while (
            r := v.post(f"/api/scans/{urchin_scan['id']}/suggestions", json={"k": 1})
        ).status_code == 401:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert r.status_code == 200, r.text
        assert len(r.json()["suggestions"]) == 1
        # Planning one is a command: a viewer's is refused.
        s = r.json()["suggestions"][0]
        plan = v.post(
            "/api/grasps", json={"scan_id": urchin_scan["id"], "p1": s["p1"], "p2": s["p2"]}
        )
        assert plan.status_code == 403


def test_409_while_the_scan_runs_then_an_aborted_scan_is_planned_on(
    api: httpx.Client, urchin_scan: dict
) -> None:
    r = api.post("/api/scans", json={"speed": 0.1})
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    try:
        r = api.post(f"/api/scans/{sid}/suggestions", json={})
        assert r.status_code == 409 and "running" in r.json()["error"]["message"], r.text
        # Wait for a few points (robot time: frames), then abort.
        deadline = time.monotonic() + 120.0
        while api.get(f"/api/scans/{sid}").json()["points"] < 200:
            assert time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        api.post(f"/api/scans/{sid}/abort")
    scan = _wait(api, sid)
    assert scan["status"] == "aborted" and scan["points"] > 0
    r = api.post(f"/api/scans/{sid}/suggestions", json={"k": 2})
    assert r.status_code == 200, r.text
    body = r.json()
    # What it suggests, the grasp route plans; when nothing, it says why.
    assert body["suggestions"] or body["reason"]
    for s in body["suggestions"]:
        plan = api.post(
            "/api/grasps",
            json={"scan_id": sid, "p1": s["p1"], "p2": s["p2"], "width_m": s["slab_width_m"]},
        )
        assert plan.status_code == 201, plan.text


def test_the_suggested_mission_example_lifts_the_object(
    console: Console, api: httpx.Client
) -> None:
    import os
    import subprocess
    import sys
    from pathlib import Path

    assert api.post("/api/sim/reset", json={"seed": 4, "scene": "sea_cucumber"}).status_code == 200
    script = Path(__file__).resolve().parents[2] / "examples" / "suggested_mission.py"
    out = subprocess.run(
        [sys.executable, str(script), "--url", console.base_url, "--token", "t", "--speed", "0.15"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ},
    )
    assert out.returncode == 0, out.stderr + out.stdout
    assert "1. score" in out.stdout and "the object is held and lifted" in out.stdout
    truth = api.get("/api/sim/truth").json()["objects"][0]
    assert truth["position"][2] > 0.08  # lifted (it lay on the floor)

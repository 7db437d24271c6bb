"""After a grasp, through the REST API on the sim (320x240, unpaced): a lift that cannot reach
`lift_m` in time ends held, not failed; the jaw's `holding` shows in the state; a scan waits
until the object is put down; place and release set it down and stow the arm, as a task that
abort and the e-stop end.

The lift timeout is set shorter than the lift takes: it stands in for a load heavy enough to
slow the lift (the sim's objects are not heavy enough to, on every run).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import httpx
import pytest

from server.config import Config
from tests.evaluation import grasped_point_rise

from .live import AUTH, Console, running_console
from .test_mission import _plan, _scan, _truth, _wait

# [s, robot time]: the vehicle's setpoint ramps at 0.1 m/s, so 0.15 m takes longer than this.
LIFT_TIMEOUT_S = 1.0
SLOW_LIFT = re.compile(r"^lifted (0\.\d\d) m of 0\.15 m \(slow: heavy load\)$")
STOW_ELBOW_RAD = 2.1
# Holding, the jaw stands near closed (-0.35 rad); open for the approach, well above this.
JAW_OPEN_ABOVE_RAD = 0.1


@pytest.fixture(scope="module")
def slow_console(config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    cfg = config.replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "execution.lift_timeout_s": LIFT_TIMEOUT_S,
            "server.data_dir": str(tmp_path_factory.mktemp("put-down")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture
def client(slow_console: Console) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=slow_console.base_url, headers=AUTH, timeout=60.0) as c:
        yield c


def _state(client: httpx.Client) -> dict:
    return client.get("/api/state").json()


def _until_phase(client: httpx.Client, phases: tuple[str, ...], timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (state := _state(client))["phase"] not in phases:
        assert time.monotonic() < deadline, f"phase still {state['phase']}"
        time.sleep(0.1)
    return state


def _grasp(client: httpx.Client, scene: str, seed: int, slow: bool) -> tuple[dict, int, object]:
    """A mission whose lift runs out of time: it ends succeeded, the object held and up; `slow`:
    short of `lift_m` (the heavy amphora), which `step` says."""
    assert client.post("/api/sim/reset", json={"seed": seed, "scene": scene}).status_code == 200
    scan = _scan(client, speed=0.1)
    assert scan["status"] == "done", scan["error"]
    before = _truth(client)
    plan, part = _plan(client, scan, scene)
    assert client.post(f"/api/grasps/{plan['id']}/approve").status_code == 202
    done = _wait(client, f"/api/grasps/{plan['id']}", ("succeeded", "failed", "aborted"))
    assert done["status"] == "succeeded", done["error"]
    lifted = [s for s in done["steps"] if s["step"] == "lifted"][-1]
    assert lifted["rise_m"] >= 0.02
    if slow:
        m = SLOW_LIFT.match(done["step"])
        assert m, done["step"]
        assert lifted["slow"] and float(m.group(1)) == pytest.approx(lifted["rise_m"], abs=0.006)
        assert lifted["rise_m"] < 0.14
    state = _state(client)
    assert state["phase"] == "succeeded" and state["holding"] is True
    assert grasped_point_rise(before, _truth(client), part) > 0.02  # truly up, and held
    return done, part, before


def test_a_slow_lift_holds_then_place_back_sets_the_object_down(
    client: httpx.Client, slow_console: Console
) -> None:
    grasp, part, before = _grasp(client, "amphora", 5, slow=True)
    gid = grasp["id"]

    # The held object hides the floor: no scan until it is put down, and the reason says how.
    r = client.post("/api/scans", json={"speed": 0.3})
    assert r.status_code == 409, r.text
    message = r.json()["error"]["message"]
    assert "the jaw holds an object" in message and f"POST /api/grasps/{gid}/place" in message
    assert "open the jaw" in message
    assert len(client.get("/api/scans").json()) == 1  # nothing started
    # Bad requests name what was wrong.
    r = client.post(f"/api/grasps/{gid}/place", json={"mode": "drop"})
    assert r.status_code == 422 and "mode" in r.json()["error"]["message"]
    assert client.post("/api/grasps/nope/place").status_code == 404

    # Abort ends a put-down at once; the jaw keeps its grip.
    r = client.post(f"/api/grasps/{gid}/place")
    assert r.status_code == 202 and r.json()["status"] == "executing", r.text
    assert _state(client)["phase"] == "executing"
    assert client.post(f"/api/grasps/{gid}/place").status_code == 409  # one task at a time
    r = client.post(f"/api/grasps/{gid}/abort")
    assert r.status_code == 200 and r.json()["status"] == "aborted", r.text
    state = _state(client)
    assert state["phase"] == "aborted" and state["holding"] is True

    # So does the e-stop; cleared, the put-down may start again.
    assert client.post(f"/api/grasps/{gid}/place", json={"mode": "place"}).status_code == 202
    assert client.post("/api/stop").json()["phase"] == "stopped"
    record = client.get(f"/api/grasps/{gid}").json()
    assert record["status"] == "aborted" and "emergency stop" in record["error"]
    assert _state(client)["holding"] is True
    assert client.post(f"/api/grasps/{gid}/place").status_code == 409  # stopped
    assert client.post("/api/stop/clear").json()["phase"] == "idle"
    assert _state(client)["holding"] is True
    assert client.post("/api/scans", json={}).status_code == 409  # still held

    r = client.post(f"/api/grasps/{gid}/place", json={"mode": "place"})
    assert r.status_code == 202, r.text
    done = _wait(client, f"/api/grasps/{gid}", ("succeeded", "failed", "aborted"))
    assert done["status"] == "succeeded" and done["step"] == "placed back", done["error"]
    steps = [s["step"] for s in done["steps"]]
    last = len(steps) - 1 - steps[::-1].index("put_down")
    assert steps[last:] == ["put_down", "lower", "lowered", "open", "rise", "stow"]
    state = _until_phase(client, ("idle",), 10.0)
    assert state["holding"] is False
    assert state["joints"]["JawOpening"] > JAW_OPEN_ABOVE_RAD
    assert abs(state["joints"]["Elbow"] - STOW_ELBOW_RAD) < 0.02  # stowed
    # Back down where it was picked up (truth, for the test only).
    assert abs(grasped_point_rise(before, _truth(client), part)) < 0.02
    assert client.post(f"/api/grasps/{gid}/place").status_code == 409  # nothing held now

    # Audited as approvals are: each put-down started, and each refusal with its reason.
    audit = [
        e for e in slow_console.app.state.console.audit.entries() if e["command"] == "put_down"
    ]
    assert [e["result"] for e in audit].count("executing") == 3
    assert all(e["grasp_id"] == gid for e in audit)
    assert any(e["result"].startswith("refused: ") and "stopped" in e["result"] for e in audit)

    scan = _scan(client, speed=0.3)
    assert scan["status"] == "done", scan["error"]


def test_release_lets_go_above_the_floor_and_stows(client: httpx.Client) -> None:
    grasp, part, before = _grasp(client, "urchin", 9, slow=False)
    r = client.post(f"/api/grasps/{grasp['id']}/place", json={"mode": "release"})
    assert r.status_code == 202, r.text
    done = _wait(client, f"/api/grasps/{grasp['id']}", ("succeeded", "failed", "aborted"))
    assert done["status"] == "succeeded" and done["step"] == "released", done["error"]
    steps = [s["step"] for s in done["steps"]]
    assert steps[steps.index("put_down") :] == ["put_down", "open", "stow"]
    state = _until_phase(client, ("idle",), 10.0)
    assert state["joints"]["JawOpening"] > JAW_OPEN_ABOVE_RAD
    assert state["holding"] is False and abs(state["joints"]["Elbow"] - STOW_ELBOW_RAD) < 0.02
    # It fell back to the floor (truth): nothing holds it up any more.
    assert abs(grasped_point_rise(before, _truth(client), part)) < 0.02

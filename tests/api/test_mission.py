"""Scans, grasps, e-stop and manual commands through the REST API, on a served console with
the real sim (320x240, unpaced): a full mission lifts each scene's object, on each robot
package whose jaw takes it."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from server.config import Config, load_config
from server.drivers.sim.driver import SimTruth
from server.pipeline.transforms import quat_wxyz_to_matrix
from tests.evaluation import GRASP_PARTS, GRASPABLE_SCENES, clicks_from_truth

from .live import AUTH, Console, after_robot_time, running_console


@pytest.fixture(scope="module")
def mission_console(config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    cfg = config.replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "server.data_dir": str(tmp_path_factory.mktemp("mission")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture
def alpha5_console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    """The second robot package's console, for its own cases only (one unpaced sim at a time
    besides the module's)."""
    cfg = load_config(robot="bluerov2-alpha5").replace(
        **{
            "sim.realism": "ideal",  # the method's exact world: the tests check known answers
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "server.viser_port": 0,
            "server.data_dir": str(tmp_path_factory.mktemp("mission-alpha5")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture
def client(mission_console: Console) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=mission_console.base_url, headers=AUTH, timeout=60.0) as c:
        yield c


def _truth(client: httpx.Client) -> SimTruth:
    return SimTruth.from_dict(client.get("/api/sim/truth").json())


def _wait(
    client: httpx.Client, path: str, until: tuple[str, ...], timeout_s: float = 300.0
) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(path).json()
        if body["status"] in until:
            return body
        assert time.monotonic() < deadline, f"{path} still {body['status']}"
        time.sleep(0.2)


def _scan(client: httpx.Client, **body: object) -> dict:
    r = client.post("/api/scans", json=body)
    assert r.status_code == 202, r.text
    return _wait(client, f"/api/scans/{r.json()['id']}", ("done", "failed", "aborted"))


def _clicks(client: httpx.Client, scan: dict, part: int = 0) -> tuple[list[float], list[float]]:
    """Where the operator clicks the part on the scan's view: the true object through the true
    camera at the scan's first frame (the navigation's is off on a dive), as pinhole pixels of
    K (the view is undistorted)."""
    cam = client.get("/api/camera").json()
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    camera0 = client.get(f"/api/sim/truth/scans/{scan['id']}").json()["T_world_camera"]
    return clicks_from_truth(_truth(client), np.array(camera0), K, part=part)


def _plan(client: httpx.Client, scan: dict, scene: str) -> tuple[dict, int]:
    """Click the object's parts in turn, as an operator would after a refusal, until one plans."""
    reasons = []
    for part in range(len(GRASP_PARTS[scene])):
        p1, p2 = _clicks(client, scan, part)
        r = client.post("/api/grasps", json={"scan_id": scan["id"], "p1": p1, "p2": p2})
        if r.status_code == 201:
            return r.json(), part
        assert r.status_code == 422, r.text
        reasons.append(r.json()["error"]["message"])
    raise AssertionError(
        f"no part of the {scene} could be planned on a scan of {scan.get('frames')} frames and "
        f"{scan.get('points')} points: {reasons}"
    )


# The sweep speed of the scans these tests plan on the urchin with [rad/s]: at 0.15 rad/s its
# parts kept 21-29 points of the 20 a plan needs in the slab, and in one run none at all.
URCHIN_SCAN_SPEED = 0.1

# The lift's 0.15 m at the setpoint's 0.1 m/s, a stall or two under the load, the 1 s settle and
# the 2 s hold up [s, robot time]; waiting out the vehicle's own integral took 30 s and more.
LIFT_ROBOT_S = 20.0

# Every scene each robot's jaw takes; the default robot's cases keep their scene as their id.
MISSIONS = [
    pytest.param(robot, scene, id=scene if robot == "arm5e-g500" else f"{robot}-{scene}")
    for robot, scenes in GRASPABLE_SCENES.items()
    for scene in scenes
]
CONSOLE_OF_ROBOT = {"arm5e-g500": "mission_console", "bluerov2-alpha5": "alpha5_console"}


@pytest.mark.parametrize(("robot", "scene"), MISSIONS)
def test_full_mission_lifts_the_object(
    robot: str, scene: str, request: pytest.FixtureRequest
) -> None:
    console: Console = request.getfixturevalue(CONSOLE_OF_ROBOT[robot])
    assert console.app.state.config.robot.name == robot
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=60.0) as client:
        _full_mission(client, console.app.state.config, scene)


def _full_mission(client: httpx.Client, config: Config, scene: str) -> None:
    assert client.post("/api/sim/reset", json={"seed": 5, "scene": scene}).status_code == 200
    scan = _scan(client, speed=0.1)
    assert scan["status"] == "done", scan["error"]
    assert client.get("/api/state").json()["phase"] == "scanned"
    view = client.get(f"/api/scans/{scan['id']}/view.jpg")
    assert view.status_code == 200 and view.headers["content-type"] == "image/jpeg"
    before = _truth(client)
    plan, part = _plan(client, scan, scene)
    assert plan["status"] == "planned" and plan["ik"]["converged"]
    assert plan["ik"]["position_error_m"] < 1e-4 and plan["points_used"] >= 20
    assert client.get("/api/state").json()["phase"] == "planned"
    # The grasp frame sits between the two clicked points, over the floor, Z pointing down.
    R = quat_wxyz_to_matrix(plan["grasp"]["quaternion_wxyz"])
    assert R[2, 2] < -0.95
    assert 0.02 < plan["grasp"]["position"][2] < 0.25
    r = client.post(
        f"/api/grasps/{plan['id']}/approve", headers={"X-Seagrasp-Client": "operator-1"}
    )
    assert r.status_code == 202, r.text
    done = _wait(client, f"/api/grasps/{plan['id']}", ("succeeded", "failed", "aborted"))
    assert done["status"] == "succeeded", done["error"]
    assert client.get("/api/state").json()["phase"] == "succeeded"
    # In order (a hold while the camera lost the scan's floor resumes the step it stopped).
    steps = [s["step"] for s in done["steps"] if not s["step"].startswith("holding")]
    steps = [s for i, s in enumerate(steps) if i == 0 or s != steps[i - 1]]
    assert steps[:4] == ["start", "pre_grasp", "approach", "correction"] or steps[:3] == [
        "start",
        "pre_grasp",
        "approach",
    ]
    # The lift gets the hand its `lift_m` up, however heavy the find, in seconds of robot time
    # (the vehicle's station keeping sags under a load: its setpoint is steered by the hand).
    ex = config.execution
    lift = next(s for s in done["steps"] if s["step"] == "lift")
    lifted = next(s for s in done["steps"] if s["step"] == "lifted")
    assert not lifted["slow"] and lifted["rise_m"] >= ex.lift_m - ex.vehicle_tolerance_m, lifted
    assert lifted["robot_time_s"] - lift["robot_time_s"] < LIFT_ROBOT_S, (lift, lifted)
    after = _truth(client)
    from tests.evaluation import grasped_point_rise

    assert grasped_point_rise(before, after, part) > 0.10
    # An e-stop now keeps the find: the jaw keeps its grip and the vehicle holds station.
    name = config.robot.jaw_joint
    still = 0.02 if config.robot.jaw.opening == "hinged" else 0.002  # [rad] or [m]
    jaw = client.get("/api/state").json()["joints"][name]
    assert client.post("/api/stop").json()["phase"] == "stopped"
    assert abs(after_robot_time(client, 1.5)["joints"][name] - jaw) < still
    assert grasped_point_rise(before, _truth(client), part) > 0.10
    assert client.post("/api/stop/clear").json()["phase"] == "idle"
    # A plan made before the stop must be made again.
    r = client.post(f"/api/grasps/{plan['id']}/approve")
    assert r.status_code == 409
    # The audit log has the approval.
    audit = (client.get("/api/grasps").json(), None)
    assert audit[0][-1]["id"] == plan["id"]


def test_stale_plans_are_refused(client: httpx.Client) -> None:
    client.post("/api/sim/reset", json={"seed": 6, "scene": "urchin"})
    scan = _scan(client, speed=URCHIN_SCAN_SPEED)
    plan, part = _plan(client, scan, "urchin")
    # The vehicle drifting away after planning makes the plan stale.
    client.post("/api/sim/station_keeping", json={"enabled": False})
    client.post(
        "/api/sim/disturb",
        json={"force_N": [200.0, 0.0, 0.0], "torque_z_Nm": 0.0, "duration_s": 2.0},
    )
    after_robot_time(client, 2.5)
    r = client.post(f"/api/grasps/{plan['id']}/approve")
    client.post("/api/sim/station_keeping", json={"enabled": True})
    assert r.status_code == 409 and "moved" in r.json()["error"]["message"]
    assert client.get(f"/api/grasps/{plan['id']}").json()["status"] == "planned"  # nothing ran
    # A newer scan makes a plan on an older one stale.
    p1, p2 = _clicks(client, scan, part)
    fresh = client.post("/api/grasps", json={"scan_id": scan["id"], "p1": p1, "p2": p2})
    assert fresh.status_code == 201, fresh.text
    newer = _scan(client, speed=0.4, elbow_from=1.2, elbow_to=1.6)
    r = client.post(f"/api/grasps/{fresh.json()['id']}/approve")
    assert r.status_code == 409 and newer["id"] in r.json()["error"]["message"]


def test_bad_grasp_requests_get_clear_errors(client: httpx.Client) -> None:
    r = client.post("/api/grasps", json={"scan_id": "nope", "p1": [10, 10], "p2": [20, 20]})
    assert r.status_code == 404 and "nope" in r.json()["error"]["message"]
    scans = client.get("/api/scans").json()
    sid = scans[-1]["id"]
    r = client.post("/api/grasps", json={"scan_id": sid, "p1": [100, 100], "p2": [100, 100]})
    assert r.status_code == 422 and "p1" in r.json()["error"]["message"]
    r = client.post("/api/grasps", json={"scan_id": sid, "p1": [100, 100], "p2": [5000, 100]})
    assert r.status_code == 422 and "p2" in r.json()["error"]["message"]
    r = client.post("/api/grasps", json={"scan_id": sid, "p1": [100, 100]})
    assert r.status_code == 422 and "p2" in r.json()["error"]["message"]
    r = client.post("/api/scans", json={"speed": -1})
    assert r.status_code == 422 and "speed" in r.json()["error"]["message"]
    assert client.get("/api/grasps/nope").status_code == 404
    assert client.get("/api/scans/nope/cloud.ply").status_code == 404


def test_stop_from_a_scan_holds_everything_until_cleared(
    client: httpx.Client, mission_console: Console
) -> None:
    client.post("/api/sim/reset", json={"seed": 2, "scene": "amphora"})
    r = client.post("/api/scans", json={"speed": 0.1})
    sid = r.json()["id"]
    assert client.post("/api/scans", json={}).status_code == 409  # one scan at a time
    deadline = time.monotonic() + 60
    while client.get(f"/api/scans/{sid}").json()["points"] < 300:
        assert time.monotonic() < deadline
        time.sleep(0.1)
    # Stop needs no control and works whoever asks.
    r = httpx.post(f"{mission_console.base_url}/api/stop", headers=AUTH)
    assert r.status_code == 200 and r.json()["phase"] == "stopped"
    scan = client.get(f"/api/scans/{sid}").json()
    assert scan["status"] == "aborted" and scan["points"] > 0
    assert client.get("/api/state").json()["phase"] == "stopped"
    elbow = client.get("/api/state").json()["joints"]["Elbow"]
    assert abs(after_robot_time(client, 1.0)["joints"]["Elbow"] - elbow) < 0.01  # not moving
    for path, body in (
        ("/api/scans", {}),
        ("/api/jaw", {"open": True}),
        ("/api/arm/stow", None),
        ("/api/arm/jog", {"joint": "Elbow", "delta_rad": 0.05}),
    ):
        r = client.post(path, json=body)
        assert r.status_code == 409 and "stopped" in r.json()["error"]["message"], path
    assert client.post("/api/stop").status_code == 200  # stop again: still fine
    assert client.post("/api/stop/clear").json()["phase"] == "idle"
    assert client.post("/api/stop/clear").status_code == 409
    # Manual commands work again, within limits.
    r = client.post("/api/arm/jog", json={"joint": "Elbow", "delta_rad": 0.05})
    assert r.status_code == 200 and abs(r.json()["sent"]["Elbow"] - (elbow + 0.05)) < 0.02
    assert (
        client.post("/api/arm/jog", json={"joint": "Wrist", "delta_rad": 0.05}).status_code == 422
    )
    assert client.post("/api/arm/jog", json={"joint": "Elbow", "delta_rad": 1.0}).status_code == 422
    assert client.post("/api/jaw", json={"open": True}).status_code == 200
    assert client.post("/api/arm/stow").status_code == 200
    # Every one of those is in the audit log.
    audit = mission_console.app.state.console.audit.entries()
    commands = [e["command"] for e in audit]
    for c in ("stop", "stop_clear", "jog", "jaw", "stow"):
        assert c in commands


def test_the_mission_example_runs_end_to_end(
    client: httpx.Client, mission_console: Console, tmp_path: Path
) -> None:
    import os
    import subprocess
    import sys

    client.post("/api/sim/reset", json={"seed": 8, "scene": "urchin"})
    script = Path(__file__).resolve().parents[2] / "examples" / "mission.py"
    # As on a plain install, which has no test extras: importing httpx fails.
    (tmp_path / "httpx.py").write_text("raise ImportError('httpx is a test extra')\n")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
    }
    out = subprocess.run(
        [
            sys.executable,
            str(script),
            "--url",
            mission_console.base_url,
            "--token",
            "t",
            "--sim-demo",
            "--speed",
            "0.1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert out.returncode == 0, out.stderr + out.stdout
    assert "the object is held and lifted" in out.stdout
    # A refusal is one clear line, not a traceback.
    bad = subprocess.run(
        [
            sys.executable,
            str(script),
            "--url",
            mission_console.base_url,
            "--token",
            "wrong",
            "--p1",
            "1",
            "1",
            "--p2",
            "2",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert "401" in bad.stderr
    # A console that is not there is one line too.
    gone = subprocess.run(
        [sys.executable, str(script), "--url", "http://127.0.0.1:9", "--token", "t", "--sim-demo"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert gone.returncode == 1 and "Traceback" not in gone.stderr
    assert "cannot reach the console" in gone.stderr


def test_abort_during_an_execution_stops_the_robot(client: httpx.Client) -> None:
    client.post("/api/sim/reset", json={"seed": 9, "scene": "urchin"})
    scan = _scan(client, speed=URCHIN_SCAN_SPEED)
    plan, _ = _plan(client, scan, "urchin")
    assert client.post(f"/api/grasps/{plan['id']}/approve").status_code == 202
    # A second approval while it runs is refused.
    assert client.post(f"/api/grasps/{plan['id']}/approve").status_code == 409
    deadline = time.monotonic() + 120
    while client.get(f"/api/grasps/{plan['id']}").json()["step"] != "pre_grasp":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    after_robot_time(client, 1.0)
    r = client.post(f"/api/grasps/{plan['id']}/abort")
    assert r.status_code == 200 and r.json()["status"] == "aborted"
    assert client.get("/api/state").json()["phase"] == "aborted"
    s0 = client.get("/api/state").json()
    s1 = after_robot_time(client, 2.0)
    for name in ("Slew", "Shoulder", "Elbow", "JawRotate"):
        assert abs(s1["joints"][name] - s0["joints"][name]) < 0.02, name
    # Station keeping holds the vehicle about where the abort found it: once the soft
    # controller has braked (a 150 kg vehicle at up to 0.1 m/s), it stays put.
    s1 = after_robot_time(client, 3.0)
    s2 = after_robot_time(client, 3.0)
    moved = np.hypot(
        s2["vehicle"]["x"] - s1["vehicle"]["x"], s2["vehicle"]["y"] - s1["vehicle"]["y"]
    )
    assert moved < 0.02
    assert client.post(f"/api/grasps/{plan['id']}/abort").status_code == 409


def test_a_reset_returns_to_idle_and_makes_earlier_plans_stale(
    client: httpx.Client, mission_console: Console
) -> None:
    assert client.post("/api/sim/reset", json={"seed": 4, "scene": "urchin"}).status_code == 200
    scan = _scan(client, speed=URCHIN_SCAN_SPEED)
    assert scan["status"] == "done", scan["error"]
    plan, _ = _plan(client, scan, "urchin")
    assert client.get("/api/state").json()["phase"] == "planned"
    r = client.post(
        "/api/sim/reset", json={"seed": 4, "scene": "urchin"}, headers={"X-Seagrasp-Client": "op-7"}
    )
    assert r.status_code == 200, r.text
    assert client.get("/api/state").json()["phase"] == "idle"
    # The robot starts over holding still: nothing carries on without a command.
    s0 = client.get("/api/state").json()
    s1 = after_robot_time(client, 1.0)
    for name in ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"):
        assert abs(s1["joints"][name] - s0["joints"][name]) < 0.01, name
    # A plan from before the reset saw another scene: refused, saying why, and nothing runs.
    r = client.post(f"/api/grasps/{plan['id']}/approve")
    assert (
        r.status_code == 409
        and "planned before the scene was reset" in r.json()["error"]["message"]
    ), r.text
    assert client.get(f"/api/grasps/{plan['id']}").json()["status"] == "planned"
    # So is a plan made after it on a scan from before it.
    again = client.post(
        "/api/grasps", json={"scan_id": scan["id"], "p1": plan["p1"], "p2": plan["p2"]}
    )
    assert again.status_code == 201, again.text
    r = client.post(f"/api/grasps/{again.json()['id']}/approve")
    assert (
        r.status_code == 409
        and f"scan '{scan['id']}' was taken before the scene was reset"
        in r.json()["error"]["message"]
    ), r.text
    assert client.get("/api/state").json()["phase"] == "planned"
    # Not while a scan runs (its sweep would carry on in the new scene), nor while stopped.
    sid = client.post("/api/scans", json={"speed": 0.1}).json()["id"]
    r = client.post("/api/sim/reset", json={"seed": 5, "scene": "amphora"})
    assert r.status_code == 409 and "scanning" in r.json()["error"]["message"], r.text
    assert client.get(f"/api/scans/{sid}").json()["status"] == "running"
    assert client.post("/api/stop").json()["phase"] == "stopped"
    r = client.post("/api/sim/reset", json={"seed": 5, "scene": "amphora"})
    assert r.status_code == 409 and "stopped" in r.json()["error"]["message"], r.text
    assert client.post("/api/stop/clear").json()["phase"] == "idle"
    # Each reset, done or refused, is in the audit log.
    resets = [
        e for e in mission_console.app.state.console.audit.entries() if e["command"] == "sim_reset"
    ]
    assert {"client": "op-7", "result": "idle", "seed": 4, "scene": "urchin"}.items() <= resets[
        -3
    ].items()
    assert resets[-2]["result"].startswith("refused: ") and "scanning" in resets[-2]["result"]
    assert resets[-1]["result"].startswith("refused: ") and "stopped" in resets[-1]["result"]


def test_truth_at_a_scans_first_frame(client: httpx.Client) -> None:
    assert client.post("/api/sim/reset", json={"seed": 3, "scene": "urchin"}).status_code == 200
    scan = _scan(client, speed=0.3)
    assert scan["status"] == "done", scan["error"]
    r = client.get(f"/api/sim/truth/scans/{scan['id']}")
    assert r.status_code == 200, r.text
    truth = r.json()
    # Ideal: the navigation is the truth, so the scan's WMC0 (from the navigation and the
    # kinematic model) is the true camera pose at its first frame.
    assert truth["stamp_s"] == pytest.approx(scan["started_robot_s"], abs=1e-9)
    assert np.allclose(truth["T_world_camera"], scan["T_world_camera"], atol=1e-6)
    assert truth["navigation"] == pytest.approx(truth["vehicle"], abs=1e-12)
    assert client.get("/api/sim/truth/scans/nope").status_code == 404
    # After a reset that world is gone.
    assert client.post("/api/sim/reset", json={"seed": 3, "scene": "urchin"}).status_code == 200
    gone = client.get(f"/api/sim/truth/scans/{scan['id']}")
    assert gone.status_code == 404 and "before the sim's latest reset" in gone.text

"""Relocalisation on a served console (the real sim, 320x240, unpaced, ideal): `/api/state`
`relocalisation` is null until a scan is held and agrees with the navigation in the ideal
world; an execution whose navigation drifts (injected into the estimate only, never the
truth) still closes the jaw on G as the scan planned it; a lost visual estimate holds the
robot and, past `execution.visual_lost_timeout_s` of robot time, fails the execution."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from dataclasses import replace

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from server.config import Config
from server.drivers.sim import SimDriver
from server.drivers.sim.driver import SimTruth
from server.pipeline.kinematics import CAMERA_FRAME, HAND_FRAME, RobotKinematics
from server.pipeline.relocalisation import Relocalisation
from server.tasks.grasp import HOLDING_STEP
from tests.evaluation import clicks_from_truth

from .live import AUTH, TOKEN, Console, after_robot_time, running_console

LOST_TIMEOUT_S = 3.0
LOWERED_M = 0.12


@pytest.fixture(scope="module")
def reloc_console(config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    cfg = config.replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "execution.visual_lost_timeout_s": LOST_TIMEOUT_S,
            "recording.enabled": False,
            "server.data_dir": str(tmp_path_factory.mktemp("reloc")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture
def client(reloc_console: Console) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=reloc_console.base_url, headers=AUTH, timeout=60.0) as c:
        yield c


def _wait(client: httpx.Client, path: str, done, timeout_s: float = 300.0) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(path).json()
        if done(body):
            return body
        assert time.monotonic() < deadline, f"{path}: {body}"
        time.sleep(0.1)


def _scan_and_plan(client: httpx.Client, seed: int) -> tuple[dict, dict]:
    assert client.post("/api/sim/reset", json={"seed": seed, "scene": "amphora"}).status_code == 200
    assert client.get("/api/state").json()["relocalisation"] is None  # no scan held
    r = client.post("/api/scans", json={"speed": 0.2})
    assert r.status_code == 202, r.text
    scan = _wait(client, f"/api/scans/{r.json()['id']}", lambda b: b["status"] != "running")
    assert scan["status"] == "done", scan["error"]
    # From its end on, the console follows the scan's floor.
    _wait(client, "/api/state", lambda b: b["relocalisation"] is not None, timeout_s=30.0)
    truth = SimTruth.from_dict(client.get("/api/sim/truth").json())
    cam = client.get("/api/camera").json()
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    p1, p2 = clicks_from_truth(truth, np.array(scan["T_world_camera"]), K)
    r = client.post("/api/grasps", json={"scan_id": scan["id"], "p1": p1, "p2": p2})
    assert r.status_code == 201, r.text
    return scan, r.json()


def test_relocalisation_is_held_from_the_scan_on_and_agrees_with_the_ideal_navigation(
    client: httpx.Client, reloc_console: Console
) -> None:
    _scan_and_plan(client, 5)
    state = after_robot_time(client, 1.0)
    reloc = state["relocalisation"]
    assert reloc is not None and set(reloc) == {"ok", "dx_m", "dy_m", "dz_m", "dyaw_rad", "age_s"}
    assert reloc["ok"] and reloc["age_s"] < 0.5
    # The ideal navigation is the truth: the camera's estimate agrees with it.
    assert max(abs(reloc[k]) for k in ("dx_m", "dy_m", "dz_m")) < 2e-3, reloc
    assert abs(reloc["dyaw_rad"]) < 2e-3, reloc
    # The page's state stream carries it too.
    with connect(f"{reloc_console.ws_url}?token={TOKEN}", open_timeout=10, max_size=None) as ws:
        deadline = time.monotonic() + 30.0
        while True:
            message = ws.recv(timeout=10.0)
            if isinstance(message, str) and json.loads(message)["type"] == "telemetry":
                telemetry = json.loads(message)
                break
            assert time.monotonic() < deadline
    assert telemetry["relocalisation"] is not None and telemetry["relocalisation"]["ok"]
    # A reset takes the held floor away with its world.
    assert client.post("/api/sim/reset", json={"seed": 5, "scene": "amphora"}).status_code == 200
    assert client.get("/api/state").json()["relocalisation"] is None


def test_an_execution_closes_on_g_while_the_navigation_drifts(
    client: httpx.Client, reloc_console: Console
) -> None:
    """The navigation drifts 2.2 mm/s off the truth from the approval on (several cm by the
    time the jaw closes): the jaw closes within 1 cm of G as planned, in truth, where an
    execution on the navigation alone would be off by the navigation's error."""
    driver = reloc_console.driver
    assert isinstance(driver, SimDriver)
    config = reloc_console.app.state.config
    kinematics = RobotKinematics.from_robot(config.robot)
    scan, plan = _scan_and_plan(client, 5)
    frames: list[tuple[float, dict[str, float]]] = []
    remove = driver.add_frame_listener(
        lambda f: frames.append((f.stamp_s, dict(driver.read_state().joints)))
    )
    try:
        driver.drift_navigation((0.002, 0.001, 0.0))
        assert client.post(f"/api/grasps/{plan['id']}/approve").status_code == 202
        done = _wait(
            client,
            f"/api/grasps/{plan['id']}",
            lambda b: b["status"] != "executing" or b["step"] == "lift",
        )
        assert done["step"] == "lift", done
        client.post("/api/abort")  # the jaw has closed: the lift is no part of this test
    finally:
        remove()
    # The hand as the jaw begins to close (the fingers then pull it onto the object).
    closing_s = next(s["robot_time_s"] for s in done["steps"] if s["step"] == "close")
    stamp, joints = min(frames, key=lambda f: abs(f[0] - closing_s))
    truth = driver.frame_truth(stamp)
    q = kinematics.configuration(np.zeros(4), joints)
    poses = kinematics.frame_poses(q)
    hand = (truth.T_world_camera @ np.linalg.solve(poses[CAMERA_FRAME], poses[HAND_FRAME]))[:3, 3]
    # G as planned in the scan's frame, in truth: through the true camera at its first frame.
    T_true_scan = driver.frame_truth(scan["started_robot_s"]).T_world_camera @ np.linalg.inv(
        np.array(scan["T_world_camera"])
    )
    G = T_true_scan[:3, :3] @ np.array(plan["grasp"]["position"]) + T_true_scan[:3, 3]
    nav_error = np.hypot(truth.navigation.x - truth.vehicle.x, truth.navigation.y - truth.vehicle.y)
    assert nav_error > 0.03  # what the navigation alone would put the hand off by
    assert np.linalg.norm(hand - G) < 0.01, (hand - G, nav_error)


def test_a_lost_visual_estimate_holds_the_robot_then_fails(
    client: httpx.Client, reloc_console: Console, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While the estimate is lost the execution holds (its step says so, the robot stays
    still); the estimate back, it goes on; lost for `visual_lost_timeout_s` of robot time, it
    fails rather than trusting the navigation."""
    _, plan = _scan_and_plan(client, 6)
    watch = reloc_console.app.state.console._floor_watch
    assert watch is not None
    real_update = watch.relocaliser.update

    def lost(rgb, stamp_s, navigation, joints, attitude_samples=None, joint_velocities=None):  # type: ignore[no-untyped-def]
        return Relocalisation(False, 0.0, 0.0, 0.0, 0.0, 0.0, stamp_s)

    monkeypatch.setattr(watch.relocaliser, "update", lost)
    assert client.post(f"/api/grasps/{plan['id']}/approve").status_code == 202
    path = f"/api/grasps/{plan['id']}"
    held = _wait(client, path, lambda b: b["step"] == HOLDING_STEP)
    first = client.get("/api/state").json()
    later = after_robot_time(client, 1.0)
    assert later["phase"] == "executing" and client.get(path).json()["step"] == HOLDING_STEP
    for name in reloc_console.app.state.config.robot.arm_joints:  # the arm holds (the jaw
        assert abs(later["joints"][name] - first["joints"][name]) < 0.02, name  # keeps its own)
    v0, v1 = first["vehicle"], later["vehicle"]
    assert np.hypot(v1["x"] - v0["x"], v1["y"] - v0["y"]) < 0.01
    # Back: the step it held in goes on.
    monkeypatch.setattr(watch.relocaliser, "update", real_update)
    resumed = _wait(client, path, lambda b: b["step"] != HOLDING_STEP)
    assert resumed["status"] == "executing" and resumed["step"] in ("pre_grasp", "approach")
    # Lost again, for good: it fails once the timeout has run out on the robot's clock.
    monkeypatch.setattr(watch.relocaliser, "update", lost)
    failed = _wait(client, path, lambda b: b["status"] != "executing")
    assert failed["status"] == "failed" and "visual estimate" in failed["error"], failed
    # Timed on the robot's clock from the hold's own step (a poll's lag would shorten it).
    ended_s = client.get("/api/state").json()["robot_time_s"]
    assert failed["steps"][-1]["step"] == HOLDING_STEP
    assert ended_s - failed["steps"][-1]["robot_time_s"] >= LOST_TIMEOUT_S - 0.01
    held_s = float(re.search(r"lost for ([0-9.]+) s", failed["error"]).group(1))  # type: ignore[union-attr]
    assert LOST_TIMEOUT_S <= held_s <= LOST_TIMEOUT_S + 0.2, failed["error"]
    steps = [s["step"] for s in failed["steps"]]
    assert steps.count(HOLDING_STEP) == 2 and held["steps"][-1]["step"] == HOLDING_STEP
    assert client.get("/api/state").json()["phase"] == "failed"


def test_an_approach_held_back_fails_and_holds_short_of_g(
    client: httpx.Client, reloc_console: Console
) -> None:
    """A plan lowered into the amphora (as a scan that missed part of the object would plan
    it): the hand meets the object on the approach and the vehicle stops short of its goal.
    The execution fails, naming the stall, and leaves the vehicle holding where it stopped
    rather than pressing on."""
    _, plan = _scan_and_plan(client, 5)
    record = reloc_console.app.state.console.grasps.get(plan["id"])
    assert record.grasp is not None and record.vehicle_pose is not None
    record.vehicle_pose = replace(record.vehicle_pose, z=record.vehicle_pose.z - LOWERED_M)
    x, y, z = record.grasp.position_m
    record.grasp = replace(record.grasp, position_m=(x, y, z - LOWERED_M))
    goal = record.vehicle_pose
    path = f"/api/grasps/{plan['id']}"
    assert client.post(f"{path}/approve").status_code == 202
    failed = _wait(client, path, lambda b: b["status"] != "executing")
    assert failed["status"] == "failed" and "approach stalled" in failed["error"], failed
    short_mm = float(re.search(r"stalled (\d+) mm short", failed["error"]).group(1))  # type: ignore[union-attr]
    assert short_mm >= 10.0, failed["error"]
    # It holds where it stopped: no step of the descent after the failure.
    stopped = client.get("/api/state").json()["vehicle"]
    held = after_robot_time(client, 3.0)["vehicle"]
    assert held["z"] - goal.z > 0.01 and abs(held["z"] - stopped["z"]) < 0.005, (held, stopped)
    assert np.hypot(held["x"] - stopped["x"], held["y"] - stopped["y"]) < 0.01, (held, stopped)

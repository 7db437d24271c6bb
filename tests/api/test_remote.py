"""The console and the robot as two processes on loopback: `seagrasp robot-sim` and
`seagrasp serve --driver zenoh`, driven through the REST API (320x240 camera).

Covers state over the link, a full scan, the robot killed mid-scan (link lost within 2 s,
server healthy, partial scan kept), the link recovering when the robot comes back, and every
command that moves the robot refused at once (503) while the link is lost.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim.driver import ObjectTruth, SimTruth
from server.drivers.sim.scene import build_scene
from server.drivers.zenoh import launch
from server.pipeline.pose import Pose
from tests.evaluation import GRASP_PARTS, clicks_from_truth

TOKEN = "remote-test"
# The method's exact world ("ideal"): the tests check known answers.
CONFIG_TOML = """
[sim]
realism = "ideal"
[server]
viser_port = 0
[camera]
width = 320
height = 240
[zenoh]
connect_timeout_s = 90.0
"""


class Remote:
    """The two processes and a client of the console."""

    def __init__(self, tmp: Path) -> None:
        self.config_path = tmp / "config.toml"
        self.config_path.write_text(CONFIG_TOML)
        self.endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
        self.robot = launch.robot_sim(
            self.config_path, self.endpoint, scene="amphora", seed=0, log_path=tmp / "robot-sim.log"
        )
        self.console = launch.console(
            self.config_path,
            self.endpoint,
            token=TOKEN,
            data_dir=tmp / "data",
            log_path=tmp / "console.log",
        )
        self.api: httpx.Client | None = None

    def start(self) -> None:
        self.robot.start()
        url = self.console.start().group("url")
        self.api = httpx.Client(
            base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0
        )

    def stop(self) -> None:
        if self.api is not None:
            self.api.close()
        self.console.stop()
        self.robot.stop()

    def get(self, path: str) -> Any:
        assert self.api is not None
        r = self.api.get(path)
        assert r.status_code == 200, r.text
        return r.json()

    def logs(self) -> str:
        return f"--- robot-sim\n{self.robot.log_tail()}\n--- console\n{self.console.log_tail()}"


@pytest.fixture(scope="module")
def remote(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Remote]:
    r = Remote(tmp_path_factory.mktemp("remote"))
    r.start()
    yield r
    r.stop()


def _wait_link(remote: Remote, alive: bool, timeout_s: float) -> dict[str, Any]:
    """The state once the console sees the link `alive` (or not)."""
    deadline = time.monotonic() + timeout_s
    while (state := remote.get("/api/state"))["driver"]["connected"] is not alive:
        assert time.monotonic() < deadline, (
            f"the link is not {'back' if alive else 'lost'}\n{remote.logs()}"
        )
        time.sleep(0.05)
    return state


def _plan_over_the_link(remote: Remote, scan: dict[str, Any]) -> dict[str, Any]:
    """A plan on `scan`, clicked where robot-sim put the amphora: there is no truth over the
    link, but the same scene and seed build the same layout here."""
    assert remote.api is not None
    built = build_scene(load_config(remote.config_path), 0, "amphora")
    yaw = built.object_yaw_rad
    R = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1]]
    )
    obj = ObjectTruth(
        built.asset.name,
        tuple(built.object_pos_world),
        (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
        built.asset.visual.vertices @ R.T + np.asarray(built.object_pos_world),
        built.asset.visual.faces,
    )
    level = Pose(0.0, 0.0, 0.0, 0.0)
    truth = SimTruth(0.0, level, level, built.floor, (obj,), np.eye(4))
    cam = remote.get("/api/camera")
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    reasons = []
    for part in range(len(GRASP_PARTS["amphora"])):
        p1, p2 = clicks_from_truth(truth, np.array(scan["T_world_camera"]), K, part=part)
        r = remote.api.post("/api/grasps", json={"scan_id": scan["id"], "p1": p1, "p2": p2})
        if r.status_code == 201:
            return r.json()
        reasons.append(r.json()["error"]["message"])
    raise AssertionError(f"no part of the amphora could be planned: {reasons}")


def _wait_scan(remote: Remote, scan_id: str, until: Any, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        scan = remote.get(f"/api/scans/{scan_id}")
        if until(scan) or time.monotonic() > deadline:
            return scan
        time.sleep(0.2)


def test_state_arrives_through_the_api(remote: Remote) -> None:
    s0 = remote.get("/api/state")
    assert s0["driver"] == {"kind": "zenoh", "connected": True}
    assert set(s0["joints"]) == {"Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening"}
    assert 0.5 < s0["vehicle"]["z"] < 3.0
    time.sleep(1.0)
    s1 = remote.get("/api/state")
    assert s1["robot_time_s"] > s0["robot_time_s"]  # the robot's own clock, moving
    link = s1["link"]
    assert link["alive"] and link["last_message_age_s"] < 0.5
    assert link["rates_hz"]["joint_states"] > 50.0 and link["rates_hz"]["camera"] > 5.0
    assert set(link["ages_s"]) == {"camera", "camera_info", "joint_states", "odometry", "altitude"}
    cam = remote.get("/api/camera")
    assert (cam["width"], cam["height"]) == (320, 240)
    assert remote.api is not None
    assert remote.api.get("/api/camera/frame.jpg").content[:2] == b"\xff\xd8"
    # Sim-only controls do not exist over the link.
    r = remote.api.post("/api/sim/reset", json={"seed": 1, "scene": "amphora"})
    assert r.status_code == 404 and "zenoh" in r.text


def test_a_full_scan_over_the_link(remote: Remote) -> None:
    assert remote.api is not None
    r = remote.api.post("/api/scans", json={"speed": 0.4})
    assert r.status_code == 202, r.text
    scan = _wait_scan(remote, r.json()["id"], lambda s: s["status"] != "running", 120.0)
    assert scan["status"] == "done", f"{scan['status']}: {scan['error']}\n{remote.logs()}"
    assert scan["points"] > 500 and scan["frames"] > 10
    assert remote.api.get(f"/api/scans/{scan['id']}/cloud.ply").status_code == 200


def test_robot_killed_mid_scan_then_back(remote: Remote) -> None:
    assert remote.api is not None
    r = remote.api.post("/api/scans", json={"speed": 0.2})
    assert r.status_code == 202, r.text
    scan_id = r.json()["id"]
    scan = _wait_scan(remote, scan_id, lambda s: s["frames"] >= 5 or s["status"] != "running", 60.0)
    assert scan["status"] == "running", f"{scan['status']}: {scan['error']}"

    robot_time_before_s = remote.get("/api/state")["robot_time_s"]
    remote.robot.kill()
    killed = time.monotonic()
    while remote.get("/api/state")["driver"]["connected"] and time.monotonic() - killed < 5.0:
        time.sleep(0.05)
    lost_s = time.monotonic() - killed
    state = remote.get("/api/state")
    assert not state["driver"]["connected"] and not state["link"]["alive"]
    assert lost_s < 2.0, f"link loss took {lost_s:.2f} s to show"
    assert state["link"]["last_message_age_s"] >= 1.0
    assert remote.get("/api/health") == {"status": "ok"}

    scan = _wait_scan(remote, scan_id, lambda s: s["status"] != "running", 10.0)
    assert scan["status"] == "failed" and scan["error"], scan
    assert scan["frames"] >= 5  # the partial scan is kept, with what it had
    assert remote.api.get(f"/api/scans/{scan_id}/cloud.ply").status_code == 200
    deadline = time.monotonic() + 5.0
    while remote.get("/api/state")["phase"] == "scanning" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert remote.get("/api/state")["phase"] == "failed"

    remote.robot.start()
    back = time.monotonic()
    while not remote.get("/api/state")["driver"]["connected"] and time.monotonic() - back < 30.0:
        time.sleep(0.1)
    state = remote.get("/api/state")
    assert state["driver"]["connected"] and state["link"]["alive"], remote.logs()
    # The restarted robot's clock started again (its stamps are used as they are).
    assert state["robot_time_s"] < robot_time_before_s
    print(
        f"link lost after {lost_s:.2f} s; scan ended: {scan['error']}; back after "
        f"{time.monotonic() - back:.1f} s"
    )


def test_commands_are_refused_at_once_while_the_link_is_lost(remote: Remote) -> None:
    assert remote.api is not None
    _wait_link(remote, True, 30.0)
    # Slow enough for a dense slab at 320x240 over the link's JPEG stream.
    r = remote.api.post("/api/scans", json={"speed": 0.1})
    assert r.status_code == 202, r.text
    scan = _wait_scan(remote, r.json()["id"], lambda s: s["status"] != "running", 120.0)
    assert scan["status"] == "done", f"{scan['status']}: {scan['error']}\n{remote.logs()}"
    plan = _plan_over_the_link(remote, scan)
    assert remote.get("/api/state")["phase"] == "planned"

    remote.robot.kill()
    _wait_link(remote, False, 10.0)
    scans = len(remote.get("/api/scans"))
    for path, body in (
        ("/api/scans", {"speed": 0.4}),
        (f"/api/grasps/{plan['id']}/approve", None),
        ("/api/arm/stow", None),
        ("/api/arm/jog", {"joint": "Elbow", "delta_rad": 0.05}),
        ("/api/jaw", {"open": True}),
    ):
        r = remote.api.post(path, json=body)
        assert r.status_code == 503, f"{path}: {r.status_code} {r.text}"
        error = r.json()["error"]
        assert (
            error["code"] == "driver_error" and "link to the robot is lost" in error["message"]
        ), path
    # Nothing was started: no new scan, the plan still waits, the phase is as it was.
    assert len(remote.get("/api/scans")) == scans
    assert remote.get(f"/api/grasps/{plan['id']}")["status"] == "planned"
    assert remote.get("/api/state")["phase"] == "planned"

    remote.robot.start()
    _wait_link(remote, True, 30.0)
    r = remote.api.post("/api/arm/stow")
    assert r.status_code == 200, r.text  # commands go through again

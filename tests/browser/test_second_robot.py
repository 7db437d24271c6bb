"""The page on the second robot, bluerov2-alpha5: the whole mission by clicking on the object
its small jaw takes (a sea cucumber), and the page's joints drawn from the robot package
(its sliding jaw in metres, without degrees), in real Chromium."""

from __future__ import annotations

import re
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from server.config import Config, load_config
from server.pipeline.transforms import quat_wxyz_to_matrix
from tests.api.live import Console, running_console
from tests.evaluation import GRASP_PARTS

from .conftest import (
    click_on_image,
    expect_execution_succeeded,
    expect_phase,
    expect_phase_on_robot_clock,
    reset_from_the_page,
    reset_sim,
    shot,
)

IMAGE = (320, 240)
ROBOT = "bluerov2-alpha5"
SCENE = "sea_cucumber"


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    """A console on the second robot (this module's own: the package's is the ARM 5E)."""
    config: Config = load_config(robot=ROBOT).replace(
        **{
            "camera.width": IMAGE[0],
            "camera.height": IMAGE[1],
            "sim.realtime": False,
            "sim.realism": "ideal",  # the method's exact world: the tests check known answers
            "server.viser_port": 0,
            "server.data_dir": str(tmp_path_factory.mktemp("alpha-data")),
        }
    )
    with running_console(config) as console:
        yield console


def _clicks_from_truth(api: httpx.Client, scan_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Pixels [u, v] on the scan's 2D view across the sea cucumber's middle (sim truth)."""
    scan = api.get(f"/api/scans/{scan_id}").json()
    cam = api.get("/api/camera").json()
    obj = api.get("/api/sim/truth").json()["objects"][0]
    assert obj["name"] == SCENE
    centre, half = GRASP_PARTS[SCENE][0]
    R, p = quat_wxyz_to_matrix(obj["quaternion_wxyz"]), np.asarray(obj["position"])
    K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
    T_camera_world = np.linalg.inv(np.asarray(scan["T_world_camera"]))
    out = []
    for sign in (1.0, -1.0):
        w = p + R @ np.asarray(centre) + sign * half * R[:, 1]
        pc = T_camera_world[:3, :3] @ w + T_camera_world[:3, 3]
        out.append((K @ (pc / pc[2]))[:2])
    return out[0], out[1]


def test_the_page_draws_the_second_robots_joints(open_page, api) -> None:
    page = open_page()
    robot = api.get("/api/robot").json()
    assert robot["name"] == ROBOT
    assert [j["name"] for j in robot["joints"]] == [
        "axis_e",
        "axis_d",
        "axis_c",
        "axis_b",
        "axis_a",
    ]
    # The joints table lists the package's joints; the sliding jaw is a length, no degrees.
    table = page.get_by_label("Joints")
    for name in ("axis_e", "axis_c", "axis_a"):
        expect(table).to_contain_text(name)
    jaw = table.locator('tr[data-joint="axis_a"]')
    expect(jaw.locator("td").nth(0)).to_have_text(re.compile(r"^0\.0\d\d m$"))
    expect(jaw.locator("td").nth(1)).to_have_text("–")
    expect(table.locator('tr[data-joint="axis_c"]').locator("td").nth(0)).not_to_contain_text("m")


def test_a_full_mission_on_the_second_robot_by_clicking(open_page, api, console) -> None:
    reset_sim(api, SCENE, seed=1)
    page = open_page()
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("You have control")).to_be_visible()
    reset_from_the_page(page, SCENE, 1)
    page.get_by_role("button", name="Scan", exact=True).click()
    expect_phase(page, "scanning")
    expect_phase_on_robot_clock(page, api, "scanned")
    shot(page, "alpha-01-scanned")
    scan = api.get("/api/scans").json()[-1]
    assert scan["status"] == "done" and scan["points"] > 0
    p1, p2 = _clicks_from_truth(api, scan["id"])
    click_on_image(page, "Grasp view", p1, IMAGE)
    click_on_image(page, "Grasp view", p2, IMAGE)
    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    grasp = api.get("/api/grasps").json()[-1]
    assert grasp["ik"]["converged"]
    # What the clicks span is within the small jaw's 0.05 m opening.
    assert 0.0 < grasp["object_width_m"] < 0.05
    shot(page, "alpha-02-planned")
    page.get_by_role("button", name="Approve").click()
    page.get_by_role("button", name="Confirm").click()
    expect_phase(page, "executing", 15_000)
    expect_execution_succeeded(page, api, grasp["id"])
    expect(page.locator("#exec-msg")).to_have_text(re.compile("Grasp succeeded"))
    shot(page, "alpha-03-succeeded")
    assert api.get("/api/state").json()["holding"] is True

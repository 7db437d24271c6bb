"""A whole mission by clicking, and the e-stop from every phase, in real Chromium."""

from __future__ import annotations

import re
import time

import httpx
import numpy as np
from playwright.sync_api import Page, expect

from server.events import Pick3DEvent
from server.pipeline.transforms import quat_wxyz_to_matrix

from .conftest import (
    MISSION_TIMEOUT_MS,
    click_on_image,
    click_points_from_truth,
    expect_execution_succeeded,
    expect_phase,
    expect_phase_on_robot_clock,
    reset_from_the_page,
    reset_sim,
    shot,
    wait_on_robot_clock,
    watch_clicks,
)

IMAGE = (320, 240)
PICKABLE = re.compile(r"\bpickable\b")
# The amphora's lip band, where the clicks go (object frame, m).
LIP_BAND = np.array([0.215, 0.0, 0.11])
# How far the approach may move the amphora before the jaw closes [m]: a vehicle sent down the
# approach a waypoint at a time reached the lip at 6-8 cm/s, and its fingers lifted the
# amphora by 2.4-5.3 mm on every run.
KICK_M = 0.0015


def _scan(page: Page, speed: float | None = None) -> None:
    if speed is not None:
        page.get_by_label("Sweep speed (rad/s)").fill(str(speed))
    page.get_by_role("button", name="Scan", exact=True).click()
    expect_phase(page, "scanning")


def _latest_scan(api: httpx.Client) -> dict:
    return api.get("/api/scans").json()[-1]


def _cloud_part_way(api: httpx.Client, viewer: object, progress: float = 0.3) -> int:
    """The 3D view's point count once the running scan is `progress` of the way through its
    sweep (by the scan's own progress, whatever pace the unpaced sim keeps)."""
    scan_id = _latest_scan(api)["id"]
    deadline = time.monotonic() + MISSION_TIMEOUT_MS / 1e3
    while time.monotonic() < deadline:
        points = viewer.cloud_points  # read first: the scan is still running after it
        scan = api.get(f"/api/scans/{scan_id}").json()
        assert scan["status"] == "running", (
            f"the scan ended ({scan['status']}) before it was watched"
        )
        if scan["progress"] >= progress and points > 0:
            return points
        time.sleep(0.05)
    raise AssertionError(f"the scan never reached {progress:.0%} with points in the 3D view")


def _lip_z(api: httpx.Client) -> float:
    """The true height of the amphora's lip band [m] (sim truth: tests only)."""
    obj = api.get("/api/sim/truth").json()["objects"][0]
    return float(
        (quat_wxyz_to_matrix(obj["quaternion_wxyz"]) @ LIP_BAND + np.asarray(obj["position"]))[2]
    )


def _amphora_position(api: httpx.Client) -> np.ndarray:
    """The amphora's true position [m] (sim truth: tests only)."""
    return np.asarray(api.get("/api/sim/truth").json()["objects"][0]["position"])


def _object_moved_before_the_close(api: httpx.Client, grasp_id: str, origin: np.ndarray) -> float:
    """How far [m] the amphora came from `origin` while grasp `grasp_id` executed, up to the
    jaw's close (sampled on the robot's clock until the record reaches that step or ends)."""
    farthest = 0.0

    def closing() -> bool:
        nonlocal farthest
        record = api.get(f"/api/grasps/{grasp_id}").json()
        if record["status"] not in ("planned", "executing") or any(
            s["step"] == "close" for s in record["steps"]
        ):
            return True
        moved = float(np.linalg.norm(_amphora_position(api) - origin))
        farthest = max(farthest, moved)
        return False

    wait_on_robot_clock(api, closing, "the execution's close")
    return farthest


def _pick_and_plan(page: Page, api: httpx.Client) -> dict:
    scan = _latest_scan(api)
    p1, p2 = click_points_from_truth(api, scan["id"])
    expect(page.get_by_label("Grasp view")).to_have_class(PICKABLE)
    click_on_image(page, "Grasp view", p1, IMAGE)
    click_on_image(page, "Grasp view", p2, IMAGE)
    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    grasp = api.get("/api/grasps").json()[-1]
    # The page sent what was clicked, to within the rounding of a CSS pixel.
    np.testing.assert_allclose(grasp["p1"], p1, atol=1.0)
    np.testing.assert_allclose(grasp["p2"], p2, atol=1.0)
    return grasp


def test_a_full_mission_by_clicking(open_page, api, console) -> None:
    reset_sim(api, "amphora", seed=0)
    page = open_page()
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("You have control")).to_be_visible()
    shot(page, "01-idle")

    # Scan, slowly enough for a dense cloud at 320x240, right after a reset (see
    # `reset_from_the_page`: once 29 points across the lip band instead of 70-80, one-sided).
    page.get_by_label("Sweep speed (rad/s)").fill("0.1")
    reset_from_the_page(page, "amphora", 0)
    _scan(page)
    viewer = console.app.state.viewer
    growing = _cloud_part_way(api, viewer)
    shot(page, "02-scanning")
    expect_phase_on_robot_clock(page, api, "scanned")
    expect(page.locator("#scan-msg")).to_contain_text("Done:")
    assert viewer.cloud_points > growing > 0, "the 3D cloud did not grow during the scan"
    shot(page, "03-scanned")

    # Two clicks across the amphora's lip band, then plan.
    grasp = _pick_and_plan(page, api)
    assert grasp["status"] == "planned" and grasp["ik"]["converged"]
    expect(page.locator("#plan-summary")).to_contain_text("converged")
    ghost = viewer.server.scene.get_handle_by_name("/grasp/ghost/finger1")
    deadline = time.monotonic() + 5
    while not ghost.visible and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ghost.visible, "the 3D view does not preview the planned pose"
    np.testing.assert_allclose(
        viewer.server.scene.get_handle_by_name("/grasp/frame").position,
        grasp["grasp"]["position"],
        atol=1e-6,
    )
    shot(page, "04-planned")

    # Approve opens the summary; Confirm executes.
    page.get_by_role("button", name="Approve").click()
    dialog = page.get_by_role("dialog")
    expect(dialog).to_be_visible()
    expect(dialog).to_contain_text("vehicle move")
    expect(dialog).to_contain_text("IK")
    shot(page, "05-confirm")
    lip_z = _lip_z(api)
    amphora_at = _amphora_position(api)
    page.get_by_role("button", name="Confirm").click()
    expect_phase(page, "executing", 15_000)
    expect(page.locator("#exec-msg")).to_have_text(re.compile("Executing|Grasp succeeded"))
    shot(page, "06-executing")
    moved_m = _object_moved_before_the_close(api, grasp["id"], amphora_at)
    expect_execution_succeeded(page, api, grasp["id"])
    # The fingers reached the lip without knocking the amphora off where the scan saw it.
    assert moved_m < KICK_M, f"the amphora moved {1e3 * moved_m:.1f} mm before the jaw closed"
    expect(page.locator("#exec-msg")).to_have_text(re.compile("Grasp succeeded"))
    shot(page, "07-succeeded")
    assert api.get(f"/api/grasps/{grasp['id']}").json()["status"] == "succeeded"

    # The held object hides the floor: Scan waits, saying why; the page offers to put it down.
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_disabled()
    expect(page.locator("#scan-msg")).to_contain_text("the jaw holds an object")
    expect(page.get_by_role("button", name="Release here")).to_be_enabled()
    expect(page.get_by_role("button", name="Stow", exact=True)).to_be_enabled()
    assert _lip_z(api) > lip_z + 0.1
    page.get_by_role("button", name="Place back").click()
    # The put-down runs as phase `executing`, then `idle`.
    wait_on_robot_clock(
        api,
        lambda: api.get("/api/state").json()["phase"] not in ("succeeded", "executing"),
        "the put-down",
    )
    expect(page.locator("#exec-msg")).to_contain_text("Placed back")
    expect_phase(page, "idle")
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_enabled()
    expect(page.get_by_role("button", name="Place back")).to_be_hidden()
    shot(page, "08-placed-back")
    assert api.get("/api/state").json()["holding"] is False
    assert abs(_lip_z(api) - lip_z) < 0.02  # back down where it lay


def _stop_and_clear(page: Page, api: httpx.Client, name: str, key_on: str | None = None) -> None:
    """Stop with the Stop button, or with Space while the button `key_on` has the focus (which
    it must not press); then Clear."""
    page.evaluate("window.buttonClicks = []")
    if key_on is None:
        page.get_by_role("button", name="Stop", exact=True).click()
    else:
        focused = page.get_by_role("button", name=key_on, exact=True)
        expect(focused).to_be_enabled()
        focused.focus()
        page.keyboard.press("Space")
    expect_phase(page, "stopped", 15_000)
    expect(page.get_by_label("Robot stop state")).to_be_visible()
    assert api.get("/api/state").json()["phase"] == "stopped"  # the robot's state, not the button's
    if key_on is not None:
        assert page.evaluate("window.buttonClicks") == [], f"Space also pressed {key_on}"
    shot(page, f"stopped-{name}")
    page.get_by_role("button", name="Clear", exact=True).click()
    expect_phase(page, "idle", 15_000)
    expect(page.get_by_label("Robot stop state")).to_be_hidden()


def test_stop_works_from_every_phase_and_clear_returns_to_idle(open_page, api) -> None:
    reset_sim(api, "amphora", seed=1)
    page = open_page()
    watch_clicks(page)
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("You have control")).to_be_visible()
    # Stop is enabled whatever the page may do; it is the one button never disabled.
    expect(page.get_by_role("button", name="Stop", exact=True)).to_be_enabled()

    _stop_and_clear(page, api, "idle")

    _scan(page)
    _stop_and_clear(page, api, "scanning", key_on="Abort")  # stopped, not aborted by the key
    assert _latest_scan(api)["status"] == "aborted"

    _scan(page, speed=0.1)
    expect_phase(page, "scanned")
    _pick_and_plan(page, api)
    # A focused Approve is not pressed by Space: no confirmation opens, the robot stops.
    _stop_and_clear(page, api, "planned", key_on="Approve")
    expect(page.get_by_role("dialog")).to_be_hidden()
    # A plan made before the stop is not approvable: the page asks for a new one.
    expect(page.get_by_role("button", name="Approve")).to_be_disabled()

    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    page.get_by_role("button", name="Approve").click()
    expect(page.get_by_role("dialog")).to_be_visible()
    # Nor is a focused Confirm: the plan is never executed.
    _stop_and_clear(page, api, "confirming", key_on="Confirm")
    expect(page.get_by_role("dialog")).to_be_hidden()
    assert api.get("/api/grasps").json()[-1]["status"] == "planned"

    # The confirmation leaves the Stop button live (it is not modal over the top bar).
    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    page.get_by_role("button", name="Approve").click()
    expect(page.get_by_role("dialog")).to_be_visible()
    _stop_and_clear(page, api, "confirming-click")
    expect(page.get_by_role("dialog")).to_be_hidden()

    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    page.get_by_role("button", name="Approve").click()
    page.get_by_role("button", name="Confirm").click()
    expect_phase(page, "executing", 15_000)
    _stop_and_clear(page, api, "executing")
    assert api.get("/api/grasps").json()[-1]["status"] == "aborted"


def test_a_refused_plan_says_why_in_words_and_points_can_be_adjusted(
    open_page, api, console
) -> None:
    # Two clicks on bare floor far from the object: the planner finds no object to grasp.
    page = open_page()
    page.get_by_role("button", name="Take control").click()
    # The lease's line changes the layout: clicks on the view wait for it.
    expect(page.get_by_text("You have control")).to_be_visible()
    scans = api.get("/api/scans").json()
    if not scans or scans[-1]["status"] != "done":
        _scan(page)
        expect_phase(page, "scanned")
    expect(page.get_by_label("Grasp view")).to_have_class(PICKABLE)
    click_on_image(page, "Grasp view", np.array([20.0, 20.0]), IMAGE)
    click_on_image(page, "Grasp view", np.array([40.0, 22.0]), IMAGE)
    page.get_by_role("button", name="Plan grasp").click()
    message = page.locator("#plan-msg")
    expect(message).to_contain_text("No plan:")
    assert len(message.inner_text()) > 30
    expect(page.get_by_role("button", name="Approve")).to_be_disabled()
    shot(page, "refused-plan")

    # The points are draggable: p2 follows the mouse.
    box = page.get_by_label("Grasp view").bounding_box()
    sx, sy = box["width"] / IMAGE[0], box["height"] / IMAGE[1]
    page.mouse.move(box["x"] + 40.5 * sx, box["y"] + 22.5 * sy)
    page.mouse.down()
    page.mouse.move(box["x"] + 60.5 * sx, box["y"] + 52.5 * sy, steps=5)
    page.mouse.up()
    expect(page.locator("#p2")).to_have_text("60, 52")
    expect(page.locator("#p1")).to_have_text("20, 20")

    # Two points picked in the 3D view arrive as p1 and p2 on the grasp view.
    scan_id = api.get("/api/scans").json()[-1]["id"]
    console.app.state.stream.publish_event(Pick3DEvent(scan_id, [100.0, 80.0], [130.0, 90.0]))
    expect(page.locator("#p1")).to_have_text("100, 80")
    expect(page.locator("#p2")).to_have_text("130, 90")
    expect(page.get_by_role("button", name="Plan grasp")).to_be_enabled()
    page.get_by_role("button", name="Reset points").click()
    expect(page.locator("#p1")).to_have_text("–")
    expect(page.get_by_role("button", name="Plan grasp")).to_be_disabled()

"""What the operator sees on a dive, in real Chromium: the vehicle's attitude as `/api/state`
says it, the laser calibration in use (the kinematic model before any) with its Calibrate
button, the phase `calibrating`, and the visual-vs-navigation offset of a held scan.

The page's websocket is the console's own where the test only watches; where it must show
a given state (a phase, an offset lost), the test holds the page's websocket and sends it
telemetry events of the console's own shape, built from a real `/api/state`."""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, Route, WebSocketRoute, expect

from server.config import Config
from server.pipeline.pose import Pose
from tests.api.live import TOKEN, Console, running_console

from .conftest import FAILED, reset_sim, shot, tidy

CALIBRATION = "**/api/calibration/laser"
WEB = Path(__file__).resolve().parents[2] / "web"
# Robot time a scan at 0.3 rad/s may take, the arm's move to the sweep start included (about
# 6 s on the dive) [s].
SCAN_ROBOT_S = 20.0


@pytest.fixture(scope="module")
def console(browser_config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    """A dive at 160x120, paced (its sim then leaves the machine's second core alone; one
    short scan and one aborted calibration run on it), with a data dir of its own: no
    calibration has ever been attempted there."""
    config = browser_config.replace(
        **{
            "camera.width": 160,
            "camera.height": 120,
            "sim.realism": "dive",
            "sim.realtime": True,
            "server.data_dir": str(tmp_path_factory.mktemp("dive-page-data")),
        }
    )
    with running_console(config) as console:
        yield console


class HeldSocket:
    """The page's websocket, held by the test: nothing from the console reaches the page but
    what `send` gives it."""

    def __init__(self) -> None:
        self.route: WebSocketRoute | None = None

    def attach(self, route: WebSocketRoute) -> None:
        self.route = route

    def send(self, event: dict) -> None:
        assert self.route is not None, "the page has not opened its websocket"
        self.route.send(json.dumps(event))


@pytest.fixture
def held_page(
    browser: Browser, console: Console, request: pytest.FixtureRequest
) -> Iterator[Callable[[], tuple[Page, HeldSocket, list[dict]]]]:
    """Open the page with its websocket held; also returns the `GET /api/state` bodies the
    page read (the console's real answers). Page errors fail the test."""
    contexts, errors = [], []

    def _open() -> tuple[Page, HeldSocket, list[dict]]:
        context = browser.new_context(viewport={"width": 1280, "height": 720})
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        socket, states = HeldSocket(), []

        def _state(route: Route) -> None:
            response = route.fetch()
            states.append(response.json())
            route.fulfill(response=response)

        page.route("**/api/state", _state)
        page.route_web_socket(re.compile(r"/ws\?"), socket.attach)
        page.goto(f"{console.base_url}/?token={TOKEN}")
        page.wait_for_function("document.getElementById('phase').textContent !== '–'")
        assert socket.route is not None
        return page, socket, states

    yield _open
    if request.node.stash.get(FAILED, False):
        for i, page in enumerate(p for c in contexts for p in c.pages):
            shot(page, f"failed-{request.node.name}-{i}")
    for context in contexts:
        context.close()
    tidy(console)
    assert not errors, f"errors on the page: {errors}"


def _shown_deg(page: Page, id_: str) -> float:
    return float(page.locator(f"#{id_}").inner_text())


def _expect_attitude(page: Page, vehicle: dict) -> None:
    """The page shows roll, pitch (2 decimals) and yaw (1 decimal) of `vehicle` in degrees."""
    for key, digits in (("roll", 2), ("pitch", 2), ("yaw", 1)):
        want = math.degrees(vehicle[key])
        expect(page.locator(f"#veh-{key}")).to_have_text(re.compile(r"^-?\d+\.\d+$"))
        assert abs(_shown_deg(page, f"veh-{key}") - want) <= 0.5 * 10**-digits + 1e-9, (
            key,
            page.locator(f"#veh-{key}").inner_text(),
            want,
        )


def test_the_attitude_is_the_states_in_degrees(held_page, api: httpx.Client) -> None:
    page, socket, states = held_page()
    # What GET /api/state said is what the panel shows (the page has nothing else yet).
    assert len(states) == 1
    vehicle = states[0]["vehicle"]
    # A dive: the vehicle tilts (an ideal one reads exactly 0; right after a reset the tilt may
    # still be tiny, so only "not exactly level" is asked).
    assert vehicle["roll"] != 0.0 and vehicle["pitch"] != 0.0, vehicle
    _expect_attitude(page, vehicle)
    # A telemetry event (the same shape) later: the panel follows it.
    state = api.get("/api/state").json()
    state["vehicle"] |= {"roll": math.radians(-3.456), "pitch": math.radians(1.234)}
    socket.send({"type": "telemetry", **state})
    expect(page.locator("#veh-roll")).to_have_text("-3.46")
    expect(page.locator("#veh-pitch")).to_have_text("1.23")
    _expect_attitude(page, state["vehicle"])
    shot(page, "dive-attitude")


def test_before_any_calibration_the_page_says_kinematic_model(open_page, api) -> None:
    r = api.get("/api/calibration/laser")
    assert r.status_code == 404 or not r.json()["in_use"], r.text
    page = open_page()
    expect(page.get_by_label("Link state")).to_have_text("live")
    expect(page.get_by_label("Laser calibration")).to_have_text("kinematic model")
    expect(page.locator("#calib-msg")).to_be_hidden()
    expect(page.get_by_role("button", name="Calibrate")).to_be_enabled()
    # No scan is held: no offset shown.
    state = api.get("/api/state").json()
    assert state.get("relocalisation") is None
    expect(page.get_by_label("Visual vs navigation offset")).to_be_hidden()
    # And the live attitude is there, as numbers.
    expect(page.locator("#veh-roll")).to_have_text(re.compile(r"^-?\d+\.\d\d$"))
    expect(page.locator("#veh-pitch")).to_have_text(re.compile(r"^-?\d+\.\d\d$"))


def _calibration(**fields) -> dict:
    body = {
        "id": "cal-1",
        "status": "done",
        "rotation_deg": [0.0, 0.1234, -0.0456],
        "offset_m": [0.00031, 0.0, 0.0],
        "sigma": {"ry_deg": 0.0041, "rz_deg": 0.0032, "dx_m": 0.00002},
        "residual_mm": 0.12,
        "points": 4321,
        "error": None,
        "finished_utc": (datetime.now(UTC) - timedelta(minutes=12)).isoformat(),
        "in_use": True,
    }
    return body | fields


def test_the_calibration_in_use_its_age_and_calibrate(held_page, api: httpx.Client) -> None:
    """GET /api/calibration/laser's answers (the contract's bodies) as the page shows them,
    and Calibrate's request."""
    answer: dict = {"body": _calibration()}
    posted: list[dict] = []

    def _calibration_route(route: Route) -> None:
        if route.request.method == "POST":
            posted.append(
                {
                    "auth": route.request.headers.get("authorization"),
                    "body": route.request.post_data_json,
                }
            )
            answer["body"] = _calibration(
                status="running", id="cal-2", in_use=False, finished_utc=None, residual_mm=None
            )
            route.fulfill(status=202, json={"id": "cal-2"})
        else:
            route.fulfill(json=answer["body"])

    page, socket, _ = held_page()
    page.route(CALIBRATION, _calibration_route)
    state = api.get("/api/state").json()

    def phase(name: str) -> None:
        socket.send({"type": "telemetry", **(state | {"phase": name})})
        expect(page.get_by_label("Phase")).to_have_text(name)

    phase("scanned")  # a phase change: the page reads the calibration again
    calib = page.get_by_label("Laser calibration")
    expect(calib).to_have_text(
        "ry 0.123° ± 0.004 · rz -0.046° ± 0.003 · dx 0.31 ± 0.02 mm · 12 min ago"
    )
    assert "4321 points" in (calib.get_attribute("title") or "")
    button = page.get_by_role("button", name="Calibrate")
    expect(button).to_be_enabled()
    # Calibrate is off where a scan may not start, on where it may.
    for name, enabled in (
        ("scanning", False),
        ("executing", False),
        ("stopped", False),
        ("idle", True),
        ("failed", True),
    ):
        phase(name)
        (expect(button).to_be_enabled if enabled else expect(button).to_be_disabled)()

    button.click()
    expect(calib).to_have_text("calibrating…")
    assert posted == [{"auth": f"Bearer {TOKEN}", "body": {}}]
    phase("calibrating")
    expect(button).to_be_disabled()
    expect(page.get_by_role("button", name="Abort")).to_be_enabled()
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_disabled()
    shot(page, "calibrating")

    # It fails: the kinematic model stays, and the reason is said.
    answer["body"] = _calibration(
        status="failed", id="cal-2", in_use=False, error="the sweeps leave rz unobservable"
    )
    phase("idle")
    expect(calib).to_have_text("kinematic model")
    expect(page.locator("#calib-msg")).to_have_text(
        "Last calibration failed: the sweeps leave rz unobservable"
    )
    expect(page.get_by_label("Alerts")).to_contain_text("the sweeps leave rz unobservable")
    # A failure after a good calibration: that one stays in use, and the page says so.
    answer["body"] = _calibration(
        status="failed",
        id="cal-3",
        in_use=False,
        error="aborted by the operator",
        current=_calibration(),
    )
    phase("aborted")
    expect(calib).to_contain_text("ry 0.123° ± 0.004 · rz -0.046° ± 0.003 · dx 0.31 ± 0.02 mm")
    expect(page.locator("#calib-msg")).to_have_text(
        "Last calibration failed: aborted by the operator"
    )
    # Gone back to the kinematic model (DELETE): a done one no longer in use.
    answer["body"] = _calibration(in_use=False)
    phase("scanned")
    expect(calib).to_have_text("kinematic model")
    expect(page.locator("#calib-msg")).to_be_hidden()


def test_the_visual_vs_navigation_offset_and_its_loss(held_page, api: httpx.Client) -> None:
    page, socket, _ = held_page()
    offset = page.get_by_label("Visual vs navigation offset")
    expect(offset).to_be_hidden()
    state = api.get("/api/state").json()
    reloc = {
        "ok": True,
        "dx_m": 0.0123,
        "dy_m": -0.0041,
        "dz_m": 0.0009,
        "dyaw_rad": math.radians(0.3),
        "age_s": 0.2,
    }
    socket.send({"type": "telemetry", **state, "phase": "executing", "relocalisation": reloc})
    expect(offset).to_be_visible()
    expect(offset).to_have_text(
        "visual − navigation x +12 · y -4 · z +1 mm · yaw +0.30° · fix 0.2 s ago"
    )
    expect(offset).not_to_have_class(re.compile(r"\bbad\b"))
    lost = reloc | {"ok": False, "age_s": 1.7}
    socket.send({"type": "telemetry", **state, "phase": "executing", "relocalisation": lost})
    expect(offset).to_contain_text("visual estimate lost")
    expect(offset).to_contain_text("last good fix 1.7 s ago")
    expect(offset).to_have_class(re.compile(r"\bbad\b"))
    expect(page.get_by_label("Alerts")).to_contain_text("Visual estimate lost")
    shot(page, "visual-estimate-lost")
    socket.send({"type": "telemetry", **state, "phase": "succeeded", "relocalisation": None})
    expect(offset).to_be_hidden()


def test_the_pages_vehicle_pose_has_the_consoles_roll_and_pitch(browser: Browser) -> None:
    """geometry.js's T_world_vehicle (the live cloud overlay's) is the console's `Pose`."""
    origin = "http://geometry.test"

    def _serve(route: Route) -> None:
        name = route.request.url.removeprefix(origin + "/")
        if name == "blank.html":
            route.fulfill(body="<!doctype html>", content_type="text/html")
        else:
            route.fulfill(body=(WEB / name).read_text(), content_type="text/javascript")

    page = browser.new_page()
    try:
        page.route(f"{origin}/**", _serve)
        page.goto(f"{origin}/blank.html")
        poses = [
            (0.3, -0.2, 1.3, 0.7, 0.05, -0.08),
            (1.0, 2.0, 3.0, -2.5, 0.0, 0.3),
            (0, 0, 1, 1, 0, 0),
        ]
        got = page.evaluate(
            """async (poses) => {
                const g = await import('/geometry.js');
                return poses.map(([x, y, z, yaw, roll, pitch]) =>
                    g.vehicleTransform({ x, y, z, yaw, roll, pitch }));
            }""",
            poses,
        )
        level = page.evaluate(
            "async () => (await import('/geometry.js')).vehicleTransform({x: 1, y: 2, z: 3, yaw: 0.4})"
        )
    finally:
        page.close()
    for (x, y, z, yaw, roll, pitch), T in zip(poses, got, strict=True):
        want = Pose(x, y, z, yaw, roll=roll, pitch=pitch).as_matrix()
        np.testing.assert_allclose(np.asarray(T), want, atol=1e-12)
    np.testing.assert_allclose(np.asarray(level), Pose(1, 2, 3, 0.4).as_matrix(), atol=1e-12)


def test_calibrate_on_the_console_and_abort_it(open_page, api: httpx.Client) -> None:
    """The console's own calibration: Calibrate enters `calibrating` (shown as such), Abort
    ends it in the phase it left, and the page says it failed and the model stays."""
    page = open_page()
    expect(page.get_by_label("Link state")).to_have_text("live")
    before = api.get("/api/state").json()["phase"]
    expect(page.get_by_label("Phase")).to_have_text(before)
    calib = page.get_by_label("Laser calibration")
    expect(calib).to_have_text("kinematic model")
    page.get_by_role("button", name="Calibrate").click()
    expect(page.get_by_label("Phase")).to_have_text("calibrating")
    expect(calib).to_have_text("calibrating…")
    expect(page.get_by_role("button", name="Calibrate")).to_be_disabled()
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_disabled()
    body = api.get("/api/calibration/laser").json()
    assert body["status"] == "running" and not body["in_use"], body
    page.get_by_role("button", name="Abort").click()
    expect(page.get_by_label("Phase")).to_have_text(before)
    expect(calib).to_have_text("kinematic model")
    body = api.get("/api/calibration/laser").json()
    assert body["status"] == "failed", body
    expect(page.locator("#calib-msg")).to_have_text(f"Last calibration failed: {body['error']}")
    expect(page.get_by_label("Alerts")).to_contain_text(
        f"Laser calibration failed: {body['error']}"
    )
    expect(page.get_by_role("button", name="Calibrate")).to_be_enabled()


def _offset_text(r: dict) -> str:
    """The page's words for a relocalisation (web/relocalisation.js `offsetText`)."""
    mm = {k: f"{1000 * r[k]:+.0f}" for k in ("dx_m", "dy_m", "dz_m")}
    return (
        f"x {mm['dx_m']} · y {mm['dy_m']} · z {mm['dz_m']} mm · "
        f"yaw {math.degrees(r['dyaw_rad']):+.2f}°"
    )


def test_a_held_scan_shows_the_consoles_offset(held_page, api: httpx.Client) -> None:
    """After a scan on the dive the console holds its floor: the offset `/api/state` gives is
    the one the page shows (runs last here: before it, no scan is held)."""
    reset_sim(api)
    start_s = api.get("/api/state").json()["robot_time_s"]
    r = api.post("/api/scans", json={"speed": 0.3})
    assert r.status_code == 202, r.text
    scan_id = r.json()["id"]

    def robot_s() -> float:
        return api.get("/api/state").json()["robot_time_s"] - start_s

    # On the robot's clock (a busy machine runs the paced sim slower than real time).
    while (scan := api.get(f"/api/scans/{scan_id}").json())["status"] == "running":
        assert robot_s() < SCAN_ROBOT_S, "the scan did not end"
        time.sleep(0.2)
    assert scan["status"] == "done", scan["error"]
    while api.get("/api/state").json()["relocalisation"] is None:
        assert robot_s() < SCAN_ROBOT_S + 5.0, "the scan's floor is not held"
        time.sleep(0.2)
    page, _, states = held_page()
    reloc = states[0]["relocalisation"]
    assert reloc is not None, states[0]
    offset = page.get_by_label("Visual vs navigation offset")
    expect(offset).to_be_visible()
    if reloc["ok"]:
        expect(offset).to_have_text(
            f"visual − navigation {_offset_text(reloc)} · fix {reloc['age_s']:.1f} s ago"
        )
    else:
        expect(offset).to_contain_text("visual estimate lost")
        expect(offset).to_contain_text(_offset_text(reloc))
    shot(page, "held-scan-offset")

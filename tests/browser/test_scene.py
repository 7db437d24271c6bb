"""Starting over and playing back: the sim's Reset scene returns the page to idle and clears
the last scan; on a replay the page says REPLAY, why Scan is off, and when it has ended."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect

from server.api import create_app
from server.config import Config
from server.recording import RECORDING_FILE, is_complete
from tests.api.live import AUTH, TOKEN, Console, serve

from .conftest import MISSION_TIMEOUT_MS, expect_phase, reset_sim, shot


def _scan(api: httpx.Client) -> dict:
    """One scan through the API, run to its end."""
    r = api.post("/api/scans", json={})
    assert r.status_code == 202, r.text
    deadline = time.monotonic() + MISSION_TIMEOUT_MS / 1e3
    while (scan := api.get(f"/api/scans/{r.json()['id']}").json())["status"] == "running":
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.1)
    assert scan["status"] == "done", scan["error"]
    return scan


def test_reset_scene_returns_the_page_to_idle_and_clears_the_last_scan(open_page, api) -> None:
    reset_sim(api, "amphora", 0)
    scan = _scan(api)
    page = open_page()
    expect_phase(page, "scanned", 15_000)
    expect(page.locator("#grasp-scan")).to_have_text(f"scan {scan['id']}")
    expect(page.locator("#grasp-empty")).to_be_hidden()  # the scan's view is loaded
    section = page.get_by_role("region", name="Sim scene")
    expect(section).to_be_visible()
    page.get_by_label("Scene", exact=True).select_option("urchin")
    page.get_by_label("Seed", exact=True).fill("4")
    page.get_by_role("button", name="Reset scene").click()
    expect_phase(page, "idle", 30_000)
    # The last scan saw the amphora: its view, cloud, points and plan are gone from the page.
    expect(page.locator("#grasp-scan")).to_have_text("no scan yet")
    expect(page.locator("#grasp-empty")).to_be_visible()
    expect(page.get_by_role("button", name="Plan grasp")).to_be_disabled()
    expect(page.get_by_label("Alerts")).to_contain_text("Scene reset: urchin, seed 4")
    assert api.get("/api/sim/truth").json()["objects"][0]["name"] == "urchin"
    assert api.get("/api/state").json()["phase"] == "idle"
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_enabled()
    shot(page, "after-reset")


@pytest.fixture
def replay_console(
    console: Console, api: httpx.Client, browser_config: Config, tmp_path: Path
) -> Iterator[Console]:
    """A second console that replays a scan just recorded on the sim, at half speed."""
    reset_sim(api, "amphora", 1)
    scan = _scan(api)
    path = console.app.state.console.scans.dir(scan["id"]) / RECORDING_FILE
    deadline = time.monotonic() + 30
    while not (path.exists() and is_complete(path)):
        assert time.monotonic() < deadline, f"{path} was not finished"
        time.sleep(0.1)
    config = browser_config.replace(
        **{
            "driver.type": "replay",
            "replay.recording": str(path),
            "replay.speed": 0.5,
            "server.data_dir": str(tmp_path / "replay-data"),
        }
    )
    app = create_app(config, token=TOKEN)
    with serve(app) as url:
        yield Console(app, url, url.replace("http://", "ws://") + "/ws")


def test_a_replay_says_so_why_scan_is_off_and_when_it_has_ended(
    browser: Browser, replay_console: Console
) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 720})
    errors: list[str] = []
    try:
        page: Page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"{replay_console.base_url}/?token={TOKEN}")
        link = page.get_by_label("Link state")
        expect(link).to_have_text("replay")
        expect(page.get_by_role("status", name="Replay", exact=True)).to_contain_text(
            RECORDING_FILE
        )
        expect(page.locator("#camera-mode")).to_have_text("replay")
        scan = page.get_by_role("button", name="Scan", exact=True)
        expect(scan).to_be_disabled()
        expect(scan).to_have_attribute("title", re.compile("replaying a recording"))
        expect(page.get_by_text("Scan is off (there is no robot to command)")).to_be_visible()
        # Only the sim's scene can be reset.
        expect(page.get_by_role("region", name="Sim scene")).to_be_hidden()
        expect(page.get_by_role("button", name="Reset scene")).to_be_hidden()

        expect(link).to_have_text("replay ended", timeout=MISSION_TIMEOUT_MS)
        banner = page.get_by_role("status", name="Replay", exact=True)
        expect(banner).to_contain_text("Replay ended")
        expect(banner).to_contain_text("--driver replay")
        expect(page.locator("#camera-mode")).to_have_text("replay ended")
        expect(scan).to_be_disabled()
        with httpx.Client(base_url=replay_console.base_url, headers=AUTH, timeout=30) as api:
            assert api.get("/api/state").json()["replay"]["ended"] is True
            # The replayed scan stays to browse: its view is on the page.
            replayed = api.get("/api/scans").json()[-1]
        expect(page.locator("#grasp-scan")).to_have_text(f"scan {replayed['id']}")
        shot(page, "replay-ended")
    finally:
        context.close()
    assert not errors, f"errors on the page: {errors}"

"""The one Abort button: it asks the console to abort whatever runs (POST /api/abort), never
guessing on the page which scan or grasp that is."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import expect

from tests.api.live import Console

from .conftest import expect_phase, reset_sim


def _has_abort_route(console: Console) -> bool:
    return "/api/abort" in console.app.openapi()["paths"]


def test_abort_posts_api_abort_and_the_running_scan_ends_aborted(
    open_page, api: httpx.Client, console: Console
) -> None:
    if not _has_abort_route(console):
        pytest.skip("this console has no POST /api/abort yet")
    reset_sim(api, "amphora", seed=2)
    page = open_page()
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("You have control")).to_be_visible()
    abort = page.get_by_role("button", name="Abort", exact=True)
    expect(abort).to_be_disabled()  # nothing runs
    page.get_by_label("Sweep speed (rad/s)").fill("0.05")  # slow: still sweeping when Abort lands
    page.get_by_role("button", name="Scan", exact=True).click()
    expect_phase(page, "scanning")
    with page.expect_request(lambda r: r.method == "POST" and "/abort" in r.url) as sent:
        abort.click()
    request = sent.value
    assert request.url.endswith("/api/abort"), request.url
    response = request.response()
    assert response is not None and response.status == 200, response and response.text()
    scan_id = api.get("/api/scans").json()[-1]["id"]
    assert response.json() == {"aborted": {"kind": "scan", "id": scan_id}}
    expect_phase(page, "aborted")
    assert api.get(f"/api/scans/{scan_id}").json()["status"] == "aborted"
    expect(page.locator("#scan-msg")).to_contain_text("Scan aborted")
    expect(abort).to_be_disabled()

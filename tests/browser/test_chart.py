"""The drift chart's dashed line is the scan's `trajectory_world` as the console sends it: the
page draws no tracker estimate of its own (it does not redo WMC0 0Mt VMC^-1)."""

from __future__ import annotations

import json

import httpx
from playwright.sync_api import Page, Route, expect

SCAN_ID = "chart-test-scan"
# Pixels of the estimate's colour (#ffb13b, also blended by antialiasing into the dark strips:
# red over green over blue) in the strips, above the legend line.
ESTIMATE_PIXELS = """() => {
    const c = document.getElementById("chart");
    const legend = 16 * (window.devicePixelRatio || 1);
    const d = c.getContext("2d").getImageData(0, 0, c.width, Math.max(1, c.height - legend)).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
        if (d[i] > d[i + 1] + 20 && d[i + 1] > d[i + 2] + 40 && d[i] > d[i + 2] + 80) n += 1;
    }
    return n;
}"""


def _scan_record(api: httpx.Client, with_world: bool) -> dict:
    """A finished scan that started now on the robot's clock; its camera displacement moves
    5 cm along x over 3 s, and (with_world) so does the vehicle in `trajectory_world` (whose
    times are robot time, where the trajectory's count from the scan's start)."""
    state = api.get("/api/state").json()
    v, t0 = state["vehicle"], state["robot_time_s"]
    steps = [k / 10 for k in range(31)]
    record = {
        "id": SCAN_ID,
        "status": "done",
        "progress": 1.0,
        "frames": 30,
        "frames_received": 30,
        "points": 0,
        "error": None,
        "started_robot_s": t0,
        "T_world_camera": [
            [1.0, 0.0, 0.0, v["x"]],
            [0.0, -1.0, 0.0, v["y"]],
            [0.0, 0.0, -1.0, v["z"]],
            [0.0, 0.0, 0.0, 1.0],
        ],
        "trajectory": [{"t": t, "x": 0.05 * t / 3, "y": 0.0, "z": 0.0, "yaw": 0.0} for t in steps],
    }
    if with_world:
        record["trajectory_world"] = [
            {"t": t0 + t, "x": v["x"] + 0.05 * t / 3, "y": v["y"], "z": v["z"], "yaw": v["yaw"]}
            for t in steps
        ]
    return record


def _serve_scan(page: Page, record: dict) -> None:
    """The page sees this one scan (and no plan on it) instead of the console's."""

    def scans(route: Route) -> None:
        route.fulfill(status=200, content_type="application/json", body=json.dumps([record]))

    def scan(route: Route) -> None:
        route.fulfill(status=200, content_type="application/json", body=json.dumps(record))

    page.route("**/api/scans", scans)
    page.route(f"**/api/scans/{SCAN_ID}", scan)


def _open_with_scan(open_page, api: httpx.Client, with_world: bool) -> Page:
    page = open_page()
    _serve_scan(page, _scan_record(api, with_world))
    page.reload()  # read again, through the routes
    expect(page.locator("#scan-msg")).to_contain_text("Done:")
    # One redraw of the chart after the scan was read (the chart draws when it has news).
    before = page.evaluate("document.getElementById('chart').toDataURL()")
    page.wait_for_function("(b) => document.getElementById('chart').toDataURL() !== b", arg=before)
    return page


def test_the_drift_chart_plots_trajectory_world(open_page, api: httpx.Client) -> None:
    page = _open_with_scan(open_page, api, with_world=True)
    page.wait_for_function(f"({ESTIMATE_PIXELS})() > 40")


def test_without_trajectory_world_the_chart_has_no_tracker_line(
    open_page, api: httpx.Client
) -> None:
    page = _open_with_scan(open_page, api, with_world=False)
    assert page.evaluate(ESTIMATE_PIXELS) == 0

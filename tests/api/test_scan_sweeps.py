"""`POST /api/scans` with `sweeps` and `coverage`: what does not go together, or lies outside
the limits, is a 422 naming it (and starts nothing); a valid multi-sweep scan is planned in
the 202 reply and reports each sweep in its status."""

from __future__ import annotations

import math
import time

import httpx
import pytest

ZERO = {"x": 0.0, "y": 0.0, "yaw": 0.0}


def _scan_count(api: httpx.Client) -> int:
    return len(api.get("/api/scans").json())


@pytest.mark.parametrize(
    ("body", "names"),
    [
        # A top-level range with sweeps, under either name.
        ({"sweeps": [{"vehicle_offset": ZERO}], "sweep_from": 1.0}, ["sweeps", "sweep_from"]),
        ({"sweeps": [{"vehicle_offset": ZERO}], "elbow_to": 1.9}, ["sweeps", "elbow_to"]),
        # Sweeps with coverage, whichever.
        ({"sweeps": [{"vehicle_offset": ZERO}], "coverage": "auto"}, ["sweeps", "coverage"]),
        ({"sweeps": [{"vehicle_offset": ZERO}], "coverage": "single"}, ["sweeps", "coverage"]),
        # The first sweep from anywhere but the start.
        (
            {"sweeps": [{"vehicle_offset": {"x": 0.1, "y": 0.0, "yaw": 0.0}}]},
            ["sweeps[0].vehicle_offset", "zero"],
        ),
        # Offsets past the limits: 1.6 m and pi.
        (
            {"sweeps": [{"vehicle_offset": ZERO}, {"vehicle_offset": {"x": 1.61}}]},
            ["sweeps[1].vehicle_offset", "1.6 m"],
        ),
        (
            {"sweeps": [{"vehicle_offset": ZERO}, {"vehicle_offset": {"y": -1.7}}]},
            ["sweeps[1].vehicle_offset", "1.6 m"],
        ),
        (
            {"sweeps": [{"vehicle_offset": ZERO}, {"vehicle_offset": {"yaw": math.pi + 0.01}}]},
            ["sweeps[1].vehicle_offset", "pi"],
        ),
        # None, or more than four.
        ({"sweeps": []}, ["sweeps", "1 to 4"]),
        ({"sweeps": [{"vehicle_offset": ZERO}] * 5}, ["sweeps", "1 to 4"]),
        # A sweep's own range outside the sweep joint's.
        (
            {"sweeps": [{"vehicle_offset": ZERO}, {"sweep_from": 9.0, "sweep_to": 1.5}]},
            ["sweeps[1].sweep_from"],
        ),
    ],
)
def test_sweeps_that_do_not_fit_are_a_422_naming_them(
    api: httpx.Client, body: dict, names: list[str]
) -> None:
    before = _scan_count(api)
    r = api.post("/api/scans", json=body)
    assert r.status_code == 422, r.text
    for name in names:
        assert name in r.text, (name, r.text)
    assert _scan_count(api) == before  # nothing started


@pytest.mark.parametrize(
    "body",
    [
        {"coverage": "everything"},
        {"sweeps": [{"vehicle_offset": {"x": "far"}}]},
        {"sweeps": [{"vehicle_offset": ZERO, "speed": 0.2}]},  # the speed is top-level
        {"sweeps": [{"offset": ZERO}]},
    ],
)
def test_malformed_sweeps_or_coverage_are_a_422(api: httpx.Client, body: dict) -> None:
    r = api.post("/api/scans", json=body)
    assert r.status_code == 422, r.text


def test_a_two_sweep_scan_is_planned_and_reports_both_sweeps(api: httpx.Client) -> None:
    assert api.post("/api/sim/reset", json={"seed": 3, "scene": "amphora"}).status_code == 200
    second = {"x": 0.04, "y": -0.03, "yaw": 0.05}
    body = {
        "sweeps": [{"vehicle_offset": ZERO}, {"vehicle_offset": second, "sweep_to": 1.9}],
        "speed": 0.3,
    }
    r = api.post("/api/scans", json=body)
    assert r.status_code == 202, r.text
    reply = r.json()
    first_plan, second_plan = reply["planned_sweeps"]
    assert first_plan["vehicle_offset"] == ZERO
    assert second_plan["vehicle_offset"] == second
    # Its sweep_from is the config's, its sweep_to as given, at the top-level speed.
    assert (second_plan["sweep_from"], second_plan["sweep_to"]) == (0.95, 1.9)
    assert second_plan["speed"] == 0.3
    deadline = time.monotonic() + 300.0
    while (scan := api.get(f"/api/scans/{reply['id']}").json())["status"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    assert scan["status"] == "done", scan["error"]
    assert scan["coverage"] == "single"
    assert scan["progress"] == 1.0
    assert [s["vehicle_offset"] for s in scan["sweeps"]] == [ZERO, second]
    a, b = scan["sweeps"]
    assert a["residual_mm"] is None and b["reason"] is None, b
    assert b["frames"] > 10 and b["points"] > 100
    assert b["residual_mm"] is not None and b["residual_mm"] < 2.0
    assert a["points"] + b["points"] == scan["points"]
    assert scan["params"]["sweep_to"] == 2.0  # the first sweep's

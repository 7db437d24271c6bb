"""`GET /api/scans/{id}/coverage` on a served console (the API tests' config, ideal sim, at
320x240 unpaced): while the scan runs the stripe has not reached all of the view yet; at its
end the lit cells are exactly those the scan's cloud projects into, the amphora's shadow lies
on the side away from the laser, viewers may ask, and an unknown scan is 404."""

from __future__ import annotations

import secrets
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from server.config import Config
from server.operators import add_operator, operators_path, revoke_operator
from server.scans.store import read_ply

from .live import AUTH, Console, running_console

W, H = 320, 240


@pytest.fixture(scope="module")
def console(config: Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    cfg = config.replace(
        **{
            "camera.width": W,
            "camera.height": H,
            "sim.realtime": False,
            "server.data_dir": str(tmp_path_factory.mktemp("coverage")),
        }
    )
    with running_console(cfg) as console:
        yield console


@pytest.fixture(scope="module")
def scanned(console: Console) -> dict:
    """The amphora (seed 0) scanned once; the coverage asked for midway through the sweep."""
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=60.0) as api:
        assert api.post("/api/sim/reset", json={"seed": 0, "scene": "amphora"}).status_code == 200
        r = api.post("/api/scans", json={"speed": 0.15})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        midway = None
        deadline = time.monotonic() + 240.0
        while (scan := api.get(f"/api/scans/{sid}").json())["status"] == "running":
            assert time.monotonic() < deadline, "the scan did not end"
            if midway is None and scan["points"] >= 300 and scan["progress"] < 0.45:
                r = api.get(f"/api/scans/{sid}/coverage")
                assert r.status_code == 200, r.text
                midway = {"coverage": r.json(), "progress": scan["progress"]}
            time.sleep(0.05)
        assert scan["status"] == "done", scan["error"]
        assert midway is not None, "no coverage was asked for while the scan ran"
        final = api.get(f"/api/scans/{sid}/coverage")
        assert final.status_code == 200, final.text
        cloud = api.get(f"/api/scans/{sid}/cloud.ply")
        assert cloud.status_code == 200
        cam = api.get("/api/camera").json()
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
        return {
            "scan": scan,
            "midway": midway,
            "final": final.json(),
            "points": read_ply(cloud.content)[0],
            "K": K,
        }


def _letters(body: dict) -> np.ndarray:
    return np.array([list(row) for row in body["cells"]])


def test_the_lit_cells_are_the_cells_the_cloud_falls_in(scanned: dict) -> None:
    body = scanned["final"]
    assert set(body) == {
        "box",
        "box_source",
        "cell_px",
        "rows",
        "cols",
        "cells",
        "lit_fraction",
        "shadow_fraction",
        "unswept_fraction",
    }
    # 8 px at 640 px width, or the stripe's step between frames where that is more.
    cell = body["cell_px"]
    assert 4 <= cell <= 12
    assert body["box_source"] == "object"  # no roi_object: the amphora's box
    x, y, w, h = body["box"]
    assert 0 <= x and 0 <= y and x + w <= W and y + h <= H and w >= 40 and h >= 40
    cells = _letters(body)
    assert cells.shape == (body["rows"], body["cols"]) == (-(-h // cell), -(-w // cell))
    # By hand: the cloud through WMC0^-1 and K, binned in the box's cells.
    T = np.array(scanned["scan"]["T_world_camera"])
    p = (scanned["points"] - T[:3, 3]) @ T[:3, :3]
    uv = p @ scanned["K"].T
    uv = uv[:, :2] / uv[:, 2:3]
    c = np.floor((uv[:, 0] - x) / cell).astype(int)
    r = np.floor((uv[:, 1] - y) / cell).astype(int)
    inside = (c >= 0) & (c < cells.shape[1]) & (r >= 0) & (r < cells.shape[0])
    inside &= (uv[:, 0] < W) & (uv[:, 1] < H)
    hit = np.zeros(cells.shape, bool)
    hit[r[inside], c[inside]] = True
    assert np.array_equal(cells == "L", hit)
    fractions = {k: float(np.mean(cells == k)) for k in "LSU"}
    assert body["lit_fraction"] == pytest.approx(fractions["L"])
    assert body["shadow_fraction"] == pytest.approx(fractions["S"])
    assert body["unswept_fraction"] == pytest.approx(fractions["U"])


def test_the_amphoras_shadow_lies_away_from_the_laser(scanned: dict) -> None:
    body = scanned["final"]
    cells = _letters(body)
    assert body["shadow_fraction"] > 0.05
    # The laser comes from the arm's side, ahead of the camera (larger u): the body hides
    # the floor and its own far side at smaller u.
    cols = np.nonzero(cells == "S")[1]
    lit_cols = np.nonzero(cells == "L")[1]
    assert np.median(cols) < np.median(lit_cols)


def test_while_the_scan_runs_the_stripe_has_not_reached_all_of_the_view(scanned: dict) -> None:
    mid, final = scanned["midway"]["coverage"], scanned["final"]
    assert mid["unswept_fraction"] > 0.1 + final["unswept_fraction"], (mid, final)
    # The stripe sweeps from the laser's side (larger u) on: what it has not reached yet
    # lies at smaller u than what it has lit.
    cells = _letters(mid)
    assert np.median(np.nonzero(cells == "U")[1]) < np.median(np.nonzero(cells == "L")[1])


@pytest.fixture
def viewer(console: Console) -> Iterator[str]:
    path = operators_path(console.app.state.config.server.data_dir)
    name = f"vic-{secrets.token_hex(3)}"
    token = add_operator(path, name, "viewer")
    try:
        yield token
    finally:
        revoke_operator(path, name)


def test_a_viewer_may_ask_and_an_unknown_scan_is_404(
    console: Console, viewer: str, scanned: dict
) -> None:
    sid = scanned["scan"]["id"]
    with httpx.Client(
        base_url=console.base_url, headers={"Authorization": f"Bearer {viewer}"}, timeout=60.0
    ) as v:
        deadline = time.monotonic() + 5.0
        while (r := v.get(f"/api/scans/{sid}/coverage")).status_code == 401:
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert r.status_code == 200, r.text
        assert r.json() == scanned["final"]
        r = v.get("/api/scans/nope/coverage")
        assert r.status_code == 404 and "nope" in r.json()["error"]["message"]

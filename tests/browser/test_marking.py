"""Scan what I mark, in a real Chromium: the operator drags a box around the object on the live
view, the scan start sends it as `roi_object` in pinhole pixels of K (through the lens when the
camera has one, as OpenCV undoes it), the scan panel shows the planned sweeps and what they
gave, and the grasp view draws the scan's coverage over its box."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, Route, expect

from .conftest import expect_phase_on_robot_clock, reset_sim, shot

WEB = Path(__file__).resolve().parents[2] / "web"
ORIGIN = "http://marking.test"
IMAGE = (320, 240)
DIVE = [-0.15, 0.03, 0.0005, -0.0004, 0.0]  # the dive profile's lens (k1 k2 p1 p2 k3)
MARGIN_PX = 12  # around the object's true outline, for the drag


def _K(cam: dict) -> np.ndarray:
    return np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])


def _drag(page: Page, label: str, a: tuple[int, int], b: tuple[int, int]) -> None:
    """A mouse drag on a view from image pixel `a` to `b` (OpenCV: pixel centres at integers)."""
    box = page.get_by_label(label).bounding_box()
    assert box is not None

    def at(uv: tuple[int, int]) -> tuple[float, float]:
        return (
            box["x"] + (uv[0] + 0.5) * box["width"] / IMAGE[0],
            box["y"] + (uv[1] + 0.5) * box["height"] / IMAGE[1],
        )

    page.mouse.move(*at(a))
    page.mouse.down()
    page.mouse.move(*at(((a[0] + b[0]) // 2, (a[1] + b[1]) // 2)), steps=3)
    page.mouse.move(*at(b), steps=3)
    page.mouse.up()


def _touch_drag(page: Page, label: str, a: tuple[int, int], b: tuple[int, int]) -> None:
    """A one-finger drag on a view from image pixel `a` to `b`, as the touch screen sends it."""
    box = page.get_by_label(label).bounding_box()
    assert box is not None
    cdp = page.context.new_cdp_session(page)
    steps = [a, ((a[0] + b[0]) // 2, (a[1] + b[1]) // 2), b]
    for i, uv in enumerate(steps):
        x = box["x"] + (uv[0] + 0.5) * box["width"] / IMAGE[0]
        y = box["y"] + (uv[1] + 0.5) * box["height"] / IMAGE[1]
        kind = "touchStart" if i == 0 else "touchMove"
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": [{"x": x, "y": y}]})
    cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": []})
    cdp.detach()


def _opencv_box(K: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> list[int]:
    """OpenCV's answer for a drag from raw pixel `a` to `b` under the DIVE lens: the raw box's
    outline (pixel centres at integers: its edges at -0.5) undistorted to K, and the whole
    pixels that bound it, in the image, as [x, y, w, h]."""
    t = np.linspace(0.0, 1.0, 201)
    (ua, va), (ub, vb) = (np.asarray(a) - 0.5), (np.asarray(b) - 0.5)
    outline = np.concatenate(
        [
            np.column_stack((ua + t * (ub - ua), np.full_like(t, va))),
            np.column_stack((ua + t * (ub - ua), np.full_like(t, vb))),
            np.column_stack((np.full_like(t, ua), va + t * (vb - va))),
            np.column_stack((np.full_like(t, ub), va + t * (vb - va))),
        ]
    )
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = cv2.undistortPoints(
        outline.reshape(-1, 1, 2), K, np.array(DIVE), R=np.eye(3), P=K, criteria=criteria
    ).reshape(-1, 2)
    lo = np.floor(und.min(axis=0) + 0.5)
    hi = np.ceil(und.max(axis=0) + 0.5)
    x0, y0 = (int(np.clip(v, 0, n)) for v, n in zip(lo, IMAGE, strict=True))
    x1, y1 = (int(np.clip(v, 0, n)) for v, n in zip(hi, IMAGE, strict=True))
    return [x0, y0, x1 - x0, y1 - y0]


def _start(page: Page) -> dict:
    """Press Scan; the body of the `POST /api/scans` it sent."""
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/api/scans")) as r:
        page.get_by_role("button", name="Scan", exact=True).click()
    # Refused (this test's console does not scan): said in the alerts.
    expect(page.get_by_label("Alerts")).to_contain_text("not scanning in this test")
    return r.value.post_data_json


def _object_box(api: httpx.Client) -> tuple[int, int, int, int]:
    """The object's outline on the live (ideal, pinhole) camera now, from sim truth, with a
    margin: [x0, y0, x1, y1] in pixels."""
    truth = api.get("/api/sim/truth").json()
    cam = api.get("/api/camera").json()
    vertices = np.asarray(truth["objects"][0]["mesh"]["vertices"])
    T_camera_world = np.linalg.inv(np.asarray(truth["T_world_camera"]))
    pc = vertices @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
    uv = (pc[:, :2] / pc[:, 2:]) * [cam["fx"], cam["fy"]] + [cam["cx"], cam["cy"]]
    lo = np.floor(uv.min(axis=0)) - MARGIN_PX
    hi = np.ceil(uv.max(axis=0)) + MARGIN_PX
    x0, y0 = (int(max(v, 0)) for v in lo)
    x1, y1 = int(min(hi[0], IMAGE[0] - 1)), int(min(hi[1], IMAGE[1] - 1))
    assert x1 - x0 > 40 and y1 - y0 > 40, "the object is not in the live view"
    return x0, y0, x1, y1


def _canvas_rgb(page: Page, canvas_id: str, uv: tuple[float, float]) -> list[int]:
    """The colour a canvas shows at image pixel `uv` (its centre)."""
    return page.evaluate(
        """([id, u, v, w, h]) => {
            const c = document.getElementById(id);
            const x = Math.floor((u + 0.5) * c.width / w), y = Math.floor((v + 0.5) * c.height / h);
            return Array.from(c.getContext('2d').getImageData(x, y, 1, 1).data.slice(0, 3));
        }""",
        [canvas_id, uv[0], uv[1], *IMAGE],
    )


def _cell_centres(cov: dict, kind: str) -> list[tuple[float, float]]:
    """Image pixels at the middle of the coverage's whole cells of `kind` ("L", "S", "U")."""
    x, y, w, h = cov["box"]
    n = cov["cell_px"]
    out = []
    for r, row in enumerate(cov["cells"]):
        for c, k in enumerate(row):
            if k == kind and (c + 1) * n <= w and (r + 1) * n <= h:
                out.append((x + c * n + (n - 1) / 2, y + r * n + (n - 1) / 2))
    return out


def _neighbours_alike(cov: dict, centre: tuple[float, float], kind: str) -> bool:
    """The cells around this one are of its kind too (its middle is far from any other kind)."""
    x, y, _, _ = cov["box"]
    n = cov["cell_px"]
    c, r = int((centre[0] - x) // n), int((centre[1] - y) // n)
    rows = cov["cells"]
    return all(
        0 <= r + dr < len(rows) and 0 <= c + dc < len(rows[0]) and rows[r + dr][c + dc] == kind
        for dr in (-1, 0, 1)
        for dc in (-1, 0, 1)
    )


def test_a_marked_object_is_scanned_and_its_coverage_drawn(open_page, api: httpx.Client) -> None:
    reset_sim(api, "amphora", 0)
    page = open_page()
    # What went wrong on the page: console errors beside failed requests, and the scan
    # routes' failed requests (the calibration's 404 before any is the page's usual).
    logged: list[str] = []
    page.on(
        "console",
        lambda m: (
            logged.append(m.text)
            if m.type == "error" and not m.text.startswith("Failed to load resource")
            else None
        ),
    )
    page.on(
        "response",
        lambda r: (
            logged.append(f"{r.status} {r.url}")
            if r.status >= 400 and "/api/scans" in r.url
            else None
        ),
    )
    expect(page.get_by_label("Camera view")).to_have_attribute("data-seq", re.compile(r"^\d+$"))
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_enabled()
    x0, y0, x1, y1 = _object_box(api)
    _drag(page, "Camera view", (x0, y0), (x1, y1))
    # The ideal sim's camera is a pinhole of K: the box is the drag's pixels themselves.
    box = [x0, y0, x1 - x0, y1 - y0]
    expect(page.get_by_label("Object box")).to_have_text(f"{x0}, {y0} · {box[2]} × {box[3]} px")
    expect(page.get_by_role("button", name="Clear box")).to_be_visible()
    shot(page, "marking-box")
    with (
        page.expect_request(
            lambda r: r.method == "POST" and r.url.endswith("/api/scans")
        ) as request,
        page.expect_response(
            lambda r: r.request.method == "POST" and r.url.endswith("/api/scans")
        ) as response,
    ):
        page.get_by_role("button", name="Scan", exact=True).click()
    sent = request.value.post_data_json
    assert sent["roi_object"] == box
    assert "coverage" not in sent  # auto coverage not asked for
    reply = response.value.json()
    assert response.value.status == 202, reply
    scan_id = reply["id"]
    # The box is spent; the planned sweep is in the scan panel, from the reply.
    expect(page.get_by_label("Object box")).to_have_text("none")
    expect(page.get_by_role("button", name="Clear box")).to_be_hidden()
    planned = reply["planned_sweeps"]
    assert len(planned) == 1
    one = f"{planned[0]['sweep_from']:.2f} → {planned[0]['sweep_to']:.2f}"
    expect(page.locator("#sweeps-summary")).to_have_text(
        f"{one} rad · {planned[0]['speed']:.2f} rad/s"
    )
    page.locator("#sweeps-box summary").click()  # the sweeps' table, folded by default
    sweeps = page.get_by_label("Sweeps", exact=True)
    expect(sweeps).to_be_visible()
    first = sweeps.locator("tr[data-sweep='1']")
    expect(first.locator("td").nth(1)).to_have_text(one)
    expect(first.locator("td").nth(2)).to_have_text(f"{planned[0]['speed']:.2f}")
    expect(sweeps.locator("thead")).to_contain_text("range rad")
    if planned[0]["reason"]:
        expect(sweeps).to_contain_text(planned[0]["reason"])

    # The scan's end, on the page's state.
    expect_phase_on_robot_clock(page, api, "scanned")
    scan = api.get(f"/api/scans/{scan_id}").json()
    assert scan["status"] == "done" and scan["points"] > 0, scan
    assert scan["roi_object"] == box
    assert len(scan["sweeps"]) == 1
    run = scan["sweeps"][0]
    expect(first.locator("td").nth(3)).to_have_text(str(run["frames"]))
    expect(first.locator("td").nth(4)).to_have_text(str(run["points"]))
    expect(page.get_by_label("Sweeps run")).to_have_text("1 / 1")
    expect(page.get_by_label("Scan progress")).to_have_attribute("value", "1")

    # The coverage over the scan's view, its fractions in words.
    cov = api.get(f"/api/scans/{scan_id}/coverage").json()
    assert cov["box_source"] == "roi_object" and cov["box"] == box
    pct = {k: math.floor(100 * cov[f"{k}_fraction"] + 0.5) for k in ("lit", "shadow", "unswept")}
    words = (
        f"the marked box: {pct['lit']} % lit · {pct['shadow']} % in shadow · "
        f"{pct['unswept']} % not swept"
    )
    expect(page.get_by_role("status", name="Coverage of the box")).to_have_text(words)
    grasp = page.get_by_label("Grasp view")
    drawn = [float(f) for f in (grasp.get_attribute("data-coverage") or "").split(",")]
    assert drawn == [cov["lit_fraction"], cov["shadow_fraction"], cov["unswept_fraction"]]
    page.locator("#ov-grasp-cloud").uncheck()  # the cloud's colours off, for a clean read
    shadow = [p for p in _cell_centres(cov, "S") if _neighbours_alike(cov, p, "S")]
    unswept = [p for p in _cell_centres(cov, "U") if _neighbours_alike(cov, p, "U")]
    lit = [p for p in _cell_centres(cov, "L") if _neighbours_alike(cov, p, "L")]
    assert lit and (shadow or unswept), cov["cells"]
    marked = (shadow or unswept)[0]
    on = (_canvas_rgb(page, "grasp", marked), _canvas_rgb(page, "grasp", lit[0]))
    shot(page, "marking-coverage")
    page.locator("#ov-grasp-coverage").uncheck()
    off = (_canvas_rgb(page, "grasp", marked), _canvas_rgb(page, "grasp", lit[0]))
    if shadow:  # the warning colour: redder than the view under it
        r, g, b = on[0]
        assert r - off[0][0] > 40 and r > g + 40 and r > b + 40, (on, off)
    else:  # unswept: dimmed and hatched
        assert on[0] != off[0], (on, off)
    assert on[1] == off[1], "a lit cell is left clear"
    page.locator("#ov-grasp-coverage").check()
    page.locator("#ov-grasp-cloud").check()
    assert not logged, logged


@pytest.mark.slow  # two sweeps and the vehicle's move between them: tens of s of robot time
def test_auto_coverage_scans_more_sweeps_and_the_panel_follows_them(
    open_page, api: httpx.Client
) -> None:
    """The marked amphora with auto coverage: the console adds viewpoints for its shadowed side;
    the panel lists every sweep the status gives, with its reason, and the coverage drawn is
    the fused scan's."""
    reset_sim(api, "amphora", 0)
    page = open_page()
    expect(page.get_by_label("Camera view")).to_have_attribute("data-seq", re.compile(r"^\d+$"))
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_enabled()
    x0, y0, x1, y1 = _object_box(api)
    _drag(page, "Camera view", (x0, y0), (x1, y1))
    page.get_by_label("auto coverage").check()
    with page.expect_response(
        lambda r: r.request.method == "POST" and r.url.endswith("/api/scans")
    ) as response:
        page.get_by_role("button", name="Scan", exact=True).click()
    assert response.value.request.post_data_json["coverage"] == "auto"
    assert response.value.status == 202, response.value.text()
    scan_id = response.value.json()["id"]
    expect_phase_on_robot_clock(page, api, "scanned")
    scan = api.get(f"/api/scans/{scan_id}").json()
    assert scan["status"] == "done" and scan["coverage"] == "auto", scan
    runs, planned = scan["sweeps"], scan["planned_sweeps"]
    assert len(runs) >= 2, runs  # the amphora's far side is in shadow after one sweep
    expect(page.get_by_label("Sweeps run")).to_have_text(f"{len(runs)} / {len(planned)} · auto")
    page.locator("#sweeps-box summary").click()
    table = page.get_by_label("Sweeps", exact=True)
    for i, run in enumerate(runs, start=1):
        cells = table.locator(f"tr[data-sweep='{i}'] td")
        expect(cells.nth(3)).to_have_text(str(run["frames"]))
        expect(cells.nth(4)).to_have_text(str(run["points"]))
        residual = run["residual_mm"]
        expect(cells.nth(5)).to_have_text("–" if residual is None else f"{residual:.1f} mm")
        for why in (planned[i - 1]["reason"], run["reason"]):
            if why:
                expect(table).to_contain_text(why)
    cov = api.get(f"/api/scans/{scan_id}/coverage").json()
    grasp = page.get_by_label("Grasp view")
    expect(grasp).to_have_attribute("data-coverage", re.compile(".+"))
    drawn = [float(f) for f in (grasp.get_attribute("data-coverage") or "").split(",")]
    assert drawn == [cov["lit_fraction"], cov["shadow_fraction"], cov["unswept_fraction"]]
    shot(page, "marking-auto")


def test_a_box_on_a_lens_camera_goes_to_pinhole_pixels_as_opencv_undoes_it(
    open_page, console
) -> None:
    def lens_camera(route: Route) -> None:
        cam = route.fetch().json()
        route.fulfill(json={**cam, "distortion": DIVE})

    def no_scan(route: Route) -> None:
        route.fulfill(
            status=409,
            json={"error": {"code": "conflict", "message": "not scanning in this test"}},
        )

    page = open_page()
    page.route("**/api/camera", lens_camera)
    page.route("**/api/scans", lambda r: no_scan(r) if r.request.method == "POST" else r.fallback())
    page.reload()
    expect(page.get_by_label("Camera view")).to_have_attribute("data-seq", re.compile(r"^\d+$"))
    expect(page.get_by_role("button", name="Scan", exact=True)).to_be_enabled()
    cam = page.evaluate("""async () => {
        const t = new URLSearchParams(location.search).get('token');
        return (await fetch('/api/camera', {headers: {Authorization: `Bearer ${t}`}})).json();
    }""")
    assert cam["distortion"] == DIVE
    # Near the image's corner, where the lens bends most.
    a, b = (14, 10), (150, 112)
    _drag(page, "Camera view", a, b)
    expected = _opencv_box(_K(cam), a, b)
    raw = [a[0], a[1], b[0] - a[0], b[1] - a[1]]
    assert max(abs(e - r) for e, r in zip(expected, raw, strict=True)) >= 3  # the lens matters here
    expect(page.get_by_label("Object box")).to_have_text(
        f"{expected[0]}, {expected[1]} · {expected[2]} × {expected[3]} px"
    )
    # Drawn where the raw stream shows it: the drag's own pixels, not the pinhole box.
    for uv in [((a[0] + b[0]) / 2, a[1] - 0.5), (a[0] - 0.5, (a[1] + b[1]) / 2)]:
        r, g, _ = _canvas_rgb(page, "camera", uv)
        assert g > 200 and r < 170, (uv, r, g)
    page.get_by_label("auto coverage").check()
    assert _start(page) == {"speed": 0.3, "roi_object": expected, "coverage": "auto"}
    # Refused: the box stays; Esc clears it, and the next start sends none.
    expect(page.get_by_label("Object box")).not_to_have_text("none")
    page.keyboard.press("Escape")
    expect(page.get_by_label("Object box")).to_have_text("none")
    page.get_by_label("auto coverage").uncheck()
    assert _start(page) == {"speed": 0.3}
    # A finger's drag marks it too.
    _touch_drag(page, "Camera view", (300, 220), (200, 150))  # from the bottom right corner
    box = _opencv_box(_K(cam), (200, 150), (300, 220))
    expect(page.get_by_label("Object box")).to_have_attribute("data-box", ",".join(map(str, box)))
    page.get_by_role("button", name="Clear box").click()
    expect(page.get_by_label("Object box")).to_have_text("none")
    # A tiny drag is no box.
    _drag(page, "Camera view", (100, 100), (110, 108))
    expect(page.get_by_label("Object box")).to_have_text("none")
    expect(page.locator("#mark-msg")).to_contain_text("16 × 16 px at least")


def test_the_pages_undistortion_is_opencvs(browser: Browser) -> None:
    page = browser.new_page()
    page.route(
        f"{ORIGIN}/**",
        lambda route: route.fulfill(
            body="<!doctype html>"
            if route.request.url.endswith("blank.html")
            else (WEB / route.request.url.removeprefix(ORIGIN + "/")).read_text(),
            content_type="text/html"
            if route.request.url.endswith("blank.html")
            else "text/javascript",
        ),
    )
    page.goto(f"{ORIGIN}/blank.html")
    cam = {"width": 640, "height": 480, "fx": 554.3, "fy": 554.3, "cx": 319.5, "cy": 239.5}
    rng = np.random.default_rng(1)
    raw = np.column_stack((rng.uniform(0, 639, 60), rng.uniform(0, 479, 60)))
    got = page.evaluate(
        """async ([cam, pts]) => {
            const g = await import('/geometry.js');
            const und = pts.map((p) => g.undistortPixel(cam, p));
            return { und, back: und.map((p) => g.distortPixel(cam, p)),
                     none: g.undistortPixel({ ...cam, distortion: [0, 0, 0, 0, 0] }, pts[0]) };
        }""",
        [{**cam, "distortion": DIVE}, raw.tolist()],
    )
    page.close()
    K = _K(cam)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    expected = cv2.undistortPoints(
        raw.reshape(-1, 1, 2), K, np.array(DIVE), R=np.eye(3), P=K, criteria=criteria
    ).reshape(-1, 2)
    np.testing.assert_allclose(got["und"], expected, atol=1e-4)
    np.testing.assert_allclose(got["back"], raw, atol=1e-5)
    assert np.abs(expected - raw).max() > 20.0  # the lens moves the corners a lot
    assert got["none"] == raw[0].tolist()


def test_the_scan_panel_shows_each_sweep_with_its_figures_and_reason(open_page) -> None:
    """A two-sweep auto scan as the contract's status gives it (the console's reply replaced):
    each sweep's planned range and speed, frames, points, floor residual and reason."""
    offset = {"x": -0.12, "y": 0.05, "yaw": math.pi}
    planned = [
        {"vehicle_offset": {"x": 0.0, "y": 0.0, "yaw": 0.0}, "sweep_from": 1.21,
         "sweep_to": 2.14, "speed": 0.3, "reason": "the stripe over the marked box"},
        {"vehicle_offset": offset, "sweep_from": 1.3, "sweep_to": 2.05, "speed": 0.25,
         "reason": "41 % of the box in shadow: yawed 180 deg about the object"},
    ]  # fmt: skip
    sweeps = [
        {"frames": 46, "points": 5590, "residual_mm": None, "reason": None,
         "vehicle_offset": planned[0]["vehicle_offset"]},
        {"frames": 38, "points": 3120, "residual_mm": 0.84,
         "reason": "another viewpoint would add 2 % of the box: done", "vehicle_offset": offset},
    ]  # fmt: skip
    scan = {
        "id": "20261223T000000-auto", "created_utc": "2026-12-23T00:00:00Z", "status": "done",
        "progress": 1.0, "frames": 84, "frames_received": 84, "points": 8710, "error": None,
        "T_world_camera": None, "trajectory": [], "trajectory_world": [], "params": {},
        "roi": None, "started_robot_s": None, "roi_object": [93, 97, 169, 97],
        "coverage": "auto", "planned_sweeps": planned, "sweeps": sweeps,
    }  # fmt: skip
    page = open_page()
    page.route(
        re.compile(r".*/api/scans(\?.*)?$"),
        lambda r: r.fulfill(json=[scan]) if r.request.method == "GET" else r.fallback(),
    )
    page.route(f"**/api/scans/{scan['id']}", lambda r: r.fulfill(json=scan))
    page.route("**/api/grasps", lambda r: r.fulfill(json=[]))
    page.reload()
    expect(page.get_by_label("Sweeps run")).to_have_text("2 / 2 · auto")
    expect(page.locator("#sweeps-summary")).to_have_text("100 % of all")
    table = page.get_by_label("Sweeps", exact=True)
    expect(table).to_be_hidden()  # folded until asked for
    page.locator("#sweeps-box summary").click()
    expect(table).to_be_visible()
    rows = [table.locator(f"tr[data-sweep='{i}'] td") for i in (1, 2)]
    expect(rows[0]).to_have_text(["1", "1.21 → 2.14", "0.30", "46", "5590", "–"])
    expect(rows[1]).to_have_text(["2", "1.30 → 2.05", "0.25", "38", "3120", "0.8 mm"])
    expect(table).to_contain_text(planned[1]["reason"] + " · " + sweeps[1]["reason"])
    expect(table.locator("tr[data-sweep='2']")).to_have_attribute(
        "title", "moved -12, 5 cm · yaw 180°"
    )
    shot(page, "marking-sweeps")


def test_a_console_without_sweeps_or_coverage_shows_a_plain_scan(open_page) -> None:
    """A scan status from before the sweeps (no planned_sweeps, sweeps, coverage) and a
    console without the coverage route: the page shows the scan as before, asks for the
    coverage once, and says nothing went wrong."""
    scan = {
        "id": "20261223T000000-old", "created_utc": "2026-12-23T00:00:00Z", "status": "done",
        "progress": 1.0, "frames": 40, "frames_received": 40, "points": 0, "error": None,
        "T_world_camera": np.eye(4).tolist(), "trajectory": [], "trajectory_world": [],
        "params": {}, "roi": None, "started_robot_s": 1.0,
    }  # fmt: skip
    view = cv2.imencode(".jpg", np.full((IMAGE[1], IMAGE[0], 3), 90, np.uint8))[1].tobytes()
    asked: list[str] = []

    def no_route(route: Route) -> None:
        asked.append(route.request.url)
        path = route.request.url.split("//", 1)[1].split("/", 1)[1]
        route.fulfill(
            status=404,
            json={"error": {"code": "not_found", "message": f"no route GET /{path}"}},
        )

    page = open_page()
    page.route(
        re.compile(r".*/api/scans(\?.*)?$"),
        lambda r: r.fulfill(json=[scan]) if r.request.method == "GET" else r.fallback(),
    )
    page.route(f"**/api/scans/{scan['id']}", lambda r: r.fulfill(json=scan))
    page.route(f"**/api/scans/{scan['id']}/view.jpg", lambda r: r.fulfill(body=view))
    page.route(f"**/api/scans/{scan['id']}/coverage", no_route)
    page.route("**/api/grasps", lambda r: r.fulfill(json=[]))
    with page.expect_request(f"**/api/scans/{scan['id']}/coverage"):
        page.reload()
    expect(page.get_by_label("Grasp view")).to_be_visible()
    expect(page.locator("#grasp-empty")).to_be_hidden()  # the scan's view is drawn
    expect(page.locator("#scan-msg")).to_have_text("Done: 0 points from 40 frames.")
    expect(page.locator("#sweeps-box")).to_be_hidden()
    expect(page.locator("#coverage-toggle")).to_be_hidden()
    expect(page.locator("#coverage-text")).to_have_text("")
    # Once per page: the page opened before these routes may have asked too (the routes
    # catch its request when they land before it), the reloaded one asks once and not again.
    assert 1 <= len(asked) <= 2, asked
    settled = len(asked)
    page.wait_for_timeout(1000)  # a page that polled a missing route would ask again by now
    assert len(asked) == settled, asked
    expect(page.get_by_label("Alerts")).not_to_contain_text("overage")

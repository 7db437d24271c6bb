"""The live view's overlays through the camera's lens, in a real Chromium: the page's lens is
OpenCV's (cv2.projectPoints), and the tracked template, a pinhole pose of K, is drawn where
the raw stream shows it."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from playwright.sync_api import Browser, Route

from server.pipeline.lens import Lens

WEB = Path(__file__).resolve().parents[2] / "web"
ORIGIN = "http://lens.test"
CAM = {"width": 640, "height": 480, "fx": 554.3, "fy": 554.3, "cx": 319.5, "cy": 239.5}
DIVE = [-0.15, 0.03, 0.0005, -0.0004, 0.0]
K = np.array([[CAM["fx"], 0.0, CAM["cx"]], [0.0, CAM["fy"], CAM["cy"]], [0.0, 0.0, 1.0]])


def _serve(route: Route) -> None:
    name = route.request.url.removeprefix(ORIGIN + "/") or "blank.html"
    if name == "blank.html":
        route.fulfill(
            body="<!doctype html><div id=box style='width:640px;height:480px'></div>",
            content_type="text/html",
        )
    else:
        route.fulfill(body=(WEB / name).read_text(), content_type="text/javascript")


def _page(browser: Browser):
    page = browser.new_page()
    page.route(f"{ORIGIN}/**", _serve)
    page.goto(f"{ORIGIN}/blank.html")
    return page


def test_the_pages_lens_is_opencvs(browser: Browser) -> None:
    page = _page(browser)
    rng = np.random.default_rng(0)
    points = np.column_stack(
        (rng.uniform(-0.6, 0.6, 40), rng.uniform(-0.45, 0.45, 40), np.ones(40))
    )
    got = page.evaluate(
        """async ([cam, pts]) => {
            const g = await import('/geometry.js');
            const flat = new Float32Array(pts.flat());
            const out = new Float32Array(2 * pts.length);
            const I = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]];
            g.projectAll(cam, I, flat, out, true);
            const pinhole = pts.map(([x, y, z]) => [cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy]);
            return { projected: Array.from(out), distorted: pinhole.map((p) => g.distortPixel(cam, p)),
                     lens: g.hasLens(cam), none: g.hasLens({ ...cam, distortion: [0, 0, 0, 0, 0] }) };
        }""",
        [{**CAM, "distortion": DIVE}, points.tolist()],
    )
    page.close()
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, np.array(DIVE))
    expected = expected.reshape(-1, 2)
    np.testing.assert_allclose(
        np.reshape(got["projected"], (-1, 2)), expected, atol=2e-3
    )  # float32
    np.testing.assert_allclose(got["distorted"], expected, atol=1e-9)
    assert got["lens"] and not got["none"]


def test_the_template_box_is_drawn_where_the_raw_stream_shows_it(browser: Browser) -> None:
    page = _page(browser)
    template = {"x": 520.0, "y": 110.0, "theta": 0.2, "w": 160, "h": 160}
    drawn = page.evaluate(
        """async ([cam, template]) => {
            const { CameraView } = await import('/camera_view.js');
            const canvas = document.createElement('canvas');
            document.getElementById('box').appendChild(canvas);
            const view = new CameraView(canvas);
            view.setCamera(cam);
            view.bitmap = await createImageBitmap(new ImageData(cam.width, cam.height));
            const ctx = view.view.ctx;
            const pts = [];
            for (const name of ['moveTo', 'lineTo']) {
                const f = ctx[name].bind(ctx);
                ctx[name] = (x, y) => { pts.push([x, y]); f(x, y); };
            }
            view.scanFrame = { peaks: [], converged: true, template };
            view.draw();
            return pts;
        }""",
        [{**CAM, "distortion": DIVE}, template],
    )
    page.close()
    c, s = math.cos(template["theta"]), math.sin(template["theta"])
    half = template["w"] / 2
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    pinhole = np.column_stack(
        (
            template["x"] + c * corners[:, 0] - s * corners[:, 1],
            template["y"] + s * corners[:, 0] + c * corners[:, 1],
        )
    )
    raw = Lens(K, DIVE, (640, 480)).distort_peaks(pinhole[:, ::-1])[:, ::-1]
    steps = 12  # the outline's samples per side
    outline = np.array(drawn[: 4 * steps])
    np.testing.assert_allclose(outline[::steps], raw, atol=1e-6)
    assert np.abs(raw - pinhole).max() > 10.0  # the lens moves this corner patch a lot
    # The axes start at the template's centre, through the lens.
    centre = Lens(K, DIVE, (640, 480)).distort_peaks([[template["y"], template["x"]]])[0, ::-1]
    np.testing.assert_allclose(drawn[4 * steps], centre, atol=1e-6)

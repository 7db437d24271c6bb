"""The operator page in a real headless Chromium (Debian's `chromium`, driven by Playwright),
against a console served in-process with the real sim: 320x240, unpaced (faster than real
time), a fast 0.3 rad/s sweep by default.

Screenshots of the main states go to `test-artifacts/browser/` (not in git).
"""

from __future__ import annotations

import os
import re

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, expect, sync_playwright

from server.config import Config, load_config
from server.pipeline.transforms import quat_wxyz_to_matrix
from server.tls import CertFiles, make_certificates
from tests.api.live import AUTH, TOKEN, Console, running_console

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "browser"
# Long enough for a scan or an execution on a busy 2-core machine [ms].
MISSION_TIMEOUT_MS = 90_000
# An execution's budget on the robot's clock [s] (the sim runs at whatever pace the machine
# allows: a wall-time budget would fail a slow run), and the wall time after which a robot
# clock that stopped counts as lost [s].
EXECUTION_ROBOT_S = 300.0
ROBOT_CLOCK_WALL_S = 900.0

expect.set_options(timeout=15_000)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    if shutil.which(CHROMIUM) is None and not Path(CHROMIUM).exists():
        skip = pytest.mark.skip(
            reason=f"{CHROMIUM} is missing (scripts/system-deps.sh installs it)"
        )
        for item in items:
            if "tests/browser" in str(item.fspath):
                item.add_marker(skip)


# Package scope: the unpaced sim takes a whole core, so it stops once these tests are done.
@pytest.fixture(scope="package")
def browser_config(tmp_path_factory: pytest.TempPathFactory) -> Config:
    return load_config().replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "sim.realism": "ideal",  # the method's exact world: the tests check known answers
            "scan.speed": 0.3,
            "scan.coverage_max_sweeps": 2,  # an auto scan's second sweep is what the page shows
            "server.viser_port": 0,
            "server.data_dir": str(tmp_path_factory.mktemp("browser-data")),
        }
    )


@pytest.fixture(scope="package")
def console(browser_config: Config) -> Iterator[Console]:
    with running_console(browser_config) as console:
        yield console


@pytest.fixture
def api(console: Console) -> Iterator[httpx.Client]:
    """A script's client (no client id): it may command only while nobody holds control."""
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=60.0) as client:
        yield client


@pytest.fixture(scope="package")
def browser() -> Iterator[Browser]:
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session", autouse=True)
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def shot(page: Page, name: str) -> Path:
    """Save a screenshot of the page as a test artifact."""
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path))
    return path


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    report = yield
    if report.when == "call":
        item.stash[FAILED] = report.failed
    return report


FAILED = pytest.StashKey[bool]()


@pytest.fixture
def open_page(
    browser: Browser, console: Console, request: pytest.FixtureRequest
) -> Iterator[Callable[..., Page]]:
    """Open the console page (token in the URL) in a fresh browser context; page errors fail
    the test. A failed test leaves screenshots of its open pages. Everything the pages left is
    tidied up afterwards: stop cleared, control free."""
    contexts = []
    errors: list[str] = []

    def _open(token: str = TOKEN, width: int = 1280, height: int = 720) -> Page:
        context = browser.new_context(viewport={"width": width, "height": height})
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"{console.base_url}/?token={token}")
        return page

    yield _open
    if request.node.stash.get(FAILED, False):
        pages = [p for c in contexts for p in c.pages if not p.is_closed()]
        for i, page in enumerate(pages):
            shot(page, f"failed-{request.node.name}-{i}")
    for context in contexts:
        context.close()
    tidy(console)
    assert not errors, f"errors on the page: {errors}"


def tidy(console: Console) -> None:
    """Back to idle with control free (a closed page's lease would end 5 s later anyway)."""
    lease = console.app.state.lease
    holder = lease.holder
    headers = {**AUTH, **({"X-Seagrasp-Client": holder} if holder else {})}
    with httpx.Client(base_url=console.base_url, headers=headers, timeout=60.0) as c:
        phase = c.get("/api/state").json()["phase"]
        if phase in ("scanning", "executing", "calibrating"):
            c.post("/api/stop")
            phase = "stopped"
        if phase == "stopped":
            c.post("/api/stop/clear")
        if holder:
            c.post("/api/control/release")


def reset_sim(api: httpx.Client, scene: str = "amphora", seed: int = 0) -> None:
    r = api.post("/api/sim/reset", json={"seed": seed, "scene": scene})
    assert r.status_code == 200, r.text


def reset_from_the_page(page: Page, scene: str, seed: int) -> None:
    """The sim's Reset scene, from the page that holds control: a mission's scan follows it at
    once. The vehicle wanders by centimetres about its station after a reset, so a scan begun
    seconds of robot time later (the page's loading, at whatever pace the sim keeps) sweeps the
    object from elsewhere, and its plan differs from run to run."""
    page.get_by_label("Scene", exact=True).select_option(scene)
    page.get_by_label("Seed", exact=True).fill(str(seed))
    page.get_by_role("button", name="Reset scene").click()
    expect(page.locator("#scene-msg")).to_have_text(f"Reset: {scene}, seed {seed}.")


def expect_phase(page: Page, phase: str, timeout_ms: float = MISSION_TIMEOUT_MS) -> None:
    expect(page.get_by_label("Phase")).to_have_text(phase, timeout=timeout_ms)


def wait_on_robot_clock(
    api: httpx.Client, done: Callable[[], bool], what: str, robot_s: float = EXECUTION_ROBOT_S
) -> None:
    """Poll `done()` until it holds, within `robot_s` of the robot's clock [s]."""
    start = api.get("/api/state").json()["robot_time_s"]
    wall_deadline = time.monotonic() + ROBOT_CLOCK_WALL_S
    while not done():
        elapsed = api.get("/api/state").json()["robot_time_s"] - start
        assert elapsed < robot_s, f"{what}: not done after {elapsed:.0f} s of robot time"
        assert time.monotonic() < wall_deadline, f"{what}: the robot's clock stopped"
        time.sleep(0.2)


def expect_phase_on_robot_clock(
    page: Page, api: httpx.Client, phase: str, robot_s: float = EXECUTION_ROBOT_S
) -> None:
    """Wait, on the robot's clock, for the console to enter `phase` (a scan's end, say), then
    for the page to show it; the console ending failed, aborted or stopped instead fails."""
    state: dict = {}

    def entered() -> bool:
        state.update(api.get("/api/state").json())
        assert state["phase"] == phase or state["phase"] not in ("failed", "aborted", "stopped"), (
            f"the console went {state['phase']}, not {phase}"
        )
        return state["phase"] == phase

    wait_on_robot_clock(api, entered, f"phase {phase}", robot_s)
    expect_phase(page, phase, 15_000)


def expect_execution_succeeded(page: Page, api: httpx.Client, grasp_id: str) -> None:
    """Wait, on the robot's clock, for the execution of grasp `grasp_id` to end; assert it
    succeeded (else say why, from its record), then that the page shows it."""
    record: dict = {}

    def ended() -> bool:
        record.update(api.get(f"/api/grasps/{grasp_id}").json())
        return record["status"] not in ("planned", "executing")

    wait_on_robot_clock(api, ended, "the execution")
    assert record["status"] == "succeeded", (
        f"the execution ended {record['status']}: {record['error']} (steps {record['steps']})"
    )
    expect_phase(page, "succeeded", 15_000)


def click_points_from_truth(api: httpx.Client, scan_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Pixels [u, v] on the scan's 2D view of two antipodal points of the object, from sim
    truth: across the amphora's lip band, or across the urchin (object frames: x along the
    amphora's axis, z up)."""
    scan = api.get(f"/api/scans/{scan_id}").json()
    cam = api.get("/api/camera").json()
    obj = api.get("/api/sim/truth").json()["objects"][0]
    local = {
        "amphora": [(0.215, 0.045, 0.11), (0.215, -0.045, 0.11)],
        "urchin": [(0.0, 0.05, 0.045), (0.0, -0.05, 0.045)],
    }[obj["name"]]
    R, p = quat_wxyz_to_matrix(obj["quaternion_wxyz"]), np.asarray(obj["position"])
    K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
    T_camera_world = np.linalg.inv(np.asarray(scan["T_world_camera"]))
    out = []
    for q in local:
        pc = T_camera_world[:3, :3] @ (R @ np.asarray(q) + p) + T_camera_world[:3, 3]
        out.append((K @ (pc / pc[2]))[:2])
    return out[0], out[1]


def click_on_image(page: Page, label: str, uv: np.ndarray, image_size: tuple[int, int]) -> None:
    """Click a view at image pixel [u, v] (OpenCV: pixel centres at integers)."""
    view = page.get_by_label(label)
    box = view.bounding_box()
    assert box is not None
    x = (uv[0] + 0.5) * box["width"] / image_size[0]
    y = (uv[1] + 0.5) * box["height"] / image_size[1]
    view.click(position={"x": float(x), "y": float(y)})


def watch_clicks(page: Page) -> None:
    """Record every click on a button (its accessible name) in `window.buttonClicks`."""
    page.evaluate("""() => {
        window.buttonClicks = [];
        document.addEventListener("click", (e) => {
            const b = e.target.closest("button");
            if (b) window.buttonClicks.push(b.getAttribute("aria-label") || b.textContent.trim());
        }, true);
    }""")


# --- HTTPS: a console with a make-cert certificate, and a Chromium trusting its CA --------------


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> CertFiles:
    return make_certificates(["127.0.0.1", "localhost"], tmp_path_factory.mktemp("tls"))


@pytest.fixture(scope="module")
def tls_console(browser_config: Config, certs: CertFiles) -> Iterator[Console]:
    """A console serving HTTPS with `certs` (one per test module: its sim runs in real time)."""
    config = browser_config.replace(
        **{
            "server.tls_cert": str(certs.cert),
            "server.tls_key": str(certs.key),
            "sim.realtime": True,  # paced: this page only watches
        }
    )
    with running_console(config) as console:
        yield console


def nss_home(home: Path, ca: Path | None) -> Path:
    """A HOME whose NSS database trusts `ca` for TLS servers (`C,,`), as the README says."""
    db = home / ".pki" / "nssdb"
    db.mkdir(parents=True)
    certutil = ["certutil", "-d", f"sql:{db}"]
    subprocess.run([*certutil, "-N", "--empty-password"], check=True, capture_output=True)
    if ca is not None:
        subprocess.run(
            [*certutil, "-A", "-t", "C,,", "-n", "seagrasp", "-i", str(ca)],
            check=True,
            capture_output=True,
        )
        listed = subprocess.run([*certutil, "-L"], check=True, capture_output=True, text=True)
        assert re.search(r"^seagrasp\s+C,,", listed.stdout, re.M), listed.stdout
    return home


def chromium_with_home(browser: Browser, home: Path) -> Browser:
    # Through the package's Playwright (one per thread), with HOME pointing at `home`.
    return browser.browser_type.launch(
        executable_path=CHROMIUM, args=CHROMIUM_ARGS, env={**os.environ, "HOME": str(home)}
    )

"""The operator page's camera as the operator sees it: frame rate and frame age in Chromium.

Starts `python -m server serve` (sim driver, default config: 640x480 at 15 fps, real time) on a
free loopback port, opens the page in headless Chromium (Debian's `chromium`, driven by
Playwright) and records, for every frame the page draws, its age: the page's clock when the
frame is on the canvas minus the frame event's `wall_s` (the server's wall clock when its
streamer got the frame from the driver). Same machine, same clock. Cases: the page alone;
the page during a scan (stripe peaks, template and the growing cloud drawn over every frame);
the page with the embedded 3D view open. The peer, in the same runs, is a bare websocket client
in Python (no decoding, no drawing): what the page adds on top of the network.

The figures go to bench/RESULTS.md, section "## Operator page (bench/ui.py)".

    .venv/bin/python bench/ui.py [--seconds 15] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import secrets
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from playwright.sync_api import Page, sync_playwright
from results import machine, start_console, write_section  # noqa: E402  (bench/ is on sys.path)
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "RESULTS.md"
SECTION = "## Operator page (bench/ui.py)"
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
GOAL_FPS = 15.0
GOAL_P95_MS = 150.0
# Collects every frame the page draws (it announces each one as a `seagrasp:frame` event).
RECORDER = """
window.benchFrames = [];
document.addEventListener("seagrasp:frame", (e) => window.benchFrames.push(
    [performance.now(), e.detail.seq, e.detail.ageMs]));
"""


@dataclass
class Run:
    name: str
    seconds: float
    ages_ms: list[float]
    seqs: list[int]
    peer_ages_ms: list[float] = field(default_factory=list)
    peer_frames: int = 0

    @property
    def fps(self) -> float:
        return len(self.ages_ms) / self.seconds

    @property
    def rendered_fps(self) -> float:
        """The camera's own rate in the span: frames the sim rendered per second."""
        return (self.seqs[-1] - self.seqs[0] + 1) / self.seconds if self.seqs else 0.0

    @property
    def shown(self) -> float:
        """Frames drawn / frames the sim rendered in the same span."""
        return len(self.seqs) / max(1, self.seqs[-1] - self.seqs[0] + 1) if self.seqs else 0.0

    def pct(self, values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")


class PeerClient:
    """A bare websocket client: each JPEG's age on arrival, nothing decoded."""

    def __init__(self, base: str, token: str) -> None:
        self.url = base.replace("http://", "ws://") + f"/ws?token={token}"
        self.ages_ms: list[float] = []
        self.recording = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        with connect(self.url, max_size=None, open_timeout=10) as ws:
            event = None
            while not self._stop.is_set():
                message = ws.recv(timeout=5)
                if isinstance(message, bytes):
                    if self.recording and event is not None:
                        self.ages_ms.append(1000.0 * (time.time() - event["wall_s"]))
                    event = None
                elif (parsed := json.loads(message))["type"] == "frame":
                    event = parsed

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def measure(page: Page, peer: PeerClient, name: str, seconds: float) -> Run:
    page.evaluate("window.benchFrames = []")
    peer.ages_ms = []
    peer.recording = True
    t0 = time.monotonic()
    page.wait_for_timeout(1000 * seconds)
    elapsed = time.monotonic() - t0
    peer.recording = False
    frames = page.evaluate("window.benchFrames")
    return Run(name, elapsed, [f[2] for f in frames], [f[1] for f in frames], list(peer.ages_ms))


def chromium_version() -> str:
    try:
        return subprocess.run(
            [CHROMIUM, "--version"], capture_output=True, text=True, timeout=20
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "chromium"


def report(runs: list[Run], seconds: float, load: float) -> str:
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today().isoformat()}. Browser: {chromium_version()}, "
        "headless, software rendering (`--disable-gpu`).",
        f"Console: `python -m server serve` in its own process, sim at 640x480 and 15 fps, real time; "
        f"about {seconds:.0f} s per case (the scan case lasts the sweep's first part), 1280x720 page, loopback.",
        "Age: from the frame being ready on the server (the streamer's `wall_s`, before JPEG encoding) to "
        "the page having drawn it on the canvas (decoded, overlays included); the peer's age is a bare "
        "Python websocket client's, on arrival, in the same seconds.",
        "",
        "| case | frames drawn | fps drawn | camera fps (rendered) | drawn / rendered | p50 age [ms] "
        "| p95 age [ms] | max [ms] | peer p50 [ms] | peer p95 [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r.name} | {len(r.ages_ms)} | {r.fps:.1f} | {r.rendered_fps:.1f} | {r.shown:.3f} | "
            f"{r.pct(r.ages_ms, 50):.0f} | "
            f"{r.pct(r.ages_ms, 95):.0f} | {max(r.ages_ms, default=float('nan')):.0f} | "
            f"{r.pct(r.peer_ages_ms, 50):.1f} | {r.pct(r.peer_ages_ms, 95):.1f} |"
        )
    base = runs[0]
    met = base.fps >= GOAL_FPS and base.pct(base.ages_ms, 95) <= GOAL_P95_MS
    lines += [
        "",
        f"Goal (page alone): >= {GOAL_FPS:.0f} fps and p95 age <= {GOAL_P95_MS:.0f} ms: "
        f"{'met' if met else 'NOT met'} ({base.fps:.1f} fps, p95 {base.pct(base.ages_ms, 95):.0f} ms). "
        f"The page cannot draw more frames than the camera renders ({base.rendered_fps:.1f} fps here: the sim "
        "renders 640x480 in software on the same 2 cores); 'drawn / rendered' says how many of them it showed. "
        "The peer runs in the benchmark's own process, beside Playwright, so its figures are an upper bound "
        f"of the network's share. Load average at the start: {load:.2f}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="measuring time per case [s]")
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    args = parser.parse_args()

    load = os.getloadavg()[0]
    token = secrets.token_urlsafe(16)
    runs: list[Run] = []
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = start_console(token, Path(tmp) / "console.log")
        auth = {"Authorization": f"Bearer {token}"}
        peer = PeerClient(base, token)
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 720})
                page.add_init_script(RECORDER)
                page.goto(f"{base}/?token={token}")
                page.wait_for_function("window.benchFrames.length > 10", timeout=60_000)
                page.wait_for_timeout(3000)  # warm-up: caches, JIT, RTF window
                runs.append(measure(page, peer, "page alone", args.seconds))
                r = httpx.post(f"{base}/api/scans", json={"speed": 0.1}, headers=auth, timeout=30)
                r.raise_for_status()
                while (
                    httpx.get(
                        f"{base}/api/scans/{r.json()['id']}", headers=auth, timeout=30
                    ).json()["progress"]
                    <= 0
                ):
                    time.sleep(0.2)  # the arm reaches the sweep start first
                runs.append(
                    measure(page, peer, "page during a scan (overlays)", min(args.seconds, 9.0))
                )
                page.get_by_role("button", name="3D").click()
                page.wait_for_timeout(5000)  # the 3D view loads and draws
                runs.append(measure(page, peer, "page with the 3D view open", args.seconds))
                browser.close()
        finally:
            peer.close()
            proc.terminate()
            proc.wait(timeout=30)
    text = report(runs, args.seconds, load)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
        print(f"written to {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The remote robot link on loopback against the in-process sim, in the same run.

Two figures, each taken first with the in-process `SimDriver` (the peer) and then over the
Zenoh link (`ZenohDriver` in this process, the sim behind `RobotSimNode` in a child
process, the way `seagrasp robot-sim` runs it):

- round-trip command latency: `send_joint_targets` of a JawRotate move (0.3 rad at 2 rad/s)
  until `read_state()` shows the joint 2 mrad on its way (polled every 0.2 ms); this
  includes the sim's 100 Hz control tick and the arm's response, identical on both paths;
- camera frame age: from the sim's frame being rendered (its frame listener, wall clock) to
  `wait_frame` returning it to a reader here; over the link that adds JPEG encoding, CDR,
  Zenoh over TCP and decoding. Both processes share the machine's wall clock.

The figures go to bench/RESULTS.md, section "## Remote link (bench/link.py)".

    .venv/bin/python bench/link.py [--trials 40] [--seconds 10] [--width 640 --height 480] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "RESULTS.md"
SECTION = "## Remote link (bench/link.py)"
JOINT = "JawRotate"
MOVE_RAD, SPEED_RAD_S, SEEN_RAD = 0.3, 2.0, 0.002

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(ROOT))


def make_config(width: int, height: int) -> Any:
    from server.config import load_config

    return load_config().replace(**{"camera.width": width, "camera.height": height})


# --- the robot's side (child process) --------------------------------------------------------


def robot_side(listen: str, record: Path, width: int, height: int) -> int:
    """The sim behind the Zenoh link; writes (stamp, render wall time) of every frame on exit."""
    from server.drivers.sim import SimDriver
    from server.drivers.zenoh.robot_sim import RobotSimNode

    config = make_config(width, height)
    rendered: list[tuple[float, float]] = []
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with SimDriver(config) as sim:
            sim.add_frame_listener(lambda f: rendered.append((f.stamp_s, time.time())))
            with RobotSimNode(sim, config, listen=[listen]):
                print("ready", flush=True)
                threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        record.write_text(json.dumps(rendered))
    return 0


# --- measuring -----------------------------------------------------------------------------


def frame_ages_ms(
    driver: Any, seconds: float, rendered_at: dict[float, float] | None
) -> tuple[list[float], list[tuple[float, float]]]:
    """Read frames for `seconds`; returns ages [ms] (when render times are known here) and
    the (stamp, received wall time) pairs."""
    received: list[tuple[float, float]] = []
    last = driver.latest_frame().seq
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        frame = driver.wait_frame(last, 1.0)
        if frame is None:
            continue
        received.append((frame.stamp_s, time.time()))
        last = frame.seq
    ages = (
        []
        if rendered_at is None
        else [1000.0 * (t - rendered_at[s]) for s, t in received if s in rendered_at]
    )
    return ages, received


def command_latencies_ms(driver: Any, trials: int, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    out: list[float] = []
    for i in range(trials):
        target = MOVE_RAD / 2 if i % 2 == 0 else -MOVE_RAD / 2
        time.sleep(0.4 + rng.uniform(0.0, 0.01))  # settled, at a random phase of the control tick
        q0 = driver.read_state().joints[JOINT]
        direction = 1.0 if target > q0 else -1.0
        t0 = time.perf_counter()
        driver.send_joint_targets({JOINT: target}, {JOINT: SPEED_RAD_S})
        while (driver.read_state().joints[JOINT] - q0) * direction < SEEN_RAD:
            if time.perf_counter() - t0 > 2.0:
                raise RuntimeError(f"{JOINT} did not move within 2 s (trial {i})")
            time.sleep(0.0002)
        out.append(1000.0 * (time.perf_counter() - t0))
    return out


def in_process(config: Any, trials: int, seconds: float) -> dict[str, Any]:
    from server.drivers.sim import SimDriver

    rendered: dict[float, float] = {}
    with SimDriver(config) as sim:
        sim.add_frame_listener(lambda f: rendered.__setitem__(f.stamp_s, time.time()))
        sim.wait_frame(0, 30.0)
        time.sleep(2.0)
        ages, _ = frame_ages_ms(sim, seconds, rendered)
        cmd = command_latencies_ms(sim, trials)
        rtf = sim.real_time_factor
    return {"frame_age_ms": ages, "command_ms": cmd, "rtf": rtf}


def over_link(config: Any, trials: int, seconds: float, tmp: Path) -> dict[str, Any]:
    from server.drivers.zenoh import ZenohDriver, launch

    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    record = tmp / "rendered.json"
    cam = config.camera
    child = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--robot-side",
            endpoint,
            "--record",
            str(record),
            "--width",
            str(cam.width),
            "--height",
            str(cam.height),
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the robot side did not start")
        cfg = config.replace(**{"driver.type": "zenoh", "zenoh.connect": [endpoint]})
        with ZenohDriver(cfg) as drv:
            drv.wait_frame(0, 30.0)
            time.sleep(2.0)
            _, received = frame_ages_ms(drv, seconds, None)
            cmd = command_latencies_ms(drv, trials)
            rtf, link = drv.real_time_factor, drv.link_status
    finally:
        child.send_signal(signal.SIGTERM)
        child.wait(timeout=30)
    # Matched by stamp, to the microsecond (the wire carries it as sec + nanosec).
    rendered = {round(s, 6): t for s, t in json.loads(record.read_text())}
    ages = [1000.0 * (t - rendered[round(s, 6)]) for s, t in received if round(s, 6) in rendered]
    return {
        "frame_age_ms": ages,
        "command_ms": cmd,
        "rtf": rtf,
        "rates": dict(link.rates_hz),
        "matched": len(ages),
        "received": len(received),
    }


# --- report --------------------------------------------------------------------------------


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def report(
    sim: dict[str, Any], link: dict[str, Any], width: int, height: int, trials: int, seconds: float
) -> str:
    load = os.getloadavg()[0]
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}, shared with other jobs (load average {load:.1f} at the end). "
        f"Date: {datetime.date.today().isoformat()}.",
        f"Sim at {width}x{height}, 15 fps, real time. In-process: `SimDriver` in this process. Link: "
        "`ZenohDriver` here, the sim behind `RobotSimNode` in a child process, Zenoh peer-to-peer "
        "over TCP on loopback, ROS 2 messages as CDR (rosbags).",
        f"Command round trip: {trials} JawRotate moves (0.3 rad at 2 rad/s), from `send_joint_targets` "
        "to `read_state()` showing the joint 2 mrad on its way; includes the 100 Hz control tick and "
        "the arm's response on both paths.",
        f"Frame age: {seconds:.0f} s of frames, from the render (the sim's frame listener) to "
        "`wait_frame` returning it here.",
        "",
        "| figure | in-process sim | over the link | ratio link / sim |",
        "|---|---|---|---|",
    ]
    for label, key in (("command round trip", "command_ms"), ("camera frame age", "frame_age_ms")):
        a, b = sim[key], link[key]
        for stat, fn in (("median", statistics.median), ("p95", lambda v: _p(v, 95)), ("max", max)):
            x, y = fn(a), fn(b)
            lines.append(f"| {label}, {stat} [ms] | {x:.2f} | {y:.2f} | {y / x:.1f} |")
    r = link["rates"]
    lines += [
        "",
        f"Over the link: joint states {r['joint_states']:.0f} Hz, odometry {r['odometry']:.0f} Hz, camera "
        f"{r['camera']:.1f} Hz at the end; {link['matched']} of {link['received']} received frames matched "
        f"to their render; real-time factor {link['rtf']:.2f} (in-process {sim['rtf']:.2f}).",
        f"Extra over the link: command {statistics.median(link['command_ms']) - statistics.median(sim['command_ms']):+.1f} ms "
        f"(median), frame {statistics.median(link['frame_age_ms']) - statistics.median(sim['frame_age_ms']):+.1f} ms "
        "(median).",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="command round trips per driver")
    parser.add_argument(
        "--seconds", type=float, default=10.0, help="frame-age measuring time per driver [s]"
    )
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    parser.add_argument("--robot-side", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--record", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.robot_side:
        return robot_side(args.robot_side, args.record, args.width, args.height)

    config = make_config(args.width, args.height)
    sim = in_process(config, args.trials, args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        link = over_link(config, args.trials, args.seconds, Path(tmp))
    text = report(sim, link, args.width, args.height, args.trials, args.seconds)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
        print(f"written to {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

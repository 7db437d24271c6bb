"""Simulated camera throughput and the cost of the laser and water effects.

Prints, at 640x480 on this machine:
- camera frames per second of the whole sim loop (physics at 500 Hz, controllers at 100 Hz,
  one render per camera frame) run as fast as it can (goal >= 15 fps);
- the median time of a full camera frame (one GL pass for RGB + depth, laser stripe, water,
  noise) as a ratio to a bare render of the same scene in the same run (RGB only, no depth
  read, no effects) (goal <= 1.3x).

Run: `MUJOCO_GL=egl .venv/bin/python bench/sim.py`
"""

from __future__ import annotations

import datetime
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.drivers.sim.render import CameraRenderer  # noqa: E402
from server.drivers.sim.scene import build_scene  # noqa: E402


def _median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def bench_effects(scene: str, n: int = 200) -> tuple[float, float]:
    config = load_config()
    built = build_scene(config, seed=0, scene=scene)
    m, d = built.model, mujoco.MjData(built.model)
    d.qpos[m.joint("vehicle_z").qposadr[0]] = config.sim.start_pose[2]
    d.qpos[m.joint("Shoulder").qposadr[0]] = 0.2
    d.qpos[m.joint("Elbow").qposadr[0]] = 1.5
    mujoco.mj_forward(m, d)
    renderer = CameraRenderer(m, config, seed=0)
    for _ in range(10):
        renderer.render(d)
        renderer.render_bare(d)
    # Interleave the two so that load from elsewhere hits both alike.
    bare, full = [], []
    for _ in range(n // 10):
        bare.append(_median_ms(lambda: renderer.render_bare(d), 5))
        full.append(_median_ms(lambda: renderer.render(d), 5))
    renderer.close()
    return statistics.median(bare), statistics.median(full)


def bench_loop(seconds: float = 10.0) -> tuple[float, float]:
    config = load_config().replace(**{"sim.realtime": False})
    with SimDriver(config) as driver:
        driver.send_joint_targets({"Elbow": 2.0}, {"Elbow": 0.1})
        first = driver.wait_frame(0, 30)
        t0 = time.monotonic()
        frame = first
        while time.monotonic() - t0 < seconds:
            frame = driver.wait_frame(frame.seq, 30)
        wall = time.monotonic() - t0
        fps = (frame.seq - first.seq) / wall
        return fps, (frame.stamp_s - first.stamp_s) / wall


SECTION = "## Simulation (bench/sim.py)"


def main() -> None:
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today()}. 640x480, MuJoCo "
        f"{mujoco.__version__} on Mesa's software EGL (llvmpipe); medians, bare and full frames "
        "interleaved on the same scene.",
        "",
    ]
    for scene in ("amphora", "urchin"):
        bare, full = bench_effects(scene)
        lines.append(
            f"- [{scene}] bare render {bare:.2f} ms, full frame (RGB + depth pass, laser, water, "
            f"noise) {full:.2f} ms: effects ratio {full / bare:.2f}x (goal <= 1.3x: "
            f"{'met' if full / bare <= 1.3 else 'NOT met'})"
        )
        print(lines[-1], flush=True)
    fps, rtf = bench_loop()
    lines.append(
        f"- sim loop (physics 500 Hz, controllers 100 Hz, one render per frame): {fps:.1f} camera "
        f"fps unpaced (goal >= 15: {'met' if fps >= 15 else 'NOT met'}), real-time factor {rtf:.2f}"
    )
    print(lines[-1])
    text = "\n".join(lines)
    write_section(SECTION, text)


if __name__ == "__main__":
    main()

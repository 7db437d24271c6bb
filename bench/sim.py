"""Simulated camera cost, the ideal and the dive profile side by side, and each stage's share.

Prints, at 640x480 on this machine, for each scene and profile:
- the median time of a bare MuJoCo RGB render of that profile's scene (no depth read, no
  effects) and of a full camera frame, the two interleaved so that load from elsewhere hits
  both alike;
- the full frame's stages, each timed inside the same frames: the GL pass (RGB + depth read),
  the laser stripe, marine snow, lamps and vignetting, water (attenuation and backscatter,
  turbidity included), motion blur, the lens warp (RGB and depth), sensor noise, and the rest
  (flips, depth to metres);
- the full frame's ratio to the bare render (goal <= 2.5x) and its median (goal <= 25 ms);
then the unpaced sim loop's camera frames per second in each profile (physics at 500 Hz,
controllers at 100 Hz, one render per camera frame; goal >= 15 fps).

The camera moves at `CAMERA_SPEED_MPS` along the vehicle's x in the frame benches, so that
the dive's motion blur runs (about 1 px at 640x480; station keeping's slower motion leaves
it below its 0.5 px threshold, and free).

Run: `MUJOCO_GL=egl .venv/bin/python bench/sim.py [--frames 200] [--loop-s 10] [--no-write]`
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import Config, load_config  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.drivers.sim.render import CameraRenderer  # noqa: E402
from server.drivers.sim.scene import build_scene  # noqa: E402

SECTION = "## Simulation (bench/sim.py)"
WIDTH, HEIGHT = 640, 480
CAMERA_SPEED_MPS = 0.25
RATIO_GOAL = 2.5
FRAME_GOAL_MS = 25.0
FPS_GOAL = 15.0
PROFILES = ("ideal", "dive")
# Stage name -> (where, attribute): a renderer method, or a stage of its dive optics.
STAGES = {
    "GL pass": ("renderer", "_draw"),
    "stripe": ("renderer", "_add_laser"),
    "snow": ("renderer", "_add_snow"),
    "lamps": ("optics", "light"),
    "water": ("renderer", "_add_water"),
    "blur": ("optics", "blur"),
    "lens warp": ("optics", "warp"),
    "noise": ("renderer", "_add_noise"),
}


def _config(realism: str) -> Config:
    return load_config().replace(
        **{"camera.width": WIDTH, "camera.height": HEIGHT, "sim.realism": realism}
    )


class StageClock:
    """Times the stages of a renderer's frames by wrapping them (`STAGES`)."""

    def __init__(self, renderer: CameraRenderer) -> None:
        self.frame: dict[str, float] = defaultdict(float)
        self.stages: list[str] = []
        optics = renderer._optics
        for name, (where, attr) in STAGES.items():
            owner: Any = renderer if where == "renderer" else optics
            fn = getattr(owner, attr, None) if owner is not None else None
            if fn is None:
                continue
            # Only the snow of a dive frame, not the ideal's (it has none).
            if name == "snow" and getattr(renderer, "_snow", None) is None:
                continue
            setattr(owner, attr, self._timed(name, fn))
            self.stages.append(name)

    def _timed(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.frame[name] += time.perf_counter() - t0

        return timed


def bench_frames(scene: str, realism: str, n: int) -> dict[str, Any]:
    """Medians [ms] of the bare render, the full frame and each of its stages."""
    config = _config(realism)
    built = build_scene(config, seed=0, scene=scene)
    m, d = built.model, mujoco.MjData(built.model)
    for i, joint in enumerate(("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")):
        d.qpos[m.joint(joint).qposadr[0]] = config.sim.start_pose[i]
    d.qpos[m.joint("Shoulder").qposadr[0]] = 0.2
    d.qpos[m.joint("Elbow").qposadr[0]] = 1.5
    d.qvel[m.joint("vehicle_x").dofadr[0]] = CAMERA_SPEED_MPS
    mujoco.mj_forward(m, d)
    renderer = CameraRenderer(m, config, seed=0)
    for _ in range(10):
        renderer.render(d)
        renderer.render_bare(d)
    blur = renderer._optics.blur if renderer._optics is not None else None
    clock = StageClock(renderer)
    bare: list[float] = []
    full: list[float] = []
    stages: dict[str, list[float]] = defaultdict(list)
    # Interleaved in blocks of 5: load from elsewhere hits both alike.
    for _ in range(max(1, n // 10)):
        for _ in range(5):
            t0 = time.perf_counter()
            renderer.render_bare(d)
            bare.append(time.perf_counter() - t0)
        for _ in range(5):
            clock.frame.clear()
            t0 = time.perf_counter()
            renderer.render(d)
            total = time.perf_counter() - t0
            full.append(total)
            for name in clock.stages:
                stages[name].append(clock.frame[name])
            stages["rest"].append(total - sum(clock.frame.values()))
    out = {
        "bare": 1e3 * statistics.median(bare),
        "full": 1e3 * statistics.median(full),
        "stages": {k: 1e3 * statistics.median(v) for k, v in stages.items()},
        "render": (renderer.width, renderer.height),
        "blur_px": blur.last_displacement_px if blur is not None else None,
    }
    renderer.close()
    return out


def bench_loop(realism: str, seconds: float) -> tuple[float, float]:
    """Camera frames per second of the unpaced sim loop, and its real-time factor."""
    config = _config(realism).replace(**{"sim.realtime": False})
    with SimDriver(config) as driver:
        driver.send_joint_targets({"Elbow": 2.0}, {"Elbow": 0.1})
        first = driver.wait_frame(0, 30)
        assert first is not None
        t0 = time.monotonic()
        frame = first
        while time.monotonic() - t0 < seconds:
            nxt = driver.wait_frame(frame.seq, 30)
            assert nxt is not None
            frame = nxt
        wall = time.monotonic() - t0
        return (frame.seq - first.seq) / wall, (frame.stamp_s - first.stamp_s) / wall


def bench_physics(realism: str, steps: int = 1000) -> tuple[float, float]:
    """Median cost of one physics step [ms] of the amphora scene at rest on its floor, and
    that per camera frame (the steps between two frames)."""
    config = _config(realism)
    m = build_scene(config, seed=0, scene="amphora").model
    d = mujoco.MjData(m)
    for i, joint in enumerate(("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")):
        d.qpos[m.joint(joint).qposadr[0]] = config.sim.start_pose[i]
    for _ in range(500):  # the object settles on the floor
        mujoco.mj_step(m, d)
    times = []
    for _ in range(steps // 100):
        t0 = time.perf_counter()
        for _ in range(100):
            mujoco.mj_step(m, d)
        times.append((time.perf_counter() - t0) / 100)
    step_ms = 1e3 * statistics.median(times)
    return step_ms, step_ms / (m.opt.timestep * config.camera.fps)


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def frame_line(scene: str, realism: str, r: dict[str, Any]) -> str:
    ratio = r["full"] / r["bare"]
    stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages"].items())
    w, h = r["render"]
    extra = ""
    if r["blur_px"] is not None:
        du, dv = r["blur_px"]
        extra = f"; render buffer {w}x{h}, blur {abs(complex(du, dv)):.2f} px"
    return (
        f"- [{scene}, {realism}] bare render {r['bare']:.2f} ms, full frame {r['full']:.2f} ms: "
        f"ratio {ratio:.2f}x (goal <= {RATIO_GOAL}x: {_met(ratio <= RATIO_GOAL)}), frame goal "
        f"<= {FRAME_GOAL_MS:.0f} ms: {_met(r['full'] <= FRAME_GOAL_MS)}. Stages [ms]: {stages}"
        f"{extra}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="full frames per case")
    parser.add_argument("--loop-s", type=float, default=10.0, help="seconds of each sim loop")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today()}. {WIDTH}x{HEIGHT}, MuJoCo "
        f"{mujoco.__version__} on Mesa's software EGL (llvmpipe); load average "
        f"{os.getloadavg()[0]:.1f} at the start (other work on the machine inflates the times "
        f"more than the ratios); medians over {args.frames} "
        "frames, bare and full frames interleaved on the same scene, each profile's own "
        f"scene; the camera moving at {CAMERA_SPEED_MPS} m/s. Stages are timed inside the "
        "full frames (snow, lamps, blur and the lens warp are the dive's; the dive's stripe "
        "has speckle, widening and saturation; turbidity only changes the water's tables).",
        "",
    ]
    for scene in ("amphora", "urchin"):
        for realism in PROFILES:
            lines.append(frame_line(scene, realism, bench_frames(scene, realism, args.frames)))
            print(lines[-1], flush=True)
    for realism in PROFILES:
        fps, rtf = bench_loop(realism, args.loop_s)
        step_ms, per_frame_ms = bench_physics(realism)
        lines.append(
            f"- [{realism}] sim loop (physics 500 Hz, controllers 100 Hz, one render per frame): "
            f"{fps:.1f} camera fps unpaced (goal >= {FPS_GOAL:.0f}: {_met(fps >= FPS_GOAL)}), "
            f"real-time factor {rtf:.2f}; physics {step_ms:.3f} ms per step, "
            f"{per_frame_ms:.1f} ms per camera frame"
        )
        print(lines[-1], flush=True)
    if not args.no_write:
        write_section(SECTION, "\n".join(lines))


if __name__ == "__main__":
    main()

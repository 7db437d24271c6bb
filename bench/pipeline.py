"""The real per-frame path of a scan at 640x480 on one core, in frames per second.

Per frame: `ScanReconstructor.process`, the live scan's own code (stripe peaks and their
filter, the tracker's laser mask, template tracking, the camera motion 0Mt, the laser plane
at the frame's joints, the laser's fan, triangulation, the points in the scan frame), with
its peaks on this thread (a live scan puts them on a second one). Two profiles, side by
side: a pinhole camera (no lens: nothing is undistorted) and the sim's dive lens
(`sim.camera.distortion`: peaks undistorted, the tracker's window resampled through the
lens) with the vehicle's attitude (an IMU's samples at 100 Hz with each frame: the 6-DOF
camera motion of a rolling and pitching vehicle, `CameraPath`). Goal >= 150 frames/s of one
core for each, judged on the thread's CPU time (what the path occupies one core for; on a
machine other jobs share, the wall time also counts the time the core serves them).

Frames: a textured floor 1 m below the camera drifting and yawing, the stripe where the
robot's laser plane meets it while its sweep joint turns (so every peak triangulates onto
the floor), sensor noise sigma 2; the dive profile renders the same frames through the lens.
One OpenCV and BLAS thread; the median over 5 passes of 60 frames of the wall time and of
the thread's CPU time (the same on an idle core; on a loaded machine the CPU time is the
cost, the wall time includes waiting for the core), and what the lens itself costs per
frame (its share of the tracker's window, the window's raw pixels made gray and remapped,
and of the peaks).
The figures go to bench/RESULTS.md, section "## Perception: per-frame path (bench/pipeline.py)".
Run: `.venv/bin/python bench/pipeline.py [--no-write] [--profile pinhole|dive|both]`
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.pipeline.attitude import AttitudeSamples  # noqa: E402
from server.pipeline.kinematics import RobotKinematics  # noqa: E402
from server.pipeline.laser import detect_stripe  # noqa: E402
from server.pipeline.lens import Lens  # noqa: E402
from server.pipeline.scan import ScanReconstructor  # noqa: E402
from tests.pipeline.synthetic import (  # noqa: E402
    FloorScene,
    Similarity,
    add_stripe,
    add_stripe_at,
    pinhole_coordinates,
    render_floor_at,
    to_uint8,
    underwater_floor,
)

SECTION = "## Perception: per-frame path (bench/pipeline.py)"
GOAL_FPS = 150.0

SHAPE = (480, 640)
ROI = (420, 20, 200, 200)  # a corner patch the stripe does not cross until late
FLOOR_Z_M = 1.0
N_FRAMES = 60
ELBOW_RAD = (1.45, 1.95)  # the stripe from the right of the image to its left


def _joints(config, elbow: float) -> dict[str, float]:
    return {**config.robot.postures.scan, config.robot.sweep_joint: float(elbow)}


def _stripe_col(kinematics: RobotKinematics, joints, K: np.ndarray):
    """The stripe's pinhole column per row where the laser plane meets the floor z = FLOOR_Z_M."""
    plane = kinematics.laser_plane(joints)
    n, d = plane.normal, float(plane.point @ plane.normal)

    def col(rows):
        y = (np.asarray(rows, dtype=np.float64) - K[1, 2]) / K[1, 1]
        return K[0, 0] * (d / FLOOR_Z_M - n[1] * y - n[2]) / n[0] + K[0, 2]

    return col


def frames(config, kinematics, K, distortion) -> tuple[list[np.ndarray], list[dict[str, float]]]:
    """The video (raw frames of a camera with `distortion`) and the joints of each frame."""
    scene = FloorScene(underwater_floor((1400, 1400), np.random.default_rng(2)))
    lens = any(distortion)
    u, v = pinhole_coordinates(K, distortion, SHAPE) if lens else (None, None)
    video, joints = [], []
    for k in range(N_FRAMES):
        s = k / (N_FRAMES - 1)
        floor = Similarity(
            320.0 + 20.0 * math.sin(2.0 * s),
            240.0 - 15.0 * s,
            math.radians(5.0) * math.sin(1.5 * s),
        )
        q = _joints(config, ELBOW_RAD[0] + s * (ELBOW_RAD[1] - ELBOW_RAD[0]))
        col = _stripe_col(kinematics, q, K)
        if lens:
            img = render_floor_at(scene, floor, u, v)
            add_stripe_at(img, u, v, col, sigma_px=2.0, strength=0.9)
        else:
            img = scene.render(floor, SHAPE)
            add_stripe(img, col, sigma_px=2.0, strength=0.9)
        video.append(to_uint8(img, np.random.default_rng(k)))
        joints.append(q)
    return video, joints


def _imu(t0_s: float, t1_s: float) -> AttitudeSamples:
    """A level IMU's samples at 100 Hz stamped in (t0_s, t1_s] (the frames' camera is level)."""
    t = np.arange(math.floor(t0_s * 100.0) + 1, math.floor(t1_s * 100.0 + 1e-6) + 1) / 100.0
    return AttitudeSamples(t, np.zeros((len(t), 2)))


def measure(config, kinematics, K, distortion, attitude: bool = False) -> dict[str, float]:
    """Median time per frame of `ScanReconstructor.process` [s], its points, and the lens's
    own costs [s]; `attitude`: with the IMU's samples (the 6-DOF motion)."""
    video, joints = frames(config, kinematics, K, distortion)
    totals, cpu, n_points, converged = [], [], [], 0
    for _ in range(5):
        recon = ScanReconstructor(
            video[0],
            K,
            ROI,
            kinematics,
            FLOOR_Z_M,
            reference_rgb=config.laser.color_rgb,
            distortion=distortion,
            stripe_filter=config.scan.stripe_filter,
            fan_deg=config.laser.fan_deg,
            attitude_samples=_imu(-1.0, 0.0) if attitude else None,
        )
        for k, (rgb, q) in enumerate(zip(video, joints, strict=True)):
            samples = _imu((k - 1) / 15.0, k / 15.0) if attitude and k > 0 else None
            t0, c0 = time.perf_counter(), time.thread_time()
            result = recon.process(rgb, k / 15.0, q, None, attitude_samples=samples)
            totals.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            n_points.append(len(result.points_cam0))
            converged += result.converged
    # The lens's own work, apart: the tracker's window through the lens (gray image and its
    # remap) and the undistortion of a frame's peaks.
    lens = Lens(K, distortion, (SHAPE[1], SHAPE[0]))
    read_window = lens.gray_window_reader()
    window, peaks_t = [], []
    peaks = [detect_stripe(rgb, config.laser.color_rgb).peaks for rgb in video]
    for rgb, p in zip(video, peaks, strict=True):
        t0 = time.perf_counter()
        if not lens.identity:
            # A 200 px template's window, as the tracker reads it.
            read_window(rgb, 152, 0, 488, 336)
        t1 = time.perf_counter()
        lens.undistort_peaks(p)
        t2 = time.perf_counter()
        window.append(t1 - t0)
        peaks_t.append(t2 - t1)
    return {
        "median_s": statistics.median(totals),
        "cpu_s": statistics.median(cpu),
        "p90_s": float(np.percentile(totals, 90)),
        "points": statistics.median(n_points),
        "converged": converged / len(totals),
        "frames": len(totals),
        "window_s": statistics.median(window),
        "load": os.getloadavg()[0],
        "peaks_s": statistics.median(peaks_t),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    parser.add_argument("--profile", choices=("pinhole", "dive", "both"), default="both")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    cv2.setNumThreads(1)
    config = load_config().replace(**{"camera.width": SHAPE[1], "camera.height": SHAPE[0]})
    kinematics = RobotKinematics.from_robot(config.robot)
    K = np.array(
        [
            [config.camera.fx, 0.0, config.camera.cx],
            [0.0, config.camera.fy, config.camera.cy],
            [0, 0, 1.0],
        ]
    )
    profiles = {"pinhole": (0.0,) * 5, "dive": tuple(config.sim.camera.distortion)}
    if args.profile != "both":
        profiles = {args.profile: profiles[args.profile]}
    lines = []
    for name, distortion in profiles.items():
        r = measure(config, kinematics, K, distortion, attitude=name == "dive")
        fps, core_fps = 1.0 / r["median_s"], 1.0 / r["cpu_s"]
        line = (
            f"- [{name}] lens {list(distortion)}: CPU time {1e3 * r['cpu_s']:.2f} ms per frame = "
            f"{core_fps:.0f} frames/s of one core (goal >= {GOAL_FPS:.0f} frames/s of one core: "
            f"{'met' if core_fps >= GOAL_FPS else 'NOT met'}); wall time {1e3 * r['median_s']:.2f} ms = "
            f"{fps:.0f} frames/s (90th percentile {1e3 * r['p90_s']:.2f} ms) at load average "
            f"{r['load']:.2f}; {r['points']:.0f} points per frame, "
            f"{100 * r['converged']:.0f} % of {r['frames']} frames tracked; the lens's own share: "
            f"tracker window {1e3 * r['window_s']:.3f} ms, peaks {1e3 * r['peaks_s']:.3f} ms"
        )
        print(line, flush=True)
        lines.append(line)
    if args.no_write:
        return
    text = (
        "\n".join(
            [
                SECTION,
                "",
                f"Machine: {machine()}, load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end. "
                f"Date: {datetime.date.today().isoformat()}. One core (OpenCV and OpenBLAS on one thread).",
                f"Per frame: `ScanReconstructor.process` (the live scan's code, its peaks on the same thread), "
                f"{SHAPE[1]}x{SHAPE[0]}, {ROI[2]}x{ROI[3]} template, 5 passes of {N_FRAMES} frames; "
                "a pinhole camera and the sim's dive lens side by side.",
                *lines,
            ]
        )
        + "\n"
    )
    write_section(SECTION, text)
    print("written to bench/RESULTS.md")


if __name__ == "__main__":
    main()

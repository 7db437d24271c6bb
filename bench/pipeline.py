"""The whole per-frame perception path at 640x480 on one core, in frames per second.

Per frame: laser peaks, their mask, template tracking with that mask, the camera motion
0Mt, the laser plane from a given 4x4 CML, triangulation and the transform of the points to
the scan-start frame, i.e. what a scan does for each camera frame (goal >= 200 frames/s).
Frames: a 200x200 floor template, a drifting and yawing camera, a laser stripe sweeping the
image, sensor noise sigma 2. One OpenCV and BLAS thread; the median over 5 passes of 60
frames, and each stage's median share.
The figures go to bench/RESULTS.md, section "## Perception: per-frame path (bench/pipeline.py)".
Run: `.venv/bin/python bench/pipeline.py [--no-write]`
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

from server.pipeline.laser import detect_peaks, laser_mask  # noqa: E402
from server.pipeline.motion import camera_motion  # noqa: E402
from server.pipeline.reconstruction import laser_plane_in_camera, transform_points, triangulate  # noqa: E402
from server.pipeline.tracking import TemplateTracker  # noqa: E402
from server.pipeline.transforms import make_transform, quat_wxyz_to_matrix  # noqa: E402
from tests.pipeline.synthetic import FloorScene, Similarity, add_stripe, to_uint8, underwater_floor  # noqa: E402

SECTION = "## Perception: per-frame path (bench/pipeline.py)"
GOAL_FPS = 200.0

SHAPE = (480, 640)
ROI = (220, 140, 200, 200)
K = np.array([[554.3, 0.0, 319.5], [0.0, 554.3, 239.5], [0.0, 0.0, 1.0]])
ALTITUDE_M = 1.2


def frames(n: int) -> list[np.ndarray]:
    scene = FloorScene(underwater_floor((1400, 1400), np.random.default_rng(2)))
    out = []
    for k in range(n):
        s = k / (n - 1)
        floor = Similarity(
            320.0 + 20.0 * math.sin(2.0 * s),
            240.0 - 15.0 * s,
            math.radians(5.0) * math.sin(1.5 * s),
            1.0,
        )
        img = scene.render(floor, SHAPE)
        add_stripe(
            img, lambda r, c=60.0 + 520.0 * s: c + 0.15 * (r - 240.0), sigma_px=2.0, strength=0.9
        )
        out.append(to_uint8(img, np.random.default_rng(k)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    cv2.setNumThreads(1)
    video = frames(60)
    T_cam_laser = make_transform(quat_wxyz_to_matrix([0.96, 0.0, 0.28, 0.0]), [-0.25, 0.0, 0.05])
    stages = {
        "peaks": [],
        "mask": [],
        "track": [],
        "motion": [],
        "plane": [],
        "triangulate": [],
        "transform": [],
    }
    totals, n_points = [], []
    for _ in range(5):
        tracker = TemplateTracker(video[0], ROI)
        track0 = tracker.track(video[0])
        for rgb in video:
            t = [time.perf_counter()]
            peaks = detect_peaks(rgb)
            t.append(time.perf_counter())
            ignore = laser_mask(rgb.shape, peaks)
            t.append(time.perf_counter())
            track = tracker.track(rgb, ignore)
            t.append(time.perf_counter())
            T_cam0_camt = camera_motion(track0, track, K, ALTITUDE_M)
            t.append(time.perf_counter())
            plane = laser_plane_in_camera(T_cam_laser)
            t.append(time.perf_counter())
            points = triangulate(peaks, K, plane.point, plane.normal)
            t.append(time.perf_counter())
            transform_points(T_cam0_camt, points)
            t.append(time.perf_counter())
            for name, a, b in zip(stages, t[:-1], t[1:], strict=True):
                stages[name].append(b - a)
            totals.append(t[-1] - t[0])
            n_points.append(len(points))
    med = statistics.median(totals)
    stage_text = ", ".join(f"{k} {1e3 * statistics.median(v):.3f}" for k, v in stages.items())
    print(
        f"Per-frame path at {SHAPE[1]}x{SHAPE[0]}, one core, {len(totals)} frames ({statistics.median(n_points):.0f} points per frame):"
    )
    print(f"median {1e3 * med:.2f} ms per frame = {1.0 / med:.0f} frames/s")
    print("stage medians [ms]: " + stage_text)
    if args.no_write:
        return
    text = (
        "\n".join(
            [
                SECTION,
                "",
                f"Machine: {machine()}, load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end. "
                f"Date: {datetime.date.today().isoformat()}. One core (OpenCV and OpenBLAS on one thread).",
                "Per frame: `detect_peaks`, `laser_mask`, `TemplateTracker.track` with that mask, `camera_motion`, "
                "`laser_plane_in_camera` from a given 4x4, `triangulate`, `transform_points`; "
                f"{SHAPE[1]}x{SHAPE[0]}, 200x200 template, {statistics.median(n_points):.0f} points per frame (median), "
                f"5 passes of {len(video)} frames.",
                f"Median {1e3 * med:.2f} ms per frame = {1.0 / med:.0f} frames/s (goal >= {GOAL_FPS:.0f} frames/s: "
                f"{'met' if 1.0 / med >= GOAL_FPS else 'NOT met'}). Stage medians [ms]: {stage_text}.",
            ]
        )
        + "\n"
    )
    write_section(SECTION, text)
    print("written to bench/RESULTS.md")


if __name__ == "__main__":
    main()

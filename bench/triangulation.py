"""Time of the ray/plane triangulation of laser peaks (and of mapping them to the scan frame).

Prints the median time per call for 1000 peaks (goal <= 50 us), on one thread, with the
plane and K of a 640x480 camera; the transform to the scan-start frame (0P = 0Mt tP) is
timed separately.
Run: `.venv/bin/python bench/triangulation.py`
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from server.pipeline.reconstruction import laser_plane_in_camera, transform_points, triangulate  # noqa: E402
from server.pipeline.transforms import make_transform, quat_wxyz_to_matrix, rot_z  # noqa: E402

K = np.array([[554.3, 0.0, 319.5], [0.0, 554.3, 239.5], [0.0, 0.0, 1.0]])


def per_call(fn, repeats: int = 200, number: int = 50) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    rows = np.sort(rng.uniform(0, 480, 1000))
    peaks = np.stack((rows, 300.0 + 0.3 * (rows - 240.0) + rng.normal(0, 0.05, 1000)), axis=1)
    T_cam_laser = make_transform(
        quat_wxyz_to_matrix([0.96, 0.0, 0.28, 0.0]) @ rot_z(0.1), [-0.25, 0.0, 0.05]
    )
    plane = laser_plane_in_camera(T_cam_laser)
    points = triangulate(peaks, K, plane.point, plane.normal)
    T_cam0_camt = make_transform(rot_z(0.02), [0.01, -0.005, 0.002])
    tri = statistics.median(per_call(lambda: triangulate(peaks, K, plane.point, plane.normal)))
    tr = statistics.median(per_call(lambda: transform_points(T_cam0_camt, points)))
    pl = statistics.median(per_call(lambda: laser_plane_in_camera(T_cam_laser)))
    print(
        f"Triangulation of {len(peaks)} peaks ({len(points)} points kept), median of 200 x 50 calls:"
    )
    print(
        f"triangulate {1e6 * tri:.1f} us per 1000 points; transform_points {1e6 * tr:.1f} us; laser_plane_in_camera {1e6 * pl:.1f} us"
    )


if __name__ == "__main__":
    main()

"""Template tracking: the ESM similarity tracker against cv2.findTransformECC, same frames, one run.

A 200x200 floor template in 640x480 frames rendered exactly (cubic spline sampling of one
continuous floor texture) with sensor noise sigma 2 and a laser stripe sweeping across.
Prints:
- corner RMS error [px] over a 60-frame sequence of smooth drift and yaw (goal <= 0.05 px),
  and over the same sequence with +-3 % altitude change (which a Euclidean warp cannot
  follow);
- success rate (converged and corner RMS error < 1 px) when started 20 px + 10 deg and
  30 px away from the truth (goals >= 95 % and >= 85 %);
- median time per frame on the sequence, and its ratio to ECC (goal <= 0.8).

ECC runs as the issue specifies: MOTION_EUCLIDEAN, criteria COUNT|EPS 50 iterations / 1e-4,
gaussFiltSize 1, warm-started from its previous frame's warp; it gets the same laser mask as
its input mask. Both run on one thread (OpenCV and BLAS).
Run: `.venv/bin/python bench/tracking.py`
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as the figures claim

import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.pipeline.laser import detect_peaks, laser_mask  # noqa: E402
from server.pipeline.tracking import TemplateTracker  # noqa: E402
from tests.pipeline.synthetic import FloorScene, Similarity, add_stripe, to_uint8, underwater_floor  # noqa: E402

SHAPE = (480, 640)
ROI = (220, 140, 200, 200)
HALF = (ROI[2] - 1) / 2
CENTRE0 = (ROI[0] + HALF, ROI[1] + HALF)
FLOOR0 = Similarity(320.0, 240.0, 0.0, 1.0)
CORNERS = np.array(
    [[-HALF, -HALF, 1.0], [HALF, -HALF, 1.0], [HALF, HALF, 1.0], [-HALF, HALF, 1.0]]
).T
ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4)


def truth_of(floor: Similarity) -> np.ndarray:
    """3x3 template-centred -> frame map of the template when the floor sits at `floor`."""
    m = floor.matrix() @ np.linalg.inv(FLOOR0.matrix())
    c = m @ [CENTRE0[0], CENTRE0[1], 1.0]
    out = m.copy()
    out[:2, 2] = c[:2]
    return out


def corner_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    d = (estimate @ CORNERS - truth @ CORNERS)[:2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=0))))


def ecc_matrix(warp: np.ndarray) -> np.ndarray:
    """ECC's 2x3 template-pixel -> frame warp as a template-centred 3x3 map."""
    m = np.vstack((warp.astype(np.float64), [0.0, 0.0, 1.0]))
    return m @ np.array([[1.0, 0.0, HALF], [0.0, 1.0, HALF], [0.0, 0.0, 1.0]])


def ecc_warp(matrix: np.ndarray) -> np.ndarray:
    m = matrix @ np.array([[1.0, 0.0, -HALF], [0.0, 1.0, -HALF], [0.0, 0.0, 1.0]])
    return m[:2].astype(np.float32)


def run_ecc(
    template: np.ndarray, gray: np.ndarray, warp: np.ndarray, mask: np.ndarray | None
) -> tuple[bool, np.ndarray]:
    try:
        _, out = cv2.findTransformECC(
            template, gray, warp.copy(), cv2.MOTION_EUCLIDEAN, ECC_CRITERIA, mask, 1
        )
    except cv2.error:
        return False, warp
    return True, out


def frame_of(
    scene: FloorScene, floor: Similarity, seed: int, stripe_col: float | None
) -> np.ndarray:
    img = scene.render(floor, SHAPE)
    if stripe_col is not None:
        add_stripe(img, lambda r: stripe_col + 0.15 * (r - 240.0), sigma_px=2.0, strength=0.9)
    return to_uint8(img, np.random.default_rng(seed))


def sequence(scene: FloorScene, n: int, altitude: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    frames = []
    for k in range(n):
        s = k / (n - 1)
        floor = Similarity(
            320.0 + 25.0 * math.sin(2.1 * s) + 4.0 * s,
            240.0 - 18.0 * math.sin(1.3 * s + 0.4) + 7.0 * s,
            math.radians(6.0) * math.sin(1.7 * s),
            1.0 + (0.03 * math.sin(3.0 * s) if altitude else 0.0),
        )
        frames.append(
            (frame_of(scene, floor, 100 + k, stripe_col=60.0 + 520.0 * s), truth_of(floor))
        )
    return frames


def track_sequence(
    first: np.ndarray, frames: list[tuple[np.ndarray, np.ndarray]]
) -> dict[str, list[float]]:
    tracker = TemplateTracker(first, ROI)
    gray0 = cv2.cvtColor(first, cv2.COLOR_RGB2GRAY)
    template = gray0[ROI[1] : ROI[1] + ROI[3], ROI[0] : ROI[0] + ROI[2]].copy()
    warp = np.array([[1.0, 0.0, ROI[0]], [0.0, 1.0, ROI[1]]], np.float32)
    out: dict[str, list[float]] = {
        "ours_err": [],
        "ecc_err": [],
        "ours_s": [],
        "ecc_s": [],
        "ours_lost": [],
        "ecc_lost": [],
    }
    for rgb, truth in frames:
        ignore = laser_mask(rgb.shape, detect_peaks(rgb))
        t0 = time.perf_counter()
        result = tracker.track(rgb, ignore)
        t1 = time.perf_counter()
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        ok, new_warp = run_ecc(template, gray, warp, (~ignore).astype(np.uint8))
        t2 = time.perf_counter()
        out["ours_s"].append(t1 - t0)
        out["ecc_s"].append(t2 - t1)
        out["ours_lost"].append(0.0 if result.converged else 1.0)
        out["ecc_lost"].append(0.0 if ok else 1.0)
        out["ours_err"].append(corner_error(result.matrix(), truth))
        if ok:
            warp = new_warp
        out["ecc_err"].append(corner_error(ecc_matrix(warp), truth))
    return out


def basin(
    scene: FloorScene,
    first: np.ndarray,
    trials: int,
    offset_px: float,
    rotation_deg: float,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """Success rates (ours, ECC) when started offset_px and rotation_deg away from the truth."""
    tracker = TemplateTracker(first, ROI)
    gray0 = cv2.cvtColor(first, cv2.COLOR_RGB2GRAY)
    template = gray0[ROI[1] : ROI[1] + ROI[3], ROI[0] : ROI[0] + ROI[2]].copy()
    ours = ecc = 0
    for k in range(trials):
        floor = Similarity(
            320.0 + rng.uniform(-40, 40),
            240.0 + rng.uniform(-30, 30),
            math.radians(rng.uniform(-20, 20)),
            1.0,
        )
        rgb = frame_of(scene, floor, 1000 + k, stripe_col=rng.uniform(100, 540))
        truth = truth_of(floor)
        angle = rng.uniform(0, 2 * math.pi)
        dtheta = math.radians(rotation_deg) * rng.choice([-1.0, 1.0])
        theta = math.atan2(truth[1, 0], truth[0, 0])
        start = (
            truth[0, 2] + offset_px * math.cos(angle),
            truth[1, 2] + offset_px * math.sin(angle),
            theta + dtheta,
            1.0,
        )
        ignore = laser_mask(rgb.shape, detect_peaks(rgb))
        result = tracker.track(rgb, ignore, start=start)
        ours += int(result.converged and corner_error(result.matrix(), truth) < 1.0)
        start_m = Similarity(*start).matrix()
        ok, warp = run_ecc(
            template,
            cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY),
            ecc_warp(start_m),
            (~ignore).astype(np.uint8),
        )
        ecc += int(ok and corner_error(ecc_matrix(warp), truth) < 1.0)
    return ours / trials, ecc / trials


def main() -> None:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(1)
    scene = FloorScene(underwater_floor((1400, 1400), np.random.default_rng(2)))
    first = frame_of(scene, FLOOR0, 99, stripe_col=None)
    print(
        f"Tracking a {ROI[2]}x{ROI[3]} template in {SHAPE[1]}x{SHAPE[0]} frames (noise sigma 2, laser stripe sweeping)"
    )

    def rms(v: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(v))))

    for altitude in (False, True):
        runs = track_sequence(first, sequence(scene, 60, altitude))
        label = "drift + yaw + 3 % altitude" if altitude else "drift + yaw"
        print(
            f"sequence ({label}, 60 frames): corner RMS error ours {rms(runs['ours_err']):.4f} px (max {max(runs['ours_err']):.4f}),"
            f" ECC {rms(runs['ecc_err']):.4f} px (max {max(runs['ecc_err']):.4f}); lost frames ours {int(sum(runs['ours_lost']))}, ECC {int(sum(runs['ecc_lost']))}"
        )
        if not altitude:
            timing = runs
    # Time again on the first sequence, interleaving the two methods frame by frame.
    frames = sequence(scene, 60, False)
    ours_t, ecc_t = [], []
    for _ in range(3):
        t = track_sequence(first, frames)
        ours_t += t["ours_s"]
        ecc_t += t["ecc_s"]
    ours_t += timing["ours_s"]
    ecc_t += timing["ecc_s"]
    a, b = statistics.median(ours_t), statistics.median(ecc_t)
    print(
        f"time per frame (median of {len(ours_t)}): ours {1e3 * a:.2f} ms, ECC {1e3 * b:.2f} ms, ratio {a / b:.2f}"
    )
    for offset, rotation in ((20.0, 10.0), (30.0, 0.0)):
        ours, ecc = basin(scene, first, 100, offset, rotation, rng)
        print(
            f"start {offset:.0f} px + {rotation:.0f} deg off (100 trials): success ours {100 * ours:.0f} %, ECC {100 * ecc:.0f} %"
        )


if __name__ == "__main__":
    main()

"""Laser peak detection at 640x480 against the paper's two steps, on the same frames in one run.

Prints, on synthetic frames whose stripe centre is known in every row:
- RMS column error of the detected peaks on clean stripes (flat dark floor; goal <= 0.05 px),
  without and with sensor noise;
- the same on textured blue-green underwater floors with noise, some with a greenish blob
  next to the stripe (goal <= 0.1 px), and on dim stripes (reported, no goal);
- false rows: peaks on rows without stripe or more than 1 px from it, per row searched
  (goal <= 1 %), and missed stripe rows;
- median time per frame, and its ratio to a plain OpenCV version of the paper's steps
  (Euclidean RGB distance to the reference under a threshold over the whole frame, then
  the centroid of each row's segmented pixels) timed on the same frames (goal < 1).

One OpenCV thread; stripes span rows 40-439, so 80 rows per frame have none.
Run: `.venv/bin/python bench/laser.py`
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.pipeline.laser import DEFAULT_MAX_DISTANCE, detect_peaks  # noqa: E402
from tests.pipeline.synthetic import StripeScene, stripe_scene  # noqa: E402

SHAPE = (480, 640)
ROWS = (40, 440)
REFERENCE = (0, 255, 0)


def paper_peaks(
    image: np.ndarray, reference=REFERENCE, max_distance: float = DEFAULT_MAX_DISTANCE
) -> np.ndarray:
    """The paper's section III: RGB distance threshold over the frame, per-row centroid."""
    diff = cv2.absdiff(image, np.full_like(image, reference)).astype(np.float32)
    dist2 = cv2.transform(cv2.multiply(diff, diff), np.ones((1, 3), np.float32))
    mask = (dist2 < max_distance * max_distance).astype(np.float32)
    count = cv2.reduce(mask, 1, cv2.REDUCE_SUM).ravel()
    moment = cv2.reduce(
        mask * np.arange(image.shape[1], dtype=np.float32), 1, cv2.REDUCE_SUM
    ).ravel()
    rows = np.flatnonzero(count > 0)
    return np.stack((rows.astype(np.float64), moment[rows] / count[rows]), axis=1)


def scenes() -> dict[str, list[StripeScene]]:
    rng = np.random.default_rng(0)
    out: dict[str, list[StripeScene]] = {
        "clean": [],
        "clean + noise": [],
        "textured": [],
        "dim": [],
    }
    seed = 0
    for sigma in (1.0, 1.5, 2.0, 3.0):
        for strength in (0.5, 0.8, 1.2):
            seed += 1
            shape_kw = dict(
                sigma_px=sigma,
                strength=strength,
                slope=float(rng.uniform(-0.4, 0.4)),
                curvature_px=float(rng.choice([0.0, 15.0, -25.0])),
                rows=ROWS,
            )
            out["clean"].append(
                stripe_scene(SHAPE, seed, textured=False, noise_sigma=0.0, **shape_kw)
            )
            out["clean + noise"].append(stripe_scene(SHAPE, seed, textured=False, **shape_kw))
            for variant in range(3):
                blob = 25.0 + 3.0 * sigma if variant == 2 else None  # blob edge 5 + 3 sigma px away
                out["textured"].append(
                    stripe_scene(
                        SHAPE,
                        100 * seed + variant,
                        blob_offset_px=blob,
                        blob_radius_px=20.0,
                        **shape_kw,
                    )
                )
        seed += 1
        out["dim"].append(
            stripe_scene(
                SHAPE, 1000 + seed, sigma_px=sigma, strength=0.3, brightness=0.6, rows=ROWS
            )
        )
    return out


def score(peaks: np.ndarray, scene: StripeScene) -> tuple[list[float], int, int]:
    """(column errors of good peaks, false rows, missed stripe rows)."""
    truth = dict(zip(scene.truth[:, 0].astype(int), scene.truth[:, 1], strict=True))
    errors, false = [], 0
    for r, c in peaks:
        t = truth.get(int(r))
        if t is None or abs(c - t) > 1.0:
            false += 1
        else:
            errors.append(c - t)
    return errors, false, len(truth) - len(errors)


def main() -> None:
    cv2.setNumThreads(1)
    print(
        f"Laser peaks, {SHAPE[1]}x{SHAPE[0]}, stripes on rows {ROWS[0]}-{ROWS[1] - 1}, reference RGB {REFERENCE}"
    )
    sets = scenes()
    print(
        f"{'set':15s} {'frames':>6s} | ours: {'RMS [px]':>8s} {'false':>9s} {'missed':>7s} | paper: {'RMS [px]':>8s} {'false':>9s} {'missed':>7s}"
    )
    for name, frames in sets.items():
        results = {}
        for method in (detect_peaks, paper_peaks):
            errors, false, missed = [], 0, 0
            for scene in frames:
                e, f, m = score(method(scene.image), scene)
                errors += e
                false += f
                missed += m
            rms = float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")
            rows = len(frames) * SHAPE[0]
            stripe_rows = len(frames) * (ROWS[1] - ROWS[0])
            results[method] = (
                f"{rms:8.4f} {100 * false / rows:8.2f}% {100 * missed / stripe_rows:6.2f}%"
            )
        print(
            f"{name:15s} {len(frames):6d} |     {results[detect_peaks]} |        {results[paper_peaks]}"
        )

    # Timing: both methods on the same frames, interleaved frame by frame, medians.
    frames = [s.image for s in sets["textured"] + sets["clean + noise"]]
    for image in frames[:5]:
        detect_peaks(image)
        paper_peaks(image)
    ours_t, paper_t = [], []
    for _ in range(15):
        for image in frames:
            t0 = time.perf_counter()
            detect_peaks(image)
            t1 = time.perf_counter()
            paper_peaks(image)
            t2 = time.perf_counter()
            ours_t.append(t1 - t0)
            paper_t.append(t2 - t1)
    a, b = statistics.median(ours_t), statistics.median(paper_t)
    print(
        f"time per frame (median of {len(ours_t)}): detect_peaks {1e3 * a:.3f} ms, paper's two steps {1e3 * b:.3f} ms, ratio {a / b:.2f}"
    )


if __name__ == "__main__":
    main()

"""Laser peak detection at 640x480 against the paper's two steps, on the same frames in one run.

Prints, on synthetic frames whose stripe centre is known in every row:
- RMS column error of the detected peaks on clean stripes (flat dark floor; goal <= 0.05 px),
  without and with sensor noise;
- the same on textured blue-green underwater floors with noise, some with a greenish blob
  next to the stripe (goal <= 0.1 px), and on dim stripes (reported, no goal);
- on a pale surface with the stripe saturated as the dive sim renders it (its full well at
  235, blooming into the neighbours, the water's gain, blur and noise: the green channel's top
  flat under 255; `tests.pipeline.synthetic.saturated_stripe_scene`; reported, no goal);
- false rows: peaks on rows without stripe or more than 1 px from it, per row searched
  (goal <= 1 %), and missed stripe rows;
- median time per frame, and its ratio to a plain OpenCV version of the paper's steps
  (Euclidean RGB distance to the reference under a threshold over the whole frame, then
  the centroid of each row's segmented pixels) timed on the same frames (goal < 1).

One OpenCV thread; stripes span rows 40-439 (the saturated ones 48-431), so 80 rows per frame
or more have none. Figures go to bench/RESULTS.md, section "## Perception: laser peaks
(bench/laser.py)".

Run: `.venv/bin/python bench/laser.py [--no-write]`
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

import server.pipeline.laser as laser_module  # noqa: E402
from server.pipeline.laser import DEFAULT_MAX_DISTANCE, detect_peaks  # noqa: E402
from tests.pipeline.synthetic import (  # noqa: E402
    StripeScene,
    saturated_stripe_scene,
    stripe_scene,
)

SECTION = "## Perception: laser peaks (bench/laser.py)"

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
        "saturated, pale": [],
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
    for k in range(8):
        out["saturated, pale"].append(
            saturated_stripe_scene(
                SHAPE,
                2000 + k,
                peak=float(rng.uniform(150.0, 250.0)),
                sigma_px=float(rng.choice([1.5, 2.0, 3.0])),
                slope=float(rng.uniform(-0.4, 0.4)),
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="do not update bench/RESULTS.md")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    load0 = os.getloadavg()[0]
    sets = scenes()
    table = {}
    for name, frames in sets.items():
        for method in (detect_peaks, paper_peaks):
            errors, false, missed = [], 0, 0
            for scene in frames:
                e, f, m = score(method(scene.image), scene)
                errors += e
                false += f
                missed += m
            rms = float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")
            rows = len(frames) * SHAPE[0]
            stripe_rows = sum(len(scene.truth) for scene in frames)
            table[name, method] = (rms, 100 * false / rows, 100 * missed / stripe_rows)

    # What the flat-top centring is worth: the same detector with it left out, same frames.
    flat_top = laser_module._plateau_rows
    laser_module._plateau_rows = lambda *args: None
    try:
        bare = [score(detect_peaks(scene.image), scene) for scene in sets["saturated, pale"]]
    finally:
        laser_module._plateau_rows = flat_top
    bare_errors = [e for errors, _, _ in bare for e in errors]
    bare_rms = float(np.sqrt(np.mean(np.square(bare_errors)))) if bare_errors else float("nan")
    pale = sets["saturated, pale"]
    bare_false = 100 * sum(f for _, f, _ in bare) / (len(pale) * SHAPE[0])
    bare_missed = 100 * sum(m for _, _, m in bare) / sum(len(sc.truth) for sc in pale)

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

    def cell(name: str, method: object) -> str:
        rms, false, missed = table[name, method]
        return f"{rms:.4f} | {false:.2f} % | {missed:.2f} %"

    ours = {n: table[n, detect_peaks] for n in sets}
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}, OpenCV {cv2.__version__} on one thread, load average "
        f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end. Date: "
        f"{datetime.date.today()}.",
        f"Synthetic {SHAPE[1]}x{SHAPE[0]} frames with the stripe centre known per row: Gaussian "
        "cross-profiles of sigma 1, 1.5, 2 and 3 px, strengths 0.5-1.2 of RGB (40, 255, 60) "
        "(1.2 clips the green channel), slopes up to 0.4 px/row, curved and straight; stripes "
        f'on rows {ROWS[0]}-{ROWS[1] - 1}. "Textured": blue-green sand with luminance and hue '
        "texture, light falloff, sensor noise sigma 2, a third of the frames with a greenish "
        'blob beside the stripe. "Dim": strength 0.3 on water at 0.6 brightness. "Saturated, '
        'pale": a pale surface, the stripe (peak 150-250 in green, sigma 1.5-3 px) through the '
        "dive sim's saturation (full well 235, blooming), the water's gain 0.92, a 1 px blur "
        "and noise sigma 2: the green channel tops out flat under 255. False rows: peaks on "
        "rows without stripe or > 1 px from it, per row searched. Paper: RGB distance to "
        "(0, 255, 0) under 180, centroid of each row's segmented pixels, OpenCV over the whole "
        "frame, timed on the same frames interleaved with ours.",
        "",
        "| set | frames | RMS column error [px] | false rows | missed rows | paper: RMS [px] "
        "| paper: false | paper: missed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, frames_ in sets.items():
        lines.append(
            f"| {name} | {len(frames_)} | {cell(name, detect_peaks)} | {cell(name, paper_peaks)} |"
        )
    worst_false = max(v[1] for v in ours.values())
    goals = [
        ("clean <= 0.05 px", max(ours["clean"][0], ours["clean + noise"][0]) <= 0.05,
         f"{ours['clean'][0]:.3f}, {ours['clean + noise'][0]:.3f} with noise"),
        ("textured <= 0.1 px", ours["textured"][0] <= 0.1, f"{ours['textured'][0]:.3f}"),
        ("false rows <= 1 %", worst_false <= 1.0, f"worst set {worst_false:.2f} %"),
        ("ratio < 1", a / b < 1.0, f"{a / b:.2f}"),
        ("<= 1 ms per frame", a <= 1e-3, f"{1e3 * a:.2f} ms"),
    ]  # fmt: skip
    lines += [
        "",
        "Saturated, pale, without the flat-top centring (the same detector, its "
        f"`_plateau_rows` pass left out, on the same frames): RMS {bare_rms:.4f} px, false rows "
        f"{bare_false:.2f} %, missed {bare_missed:.2f} %: the score dips under the flat top and "
        "the fit takes a shoulder.",
        "",
        f"Time per frame (median of {len(ours_t)}): `detect_peaks` {1e3 * a:.3f} ms, the "
        f"paper's two steps {1e3 * b:.3f} ms, ratio {a / b:.2f}.",
        "Goals: "
        + "; ".join(f"{g} {'met' if ok else 'NOT met'} ({v})" for g, ok, v in goals)
        + ".",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

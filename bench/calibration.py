"""Laser self-calibration on the dive sim against the truth (the calibration part of the
figures).

Each trial (a seed): the default dive (`sim.realism = "dive"`: the laser mounted off its
model by the seed's error, speckle, marine snow, the lens) at `--width`, the vehicle held
still (`sim.lock_vehicle`), or with `--drifting` free to drift under the current as where the
console calibrates on a dive, the calibration sweeps of `CalibrationTask` (the config's
`[calibration]` configurations), the fit. Against the sim's true `laser_mount_error`:

- the plane's tilt error [deg]: the angle between the true plane's normal and the model's
  (before) or the calibrated one's (after);
- its offset error [mm]: the distance along the true normal between the true plane and the
  model's (before) or the calibrated one's (after), at the laser's origin;
- what it is worth on the cloud: the median signed height [mm] of the sweeps' floor points
  over the true floor (points within 2 cm of it), triangulated with the model (before) and
  with the calibration (after), each sweep's frames through the true camera (held still
  only: the figure takes one camera for every frame).

Trials go to a log, one JSON line each (`--log`); a trial already in it is not run again, so
the bench resumes where it stopped.

    MUJOCO_GL=egl .venv/bin/python bench/calibration.py [--seeds 10] [--first-seed 0] [--width 640]
        [--drifting] [--log bench/calibration.jsonl] [--report-only] [--no-write]

Figures go to bench/RESULTS.md, section "## Laser self-calibration (bench/calibration.py)"
(`--drifting`: "## Laser self-calibration on a drifting vehicle ...").
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from results import ROOT, code_version, code_versions, machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.pipeline import laser_calibration as lc  # noqa: E402
from server.pipeline.kinematics import RobotKinematics  # noqa: E402
from server.tasks.calibration import CalibrationTask  # noqa: E402
from tests.evaluation import TruthSurfaces  # noqa: E402

SECTION = "## Laser self-calibration (bench/calibration.py)"
DRIFTING_SECTION = (
    "## Laser self-calibration on a drifting vehicle (bench/calibration.py --drifting)"
)
GOAL_TILT_DEG = 0.05
GOAL_OFFSET_MM = 0.3
SCENE = "amphora"


def plane_errors(T_true: np.ndarray, T_used: np.ndarray) -> tuple[float, float]:
    """(tilt [deg], offset [mm]) of the plane of laser frame `T_used` against `T_true`'s,
    both in the modelled laser frame: the angle between their normals and the distance along
    the true normal between the planes at the laser's origin."""
    n_true, n_used = T_true[:3, 0], T_used[:3, 0]
    tilt = math.degrees(math.acos(min(1.0, abs(float(n_true @ n_used)))))
    # Where the used plane meets the line through the true origin along the true normal.
    offset = abs(float(n_used @ (T_used[:3, 3] - T_true[:3, 3])) / float(n_used @ n_true))
    return tilt, offset * 1e3


def trial(seed: int, width: int, drifting: bool = False) -> dict[str, Any]:
    config = load_config().replace(
        **{
            "camera.width": width,
            "camera.height": width * 3 // 4,
            "sim.realtime": False,
            "sim.realism": "dive",
            "sim.lock_vehicle": not drifting,
            # Still: clamped, as a landed vehicle (the lock puts the vehicle at its setpoint,
            # which a hold would move); drifting: held by the floor tracker.
            "calibration.vehicle": "hovering" if drifting else "landed",
            "scan.frame_timeout_s": 60.0,
        }
    )
    t0 = time.monotonic()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with SimDriver(config) as driver:
            driver.set_stepped(True)
            driver.reset(seed, SCENE)
            truth = driver.truth()
            task = CalibrationTask(driver, RobotKinematics.from_robot(config.robot), config)
            task.start()
            task.join(3600)
            K = driver.camera_info.K
            # Where the camera ended up against where it began, in truth.
            moved_m = float(
                np.linalg.norm(driver.truth().T_world_camera[:3, 3] - truth.T_world_camera[:3, 3])
            )
    finally:
        cv2.setNumThreads(threads)
    E = lc.correction_transform(
        truth.laser_mount_error.rotation_deg, truth.laser_mount_error.offset_m
    )
    tilt0, off0 = plane_errors(E, np.eye(4))
    out: dict[str, Any] = {
        "status": task.record.status,
        "error": task.record.error,
        "mount_error": truth.laser_mount_error.as_dict(),
        "tilt_before_deg": tilt0,
        "offset_before_mm": off0,
        "wall_s": time.monotonic() - t0,
        "camera_moved_mm": 1e3 * moved_m,
        "tracked_motion_mm": 1e3
        * max(
            (float(np.linalg.norm(f.T_cam0_camt[:3, 3])) for f in task.sweep_frames), default=0.0
        ),
        "hold_setpoints": task.hold.setpoints if task.hold is not None else 0,
        "time_utc": datetime.datetime.now(datetime.UTC).isoformat(),
    }
    cal = task.result
    if cal is None:
        return out
    tilt1, off1 = plane_errors(E, cal.transform())
    out |= {
        "tilt_after_deg": tilt1,
        "offset_after_mm": off1,
        "sigma": task.record.sigma,
        "residual_mm": cal.residual_mm,
        "points": cal.points,
    }
    if drifting:
        return out  # the floor heights below take one camera for every frame: a still one
    surfaces = TruthSurfaces(truth)
    problem = lc._Problem(task.sweep_frames, K)
    T_wc = truth.T_world_camera  # the vehicle is held still: the camera of every frame
    heights = {}
    for name, x in (
        ("before", np.zeros(3)),
        ("after", np.array([math.radians(cal.ry_deg), math.radians(cal.rz_deg), cal.dx_m])),
    ):
        p = problem.points(x)
        p = p[np.all(np.isfinite(p), axis=1)]
        pw = p @ T_wc[:3, :3].T + T_wc[:3, 3]
        h = pw[:, 2] - surfaces.floor.height_at(pw[:, 0], pw[:, 1])
        heights[name] = float(np.median(h[np.abs(h) < 0.02]) * 1e3)
    out |= {"floor_before_mm": heights["before"], "floor_after_mm": heights["after"]}
    return out


def _load(path: Path) -> dict[tuple[int, int, bool], dict[str, Any]]:
    done: dict[tuple[int, int, bool], dict[str, Any]] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["width"], r["seed"], bool(r.get("drifting", False)))] = r
    return done


def _height(r: dict[str, Any], key: str) -> str:
    """A floor height figure [mm], '-' where the trial has none (a drifting vehicle's)."""
    return f"{r[key]:+.2f}" if key in r else "-"


def _moved(r: dict[str, Any]) -> str:
    """How far the camera moved over the task [mm]: in truth (start to end) and the farthest
    the floor tracker put it from its first frame; '-' for trials that did not record it."""
    if "camera_moved_mm" not in r:
        return "-"
    return f"{r['camera_moved_mm']:.0f}, {r['tracked_motion_mm']:.0f}"


def report(
    done: dict[tuple[int, int, bool], dict[str, Any]],
    seeds: list[int],
    width: int,
    drifting: bool = False,
) -> str:
    rows = [done[(width, s, drifting)] for s in seeds if (width, s, drifting) in done]
    vehicle = (
        "the vehicle hovering under the current, held by the floor tracker: "
        '`calibration.vehicle = "hovering"`, the default'
        if drifting
        else 'the vehicle locked still by the sim, calibrated as `"landed"`'
    )
    lines = [
        DRIFTING_SECTION if drifting else SECTION,
        "",
        f"Default dive ({SCENE}, {width}x{width * 3 // 4}, {vehicle}), "
        f"{len(rows)} of {len(seeds)} seeds; {machine()}. Code: {code_versions(rows)}.",
        "",
        "| seed | status | tilt before [deg] | tilt after [deg] | offset before [mm] | "
        "offset after [mm] | floor before [mm] | floor after [mm] | sigma ry, rz [deg], dx [mm] | "
        "camera moved: truth start to end, tracker farthest [mm] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["status"] == "done":
            sig = r["sigma"]
            lines.append(
                f"| {r['seed']} | done | {r['tilt_before_deg']:.3f} | {r['tilt_after_deg']:.3f} | "
                f"{r['offset_before_mm']:.2f} | {r['offset_after_mm']:.3f} | "
                f"{_height(r, 'floor_before_mm')} | {_height(r, 'floor_after_mm')} | "
                f"{sig['ry_deg']:.3f}, {sig['rz_deg']:.3f}, {sig['dx_m'] * 1e3:.3f} | "
                f"{_moved(r)} |"
            )
        else:
            lines.append(
                f"| {r['seed']} | {r['status']}: {r['error']} | {r['tilt_before_deg']:.3f} | - | "
                f"{r['offset_before_mm']:.2f} | - | - | - | - | {_moved(r)} |"
            )
    ok = [r for r in rows if r["status"] == "done"]
    if rows:
        lines.append("")
        if len(ok) < len(rows) or len(rows) < len(seeds):
            lines.append(
                f"Calibrations done: {len(ok)} of {len(rows)} run ({len(seeds)} wanted): "
                "NOT met (every seed must calibrate)."
            )
        if ok:
            tilt = max(r["tilt_after_deg"] for r in ok)
            off = max(r["offset_after_mm"] for r in ok)
            lines += [
                f"Worst tilt error after: {tilt:.3f} deg (before: "
                f"{max(r['tilt_before_deg'] for r in rows):.3f}); goal <= {GOAL_TILT_DEG} deg: "
                f"{'met' if tilt <= GOAL_TILT_DEG and len(ok) == len(seeds) else 'NOT met'}.",
                f"Worst offset error after: {off:.3f} mm (before: "
                f"{max(r['offset_before_mm'] for r in rows):.2f}); goal <= {GOAL_OFFSET_MM} mm: "
                f"{'met' if off <= GOAL_OFFSET_MM and len(ok) == len(seeds) else 'NOT met'}.",
            ]
            if not drifting:
                lines.append(
                    f"Floor points' median height over the true floor, worst seed: "
                    f"{max(abs(r['floor_before_mm']) for r in ok):.2f} mm before, "
                    f"{max(abs(r['floor_after_mm']) for r in ok):.2f} mm after."
                )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="how many seeds")
    parser.add_argument("--first-seed", type=int, default=0, help="the first of them")
    parser.add_argument("--width", type=int, default=640, help="camera width (height = 3/4)")
    parser.add_argument("--log", type=Path, default=ROOT / "bench" / "calibration.jsonl")
    parser.add_argument(
        "--drifting",
        action="store_true",
        help="the vehicle free to drift under the current (as on a dive), not held still",
    )
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    done = _load(args.log)
    mode = bool(args.drifting)
    section = DRIFTING_SECTION if mode else SECTION
    todo = [] if args.report_only else [s for s in seeds if (args.width, s, mode) not in done]
    code = code_version()
    for i, seed in enumerate(todo, 1):
        r = trial(seed, args.width, mode) | {
            "seed": seed,
            "width": args.width,
            "drifting": mode,
            "code": code,
        }
        done[(args.width, seed, mode)] = r
        with args.log.open("a") as f:
            f.write(json.dumps(r) + "\n")
        after = (
            f"tilt {r['tilt_after_deg']:.3f} deg, offset {r['offset_after_mm']:.3f} mm"
            if r["status"] == "done"
            else f"{r['status']}: {r['error']}"
        )
        print(f"[{i}/{len(todo)} seed {seed}] {after} ({r['wall_s']:.0f} s)", flush=True)
        if not args.no_write:
            write_section(section, report(done, seeds, args.width, mode))
    text = report(done, seeds, args.width, mode)
    print(text)
    if not args.no_write:
        write_section(section, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

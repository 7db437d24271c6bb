"""Randomised sim grasp missions (the success-rate part of the grasp benchmark).

Each trial, for each robot package and each scene its jaw can take (`GRASPABLE_SCENES`): a
fresh scene (the seed sets the object's shape variation, position and heading,
the seafloor, the current's noise), a random mean current, a full scan at the configured
resolution, two clicks from the sim's truth with +/-3 px of uniform noise (the operator),
plan, approve, execute. A refused plan is clicked again on the scene's next graspable part,
as an operator would after reading the reason (counted as a retry). Success is what the
console itself reports (jaw holding after the lift), cross-checked against truth: the
grasped part of the object rose by at least 10 cm.

    MUJOCO_GL=egl .venv/bin/python bench/missions.py [--trials 20] [--width 640] [--no-write]
        [--robot arm5e-g500] [--scene urchin]

Figures go to bench/RESULTS.md, section "## Grasp missions (bench/missions.py)".
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
# The repository's root, for the test helpers that score against the sim's truth (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.console import Console  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.errors import SeagraspError  # noqa: E402
from server.tasks import ScanParams  # noqa: E402
from tests.evaluation import (  # noqa: E402
    GRASP_PARTS,
    GRASPABLE_SCENES,
    clicks_from_truth,
    grasped_point_rise,
)

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Grasp missions (bench/missions.py)"


def trial(
    robot: str, scene: str, seed: int, width: int, data_dir: str, realism: str
) -> dict[str, object]:
    rng = np.random.default_rng([seed, 77])
    current = [float(v) for v in rng.uniform(-0.08, 0.08, size=2)] + [0.0]
    height = width * 3 // 4
    config = load_config(robot=robot).replace(
        **{
            "camera.width": width,
            "camera.height": height,
            "sim.realtime": False,
            "sim.current.mean_mps": current,
            "sim.realism": realism,
            "server.data_dir": data_dir,
        }
    )
    t0 = time.perf_counter()
    with SimDriver(config) as driver:
        driver.reset(seed, scene)
        console = Console(config, driver)
        scan = console.start_scan(ScanParams())
        while console.running_scan() is not None:
            time.sleep(0.1)
        scan = console.scans.get(scan.id)
        if scan.status != "done":
            return {
                "ok": False,
                "why": f"scan {scan.status}: {scan.error}",
                "wall_s": time.perf_counter() - t0,
            }
        before = driver.truth()
        # The operator clicks where the object shows on the view: the true camera at the scan's
        # first frame took it, through the lens.
        assert scan.started_robot_s is not None
        camera0 = driver.frame_truth(scan.started_robot_s).T_world_camera
        info = driver.camera_info
        distortion = info.distortion if any(info.distortion) else None
        reasons, plan, part = [], None, 0
        for part in range(len(GRASP_PARTS[scene])):
            p1, p2 = clicks_from_truth(before, camera0, info.K, 3.0, rng, part, distortion)
            try:
                plan = console.plan_grasp(scan.id, p1, p2, None)
                break
            except SeagraspError as exc:
                reasons.append(exc.message)
        if plan is None:
            return {
                "ok": False,
                "why": f"no plan: {reasons[-1]}",
                "retries": len(reasons),
                "wall_s": time.perf_counter() - t0,
            }
        console.approve(plan.id, "bench")
        while console.phase == "executing":
            time.sleep(0.2)
        rise = grasped_point_rise(before, driver.truth(), part)
        ok = plan.status == "succeeded"
        return {
            "ok": ok,
            "truth_ok": rise > 0.10,
            "why": plan.error,
            "retries": len(reasons),
            "rise_m": rise,
            "wall_s": time.perf_counter() - t0,
            "ik_iterations": plan.ik.iterations if plan.ik is not None else None,
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per scene")
    parser.add_argument("--width", type=int, default=640, help="camera width (height = 3/4 of it)")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument(
        "--robot", action="append", choices=sorted(GRASPABLE_SCENES), help="robot package (all)"
    )
    parser.add_argument("--scene", action="append", help="only these scenes (all each robot takes)")
    parser.add_argument(
        "--realism", action="append", choices=("ideal", "dive"), help="sim profile (both)"
    )
    args = parser.parse_args()
    pairs = [
        (realism, robot, scene)
        for robot in args.robot or GRASPABLE_SCENES
        for scene in GRASPABLE_SCENES[robot]
        if not args.scene or scene in args.scene
        for realism in args.realism or ("ideal", "dive")
    ]
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. "
        f"Date: {datetime.date.today()}. Camera {args.width}x{args.width * 3 // 4}, each package's "
        "sweep, sim unpaced; clicks from truth +/-3 px (projected by the true camera at the "
        "scan's first frame, through the lens); random mean current up to 0.08 m/s per axis. "
        '`ideal`: the world the method\'s model describes; `dive`: `sim.realism = "dive"` '
        "(drifting navigation, tilting vehicle, DVL, lens, relief, marine snow, laser mount "
        "error; the console does not compensate any of it yet).",
        "",
        "| profile | robot | scene | trials | succeeded (console) | lifted >= 10 cm (truth) | plans needing a re-click | median wall per mission [s] | failures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for realism, robot, scene in pairs:
        results = []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(args.trials):
                r = trial(robot, scene, 100 + k, args.width, tmp, realism)
                results.append(r)
                print(
                    f"[{realism} {robot} {scene} {k + 1}/{args.trials}] "
                    f"{'ok' if r['ok'] else 'FAILED'} "
                    f"{'' if r['ok'] else r['why']} ({r['wall_s']:.0f} s)",
                    flush=True,
                )
        ok = sum(bool(r["ok"]) for r in results)
        truth_ok = sum(bool(r.get("truth_ok")) for r in results)
        retried = sum(1 for r in results if r.get("retries"))
        wall = statistics.median(float(r["wall_s"]) for r in results)
        fails = "; ".join(sorted({str(r["why"])[:80] for r in results if not r["ok"]})) or "-"
        line = (
            f"| {realism} | {robot} | {scene} | {len(results)} | {ok} ({100 * ok / len(results):.0f} %) | {truth_ok} | {retried} | "
            f"{wall:.0f} | {fails} |"
        )
        print(line, flush=True)
        lines.append(line)
    lines += ["", "Goal: >= 95 % per robot and scene."]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Randomised sim grasp missions (the success-rate part of the grasp benchmark).

Each trial (a robot package, a scene, a seed): a fresh scene (the seed sets the object's
shape variation, position and heading, the seafloor, the current's noise, the laser's mount
error, the navigation's drift), a random mean current, a full scan at `--width`, two clicks
from the sim's truth with +/-3 px of uniform noise (the operator) on the scan's view (pinhole
pixels of K: the view is undistorted; a click beyond the view on its edge), plan, approve, execute. A refused plan is clicked
again on the object's next graspable part, as an operator would after reading the reason
(counted as a retry); when no part plans because the scan holds too few points on it (the
default sweep missed it, or lit it too thinly), the operator marks the object on the live
view (`roi_object`, the console plans the sweep over it) and scans again, once. Success is what the console itself reports (the jaw holding after the
lift), cross-checked against the truth: the grasped part of the object rose by at least 10 cm.

Scenes: each robot package's built-in ones (`GRASPABLE_SCENES`) and, for the arm5e-g500
(whose jaw takes them), scene "mesh" with each of `tests.objects.MESHES` (named
`mesh:<name>`).

Where the jaw closed, in truth: the hand frame H as the jaw starts closing (the close
step's first frame; the robot holds still while it closes), through the true camera at that frame and the forward kinematics of the joints, against
the planned G mapped into the true world through the true camera at the scan's first frame
(the plan lives in the navigation's world). The navigation's error at the scan's start and at
the close are reported apart, and so is how far the object had moved from where the scan saw
it when the jaw started closing (`object_moved_at_close_mm`: an arm that brushes it on the way
moves it).

Trials go to a log, one JSON line each (`--log`); a trial already in it is not run again, so
the bench resumes where it stopped.

    MUJOCO_GL=egl .venv/bin/python bench/missions.py [--trials 20] [--width 640]
        [--realism dive] [--robot arm5e-g500] [--scene urchin --scene mesh:box]
        [--log bench/missions.jsonl] [--report-only] [--no-write]

Figures go to bench/RESULTS.md, section "## Grasp missions (bench/missions.py)".
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
# The repository's root, for the test helpers that score against the sim's truth (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from results import code_version, code_versions, machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.console import Console  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.drivers.sim.assets import ObjectAsset  # noqa: E402
from server.drivers.sim.mesh import mesh_asset  # noqa: E402
from server.errors import SeagraspError  # noqa: E402
from server.pipeline.kinematics import CAMERA_FRAME, HAND_FRAME, RobotKinematics  # noqa: E402
from server.pipeline.transforms import quat_wxyz_to_matrix  # noqa: E402
from server.tasks import ScanParams  # noqa: E402
from tests.evaluation import (  # noqa: E402
    GRASP_PARTS,
    GRASPABLE_SCENES,
    clicks_from_truth,
    grasped_point_rise,
    navigation_to_truth,
    object_box_px,
    part_in_world,
)
from tests.objects import MESHES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Grasp missions (bench/missions.py)"
GOAL_SUCCESS = 0.95
GOAL_TRIALS = 20
GOAL_CLOSE_M = 0.01
# The robot package whose jaw takes the meshes.
MESH_ROBOT = "arm5e-g500"
MESH_PREFIX = "mesh:"
# Where the meshes' convex decompositions are kept between runs.
MESH_CACHE_DIR = Path(tempfile.gettempdir()) / "seagrasp-missions-meshes"
Parts = tuple[tuple[tuple[float, float, float], float], ...]


def scenes_of(robot: str) -> tuple[str, ...]:
    """The scenes a robot package's trials run: its built-in ones, then the meshes."""
    meshes = tuple(MESH_PREFIX + m for m in MESHES) if robot == MESH_ROBOT else ()
    return GRASPABLE_SCENES[robot] + meshes


def scene_object(scene: str, cache_dir: Path) -> tuple[str, ObjectAsset | None, Parts]:
    """(the sim's scene, its mesh or None, the grasp parts) of a bench scene name."""
    if not scene.startswith(MESH_PREFIX):
        return scene, None, GRASP_PARTS[scene]
    build, parts = MESHES[scene.removeprefix(MESH_PREFIX)]
    vertices, faces = build()
    return "mesh", mesh_asset(vertices, faces, cache_dir=cache_dir), parts


def _pose_error_mm(truth: Any) -> list[float]:
    """The navigation's error (estimate minus truth) x, y, z [mm] and yaw [deg] of a truth."""
    t, n = truth.vehicle, truth.navigation
    dyaw = (n.yaw - t.yaw + np.pi) % (2 * np.pi) - np.pi
    return [round(1e3 * (n.x - t.x), 1), round(1e3 * (n.y - t.y), 1), round(1e3 * (n.z - t.z), 1),
            round(float(np.degrees(dyaw)), 2)]  # fmt: skip


def hand_at_close(
    driver: SimDriver,
    kinematics: RobotKinematics,
    stamp_s: float,
    frame_stamps: list[float],
) -> tuple[np.ndarray, Any] | None:
    """H in the true world [m] at the frame nearest robot time `stamp_s` (the true camera and
    the joints there), with that frame's truth; None without a frame within 0.2 s."""
    if not frame_stamps:
        return None
    stamp = min(frame_stamps, key=lambda s: abs(s - stamp_s))
    if abs(stamp - stamp_s) > 0.2:
        return None
    truth = driver.frame_truth(stamp)
    states = driver.states_between(stamp - 0.05, stamp + 0.05)
    state = min(states, key=lambda s: abs(s.stamp_s - stamp))
    poses = kinematics.frame_poses(kinematics.configuration((0, 0, 0, 0), state.joints))
    T_camera_hand = np.linalg.solve(poses[CAMERA_FRAME], poses[HAND_FRAME])
    return (truth.T_world_camera @ T_camera_hand)[:3, 3], truth


class CloseWatch:
    """Polled while an execution runs: keeps the recent frames' stamps and, once the close
    step has begun, `hand_at_close` of its first frame (`closed`, None until then)."""

    def __init__(self, driver: SimDriver, kinematics: RobotKinematics) -> None:
        self.driver, self.kinematics = driver, kinematics
        self.frame_stamps: list[float] = []
        self.closed: tuple[np.ndarray, Any] | None = None

    def poll(self, steps: list[Any]) -> bool:
        """Look at the latest frame and the execution's `steps`; True on the poll that first
        found where the jaw closed."""
        frame = self.driver.latest_frame()
        stamps = self.frame_stamps
        if frame is not None and (not stamps or frame.stamp_s != stamps[-1]):
            self.frame_stamps = [*stamps[-200:], frame.stamp_s]
        if self.closed is not None:
            return False
        close = [s.robot_time_s for s in steps if s.step == "close" and s.robot_time_s is not None]
        if close:
            self.closed = hand_at_close(self.driver, self.kinematics, close[0], self.frame_stamps)
        return self.closed is not None


def trial(
    robot: str, scene: str, seed: int, width: int, data_dir: str, realism: str, cache_dir: Path
) -> dict[str, Any]:
    """One mission; the outcome as a JSON-able dict."""
    rng = np.random.default_rng([seed, 77])
    current = [float(v) for v in rng.uniform(-0.08, 0.08, size=2)] + [0.0]
    config = load_config(robot=robot).replace(
        **{
            "camera.width": width,
            "camera.height": width * 3 // 4,
            "sim.realtime": False,
            "sim.current.mean_mps": current,
            "sim.realism": realism,
            "server.data_dir": data_dir,
        }
    )
    sim_scene, mesh, parts = scene_object(scene, cache_dir)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"ok": False, "truth_ok": False, "stage": "scan"}
    with SimDriver(config) as driver:
        driver.reset(seed, sim_scene, mesh=mesh)
        console = Console(config, driver)
        info = driver.camera_info
        scan, plan, part, reasons = None, None, 0, []
        # The operator scans with the default sweep, clicks the parts in turn; when none of
        # them was scanned well enough to plan (the sweep missed it, or lit it too thinly),
        # marks the object on the live view (`roi_object`: its true meshes through the true
        # camera, as `bench/coverage.py`'s marked mode) and scans again, once.
        for marked in (False, True):
            roi_object = (
                object_box_px(driver.truth(), info.K, (info.width, info.height)) if marked else None
            )
            if marked and roi_object is None:
                break
            scan = console.start_scan(ScanParams(roi_object=roi_object))
            while console.running_scan() is not None:
                time.sleep(0.1)
            scan = console.scans.get(scan.id)
            out["points"] = scan.points
            out["rescanned"] = marked
            if scan.status != "done" or scan.T_world_camera is None:
                return out | {
                    "why": f"scan {scan.status}: {scan.error}",
                    "wall_s": time.perf_counter() - t0,
                }
            assert scan.started_robot_s is not None
            before = driver.truth()
            start = driver.frame_truth(scan.started_robot_s)
            out["nav_error_scan_start"] = _pose_error_mm(start)
            # The true world from the console's (navigation's) one, at the scan's first frame.
            T_true_nav = navigation_to_truth(start.T_world_camera, scan.T_world_camera)
            out["stage"] = "plan"
            for part in range(len(parts)):
                # The view is the first frame undistorted to K: clicks are pinhole pixels of K.
                p1, p2 = clicks_from_truth(before, start.T_world_camera, info.K, 3.0, rng, part,
                                           parts=parts, image_size=(info.width, info.height))  # fmt: skip
                try:
                    plan = console.plan_grasp(scan.id, p1, p2, None)
                    break
                except SeagraspError as exc:
                    reasons.append(exc.message)
            if plan is not None or not all(unscanned(r) for r in reasons):
                break
        out["retries"] = len(reasons)
        if plan is None or plan.grasp is None:
            return out | {"why": f"no plan: {reasons[-1]}", "wall_s": time.perf_counter() - t0}
        T_G = np.eye(4)
        T_G[:3, :3] = quat_wxyz_to_matrix(plan.grasp.quaternion_wxyz)
        T_G[:3, 3] = plan.grasp.position_m
        G_true = (T_true_nav @ T_G)[:3, 3]
        obj = before.objects[0]
        part_true, _ = part_in_world(obj, part, parts)
        # Where the plan put G against the clicked part's point, in truth (x, y, z [mm]).
        out["G_vs_part_mm"] = [round(float(v), 1) for v in 1e3 * (G_true - part_true)]
        out["stage"] = "execution"
        kinematics = RobotKinematics.from_robot(config.robot)
        console.approve(plan.id, "bench")
        watch = CloseWatch(driver, kinematics)
        while console.phase == "executing":
            if watch.poll(console.grasps.get(plan.id).steps):
                # Whether the object was where the plan saw it when the jaw closed (an arm
                # that brushes it on the way moves it).
                moved = np.asarray(driver.truth().objects[0].position) - np.asarray(obj.position)
                out["object_moved_at_close_mm"] = [round(float(v), 1) for v in 1e3 * moved]
            time.sleep(0.02)
        plan = console.grasps.get(plan.id)
        if watch.closed is not None:
            hand_true, truth_close = watch.closed
            out["hand_vs_G_mm"] = [round(float(v), 1) for v in 1e3 * (hand_true - G_true)]
            out["nav_error_close"] = _pose_error_mm(truth_close)
        rise = grasped_point_rise(before, driver.truth(), part, parts=parts)
        steps = [s.step for s in plan.steps]
        return out | {
            "ok": plan.status == "succeeded",
            "truth_ok": rise > 0.10,
            "stage": "done" if plan.status == "succeeded" else f"execution: {plan.step}",
            "why": plan.error,
            "steps": steps,
            "rise_m": round(rise, 3),
            "wall_s": time.perf_counter() - t0,
            "ik_iterations": plan.ik.iterations if plan.ik is not None else None,
        }


def unscanned(reason: str) -> bool:
    """Whether a plan's refusal says the clicked part was not scanned (too few points in the
    slab, or only the floor's: the fingertips would go below it), not that it cannot be
    grasped."""
    return "too few points" in reason or "would go below the floor" in reason


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["realism"], r["robot"], r["width"], r["scene"], r["seed"])


def _load(log: Path) -> dict[tuple[Any, ...], dict[str, Any]]:
    done: dict[tuple[Any, ...], dict[str, Any]] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[_key(r)] = r
    return done


def _close_m(r: dict[str, Any]) -> float | None:
    v = r.get("hand_vs_G_mm")
    return None if v is None else 1e-3 * float(np.linalg.norm(v))


def report(
    done: dict[tuple[Any, ...], dict[str, Any]], pairs: list[tuple[str, str, str]], trials: int,
    width: int,
) -> str:  # fmt: skip
    """The section of bench/RESULTS.md for the trials in `done` (seeds 100 on)."""
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today()}. Camera {width}x{width * 3 // 4}, "
        "each package's sweep, sim unpaced; clicks from truth +/-3 px (projected by the true "
        "camera at the scan's first frame onto the undistorted view, a click beyond it on its "
        "edge); random mean current up "
        "to 0.08 m/s per axis; seeds 100 on. `ideal`: the world the method's model describes; "
        '`dive`: `sim.realism = "dive"` (drifting navigation, tilting vehicle, '
        "DVL, lens, relief, marine snow, the laser's mount error). Meshes (`mesh:<name>`) are "
        "`tests/objects.py`'s, in the sim's scene \"mesh\". Success: the console's (the jaw "
        "holds after the lift); truth: the grasped part rose >= 10 cm. When no part of the default "
        "scan plans for want of points (the sweep missed the part), the operator marks the "
        "object on the live view (`roi_object`: the true meshes through the true camera, +8 px) "
        "and scans again, once. Jaw at closing: the "
        "hand frame H in truth as the jaw starts closing, against the planned G mapped into the "
        "true world through the true camera at the scan's first frame.",
        "",
        "| profile | robot | scene | trials | succeeded (console) | lifted >= 10 cm (truth) | "
        "plans needing a re-click | scans again with the object marked | jaw vs G at closing, "
        "median [mm] | navigation error at closing, median [mm] | median wall per mission [s] | "
        "failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    goals: list[tuple[str, str, float, int]] = []
    closes: list[float] = []
    reported: list[dict[str, Any]] = []
    for realism, robot, scene in pairs:
        rs = [
            done[k]
            for k in ((realism, robot, width, scene, 100 + i) for i in range(trials))
            if k in done
        ]
        if not rs:
            continue
        reported += rs
        n = len(rs)
        ok = sum(bool(r["ok"]) for r in rs)
        truth_ok = sum(bool(r.get("truth_ok")) for r in rs)
        retried = sum(1 for r in rs if r.get("retries"))
        rescanned = sum(1 for r in rs if r.get("rescanned"))
        wall = statistics.median(float(r["wall_s"]) for r in rs)
        close = [c for r in rs if (c := _close_m(r)) is not None]
        nav = [
            float(np.linalg.norm(r["nav_error_close"][:3])) for r in rs if r.get("nav_error_close")
        ]
        if realism == "dive":
            closes += close
        fails = (
            "; ".join(
                sorted({f"{r.get('stage')}: {str(r.get('why'))[:90]}" for r in rs if not r["ok"]})
            )
            or "-"
        )
        lines.append(
            f"| {realism} | {robot} | {scene} | {n} | {ok} ({100 * ok / n:.0f} %) | {truth_ok} | "
            f"{retried} | {rescanned} | {1e3 * statistics.median(close) if close else float('nan'):.1f} | "
            f"{statistics.median(nav) if nav else float('nan'):.1f} | {wall:.0f} | {fails} |"
        )
        if realism == "dive":
            goals.append((robot, scene, ok / n, n))
    met = all(rate >= GOAL_SUCCESS and n >= GOAL_TRIALS for _, _, rate, n in goals)
    scenes = {s for _, s, _, _ in goals}
    meshes = {s for s in scenes if s.startswith(MESH_PREFIX)}
    enough = {"amphora", "urchin"} <= scenes and len(meshes) >= 5
    close_median = statistics.median(closes) if closes else float("nan")
    lines += [
        "",
        f"Code measured: {code_versions(reported)}.",
        "",
        f"Goals on the dive: success >= {100 * GOAL_SUCCESS:.0f} % per scene over >= "
        f"{GOAL_TRIALS} trials on amphora, urchin and >= 5 meshes: "
        f"{'met' if met and enough else 'NOT met'} ("
        + ", ".join(
            f"{s if robot == MESH_ROBOT else robot + ' ' + s} {100 * r:.0f} % of {n}"
            for robot, s, r, n in goals
        )
        + f"); the jaw at closing within {1e3 * GOAL_CLOSE_M:.0f} mm of the planned G in "
        f"median: {'met' if close_median <= GOAL_CLOSE_M else 'NOT met'} "
        f"({1e3 * close_median:.1f} mm over {len(closes)} closes).",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=GOAL_TRIALS, help="trials per scene")
    parser.add_argument("--width", type=int, default=640, help="camera width (height = 3/4 of it)")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument(
        "--robot", action="append", choices=sorted(GRASPABLE_SCENES), help="robot package (all)"
    )
    parser.add_argument(
        "--scene", action="append", help="only these scenes (all each robot takes; mesh:NAME)"
    )
    parser.add_argument(
        "--realism", action="append", choices=("ideal", "dive"), help="sim profile (dive)"
    )
    parser.add_argument("--log", type=Path, default=ROOT / "bench" / "missions.jsonl")
    parser.add_argument(
        "--report-only", action="store_true", help="write the figures of the log, run nothing"
    )
    args = parser.parse_args()
    pairs = [
        (realism, robot, scene)
        for robot in args.robot or GRASPABLE_SCENES
        for scene in scenes_of(robot)
        if not args.scene or scene in args.scene
        for realism in args.realism or ("dive",)
    ]
    done = _load(args.log)
    # CoACD's convex pieces of the meshes, kept across runs (seconds each to make).
    cache_dir = MESH_CACHE_DIR
    todo = [
        (realism, robot, scene, 100 + k)
        for k in range(args.trials)
        for realism, robot, scene in pairs
        if (realism, robot, args.width, scene, 100 + k) not in done
    ]
    if args.report_only:
        todo = []
    code = code_version()
    with tempfile.TemporaryDirectory() as tmp:
        for i, (realism, robot, scene, seed) in enumerate(todo, 1):
            try:
                r = trial(robot, scene, seed, args.width, tmp, realism, cache_dir)
            except Exception as exc:  # noqa: BLE001  the bench could not run it (not the robot)
                # Not logged: a resumed run tries it again (e.g. a config being edited).
                print(f"[{i}/{len(todo)} {realism} {robot} {scene} {seed}] not run: "
                      f"{type(exc).__name__}: {exc}", flush=True)  # fmt: skip
                time.sleep(30.0)
                continue
            r |= {"realism": realism, "robot": robot, "width": args.width, "scene": scene,
                  "seed": seed, "code": code}  # fmt: skip
            done[_key(r)] = r
            with args.log.open("a") as f:
                f.write(json.dumps(r) + "\n")
            print(
                f"[{i}/{len(todo)} {realism} {robot} {scene} {seed}] "
                f"{'ok' if r['ok'] else 'FAILED ' + str(r.get('stage')) + ': ' + str(r.get('why'))}"
                f" ({r['wall_s']:.0f} s)",
                flush=True,
            )
            if not args.no_write and i % 5 == 0:
                write_section(SECTION, report(done, pairs, args.trials, args.width))
    text = report(done, pairs, args.trials, args.width)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

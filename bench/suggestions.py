"""Suggested grasps on the sim: the top suggestion executed, against a random antipodal pair of
the same candidates and the truth clicks; each ranking term left out; the route's time.

Each trial (robot arm5e-g500, a scene: a built-in one or one of `tests.objects.MESHES` in
the sim's scene "mesh" as `mesh:<name>`, a seed): a fresh scene (the seed sets the object's
shape variation, pose, the floor and the current's noise), a random mean current, a full
scan at `--width`, then one method picks the two clicks, the console plans them
(`Console.plan_grasp`, what `POST /api/grasps` runs), approves and executes:

- `suggest`: the best of `Console.suggest_grasps` (what `POST /api/scans/{id}/suggestions`
  returns first);
- `random`: a random pair of the same antipodal candidates, the first of them that plans
  (`suggest_grasps(shuffle=...)`): what the ranking is worth;
- `truth`: the two clicks from the sim's truth that `bench/missions.py` makes (+/-3 px, on
  the view's edge when beyond it, the next graspable part after a refusal);
- `no-<term>`: the suggestion ranked with that term left out (weight 0), for the ablation.

When the console says the object was not scanned well enough (the suggestions' reason asks
for another scan; for `truth`, every part refused for want of points, as `bench/missions.py`
has it), the operator marks the object on the live view and scans it again from more sides
(`roi_object`, `coverage` "auto"), once, whatever the method (`rescanned`).

Success is the console's (the jaw holds after the lift), cross-checked against the truth:
the grasped point of the object (G in truth, in the object's frame at the grasp) rose 10 cm
or more. Each trial also says where the plan put G in truth (`G_surface_mm`: its distance to
the object's true surface; `G_floor_mm`: its height over the true floor) and where the jaw
closed against it (`hand_vs_G_mm`, x, y, z in the true world, as `bench/missions.py` measures
it): a jaw that closed on nothing near G was let down by the plan, one far from it by the
execution.
Trials go to a log, one JSON line each; a trial already in it is not run again, so the bench
resumes where it stopped (`--log`). The route's time is measured on `seagrasp serve` at the
robot's full camera size (640x480), k = 5, over HTTP on loopback, after a scan of each scene.

    MUJOCO_GL=egl .venv/bin/python bench/suggestions.py [--trials 10] [--width 640]
        [--realism ideal|dive] [--scene amphora] [--method suggest] [--ablation-trials 5]
        [--ablation-scene amphora] [--timing-calls 20] [--log bench/suggestions.jsonl]
        [--no-write]

Figures go to bench/RESULTS.md, section "## Suggested grasps (bench/suggestions.py)".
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
from missions import MESH_CACHE_DIR, MESH_PREFIX, CloseWatch, scene_object, unscanned  # noqa: E402  (bench/ is on sys.path)
from results import code_version, machine, start_console, write_section  # noqa: E402

from server.config import load_config  # noqa: E402
from server.console import Console  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.drivers.sim.driver import SimTruth  # noqa: E402
from server.errors import SeagraspError  # noqa: E402
from server.pipeline.kinematics import RobotKinematics  # noqa: E402
from server.pipeline.suggest import ASKS_RESCAN, TERMS, WEIGHTS  # noqa: E402
from server.pipeline.transforms import quat_wxyz_to_matrix  # noqa: E402
from server.tasks import ScanParams  # noqa: E402
from tests.evaluation import (  # noqa: E402
    TruthSurfaces,
    clicks_from_truth,
    navigation_to_truth,
    object_box_px,
)
from tests.objects import MESHES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Suggested grasps (bench/suggestions.py)"
ROBOT = "arm5e-g500"
# The built-in scenes, then the meshes (primitives and rocks) in the sim's scene "mesh".
BUILTIN = ("amphora", "urchin", "sea_cucumber")
SCENES = BUILTIN + tuple(MESH_PREFIX + m for m in MESHES)
METHODS = ("suggest", "random", "truth")
GOAL_SUCCESS = 0.95
GOAL_ROUTE_MS = 300.0
# The grasped point must rise this much for the truth to agree [m].
RISE_M = 0.10


def _rise(before: SimTruth, after: SimTruth, point_world: np.ndarray) -> float:
    """How far a point fixed to the object (at `point_world` before) rose [m]."""
    o0, o1 = before.objects[0], after.objects[0]
    local = quat_wxyz_to_matrix(o0.quaternion_wxyz).T @ (point_world - np.asarray(o0.position))
    moved = quat_wxyz_to_matrix(o1.quaternion_wxyz) @ local + np.asarray(o1.position)
    return float(moved[2] - point_world[2])


def trial(
    scene: str, seed: int, method: str, width: int, realism: str, data_dir: str
) -> dict[str, Any]:
    """One mission with `method`'s clicks; the outcome as a JSON-able dict."""
    rng = np.random.default_rng([seed, 77])
    current = [float(v) for v in rng.uniform(-0.08, 0.08, size=2)] + [0.0]
    config = load_config(robot=ROBOT).replace(
        **{
            "camera.width": width,
            "camera.height": width * 3 // 4,
            "sim.realtime": False,
            "sim.current.mean_mps": current,
            "sim.realism": realism,
            "server.data_dir": data_dir,
        }
    )
    sim_scene, mesh, parts = scene_object(scene, MESH_CACHE_DIR)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"ok": False, "truth_ok": False}
    with SimDriver(config) as driver:
        driver.reset(seed, sim_scene, mesh=mesh)
        console = Console(config, driver)
        info = driver.camera_info
        plan = None
        # The operator scans with the default sweep and picks; when the console says the
        # object was not scanned well enough (the suggestions' reason asks for another scan;
        # for the truth clicks, every part refused for want of points, as `bench/missions.py`
        # has it), they mark the object on the live view and scan it again from more sides
        # (`roi_object`, `coverage` "auto"), once, whatever the method.
        for marked in (False, True):
            params = ScanParams()
            if marked:
                box = object_box_px(driver.truth(), info.K, (info.width, info.height))
                if box is None:
                    break
                params = ScanParams(roi_object=box, coverage="auto")
            scan = console.start_scan(params)
            while console.running_scan() is not None:
                time.sleep(0.1)
            scan = console.scans.get(scan.id)
            out["points"] = scan.points
            out["rescanned"] = marked
            if scan.status != "done":
                return out | {
                    "why": f"scan {scan.status}: {scan.error}",
                    "wall_s": time.perf_counter() - t0,
                }
            before = driver.truth()
            assert scan.started_robot_s is not None and scan.T_world_camera is not None
            camera0 = driver.frame_truth(scan.started_robot_s).T_world_camera
            try:
                if method == "truth":
                    reasons = []
                    for part in range(len(parts)):
                        # The view is undistorted to K: its clicks are pinhole pixels.
                        p1, p2 = clicks_from_truth(
                            before,
                            camera0,
                            info.K,
                            3.0,
                            rng,
                            part,
                            parts=parts,
                            image_size=(info.width, info.height),
                        )
                        try:
                            plan = console.plan_grasp(scan.id, p1, p2, None)
                            break
                        except SeagraspError as exc:
                            reasons.append(exc.message)
                    out["retries"] = len(reasons)
                    if plan is None:
                        if not marked and all(unscanned(r) for r in reasons):
                            continue
                        return out | {
                            "why": f"no plan: {reasons[-1]}",
                            "wall_s": time.perf_counter() - t0,
                        }
                else:
                    weights = None
                    if method.startswith("no-"):
                        weights = {t: (0.0 if t == method[3:] else w) for t, w in WEIGHTS.items()}
                    t1 = time.perf_counter()
                    got = console.suggest_grasps(
                        scan.id,
                        1 if method == "random" else 5,
                        weights=weights,
                        shuffle=np.random.default_rng([seed, 99]) if method == "random" else None,
                    )
                    out["suggest_ms"] = 1e3 * (time.perf_counter() - t1)
                    out["candidates"] = got.candidates
                    if not got.suggestions:
                        if not marked and got.reason is not None and ASKS_RESCAN in got.reason:
                            continue
                        return out | {
                            "why": f"no suggestion: {got.reason}",
                            "wall_s": time.perf_counter() - t0,
                        }
                    best = got.suggestions[0]
                    out["score"] = best.score
                    out["terms"] = best.terms
                    plan = console.plan_grasp(
                        scan.id, list(best.p1_uv), list(best.p2_uv), best.slab_width_m
                    )
                    # The route's promise: the plan of its clicks is its grasp.
                    assert plan.grasp is not None
                    out["dG_mm"] = 1e3 * float(
                        np.linalg.norm(np.subtract(plan.grasp.position_m, best.grasp.position_m))
                    )
            except SeagraspError as exc:
                return out | {"why": f"no plan: {exc.message}", "wall_s": time.perf_counter() - t0}
            break
        if plan is None:
            return out | {
                "why": "the object is not in view to mark",
                "wall_s": time.perf_counter() - t0,
            }
        assert plan.grasp is not None
        # Where the plan put G in truth (through the true camera at the scan's first frame):
        # its distance to the object's true surface and its height over the true floor.
        T_true_nav = navigation_to_truth(camera0, scan.T_world_camera)
        G_true = (T_true_nav @ np.r_[plan.grasp.position_m, 1.0])[:3]
        surfaces = TruthSurfaces(before)
        out["G_surface_mm"] = round(1e3 * float(surfaces.object_distance(G_true[None])[0]), 1)
        out["G_floor_mm"] = round(1e3 * float(surfaces.floor_distance(G_true[None])[0]), 1)
        kinematics = RobotKinematics.from_robot(config.robot)
        console.approve(plan.id, "bench")
        watch = CloseWatch(driver, kinematics)
        while console.phase == "executing":
            watch.poll(console.grasps.get(plan.id).steps)
            time.sleep(0.02)
        plan = console.grasps.get(plan.id)
        if watch.closed is not None:
            out["hand_vs_G_mm"] = [round(float(v), 1) for v in 1e3 * (watch.closed[0] - G_true)]
        # How far the arm's drift correction left the hand from G (the console's own figure):
        # a miss it accepted shows here before the jaw closes on nothing.
        correction = [s.residual_m for s in plan.steps if s.step == "correction"]
        if correction and correction[-1] is not None:
            out["correction_residual_mm"] = round(1e3 * float(correction[-1]), 1)
        rise = _rise(before, driver.truth(), G_true)
        return out | {
            "ok": plan.status == "succeeded",
            "truth_ok": rise >= RISE_M,
            "why": plan.error,
            "rise_m": rise,
            "width_m": plan.object_width_m,
            "wall_s": time.perf_counter() - t0,
        }


def _key(r: dict[str, Any]) -> tuple:
    return (r["realism"], r["width"], r["scene"], r["seed"], r["method"])


def _load(log: Path) -> dict[tuple, dict[str, Any]]:
    done: dict[tuple, dict[str, Any]] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[_key(r)] = r
    return done


def route_timing(calls: int, scenes: tuple[str, ...]) -> list[dict[str, Any]]:
    """`POST /api/scans/{id}/suggestions` with k = 5 timed over HTTP on `seagrasp serve` (the
    robot's 640x480 camera, the sim in real time), after a full scan of each scene: the first
    call as soon as the scan reads `done`, and `calls` more."""
    import httpx

    token = "bench-suggestions"
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "serve.log"
        proc, base = start_console(token, log)
        try:
            with httpx.Client(
                base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=120.0
            ) as c:
                for scene in scenes:
                    # A full answer is the one to time: the first seed whose scan gives the 5.
                    for seed in range(100, 105):
                        r = c.post("/api/sim/reset", json={"seed": seed, "scene": scene})
                        assert r.status_code == 200, r.text
                        sid = c.post("/api/scans", json={}).json()["id"]
                        while (scan := c.get(f"/api/scans/{sid}").json())["status"] == "running":
                            time.sleep(0.05)
                        times, n = [], 0
                        for _ in range(calls + 1):
                            t = time.perf_counter()
                            r = c.post(f"/api/scans/{sid}/suggestions", json={"k": 5})
                            times.append(1e3 * (time.perf_counter() - t))
                            assert r.status_code == 200, r.text
                            n = len(r.json()["suggestions"])
                        if n == 5:
                            break
                    out.append(
                        {
                            "scene": scene,
                            "seed": seed,
                            "points": scan["points"],
                            "suggestions": n,
                            "first_ms": times[0],
                            "median_ms": statistics.median(times[1:]),
                            "max_ms": max(times[1:]),
                            "load": os.getloadavg()[0],
                        }
                    )
                    print(f"[route {scene}] {out[-1]}", flush=True)
        finally:
            proc.terminate()
            proc.wait(30)
    return out


def _rate(rows: list[dict[str, Any]], key: str) -> str:
    n = sum(bool(r.get(key)) for r in rows)
    return f"{n}/{len(rows)} ({100 * n / len(rows):.0f} %)" if rows else "-"


def _median(rows: list[dict[str, Any]], key: str) -> str:
    """The median of a trial figure (a vector's length) over the trials that have it, with
    how many do: "4.2 (7)"; "-" when none does."""
    values = [float(np.linalg.norm(r[key])) for r in rows if r.get(key) is not None]
    return f"{statistics.median(values):.1f} ({len(values)})" if values else "-"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10, help="trials per scene and method")
    parser.add_argument("--width", type=int, default=640, help="camera width (height = 3/4 of it)")
    parser.add_argument(
        "--realism",
        choices=("ideal", "dive"),
        default=load_config().sim.realism,
        help="sim profile (default: the config's)",
    )
    parser.add_argument("--scene", action="append", choices=SCENES, help="only these (all)")
    parser.add_argument(
        "--method", action="append", choices=METHODS, help="only these methods (all three)"
    )
    parser.add_argument("--ablation-trials", type=int, default=5, help="trials per term left out")
    parser.add_argument(
        "--ablation-scene", action="append", choices=SCENES, help="the ablation's scenes (amphora)"
    )
    parser.add_argument(
        "--timing-calls", type=int, default=20, help="timed calls per scene (0: none)"
    )
    parser.add_argument("--log", type=Path, default=ROOT / "bench" / "suggestions.jsonl")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    scenes = tuple(args.scene or SCENES)
    ablation_scenes = tuple(args.ablation_scene or ("amphora",))
    done = _load(args.log)
    methods = tuple(args.method or METHODS)
    # Seed by seed, so that a run stopped early has every scene and method to the same depth.
    plan: list[tuple[str, int, str]] = [
        (scene, 100 + k, method)
        for k in range(args.trials)
        for scene in scenes
        for method in methods
    ]
    plan += [
        (scene, 100 + k, f"no-{term}")
        for scene in ablation_scenes
        for term in TERMS
        for k in range(args.ablation_trials)
    ]
    code = code_version()
    with tempfile.TemporaryDirectory() as tmp:
        for n, (scene, seed, method) in enumerate(plan, 1):
            key = (args.realism, args.width, scene, seed, method)
            if key in done:
                continue
            r = trial(scene, seed, method, args.width, args.realism, tmp)
            r.update(zip(("realism", "width", "scene", "seed", "method"), key, strict=True))
            r["code"] = code
            done[key] = r
            with args.log.open("a") as f:
                f.write(json.dumps(r) + "\n")
            print(
                f"[{n}/{len(plan)} {args.realism} {scene} {seed} {method}] "
                f"{'ok' if r['ok'] else 'FAILED ' + str(r.get('why'))} ({r['wall_s']:.0f} s)",
                flush=True,
            )
    timed = tuple(s for s in scenes if s in BUILTIN)
    timing = route_timing(args.timing_calls, timed) if args.timing_calls > 0 and timed else []

    def rows(scene: str, method: str, n: int) -> list[dict[str, Any]]:
        return [
            done[k]
            for k in ((args.realism, args.width, scene, 100 + i, method) for i in range(n))
            if k in done
        ]

    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today()}. Robot {ROBOT}, camera "
        f"{args.width}x{args.width * 3 // 4}, sim `{args.realism}`, unpaced, the package's sweep, "
        "random mean current up to 0.08 m/s per axis, seeds 100 on. Success: the console's "
        f"(the jaw holds after the lift); truth: the grasped point rose >= {100 * RISE_M:.0f} cm. "
        "`suggest`: the best suggestion; `random`: a random antipodal candidate of the same "
        "model, the first that plans; `truth`: the mission bench's clicks from the truth "
        "(+/-3 px, on the view's edge when beyond it, the next part after a refusal). Scanned "
        "again: when the console says the object was not scanned well enough (the suggestions' "
        "reason asks for another scan; for the truth clicks, every part refused for want of "
        "points), the operator marks the object on the live view (its true meshes through the "
        "true camera, +8 px) and scans it again from more sides (`roi_object`, `coverage` "
        '"auto"), once, whatever the method. G off the '
        "true surface: the planned G in truth (through the true camera at the scan's first "
        "frame), its distance to the object's true surface; jaw vs G: the hand frame H in truth "
        "as the jaw starts closing, against that G (trials measured since both were recorded). "
        "The time to suggest in a trial is "
        "`Console.suggest_grasps` right after the scan, in the trial's process beside its "
        "unpaced sim (which takes a core); the route's time on a served console is below.",
    ]
    if args.trials < 10:
        lines += [
            "",
            f"Smoke run: {args.trials} trials per scene and method, not the benchmark (>= 10).",
        ]
    lines += [
        "",
        "| scene | method | trials | succeeded (console) | lifted (truth) | scanned again | median suggest in the trial [ms] | G off the true surface, median [mm] | jaw vs G at closing, median [mm] | failures |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    goals = []
    for scene in scenes:
        for method in METHODS:
            rs = rows(scene, method, args.trials)
            ms = [r["suggest_ms"] for r in rs if "suggest_ms" in r]
            fails = "; ".join(sorted({str(r.get("why"))[:70] for r in rs if not r["ok"]})) or "-"
            lines.append(
                f"| {scene} | {method} | {len(rs)} | {_rate(rs, 'ok')} | {_rate(rs, 'truth_ok')} | "
                f"{sum(bool(r.get('rescanned')) for r in rs)} | "
                f"{statistics.median(ms) if ms else float('nan'):.0f} | "
                f"{_median(rs, 'G_surface_mm')} | {_median(rs, 'hand_vs_G_mm')} | {fails} |"
            )
            if method == "suggest":
                rate = sum(bool(r["ok"]) for r in rs) / max(len(rs), 1)
                goals.append((scene, rate, len(rs)))
    lines += [
        "",
        f"Ablation on {', '.join(ablation_scenes)} ({args.ablation_trials} trials each, seeds 100 on): "
        "the best suggestion with one term's weight set to 0 (the others renormalised).",
        "",
        "| left out | trials | succeeded (console) | lifted (truth) |",
        "|---|---|---|---|",
    ]
    full = [r for s in ablation_scenes for r in rows(s, "suggest", args.ablation_trials)]
    lines.append(f"| (none) | {len(full)} | {_rate(full, 'ok')} | {_rate(full, 'truth_ok')} |")
    for term in TERMS:
        rs = [r for s in ablation_scenes for r in rows(s, f"no-{term}", args.ablation_trials)]
        lines.append(f"| {term} | {len(rs)} | {_rate(rs, 'ok')} | {_rate(rs, 'truth_ok')} |")
    worst_ms = max((t["max_ms"] for t in timing), default=float("nan"))
    if timing:
        lines += [
            "",
            "Time to suggest on the route: `POST /api/scans/{id}/suggestions`, k = 5, over HTTP "
            f"on loopback to `seagrasp serve` (640x480, sim in real time, a scan at the package's "
            f"sweep first), the first call as soon as the scan reads `done` (the console prepares "
            f"the scan for it meanwhile), then {args.timing_calls} more, on the first of seeds "
            "100-104 (the trials' first five) whose scan gives all 5.",
            "",
            "| scene | seed | points | suggestions | first [ms] | median [ms] | max [ms] | load average |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for t in timing:
            lines.append(
                f"| {t['scene']} | {t['seed']} | {t['points']} | {t['suggestions']} | "
                f"{t['first_ms']:.0f} | "
                f"{t['median_ms']:.0f} | {t['max_ms']:.0f} | {t['load']:.1f} |"
            )
        worst_ms = max(max(t["max_ms"], t["first_ms"]) for t in timing)
    used = [
        r
        for scene in set(scenes) | set(ablation_scenes)
        for method in (*METHODS, *(f"no-{t}" for t in TERMS))
        for r in rows(scene, method, max(args.trials, args.ablation_trials))
    ]
    versions = sorted({str(r.get("code")) for r in used})
    lines += [
        "",
        f"Code of the trials above ({len(used)}): "
        + ", ".join(f"{v} ({sum(r.get('code') == v for r in used)})" for v in versions)
        + ".",
    ]
    met = all(rate >= GOAL_SUCCESS and n >= 10 for _, rate, n in goals)
    lines += [
        "",
        f"Goals: top-1 suggestion succeeds >= {100 * GOAL_SUCCESS:.0f} % per scene over >= 10 "
        f"trials: {'met' if met else 'NOT met'} ("
        + ", ".join(f"{s} {100 * r:.0f} % of {n}" for s, r, n in goals)
        + f"); the route within {GOAL_ROUTE_MS:.0f} ms (every call, first included): "
        + (
            "not measured"
            if not timing
            else f"{'met' if worst_ms <= GOAL_ROUTE_MS else 'NOT met'} (worst {worst_ms:.0f} ms)"
        )
        + ".",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

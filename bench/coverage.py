"""Complete scans on the dive sim against the truth: how much of the object a scan covers
with one sweep and with `coverage: "auto"`, how well the later sweeps register, and what
fusing them does to the cloud's accuracy.

Each trial (a scene, a seed, a coverage mode): the default dive (`sim.realism = "dive"`, set
here: the config's default is "ideal") at `--width`, the sim unpaced, the robot package's
scan posture and sweep, one scan through the console (`POST /api/scans`' path) with
`coverage` "single" or "auto"; the modes "single-marked" and "auto-marked" send the object's
box too (`roi_object`: the true meshes through the true camera on the live view, widened by
8 px, as a mission script would mark it), so the first sweep is planned over it. Against the
truth:

- coverage: the object's upper surface (its true mesh's faces whose outward normal has a
  world z > 0.3, above the true floor), sampled by area (one sample per mm^2); the cloud is
  mapped into the true world through the true camera at the scan's first frame
  (`cloud_true = T_true_wc0 @ inv(T_est_wc0) @ p`); the covered fraction is the share of the
  samples with a cloud point within 3 mm;
- registration of each later sweep against the first, in truth: the scan's camera poses in
  cam0 (its trajectory, every tracked frame) against the true ones
  (`inv(T_true_wc0) @ T_true_wct`), each frame's error `T_est @ inv(T_true)` applied to the
  object's upper-surface samples in cam0: the RMS displacement [mm] that the pose error
  gives a point of the object, over the sweep's frames (the first sweep's, its motion
  estimate's error, is given beside it). A frame belongs to the sweep whose vehicle offset
  is nearest the true vehicle's displacement since the first frame. Where the scan's
  trajectory holds no frame of a later sweep, its points stand in: what the RMS distance of
  its points to the true surfaces (those within 10 mm) adds in quadrature to the first
  sweep's (the report says which measured it);
- fused accuracy: RMS distance [mm] of the cloud's object points (those nearer the object's
  true mesh than the true floor) to the true surfaces, auto against single on the same seed.

Trials go to a log, one JSON line each stamped with the code version (`--log`); a trial
already in it is not run again, so the bench resumes where it stopped.

    MUJOCO_GL=egl .venv/bin/python bench/coverage.py [--trials 3] [--width 640]
        [--scene amphora --scene mesh:box] [--mode single --mode auto --mode auto-marked]
        [--log bench/coverage.jsonl] [--report-only] [--no-write]

Figures go to bench/RESULTS.md, section "## Coverage (bench/coverage.py)".
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
# The repository's root, for the test helpers that score against the sim's truth (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from results import ROOT, code_version, code_versions, machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import load_config  # noqa: E402
from server.console import Console  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.drivers.sim.assets import ObjectAsset  # noqa: E402
from server.drivers.sim.driver import SimTruth  # noqa: E402
from server.drivers.sim.mesh import mesh_asset  # noqa: E402
from server.pipeline.motion import TrajectorySample  # noqa: E402
from server.tasks import ScanParams  # noqa: E402
from tests.evaluation import (  # noqa: E402
    COVERED_WITHIN_M,
    UPPER_NORMAL_Z,
    SurfaceSamples,
    TruthSurfaces,
    covered,
    navigation_to_truth,
    object_box_px,
    true_object_upper_surface,
)
from tests.objects import MESHES  # noqa: E402

SECTION = "## Coverage (bench/coverage.py)"
ROBOT = "arm5e-g500"  # the package whose jaw takes the meshes (scene "mesh")
MESH_PREFIX = "mesh:"
SCENES = ("amphora", "mesh:box", "mesh:bottle", "mesh:rock")
MODES = ("single", "auto")
# A mode's suffix for a scan of the object marked on the live view (`roi_object`, from the
# truth: the object's box through the true camera, as a mission script would send it).
MARKED = "-marked"
ALL_MODES = (*MODES, *(m + MARKED for m in MODES))
FIRST_SEED = 100
GOAL_COVERAGE_AUTO_AMPHORA = 0.90
GOAL_REGISTRATION_MM = 2.0
GOAL_ACCURACY_RATIO = 1.2
# Upper-surface samples per mm^2 (coverage) and how many of them score the registration.
SAMPLE_SPACING_M = 0.001
REGISTRATION_SAMPLES = 400
# Object points farther than this from the true surfaces count as strays beside the RMS [m].
INLIER_M = 0.01
# Longest a scan may take [s, wall] before the bench gives up on it.
SCAN_TIMEOUT_S = 1800.0


def _object(scene: str, cache_dir: Path) -> tuple[str, ObjectAsset | None]:
    """(the sim's scene, its mesh or None) of a bench scene name (`mesh:<name>`: a
    `tests.objects.MESHES` mesh in the sim's scene "mesh")."""
    if not scene.startswith(MESH_PREFIX):
        return scene, None
    build, _parts = MESHES[scene.removeprefix(MESH_PREFIX)]
    vertices, faces = build()
    return "mesh", mesh_asset(vertices, faces, cache_dir=cache_dir)


def _scan_params(mode: str, roi_object: tuple[int, int, int, int] | None) -> ScanParams:
    """The scan's request: the default sweep (or the one planned over `roi_object`),
    `coverage` as the mode says ("single" is the default, asked for by giving nothing, as a
    client that knows no coverage would)."""
    coverage = mode.removesuffix(MARKED)
    if coverage == "single":
        return ScanParams(roi_object=roi_object)
    return ScanParams(coverage=coverage, roi_object=roi_object)


def _offset_in_start_frame(
    x0: float, y0: float, yaw0: float, x: float, y: float, yaw: float
) -> tuple[float, float, float]:
    """A pose's (x, y [m], yaw [rad]) relative to the start pose, in the start's body frame."""
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = x - x0, y - y0
    dyaw = (yaw - yaw0 + math.pi) % (2 * math.pi) - math.pi
    return c * dx + s * dy, -s * dx + c * dy, dyaw


def _sweep_of(
    offset: tuple[float, float, float], sweeps: list[dict[str, Any]], object_range_m: float
) -> int:
    """Index of the sweep whose vehicle offset is nearest `offset` (x, y [m], yaw [rad]); a
    yaw counts as the arc it moves a point at the object's range."""
    best, best_d = 0, math.inf
    for i, s in enumerate(sweeps):
        o = s.get("vehicle_offset") or {}
        dyaw = (offset[2] - float(o.get("yaw", 0.0)) + math.pi) % (2 * math.pi) - math.pi
        d = math.hypot(
            math.hypot(offset[0] - float(o.get("x", 0.0)), offset[1] - float(o.get("y", 0.0))),
            object_range_m * dyaw,
        )
        if d < best_d:
            best, best_d = i, d
    return best


def registration_errors(
    trajectory: list[TrajectorySample],
    started_robot_s: float,
    driver: SimDriver,
    sweeps: list[dict[str, Any]],
    object_cam0: npt.NDArray[np.float64],
) -> list[dict[str, Any]]:
    """Per sweep: its frames' camera poses in cam0 against the truth, as the RMS displacement
    [mm] the pose error gives the object's points `object_cam0` (N, 3, true cam0 [m]), with
    the frames counted and the true vehicle offset reached (median over its frames)."""
    start = driver.frame_truth(started_robot_s)
    T_true_wc0 = start.T_world_camera
    v0 = start.vehicle
    q = np.c_[object_cam0, np.ones(len(object_cam0))]
    object_range_m = float(np.linalg.norm(object_cam0.mean(axis=0)))
    per: dict[int, list[float]] = {}
    offsets: dict[int, list[tuple[float, float, float]]] = {}
    for sample in trajectory:
        if sample.t_s <= 0.0:
            continue
        truth = driver.frame_truth(started_robot_s + sample.t_s)
        T_true = np.linalg.solve(T_true_wc0, truth.T_world_camera)
        E = sample.matrix() @ np.linalg.inv(T_true)
        err = np.linalg.norm((q @ E.T)[:, :3] - object_cam0, axis=1)
        v = truth.vehicle
        offset = _offset_in_start_frame(v0.x, v0.y, v0.yaw, v.x, v.y, v.yaw)
        k = _sweep_of(offset, sweeps, object_range_m) if sweeps else 0
        per.setdefault(k, []).extend((err**2).tolist())
        offsets.setdefault(k, []).append(offset)
    out = []
    for k in range(max(len(sweeps), 1)):
        sq = per.get(k, [])
        reached = np.median(np.array(offsets[k]), axis=0) if k in offsets else None
        out.append(
            {
                "sweep": k,
                "frames": len(offsets.get(k, [])),
                "rms_mm": 1e3 * math.sqrt(statistics.fmean(sq)) if sq else None,
                "true_offset": None
                if reached is None
                else {
                    "x": round(float(reached[0]), 4),
                    "y": round(float(reached[1]), 4),
                    "yaw": round(float(reached[2]), 4),
                },  # fmt: skip
            }
        )
    return out


def sweep_point_figures(
    cloud: npt.NDArray[np.float64],
    sweeps: list[dict[str, Any]],
    upper: SurfaceSamples,
    d: npt.NDArray[np.float64],
    on_object: npt.NDArray[np.bool_],
    truth: SimTruth,
) -> list[dict[str, Any]] | None:
    """Per sweep, from its own points in the fused cloud (true world): the coverage it gives
    alone, its object points' median distance and RMS within `INLIER_M` [mm], and its floor
    points' median height over the true floor [mm] (a registration error shows as an offset
    of the sweep's floor). The fused cloud holds the sweeps' points in order, each entry's
    `points` counting its share; None when the counts do not add up to the cloud."""
    counts = [int(s.get("points", 0)) for s in sweeps]
    if not sweeps or sum(counts) != len(cloud):
        return None
    out = []
    ends = np.cumsum([0, *counts])
    for a, b in zip(ends[:-1], ends[1:], strict=True):
        part, dk, obj = cloud[a:b], d[a:b], on_object[a:b]
        height = part[~obj, 2] - truth.floor.height_at(part[~obj, 0], part[~obj, 1])
        near = height[np.abs(height) < 0.02]
        out.append(
            {
                "points": int(b - a),
                "coverage_alone": float(covered(upper, part).mean()) if len(upper.points) else None,
                "object_median_mm": 1e3 * float(np.median(dk[obj])) if obj.any() else None,
                "object_inlier_rms_mm": _rms_mm(dk[obj & (dk <= INLIER_M)]),
                "floor_median_mm": 1e3 * float(np.median(near)) if len(near) else None,
                "surface_inlier_rms_mm": _rms_mm(dk[dk <= INLIER_M]),
            }
        )
    # What a later sweep's points add to the first's error (in quadrature): its registration
    # error as the points show it.
    first = out[0]["surface_inlier_rms_mm"]
    for figures in out[1:]:
        own = figures["surface_inlier_rms_mm"]
        figures["points_excess_mm"] = (
            None if own is None or first is None else math.sqrt(max(0.0, own**2 - first**2))
        )
    return out


def trial(
    scene: str, seed: int, mode: str, width: int, data_dir: str, cache_dir: Path,
    realism: str = "dive",
) -> dict[str, Any]:  # fmt: skip
    """One scan of `scene` (seed) in coverage `mode` on sim profile `realism`; its figures
    as a JSON-able dict."""
    config = load_config(robot=ROBOT).replace(
        **{
            "camera.width": width,
            "camera.height": width * 3 // 4,
            "sim.realtime": False,
            "sim.realism": realism,
            "server.data_dir": data_dir,
            "recording.enabled": False,
        }
    )
    sim_scene, mesh = _object(scene, cache_dir)
    t0 = time.perf_counter()
    with SimDriver(config) as driver:
        driver.reset(seed, sim_scene, mesh=mesh)
        console = Console(config, driver)
        info = driver.camera_info
        roi_object = (
            object_box_px(driver.truth(), info.K, (info.width, info.height))
            if mode.endswith(MARKED)
            else None
        )
        if mode.endswith(MARKED) and roi_object is None:
            raise RuntimeError("the object is not in the live view: nothing to mark")
        record = console.start_scan(_scan_params(mode, roi_object))
        deadline = time.monotonic() + SCAN_TIMEOUT_S
        while console.running_scan() is not None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the scan took longer than {SCAN_TIMEOUT_S:.0f} s")
            time.sleep(0.2)
        wall_s = time.perf_counter() - t0
        rec = console.scans.get(record.id)
        sweeps = [dict(s) for s in getattr(rec, "sweeps", None) or []]
        out: dict[str, Any] = {
            "status": rec.status,
            "error": rec.error,
            "points": rec.points,
            "frames": rec.frames,
            "sweeps": sweeps,
            "roi_object": list(roi_object) if roi_object is not None else None,
            "planned_sweeps": list(getattr(rec, "planned_sweeps", None) or []),
            "wall_s": round(wall_s, 1),
            "time_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
        if rec.status != "done" or rec.T_world_camera is None or rec.started_robot_s is None:
            return out
        points_nav, _ = console.scans.load_cloud(rec.id)
        truth = driver.truth()
        start = driver.frame_truth(rec.started_robot_s)
        T_true_nav = navigation_to_truth(start.T_world_camera, rec.T_world_camera)
        cloud = points_nav @ T_true_nav[:3, :3].T + T_true_nav[:3, 3]
        upper = true_object_upper_surface(truth, SAMPLE_SPACING_M)
        hit = covered(upper, cloud)
        # Beside it, within INLIER_M: where the scan has points but they are off by more than
        # COVERED_WITHIN_M (the reconstruction's error, not a shadow).
        hit_loose = covered(upper, cloud, INLIER_M)
        surfaces = TruthSurfaces(truth)
        d_object = surfaces.object_distance(cloud)
        d_floor = surfaces.floor_distance(cloud)
        on_object = d_object < d_floor
        d = np.minimum(d_object, d_floor)
        pick = np.random.default_rng(0).choice(
            len(upper.points), size=min(REGISTRATION_SAMPLES, len(upper.points)), replace=False
        )
        object_cam0 = (
            np.linalg.solve(start.T_world_camera, np.c_[upper.points[pick], np.ones(len(pick))].T)
            .T[:, :3]
        )  # fmt: skip
        registration = registration_errors(
            rec.trajectory, rec.started_robot_s, driver, sweeps, object_cam0
        )
        per_sweep = sweep_point_figures(cloud, sweeps, upper, d, on_object, truth)
        for entry, figures in zip(registration, per_sweep or [], strict=False):
            entry |= figures
    nav_err = np.subtract(start.navigation.as_matrix()[:3, 3], start.vehicle.as_matrix()[:3, 3])
    return out | {
        "upper_area_cm2": round(1e4 * upper.area_m2, 2),
        "upper_samples": len(upper.points),
        "coverage": float(hit.mean()) if len(hit) else None,
        "coverage_loose": float(hit_loose.mean()) if len(hit_loose) else None,
        "object_points": int(on_object.sum()),
        "object_rms_mm": _rms_mm(d[on_object]),
        "object_median_mm": 1e3 * float(np.median(d[on_object])) if on_object.any() else None,
        # Strays over the object (snow, specks) dominate an RMS: the share beyond
        # INLIER_M and the RMS of the rest, beside it.
        "object_over_10mm_pct": 100 * float(np.mean(d[on_object] > INLIER_M))
        if on_object.any()
        else None,
        "object_inlier_rms_mm": _rms_mm(d[on_object & (d <= INLIER_M)]),
        "floor_rms_mm": _rms_mm(d[~on_object]),
        "registration": registration,
        "nav_error_start_mm": round(1e3 * float(np.linalg.norm(nav_err)), 1),
    }


def _rms_mm(d_m: npt.NDArray[np.float64]) -> float | None:
    """RMS [mm] of distances [m]; None for none."""
    return 1e3 * float(np.sqrt(np.mean(d_m**2))) if len(d_m) else None


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["realism"], r["width"], r["scene"], r["seed"], r["mode"])


def _load(log: Path) -> dict[tuple[Any, ...], dict[str, Any]]:
    done: dict[tuple[Any, ...], dict[str, Any]] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[_key(r)] = r
    return done


def _fmt(v: float | None, spec: str = ".2f", scale: float = 1.0) -> str:
    return "-" if v is None else format(scale * v, spec)


def _mean(rows: list[dict[str, Any]], name: str) -> float | None:
    """The mean of a figure over the trials that have it (None: none has)."""
    values = [float(r[name]) for r in rows if r.get(name) is not None]
    return statistics.fmean(values) if values else None


def _later_sweeps_rms(r: dict[str, Any]) -> list[tuple[float, str]]:
    """The registration error [mm] of a trial's later sweeps, with what measured it: the
    camera poses' error in truth ("poses"), or where the scan has no poses for the sweep,
    what its points add to the first sweep's distance to the true surfaces ("points")."""
    out = []
    for s in r.get("registration") or []:
        if s["sweep"] == 0:
            continue
        if s.get("rms_mm") is not None:
            out.append((float(s["rms_mm"]), "poses"))
        elif s.get("points_excess_mm") is not None:
            out.append((float(s["points_excess_mm"]), "points"))
    return out


def _goal_lines(
    by: dict[tuple[str, str], list[dict[str, Any]]], scenes: list[str], suffix: str
) -> list[str]:
    """The verdicts of the coverage goals for the modes with `suffix` ("" or `MARKED`)."""
    single, auto = "single" + suffix, "auto" + suffix
    tag = " (object marked: `roi_object`)" if suffix else ""
    lines = []
    # Goal 1: coverage with auto on the amphora; what one sweep gives beside it.
    single_a, auto_a = by.get(("amphora", single), []), by.get(("amphora", auto), [])
    say_single = (
        f"one sweep gives {100 * min(float(r['coverage']) for r in single_a):.1f} % "
        f"(worst of {len(single_a)})"
        if single_a
        else "no single-sweep trial"
    )
    head = (
        f"- Coverage of the amphora's upper surface with auto{tag} >= "
        f"{100 * GOAL_COVERAGE_AUTO_AMPHORA:.0f} %:"
    )
    if auto_a:
        worst = min(float(r["coverage"]) for r in auto_a)
        n = sorted({len(r["sweeps"]) or 1 for r in auto_a})
        lines.append(
            f"{head} {'met' if worst >= GOAL_COVERAGE_AUTO_AMPHORA else 'NOT met'} "
            f"({100 * worst:.1f} % worst of {len(auto_a)}, in {'-'.join(map(str, n))} "
            f"sweep(s); {say_single})."
        )
    else:
        lines.append(f"{head} NOT met (no auto trial done; {say_single}).")
    # Goal 2: the later sweeps' registration.
    measured = [x for (_, mode), rs in by.items() if mode == auto for r in rs for x in _later_sweeps_rms(r)]  # fmt: skip
    later = [v for v, _ in measured]
    how = sorted({h for _, h in measured})
    head = (
        f"- Registration of the later sweeps against the first in truth{tag} <= "
        f"{GOAL_REGISTRATION_MM:.0f} mm RMS:"
    )
    if later:
        lines.append(
            f"{head} {'met' if max(later) <= GOAL_REGISTRATION_MM else 'NOT met'} (worst "
            f"{max(later):.2f} mm, median {statistics.median(later):.2f} mm over {len(later)} "
            f"later sweeps; measured by the {' and the '.join(how)} error, see above)."
        )
    else:
        why = sorted(
            {
                str(r["sweeps"][-1].get("reason"))
                for (_, mode), rs in by.items()
                if mode == auto
                for r in rs
                if len(r["sweeps"]) <= 1 and r["sweeps"]
            }
        )
        lines.append(
            f"{head} NOT met (no later sweep measured"
            + (f"; auto made one sweep: {'; '.join(why)}" if why else "")
            + ")."
        )
    # Goal 3: fused accuracy, auto (more than one sweep) against single on the same seeds.
    ratios: list[str] = []
    worst_ratio = 0.0
    for scene in scenes:
        singles = {r["seed"]: r for r in by.get((scene, single), [])}
        pairs = [
            (float(r["object_rms_mm"]), float(singles[r["seed"]]["object_rms_mm"]))
            for r in by.get((scene, auto), [])
            if len(r["sweeps"]) > 1
            and r["seed"] in singles
            and r.get("object_rms_mm") is not None
            and singles[r["seed"]].get("object_rms_mm") is not None
        ]
        if pairs:
            ratio = max(a / s for a, s in pairs)
            worst_ratio = max(worst_ratio, ratio)
            ratios.append(f"{scene} {ratio:.2f}x of {len(pairs)}")
    head = (
        f"- Fused cloud's object RMS{tag} no worse than {GOAL_ACCURACY_RATIO}x one sweep's "
        "(same seed):"
    )
    if ratios:
        lines.append(
            f"{head} {'met' if worst_ratio <= GOAL_ACCURACY_RATIO else 'NOT met'} (worst "
            f"per scene: {', '.join(ratios)})."
        )
    else:
        lines.append(
            f"{head} NOT met (no seed with a single trial and an auto trial of more than one "
            "sweep)."
        )
    return lines


def report(
    done: dict[tuple[Any, ...], dict[str, Any]],
    scenes: list[str],
    trials: int,
    width: int,
    realism: str = "dive",
) -> str:
    """The section of bench/RESULTS.md for the trials in `done` (seeds 100 on)."""
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: {datetime.date.today()}. "
        + ('The default dive (`sim.realism = "dive"`)' if realism == "dive" else f"`{realism}`")
        + f", {ROBOT}, camera {width}x{width * 3 // 4}, the package's "
        f"sweep, sim unpaced, seeds {FIRST_SEED} on; one scan per trial through the console "
        '(`coverage` "single": one sweep; "auto": the console adds sweeps from the first '
        "sweep's shadow map; \"-marked\": the request carries the object's box, `roi_object`, "
        "its true meshes projected on the live view +8 px, and the first sweep is planned over "
        "it). Coverage: the share of the object's upper surface (true mesh "
        f"faces with normal z > {UPPER_NORMAL_Z} in the world, above the true floor, "
        f"sampled 1 per mm^2) with a cloud point within {1e3 * COVERED_WITHIN_M:.0f} mm, the "
        "cloud mapped through the true camera at the scan's first frame; beside it, the share "
        f"with a point within {1e3 * INLIER_M:.0f} mm (the difference is surface the scan saw "
        "but placed too far off, not shadow). Registration: per "
        "later sweep, the RMS displacement its camera poses' error (the scan's trajectory in "
        "cam0 against the true camera) gives the object's surface points, over its frames "
        "(sweep 1 = the first: its own motion estimate's error); a sweep without poses in the "
        "trajectory is measured by its points (what their RMS distance to the true surfaces, "
        "within 10 mm, adds in quadrature to the first sweep's). Object RMS: distance of the "
        "cloud's object points (nearer the object's mesh than the floor) to the true surfaces.",
        "",
        "| scene | mode | trials done | sweeps | coverage, mean (min) | within "
        f"{1e3 * INLIER_M:.0f} mm, mean | object points | "
        "object RMS [mm] | object median [mm] | object points > 10 mm off [%] | object RMS "
        "within 10 mm [mm] | floor RMS [mm] | registration RMS per sweep [mm], worst trial | "
        "scan wall [s] | not done |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    reported: list[dict[str, Any]] = []
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for scene in scenes:
        for mode in ALL_MODES:
            rs = [
                done[k]
                for k in ((realism, width, scene, FIRST_SEED + i, mode) for i in range(trials))
                if k in done
            ]
            if not rs:
                continue
            reported += rs
            ok = [r for r in rs if r["status"] == "done" and r.get("coverage") is not None]
            by[(scene, mode)] = ok
            fails = "; ".join(
                sorted({f"{r['status']}: {str(r.get('error'))[:80]}" for r in rs if r not in ok})
            )
            if not ok:
                lines.append(f"| {scene} | {mode} | 0 of {len(rs)} | - | - | - | - | - | - | - "
                             f"| - | - | - | - | {fails} |")  # fmt: skip
                continue
            cov = [float(r["coverage"]) for r in ok]
            nsweeps = [len(r["sweeps"]) or 1 for r in ok]
            reg = max(
                (r.get("registration") or [] for r in ok),
                key=lambda s: max((x["rms_mm"] or 0.0 for x in s), default=0.0),
            )
            reg_text = ", ".join(_fmt(x["rms_mm"]) for x in reg) or "-"
            lines.append(
                f"| {scene} | {mode} | {len(ok)} of {len(rs)} | "
                f"{min(nsweeps)}-{max(nsweeps)} | {100 * statistics.fmean(cov):.1f} % "
                f"({100 * min(cov):.1f} %) | {_fmt(_mean(ok, 'coverage_loose'), '.1f', 100)}"
                f"{' %' if _mean(ok, 'coverage_loose') is not None else ''} | "
                f"{statistics.median(r['object_points'] for r in ok):.0f} | "
                f"{_fmt(_mean(ok, 'object_rms_mm'))} | {_fmt(_mean(ok, 'object_median_mm'))} | "
                f"{_fmt(_mean(ok, 'object_over_10mm_pct'), '.1f')} | "
                f"{_fmt(_mean(ok, 'object_inlier_rms_mm'))} | {_fmt(_mean(ok, 'floor_rms_mm'))} | "
                f"{reg_text} | {statistics.median(float(r['wall_s']) for r in ok):.0f} | "
                f"{fails or '-'} |"
            )
    multi = [
        r for (_, mode), rs in by.items() if mode == "auto" for r in rs if len(r["sweeps"]) > 1
    ]
    if multi:
        lines += [
            "",
            "Per sweep of the auto trials with more than one: the vehicle offset asked for and "
            "reached in truth (x, y [m], yaw [deg], in the start's body frame), the scan's own "
            "floor residual, the registration error in truth (from its camera poses), and from "
            "the sweep's own points in the fused cloud: what they add in quadrature to the first "
            "sweep's RMS distance to the true surfaces (points within 10 mm), the coverage they "
            "give alone, the object points' median distance to the true mesh and the floor "
            "points' median height over the true floor.",
            "",
            "| scene | seed | sweep | offset asked | offset reached (truth) | frames | points | "
            "floor residual (scan) [mm] | registration RMS, poses [mm] | points' excess [mm] | "
            "coverage alone | object median [mm] | floor median height [mm] | reason |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in multi:
            regs = r.get("registration") or []
            for k, sw in enumerate(r["sweeps"]):
                g = regs[k] if k < len(regs) else {}
                o, t = sw.get("vehicle_offset") or {}, g.get("true_offset")
                asked = f"{o.get('x', 0):+.3f}, {o.get('y', 0):+.3f}, {math.degrees(o.get('yaw', 0)):+.1f}"
                reached = (
                    "-" if not t else
                    f"{t['x']:+.3f}, {t['y']:+.3f}, {math.degrees(t['yaw']):+.1f}"
                )  # fmt: skip
                cov_alone = g.get("coverage_alone")
                lines.append(
                    f"| {r['scene']} | {r['seed']} | {k + 1} | {asked} | {reached} | "
                    f"{sw.get('frames')} | {sw.get('points')} | {_fmt(sw.get('residual_mm'))} | "
                    f"{_fmt(g.get('rms_mm'))} | {_fmt(g.get('points_excess_mm'))} | "
                    f"{'-' if cov_alone is None else f'{100 * cov_alone:.1f} %'} | "
                    f"{_fmt(g.get('object_median_mm'))} | {_fmt(g.get('floor_median_mm'), '+.2f')} "
                    f"| {str(sw.get('reason') or '-')[:100]} |"
                )
    lines += ["", f"Code measured: {code_versions(reported)}.", ""]
    for suffix in ("", MARKED):
        if any(mode.endswith(MARKED) == bool(suffix) for _, mode in by):
            lines += _goal_lines(by, scenes, suffix)
    lines.append(
        "- Grasp missions needing the shadowed side with auto coverage (>= 20 trials): NOT met "
        "(not run)."
    )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3, help="seeds per scene and mode")
    parser.add_argument("--width", type=int, default=640, help="camera width (height = 3/4)")
    parser.add_argument("--scene", action="append", help=f"scenes (all: {', '.join(SCENES)})")
    parser.add_argument(
        "--mode", action="append", choices=ALL_MODES,
        help=f"coverage modes ({', '.join(MODES)}; {MARKED}: over the object marked on the view)",
    )  # fmt: skip
    parser.add_argument("--log", type=Path, default=ROOT / "bench" / "coverage.jsonl")
    parser.add_argument("--report-only", action="store_true", help="write the log's figures")
    parser.add_argument(
        "--realism", choices=("dive", "ideal"), default="dive",
        help="sim profile (dive; ideal only to check the bench: the figures are the dive's)",
    )  # fmt: skip
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    # The section holds the dive's figures: another profile's only print.
    args.no_write = args.no_write or args.realism != "dive"
    scenes = args.scene or list(SCENES)
    modes = args.mode or list(MODES)
    done = _load(args.log)
    todo = [
        (scene, FIRST_SEED + k, mode)
        for k in range(args.trials)
        for scene in scenes
        for mode in modes
        if (args.realism, args.width, scene, FIRST_SEED + k, mode) not in done
    ]
    if args.report_only:
        todo = []
    code = code_version()
    # CoACD's convex pieces of the meshes, kept across runs (seconds each to make).
    cache_dir = Path(tempfile.gettempdir()) / "seagrasp-missions-meshes"
    with tempfile.TemporaryDirectory() as tmp:
        for i, (scene, seed, mode) in enumerate(todo, 1):
            tag = f"[{i}/{len(todo)} {scene} {seed} {mode}]"
            try:
                r = trial(scene, seed, mode, args.width, tmp, cache_dir, args.realism)
            except Exception as exc:  # noqa: BLE001  the bench could not run it (not the scan)
                # Not logged: a resumed run tries it again (e.g. a mode still being built).
                print(f"{tag} not run: {type(exc).__name__}: {exc}", flush=True)
                continue
            r |= {"realism": args.realism, "width": args.width, "scene": scene, "seed": seed,
                  "mode": mode, "code": code}  # fmt: skip
            done[_key(r)] = r
            with args.log.open("a") as f:
                f.write(json.dumps(r) + "\n")
            if r["status"] == "done" and r.get("coverage") is not None:
                reg = ", ".join(_fmt(x["rms_mm"]) for x in r["registration"])
                print(
                    f"{tag} coverage {100 * r['coverage']:.1f} % of {r['upper_area_cm2']} cm^2, "
                    f"{len(r['sweeps']) or 1} sweep(s), {r['points']} points, object RMS "
                    f"{_fmt(r['object_rms_mm'])} mm ({r['object_points']} points), "
                    f"registration RMS per sweep {reg} mm ({r['wall_s']:.0f} s)",
                    flush=True,
                )
            else:
                print(f"{tag} scan {r['status']}: {r['error']} ({r['wall_s']:.0f} s)", flush=True)
            if not args.no_write:
                write_section(SECTION, report(done, scenes, args.trials, args.width, args.realism))
    text = report(done, scenes, args.trials, args.width, args.realism)
    print(text)
    if not args.no_write:
        write_section(SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

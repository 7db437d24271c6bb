"""Reconstruction accuracy of full 640x480 sim scans against the true surfaces, in the ideal
world and on the dive (`sim.realism`), side by side.

Prints, per scene:
- ideal: point-to-true-surface RMS error with the vehicle held still (goal <= 1.5 mm), the
  same with the default current and arm coupling (goal <= 3 mm), and the same scan without
  motion compensation, as a ratio (goal: compensation >= 5x better);
- dive (drifting vehicle, the laser off its model by the seed's mount error): the console's
  own laser self-calibration with the vehicle held still (landed: the calibration refuses
  sweeps from a vehicle the current moves by more than `calibration.max_motion_m`), then the
  same drifting scan before it (the kinematic model) and after it. Each: the cloud against the true surfaces split into object
  and floor points (goals RMS <= 2 mm each, median <= 0.5 mm, <= 1 % of points over 5 mm
  off); the same frames' points moved by the navigation estimate instead of the floor
  tracker, a console without the paper's idea (goal: >= 5x our RMS, both without the final
  clean-up, on the same points);
- camera displacement error of the motion estimate against truth, position and rotation
  (goals <= 2 mm and <= 0.1 deg RMS);
- wall time of a full scan and the share of it spent in the per-frame pipeline;
and writes bench/figures/trajectory_<scene>.png (ideal) and trajectory_<scene>_dive.png, the
estimated and true camera displacement over the scan, like the paper's Fig. 8.

The cloud lives in the navigation's world: it is mapped into the true world through the true
camera pose at the scan's first frame (the scan frame), and the navigation error at that
frame is reported apart. The floor is the true height field (flat in the ideal world).

Run: `MUJOCO_GL=egl .venv/bin/python bench/reconstruction.py [--seed 3]`
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
# The repository's root, for the test helpers that score against the sim's truth (not installed).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from results import machine, write_section  # noqa: E402  (bench/ is on sys.path)

from server.config import Config, load_config  # noqa: E402
from server.drivers.base import Pose  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.pipeline.kinematics import RobotKinematics  # noqa: E402
from server.pipeline.transforms import yaw_from_rotation  # noqa: E402
from server.scans.store import read_ply  # noqa: E402
from server.tasks.calibration import CalibrationRecord, CalibrationTask  # noqa: E402
from server.tasks.headless import run_sim_scan  # noqa: E402
from tests.evaluation import TruthSurfaces  # noqa: E402

OUT = Path(__file__).resolve().parent / "figures"


class _Truth:
    """Per frame: the true camera pose and the driver's navigation estimate of the vehicle."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []
        self.navigation: list[Pose] = []

    def __call__(self, driver: SimDriver) -> None:
        t = driver.truth()
        self.stamps.append(t.stamp_s)
        self.poses.append(t.T_world_camera)
        self.navigation.append(driver.read_state().vehicle)

    def _index(self, stamp_s: float) -> int:
        return int(np.argmin(np.abs(np.asarray(self.stamps) - stamp_s)))

    def at(self, stamp_s: float) -> np.ndarray:
        return self.poses[self._index(stamp_s)]

    def navigation_at(self, stamp_s: float) -> Pose:
        return self.navigation[self._index(stamp_s)]


def calibrate(config: Config, scene: str, seed: int) -> CalibrationRecord:
    """The console's laser self-calibration on (scene, seed), the vehicle held still (landed)."""
    with SimDriver(config.replace(**{"sim.lock_vehicle": True})) as driver:
        driver.set_stepped(True)
        driver.reset(seed, scene)
        task = CalibrationTask(driver, RobotKinematics.from_robot(config.robot), config)
        task.start()
        task.join(3600)
    return task.record


def _rotation_deg(R: np.ndarray) -> float:
    """The angle of rotation matrix R [deg]."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _errors(points: np.ndarray, surfaces: TruthSurfaces) -> dict[str, float]:
    dist = surfaces.distance(points)
    on_floor = surfaces.floor_distance(points) < surfaces.object_distance(points)
    return {
        "rms_mm": 1e3 * float(np.sqrt(np.mean(dist**2))),
        "median_mm": 1e3 * float(np.median(dist)),
        "object_rms_mm": 1e3 * float(np.sqrt(np.mean(dist[~on_floor] ** 2))),
        "object_median_mm": 1e3 * float(np.median(dist[~on_floor])),
        "floor_rms_mm": 1e3 * float(np.sqrt(np.mean(dist[on_floor] ** 2))),
        "floor_median_mm": 1e3 * float(np.median(dist[on_floor])),
        "over_5mm_pct": 100.0 * float(np.mean(dist > 0.005)),
    }


def scan(
    scene: str, seed: int, calibration: CalibrationRecord | None = None, **overrides: object
) -> dict[str, object]:
    config = load_config().replace(**{"sim.realtime": False, **overrides})
    truth = _Truth()
    with tempfile.TemporaryDirectory() as tmp, SimDriver(config) as driver:
        t0 = time.perf_counter()
        runner = run_sim_scan(
            config, scene, seed, tmp, driver=driver, on_frame=truth, calibration=calibration
        )
        wall = time.perf_counter() - t0
        rec = runner.record
        if rec.status != "done":
            raise SystemExit(f"{scene}: scan {rec.status}: {rec.error}")
        points_nav, _ = read_ply(Path(tmp) / "scans" / rec.id / "cloud.ply")
        surfaces = TruthSurfaces(driver.truth())
        start = driver.frame_truth(rec.started_robot_s)
        path = runner.refined_path()
        T_vehicle_camera = RobotKinematics.from_robot(config.robot).T_world_camera(np.zeros(4))
    T_wc0 = truth.at(rec.started_robot_s)
    # Navigation world -> true world, through the scan frame.
    T_true_nav = T_wc0 @ np.linalg.inv(np.asarray(rec.T_world_camera))

    def to_true(points_cam0: np.ndarray) -> np.ndarray:
        T = T_true_nav @ np.asarray(rec.T_world_camera)
        return points_cam0 @ T[:3, :3].T + T[:3, 3]

    points = points_nav @ T_true_nav[:3, :3].T + T_true_nav[:3, 3]
    peer: dict[str, float] | None = None
    if path:
        # The same frames' points, before the final clean-up: moved into cam0 by the floor
        # tracker's 0Mt (ours) and by the navigation estimate's (the peer).
        def camera_by_navigation(stamp_s: float) -> np.ndarray:
            return truth.navigation_at(stamp_s).as_matrix() @ T_vehicle_camera

        A0 = camera_by_navigation(path[0].stamp_s)
        ours, theirs = [], []
        for f in path:
            p_camt = (f.points_cam0 - f.T_cam0_camt[:3, 3]) @ f.T_cam0_camt[:3, :3]
            T_nav = np.linalg.solve(A0, camera_by_navigation(f.stamp_s))
            ours.append(f.points_cam0)
            theirs.append(p_camt @ T_nav[:3, :3].T + T_nav[:3, 3])
        ours_e = _errors(to_true(np.concatenate(ours)), surfaces)
        theirs_e = _errors(to_true(np.concatenate(theirs)), surfaces)
        peer = {"ours_rms_mm": ours_e["rms_mm"], "navigation_rms_mm": theirs_e["rms_mm"]}
    nav, true_vehicle = start.navigation, start.vehicle
    nav_err_m = float(
        np.linalg.norm(np.subtract(nav.as_matrix()[:3, 3], true_vehicle.as_matrix()[:3, 3]))
    )
    nav_err_deg = float(np.degrees(abs(nav.yaw - true_vehicle.yaw)))
    t, est, true, rot_err = [], [], [], []
    for e in rec.trajectory:
        T = np.linalg.solve(T_wc0, truth.at(rec.started_robot_s + e.t_s))
        t.append(e.t_s)
        est.append([e.x, e.y, e.z, e.yaw])
        true.append([*T[:3, 3], yaw_from_rotation(T[:3, :3])])
        rot_err.append(_rotation_deg(e.matrix()[:3, :3].T @ T[:3, :3]))
    est_a, true_a = np.array(est), np.array(true)
    disp_err = np.linalg.norm(est_a[:, :3] - true_a[:, :3], axis=1)
    return {
        **_errors(points, surfaces),
        "peer": peer,
        "disp_rot_rms_deg": float(np.sqrt(np.mean(np.square(rot_err)))),
        "nav_err_mm": 1e3 * nav_err_m,
        "nav_err_deg": nav_err_deg,
        "points": len(points),
        "frames": rec.frames,
        "frames_received": rec.frames_received,
        "disp_rms_mm": 1e3 * float(np.sqrt(np.mean(disp_err**2))),
        "max_motion_mm": 1e3 * float(np.linalg.norm(true_a[:, :3], axis=1).max()),
        "wall_s": wall,
        "pipeline_share": runner.pipeline_s / wall,
        "t": np.array(t),
        "est": est_a,
        "true": true_a,
    }


def plot(scene: str, r: dict[str, object], suffix: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    OUT.mkdir(exist_ok=True)
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    t, est, true = r["t"], r["est"], r["true"]
    for k, (name, colour) in enumerate((("X", "tab:red"), ("Y", "tab:green"), ("Z", "tab:blue"))):
        axes[0].plot(t, 1e3 * est[:, k], color=colour, label=f"{name} estimated")
        axes[0].plot(t, 1e3 * true[:, k], color=colour, ls="--", lw=1, label=f"{name} true")
    axes[0].set_ylabel("displacement [mm]")
    axes[0].legend(ncol=3, fontsize=7)
    axes[1].plot(t, np.degrees(est[:, 3]), color="k", label="yaw estimated")
    axes[1].plot(t, np.degrees(true[:, 3]), color="k", ls="--", lw=1, label="yaw true")
    axes[1].set_ylabel("yaw [deg]")
    axes[1].set_xlabel("time since scan start [s]")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"Camera displacement during the {scene} scan (scan frame){suffix}")
    path = OUT / f"trajectory_{scene}{suffix.replace(' ', '_').replace(',', '')}.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


SECTION = "## Reconstruction (bench/reconstruction.py)"


def verdict(value: float, goal: float, at_least: bool = False) -> str:
    """'met' or 'NOT met' for a figure against its goal (at most `goal`, or at least)."""
    return "met" if (value >= goal if at_least else value <= goal) else "NOT met"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    lines = [
        SECTION,
        "",
        f"Machine: {machine()}. Date: "
        f"{datetime.date.today()}. Full 640x480 sim scans, default sweep (elbow 0.95 -> 2.0 rad at "
        f"0.1 rad/s), seed {args.seed}, sim unpaced (it waits for the pipeline: no frame dropped). "
        "Error: distance of each cloud point to the true surfaces (the object's visual mesh, the floor). "
        "The dive's trajectory plot is the last scan of the scene on it.",
        "",
    ]

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    for scene in ("amphora", "urchin"):
        # The ideal world is asked for by name: the sim's default is the dive.
        ideal = {"sim.realism": "ideal"}
        still = scan(scene, args.seed, **ideal, **{"sim.lock_vehicle": True})
        say(
            f"- [ideal {scene}] vehicle held still: RMS {still['rms_mm']:.2f} mm, median {still['median_mm']:.2f} mm, "
            f"{still['points']} points (goal RMS <= 1.5 mm: {verdict(still['rms_mm'], 1.5)})"
        )
        tag = f"ideal {scene}"
        moving = scan(scene, args.seed, **ideal)
        raw = scan(scene, args.seed, **ideal, **{"scan.motion_compensation": False})
        say(
            f"- [{tag}] default current and arm coupling: RMS {moving['rms_mm']:.2f} mm, median "
            f"{moving['median_mm']:.2f} mm (goal <= 3 mm: {verdict(moving['rms_mm'], 3.0)}); object points RMS "
            f"{moving['object_rms_mm']:.2f} mm, floor points RMS {moving['floor_rms_mm']:.2f} mm, "
            f"{moving['over_5mm_pct']:.1f} % of points > 5 mm off; the vehicle moved up to "
            f"{moving['max_motion_mm']:.1f} mm"
        )
        say(
            f"- [{tag}] the same scan without motion compensation: RMS {raw['rms_mm']:.2f} mm, median "
            f"{raw['median_mm']:.2f} mm: compensation {raw['rms_mm'] / moving['rms_mm']:.1f}x better in RMS, "
            f"{raw['median_mm'] / moving['median_mm']:.1f}x in median (goal >= 5x in RMS: "
            f"{verdict(raw['rms_mm'] / moving['rms_mm'], 5.0, at_least=True)})"
        )
        say(
            f"- [{tag}] camera displacement error of the motion estimate vs truth: RMS "
            f"{moving['disp_rms_mm']:.3f} mm, {moving['disp_rot_rms_deg']:.4f} deg (goal <= 2 mm: "
            f"{verdict(moving['disp_rms_mm'], 2.0)})"
        )
        say(
            f"- [{tag}] wall time of the full scan {moving['wall_s']:.1f} s ({moving['frames']} frames, "
            f"{moving['frames_received']} received), {100 * moving['pipeline_share']:.0f} % of it in the "
            f"per-frame pipeline; trajectory plot bench/figures/trajectory_{scene}.png"
        )
        plot(scene, moving)

        dive = {"sim.realism": "dive"}
        cal = calibrate(load_config().replace(**{"sim.realtime": False, **dive}), scene, args.seed)
        if cal.status == "done":
            say(
                f"- [dive {scene}] laser self-calibration with the vehicle held still: done, rotation "
                f"{', '.join(f'{v:+.3f}' for v in cal.rotation_deg)} deg, offset dx "
                f"{1e3 * cal.offset_m[0]:+.2f} mm (sigma ry {cal.sigma['ry_deg']:.3f} deg, rz "
                f"{cal.sigma['rz_deg']:.3f} deg, dx {1e3 * cal.sigma['dx_m']:.2f} mm), residual "
                f"{cal.residual_mm:.2f} mm over {cal.points} points"
            )
        else:
            say(
                f"- [dive {scene}] laser self-calibration with the vehicle held still: {cal.status}: {cal.error}"
            )
        runs = [("before calibration", None)]
        if cal.status == "done":
            runs.append(("after calibration", cal))
        for when, record in runs:
            tag = f"dive {scene}, {when}"
            r = scan(scene, args.seed, record, **dive)
            obj_ok = r["object_rms_mm"] <= 2.0 and r["object_median_mm"] <= 0.5
            floor_ok = r["floor_rms_mm"] <= 2.0 and r["floor_median_mm"] <= 0.5
            say(
                f"- [{tag}] drifting vehicle: RMS {r['rms_mm']:.2f} mm, median {r['median_mm']:.2f} mm, "
                f"{r['points']} points; object points RMS {r['object_rms_mm']:.2f} mm, median "
                f"{r['object_median_mm']:.2f} mm (goal <= 2 mm, <= 0.5 mm: {'met' if obj_ok else 'NOT met'}); "
                f"floor points RMS {r['floor_rms_mm']:.2f} mm, median {r['floor_median_mm']:.2f} mm "
                f"(goal <= 2 mm, <= 0.5 mm: {'met' if floor_ok else 'NOT met'}); {r['over_5mm_pct']:.1f} % of "
                f"points > 5 mm off (goal <= 1 %: {verdict(r['over_5mm_pct'], 1.0)}); the vehicle moved up to "
                f"{r['max_motion_mm']:.1f} mm; navigation error at scan start {r['nav_err_mm']:.1f} mm, "
                f"{r['nav_err_deg']:.2f} deg yaw"
            )
            peer = r["peer"]
            if peer is not None:
                ratio = peer["navigation_rms_mm"] / peer["ours_rms_mm"]
                say(
                    f"- [{tag}] the same frames' points (before the clean-up) moved by the navigation "
                    f"estimate instead of the floor tracker: RMS {peer['navigation_rms_mm']:.2f} mm vs ours "
                    f"{peer['ours_rms_mm']:.2f} mm, {ratio:.1f}x (goal >= 5x: {verdict(ratio, 5.0, at_least=True)})"
                )
            disp_ok = r["disp_rms_mm"] <= 2.0 and r["disp_rot_rms_deg"] <= 0.1
            say(
                f"- [{tag}] camera displacement error of the motion estimate vs truth: RMS "
                f"{r['disp_rms_mm']:.3f} mm, {r['disp_rot_rms_deg']:.4f} deg (goal <= 2 mm, <= 0.1 deg: "
                f"{'met' if disp_ok else 'NOT met'}); wall time of the full scan {r['wall_s']:.1f} s "
                f"({r['frames']} frames), {100 * r['pipeline_share']:.0f} % of it in the per-frame pipeline"
            )
            if record is not None or len(runs) == 1:
                plot(scene, r, ", dive")
    if not args.no_write:
        text = "\n".join(lines)
        write_section(SECTION, text)


if __name__ == "__main__":
    main()

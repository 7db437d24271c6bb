"""Reconstruction accuracy of full 640x480 sim scans against the true surfaces, in the ideal
world and on the dive (`sim.realism`), side by side.

Prints, per profile and scene:
- point-to-true-surface RMS error with the vehicle held still (goal <= 1.5 mm);
- the same with the default current and arm coupling (goal <= 3 mm), and the same scan
  without motion compensation, as a ratio (goal: compensation >= 5x better);
- camera displacement error of the motion estimate against truth (goal <= 2 mm RMS);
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

from server.config import load_config  # noqa: E402
from server.drivers.sim import SimDriver  # noqa: E402
from server.pipeline.transforms import yaw_from_rotation  # noqa: E402
from server.scans.store import read_ply  # noqa: E402
from server.tasks.headless import run_sim_scan  # noqa: E402
from tests.evaluation import TruthSurfaces  # noqa: E402

OUT = Path(__file__).resolve().parent / "figures"


class _Truth:
    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []

    def __call__(self, driver: SimDriver) -> None:
        t = driver.truth()
        self.stamps.append(t.stamp_s)
        self.poses.append(t.T_world_camera)

    def at(self, stamp_s: float) -> np.ndarray:
        return self.poses[int(np.argmin(np.abs(np.asarray(self.stamps) - stamp_s)))]


def scan(scene: str, seed: int, **overrides: object) -> dict[str, object]:
    config = load_config().replace(**{"sim.realtime": False, **overrides})
    truth = _Truth()
    with tempfile.TemporaryDirectory() as tmp, SimDriver(config) as driver:
        t0 = time.perf_counter()
        runner = run_sim_scan(config, scene, seed, tmp, driver=driver, on_frame=truth)
        wall = time.perf_counter() - t0
        rec = runner.record
        if rec.status != "done":
            raise SystemExit(f"{scene}: scan {rec.status}: {rec.error}")
        points_nav, _ = read_ply(Path(tmp) / "scans" / rec.id / "cloud.ply")
        surfaces = TruthSurfaces(driver.truth())
        start = driver.frame_truth(rec.started_robot_s)
    T_wc0 = truth.at(rec.started_robot_s)
    # Navigation world -> true world, through the scan frame.
    T_true_nav = T_wc0 @ np.linalg.inv(np.asarray(rec.T_world_camera))
    points = points_nav @ T_true_nav[:3, :3].T + T_true_nav[:3, 3]
    nav, true_vehicle = start.navigation, start.vehicle
    nav_err_m = float(
        np.linalg.norm(np.subtract(nav.as_matrix()[:3, 3], true_vehicle.as_matrix()[:3, 3]))
    )
    nav_err_deg = float(np.degrees(abs(nav.yaw - true_vehicle.yaw)))
    dist = surfaces.distance(points)
    on_floor = surfaces.floor_distance(points) < surfaces.object_distance(points)
    t, est, true = [], [], []
    for e in rec.trajectory:
        T = np.linalg.solve(T_wc0, truth.at(rec.started_robot_s + e.t_s))
        t.append(e.t_s)
        est.append([e.x, e.y, e.z, e.yaw])
        true.append([*T[:3, 3], yaw_from_rotation(T[:3, :3])])
    est_a, true_a = np.array(est), np.array(true)
    disp_err = np.linalg.norm(est_a[:, :3] - true_a[:, :3], axis=1)
    return {
        "rms_mm": 1e3 * float(np.sqrt(np.mean(dist**2))),
        "median_mm": 1e3 * float(np.median(dist)),
        "object_rms_mm": 1e3 * float(np.sqrt(np.mean(dist[~on_floor] ** 2))),
        "floor_rms_mm": 1e3 * float(np.sqrt(np.mean(dist[on_floor] ** 2))),
        "over_5mm_pct": 100.0 * float(np.mean(dist > 0.005)),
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
        "Error: distance of each cloud point to the true surfaces (the object's visual mesh, the floor).",
        "",
    ]

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    for scene in ("amphora", "urchin"):
        still = scan(scene, args.seed, **{"sim.lock_vehicle": True})
        say(
            f"- [ideal {scene}] vehicle held still: RMS {still['rms_mm']:.2f} mm, median {still['median_mm']:.2f} mm, "
            f"{still['points']} points (goal RMS <= 1.5 mm: {verdict(still['rms_mm'], 1.5)})"
        )
        for realism in ("ideal", "dive"):
            tag = f"{realism} {scene}"
            moving = scan(scene, args.seed, **{"sim.realism": realism})
            raw = scan(
                scene, args.seed, **{"sim.realism": realism, "scan.motion_compensation": False}
            )
            say(
                f"- [{tag}] default current and arm coupling: RMS {moving['rms_mm']:.2f} mm, median "
                f"{moving['median_mm']:.2f} mm (goal <= 3 mm: {verdict(moving['rms_mm'], 3.0)}); object points RMS "
                f"{moving['object_rms_mm']:.2f} mm, floor points RMS {moving['floor_rms_mm']:.2f} mm, "
                f"{moving['over_5mm_pct']:.1f} % of points > 5 mm off; the vehicle moved up to "
                f"{moving['max_motion_mm']:.1f} mm; navigation error at scan start "
                f"{moving['nav_err_mm']:.1f} mm, {moving['nav_err_deg']:.2f} deg yaw"
            )
            say(
                f"- [{tag}] the same scan without motion compensation: RMS {raw['rms_mm']:.2f} mm, median "
                f"{raw['median_mm']:.2f} mm: compensation {raw['rms_mm'] / moving['rms_mm']:.1f}x better in RMS, "
                f"{raw['median_mm'] / moving['median_mm']:.1f}x in median (goal >= 5x in RMS: "
                f"{verdict(raw['rms_mm'] / moving['rms_mm'], 5.0, at_least=True)})"
            )
            say(
                f"- [{tag}] camera displacement error of the motion estimate vs truth: RMS "
                f"{moving['disp_rms_mm']:.3f} mm (goal <= 2 mm: {verdict(moving['disp_rms_mm'], 2.0)})"
            )
            suffix = "" if realism == "ideal" else "_dive"
            say(
                f"- [{tag}] wall time of the full scan {moving['wall_s']:.1f} s ({moving['frames']} frames, "
                f"{moving['frames_received']} received), {100 * moving['pipeline_share']:.0f} % of it in the "
                f"per-frame pipeline; trajectory plot bench/figures/trajectory_{scene}{suffix}.png"
            )
            plot(scene, moving, "" if realism == "ideal" else ", dive")
    if not args.no_write:
        text = "\n".join(lines)
        write_section(SECTION, text)


if __name__ == "__main__":
    main()

"""A scan on the dive, against the sim's truth: the vehicle rolls and pitches, the DVL is noisy
and sees the amphora under the vehicle. The 6-DOF camera motion (IMU attitude, fused template
depth) against the true camera at every frame, mapped through the true camera at the scan's
first frame, and the same recording with the motion of a level vehicle; the fused depth of
the floor under the template against the true floor; reprocessing the recording gives the
cloud back. The lens is left out (`sim.camera.distortion` 0): these figures are the motion's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.config import load_config
from server.drivers.base import CameraInfo
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.motion import TrajectorySample, vehicle_trajectory_world
from server.pipeline.scan import ScanReconstructor
from server.recording import RECORDING_FILE, Recording
from server.recording import _messages as msg
from server.recording.reprocess import read_meta, recorded_frames, reprocess
from server.tasks.headless import run_sim_scan

DIVE = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "dive",
    "sim.camera.distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
    "scan.speed": 0.3,
}
SEED = 1


@pytest.fixture(scope="module")
def config():
    return load_config().replace(**DIVE)


@pytest.fixture(scope="module")
def scan(config, tmp_path_factory):
    """One recorded dive scan of the amphora: the runner, its recording, and per trajectory
    entry the true camera's pose in the true camera at the first frame."""
    data = tmp_path_factory.mktemp("dive")
    with SimDriver(config) as driver:
        runner = run_sim_scan(config, "amphora", SEED, data, driver=driver, record=True)
        rec = runner.record
        assert rec.status == "done", rec.error
        T0 = driver.frame_truth(rec.started_robot_s).T_world_camera
        frames = {e.t_s: driver.frame_truth(rec.started_robot_s + e.t_s) for e in rec.trajectory}
        truth = {t: np.linalg.solve(T0, f.T_world_camera) for t, f in frames.items()}
        world = driver.truth()
    return runner, data / "scans" / rec.id / RECORDING_FILE, truth, T0, world, frames


def _errors(
    trajectory: list[TrajectorySample], truth: dict[float, np.ndarray]
) -> tuple[float, float]:
    """RMS camera displacement error [m] and rotation error [deg] over a trajectory."""
    dists, angles = [], []
    stamps = np.array(sorted(truth))
    for e in trajectory:
        nearest = float(stamps[np.argmin(np.abs(stamps - e.t_s))])
        assert abs(nearest - e.t_s) < 1e-6
        T_true = truth[nearest]
        T = e.matrix()
        dists.append(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
        dR = T[:3, :3].T @ T_true[:3, :3]
        angles.append(math.degrees(math.acos(min(1.0, (np.trace(dR) - 1.0) / 2.0))))
    return float(np.sqrt(np.mean(np.square(dists)))), float(np.sqrt(np.mean(np.square(angles))))


def _camera_matrix(meta: dict) -> np.ndarray:
    camera = {k: (tuple(v) if k == "distortion" else v) for k, v in meta["camera"].items()}
    return CameraInfo(**camera).K


def _level_vehicle_trajectory(recording, config) -> list[TrajectorySample]:
    """The recording's frames through the 4-DOF motion (no attitude), as before the IMU."""
    meta = read_meta(recording)
    kinematics = RobotKinematics.from_robot(config.robot)
    frames = recorded_frames(recording)
    frame0 = next(frames)
    K = _camera_matrix(meta)
    recon = ScanReconstructor(
        frame0.rgb,
        K,
        tuple(meta["roi"]),
        kinematics,
        meta["altitude0_m"],
        reference_rgb=tuple(config.laser.color_rgb),
    )
    out = []
    for frame in [frame0, *frames]:
        result = recon.process(frame.rgb, frame.stamp_s, frame.joints, frame.altitude_m)
        if result.converged and frame.stamp_s > meta["started_robot_s"]:
            out.append(
                TrajectorySample.from_transform(
                    frame.stamp_s - meta["started_robot_s"], result.T_cam0_camt
                )
            )
    return out


def test_the_camera_motion_on_a_dive_is_6dof_and_within_2mm(scan, config) -> None:
    runner, recording, truth, _, _, _ = scan
    rec = runner.record
    moved = max(np.linalg.norm(T[:3, 3]) for T in truth.values())
    tilted = max(
        math.degrees(math.acos(min(1.0, (np.trace(T[:3, :3]) - 1) / 2))) for T in truth.values()
    )
    assert moved > 0.015 and tilted > 0.5  # the vehicle drifted, heaved and swung
    # Every entry carries the tilt, and it is the camera's.
    assert all(
        set(e.as_dict()) == {"t", "x", "y", "z", "roll", "pitch", "yaw"} for e in rec.trajectory
    )
    assert max(abs(e.pitch) + abs(e.roll) for e in rec.trajectory) > math.radians(0.3)
    disp_m, rot_deg = _errors(rec.trajectory[1:], truth)
    assert disp_m < 0.002, f"{1e3 * disp_m:.2f} mm"
    assert rot_deg < 0.1
    # The same frames with the motion of a level vehicle: bent by the tilt and the DVL.
    level_m, level_deg = _errors(_level_vehicle_trajectory(recording, config), truth)
    assert level_m > 4 * disp_m and level_m > 0.005, f"{1e3 * level_m:.1f} mm"
    assert level_deg > 3 * rot_deg


def test_the_fused_template_depth_beats_the_dvl_against_the_true_floor(scan, config) -> None:
    """The floor's depth under the template (the mean over its footprint, through the true
    camera and the true height field) against the fused depth, and against the DVL's."""
    runner, recording, truth, T0, world, _ = scan
    meta = read_meta(recording)
    K = _camera_matrix(meta)
    w = meta["roi"][2]
    fused = {
        m.stamp_s: msg.decode_range(m.data).value
        for m in Recording(recording).messages(["/seagrasp/scan/altitude_fused"])
    }
    dvl = {
        m.stamp_s: msg.decode_range(m.data).value
        for m in Recording(recording).messages(["/seagrasp/scan/altitude"])
    }
    tracks = {m.stamp_s: m for m in Recording(recording).messages(["/seagrasp/scan/track"])}
    assert len(fused) > 40
    start = meta["started_robot_s"]
    err_fused, err_dvl = [], []
    for stamp, depth in fused.items():
        T_wc = T0 @ truth[min(truth, key=lambda t: abs(start + t - stamp))]
        pose = msg.decode(tracks[stamp].data, "geometry_msgs/msg/PoseStamped").pose.position
        u0, v0 = pose.x, pose.y  # the template's centre [px]
        true_depth = _floor_depth(world.floor, T_wc, K, u0, v0, 0.4 * w)
        err_fused.append(depth - true_depth)
        # The DVL's range along the axis, carried to the template's ray on a level floor.
        err_dvl.append(_dvl_depth(dvl[stamp], T_wc, K, u0, v0) - true_depth)
    fused_rms = float(np.sqrt(np.mean(np.square(err_fused[len(err_fused) // 2 :]))))
    dvl_rms = float(np.sqrt(np.mean(np.square(err_dvl))))
    assert fused_rms < 0.01, f"fused {1e3 * fused_rms:.1f} mm"
    assert fused_rms < dvl_rms / 3, f"fused {1e3 * fused_rms:.1f} mm, DVL {1e3 * dvl_rms:.1f} mm"


def _floor_depth(
    floor, T_wc: np.ndarray, K: np.ndarray, u: float, v: float, half_px: float
) -> float:
    """Mean z along the optical axis of the true floor over a square of pixels about (u, v)."""
    depths = []
    for du in np.linspace(-half_px, half_px, 5):
        for dv in np.linspace(-half_px, half_px, 5):
            m = np.linalg.solve(K, (u + du, v + dv, 1.0))
            d = T_wc[:3, :3] @ m
            s = 1.0
            for _ in range(40):  # the ray's depth where it meets the height field
                p = T_wc[:3, 3] + s * d
                s += 0.8 * (p[2] - float(floor.height_at(p[0], p[1]))) / -d[2]
            depths.append(s)
    return float(np.mean(depths))


def _dvl_depth(range_m: float, T_wc: np.ndarray, K: np.ndarray, u: float, v: float) -> float:
    down = T_wc[:3, :3].T @ (0.0, 0.0, -1.0)
    m = np.linalg.solve(K, (u, v, 1.0))
    return range_m * down[2] * 1.0 / float(down @ m)


def test_the_dive_recording_reprocesses_to_the_live_cloud(scan) -> None:
    runner, recording, _, _, _, _ = scan
    live, _ = runner.cloud()
    again = reprocess(recording)
    assert again.status == "done" and again.points_world.shape == live.shape
    # The altitude is a float32 in the recording: the only rounding between live and offline.
    np.testing.assert_allclose(again.points_world, live, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(reprocess(recording).points_world, again.points_world)


def test_the_vehicles_path_in_the_world_rolls_and_pitches_as_the_true_one(scan) -> None:
    """`trajectory_world` (WMC0 0Mt VMC^-1, WMC0 with the IMU's tilt at the first frame)
    against the true vehicle's roll and pitch at each entry."""
    runner, _, _, _, _, frames = scan
    rec = runner.record
    kinematics = RobotKinematics.from_robot(runner.config.robot)
    world = vehicle_trajectory_world(
        rec.T_world_camera,
        rec.trajectory,
        kinematics.T_world_camera(np.zeros(4)),
        rec.started_robot_s,
    )
    true = np.array([(f.vehicle.roll, f.vehicle.pitch) for f in frames.values()])
    est = np.array([(p.roll, p.pitch) for p in world])
    error_deg = math.degrees(float(np.sqrt(np.mean(np.square(est - true)))))
    swing_deg = math.degrees(float(np.sqrt(np.mean(np.square(true)))))
    assert swing_deg > 0.2
    assert error_deg < 0.1 and error_deg < swing_deg / 3, f"{error_deg:.3f} of {swing_deg:.3f} deg"

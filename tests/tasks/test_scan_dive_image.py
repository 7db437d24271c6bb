"""A dive scan's image side against the sim's truth: through the advertised lens and with the
stripe filter, far fewer of a frame's points lie off the true surfaces (marine snow and algae
make none), and the recording reprocesses with its recorded lens: the same stripe, frame
by frame.

The vehicle is held still and the laser mounted where the model says, so what is measured is
the image side alone: each frame's points are mapped through the true camera at that frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.scan import ScanReconstructor
from server.recording import Recording
from server.recording import _messages as msg
from server.recording.reprocess import read_meta, recorded_frames, reprocess
from server.tasks.headless import run_sim_scan
from tests.evaluation import TruthSurfaces

DIVE = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "dive",
    "scan.speed": 0.3,
    "sim.lock_vehicle": True,
    "sim.laser.mount_error_rotation_deg": 0.0,
    "sim.laser.mount_error_offset_m": 0.0,
    # Murky water and a weedy floor: many lit specks and algae patches.
    "sim.water.snow_per_m3": 3000.0,
    "sim.floor.algae_patches_per_m2": 20.0,
}


@pytest.fixture(scope="module")
def dive_scan(tmp_path_factory):
    config = load_config().replace(**DIVE)
    poses: dict[float, np.ndarray] = {}

    def on_frame(driver: SimDriver) -> None:
        truth = driver.truth()
        poses[truth.stamp_s] = truth.T_world_camera

    with SimDriver(config) as driver:
        tmp = tmp_path_factory.mktemp("dive")
        runner = run_sim_scan(
            config, "amphora", 3, tmp, driver=driver, on_frame=on_frame, record=True
        )
        surfaces = TruthSurfaces(driver.truth())
    assert runner.record.status == "done", runner.record.error
    path = tmp / "scans" / runner.record.id / "recording.mcap"
    return config, runner, path, poses, surfaces


def test_a_dive_recording_reprocesses_with_its_recorded_lens(dive_scan) -> None:
    config, runner, path, _, _ = dive_scan
    meta = read_meta(path)
    assert meta["camera"]["distortion"] == list(config.sim.camera.distortion) != [0.0] * 5
    # Every frame's stripe, as the live scan found it (raw pixels), found again from the
    # recording: the reconstructor reprocess makes, with the recorded lens.
    live = [
        msg.decode_point_cloud(m.data) for m in Recording(path).messages(["/seagrasp/scan/peaks"])
    ]
    again = reprocess(path)
    assert again.status == "done" and again.frames == runner.record.frames == len(live)
    recon = _reconstructor(dive_scan, tuple(meta["camera"]["distortion"]), True)
    for (_, _, peaks), frame in zip(live, recorded_frames(path), strict=True):
        result = recon.process(frame.rgb, frame.stamp_s, frame.joints, frame.altitude_m)
        np.testing.assert_array_equal(peaks["v"], result.peaks[:, 0].astype(peaks["v"].dtype))
        np.testing.assert_array_equal(peaks["u"], result.peaks[:, 1].astype(peaks["u"].dtype))
    live_cloud, _ = runner.cloud()
    assert again.points_world.shape == live_cloud.shape


def _reconstructor(dive_scan, distortion, stripe_filter: bool) -> ScanReconstructor:
    """A reconstructor for the recorded scan's first frame, as `reprocess` makes it, with this
    lens and filter (and the laser's fan with the filter)."""
    config, _, path, _, _ = dive_scan
    meta = read_meta(path)
    camera = meta["camera"]
    K = np.array([[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1.0]])
    frame0 = next(iter(recorded_frames(path)))
    return ScanReconstructor(
        frame0.rgb,
        K,
        tuple(meta["roi"]),
        RobotKinematics.from_robot(config.robot),
        meta["altitude0_m"],
        reference_rgb=config.laser.color_rgb,
        distortion=distortion,
        stripe_filter=stripe_filter,
        fan_deg=config.laser.fan_deg if stripe_filter else None,
    )


def _off_surface(dive_scan, distortion, stripe_filter: bool) -> np.ndarray:
    """Distance [m] to the true surfaces of every point the frames give (through the truth)."""
    _, _, path, poses, surfaces = dive_scan
    stamps = np.array(sorted(poses))
    recon = _reconstructor(dive_scan, distortion, stripe_filter)
    out = []
    for f in recorded_frames(path):
        r = recon.process(f.rgb, f.stamp_s, f.joints, None)
        if not r.converged or not len(r.points_cam0):
            continue
        # The frame's own points (camera at t), into the world through the true camera.
        T_tc0 = np.linalg.inv(r.T_cam0_camt)
        p_t = r.points_cam0 @ T_tc0[:3, :3].T + T_tc0[:3, 3]
        T = poses[float(stamps[np.argmin(np.abs(stamps - f.stamp_s))])]
        out.append(surfaces.distance(p_t @ T[:3, :3].T + T[:3, 3]))
    return np.concatenate(out)


def test_through_the_lens_and_the_stripe_filter_the_points_lie_on_the_true_surfaces(
    dive_scan,
) -> None:
    config = dive_scan[0]
    lens = config.sim.camera.distortion
    pinhole = _off_surface(dive_scan, (0.0,) * 5, False)  # the lens ignored, every peak
    undistorted = _off_surface(dive_scan, lens, False)
    filtered = _off_surface(dive_scan, lens, True)
    share = {
        name: (float(np.mean(d > 0.005)), float(np.mean(d > 0.02)), len(d))
        for name, d in (("pinhole", pinhole), ("lens", undistorted), ("filtered", filtered))
    }
    # The lens: most points of a pinhole model are more than 5 mm off.
    assert share["pinhole"][0] > 0.3
    assert share["lens"][0] < 0.15
    # Snow and algae: points far off (> 20 mm) the filter removes, the rest it keeps.
    assert share["lens"][1] > 0.005
    assert share["filtered"][1] < 0.001
    assert share["filtered"][0] < 0.9 * share["lens"][0]
    assert share["filtered"][2] > 0.9 * share["lens"][2]

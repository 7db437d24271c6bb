"""Multi-sweep scans on the ideal sim against its truth: a box whose far face slopes away
from the laser is in shadow after one sweep and lit after a second from the vehicle yawed
180 deg about it; the later sweep registers into the first sweep's cam0 within 2 mm of the
truth; the status gives each sweep's figures and a progress over all of them; the vehicle
comes back so that the floor odometry goes on from the first sweep's view; an abort during
the move keeps the first sweep's cloud and holds the vehicle."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.drivers.sim.mesh import mesh_asset
from server.pipeline.floor_odometry import FloorOdometry
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.sweep_plan import VehicleOffset
from server.pipeline.transforms import quat_wxyz_to_matrix
from server.recording import RECORDING_FILE, ScanRecorder
from server.recording.reprocess import recorded_sweeps, reprocess
from server.scans import ScanStore
from server.scans.store import read_ply
from server.tasks import ScanParams, ScanTask
from server.tasks.scan import SweepSpec
from tests.evaluation import TruthSurfaces
from tests.objects import box

# As tests/tasks/test_scan.py, and offsets up to 2 m: the object lies 0.77 m ahead of the
# vehicle's origin, so a yaw of 180 deg about it moves the origin by twice that.
FAST = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "ideal",
    "scan.speed": 0.3,
    "scan.max_vehicle_offset_m": 2.0,
}
SEED = 3
# The wedge: a box (x 0.09 m, y 0.05 m, 0.045 m tall) whose -x face slopes at 48 deg from
# the floor. The laser comes from the vehicle's +x, 37 deg above the floor: that face is in
# its shadow from the start pose and faces it from the vehicle yawed 180 deg about the box.
WEDGE_BOTTOM_X = (-0.05, 0.04)
WEDGE_TOP_X = (-0.01, 0.04)
WEDGE_Y = 0.025
WEDGE_Z = 0.045


def wedge() -> tuple[np.ndarray, np.ndarray]:
    v = np.array(
        [
            [x, y, z]
            for z in (0.0, WEDGE_Z)
            for y in (-WEDGE_Y, WEDGE_Y)
            for x in (WEDGE_BOTTOM_X if z == 0.0 else WEDGE_TOP_X)
        ],
        dtype=np.float64,
    )
    return v, box()[1]  # the same corners in the same order: the box's faces


def sloped_face_points(points: np.ndarray, position: np.ndarray, R: np.ndarray) -> int:
    """Points within 3 mm of the wedge's sloped face, inside its extent (not its edges)."""
    local = (points - position) @ R
    n = np.array([-WEDGE_Z, 0.0, WEDGE_TOP_X[0] - WEDGE_BOTTOM_X[0]])
    n /= np.linalg.norm(n)
    dist = (local - [WEDGE_BOTTOM_X[0], 0.0, 0.0]) @ n
    on = np.abs(dist) < 0.003
    inside = (local[:, 2] > 0.005) & (local[:, 2] < WEDGE_Z - 0.005)
    inside &= np.abs(local[:, 1]) < WEDGE_Y - 0.003
    return int((on & inside).sum())


class Truth:
    """The true camera pose at every frame (from the sim thread)."""

    def __init__(self) -> None:
        self.poses: dict[float, np.ndarray] = {}

    def __call__(self, driver: SimDriver) -> None:
        t = driver.truth()
        self.poses[round(t.stamp_s, 6)] = t.T_world_camera

    def at(self, stamp_s: float) -> np.ndarray:
        return self.poses[round(stamp_s, 6)]


def run_scan(driver, config, asset, params, data_dir, on_poll=None, record=False):
    """Reset to the wedge and run one scan to its end on the stepped sim (`record`: with its
    recording)."""
    driver.set_stepped(True)
    driver.reset(SEED, "mesh", mesh=asset)
    truth = Truth()
    remove = driver.add_frame_listener(lambda _f: truth(driver))
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        kin = RobotKinematics.from_robot(config.robot)
        store = ScanStore(data_dir, load=False)
        task = ScanTask(driver, kin, config, store, params)
        if record:
            task.recorder = ScanRecorder(store.dir(task.record.id) / RECORDING_FILE, config, driver)
        task.start()
        while not task.join(0.05):
            if on_poll is not None:
                on_poll(task)
        return task, truth
    finally:
        remove()
        cv2.setNumThreads(threads)


def yaw_about_object(driver: SimDriver, yaw_rad: float) -> VehicleOffset:
    """The offset p = o - R(yaw) o that yaws the vehicle about the object's centre o (in the
    body frame at the start): the object stays at the same pixel."""
    t = driver.truth()
    v = t.vehicle
    d = np.array(t.objects[0].position[:2]) - [v.x, v.y]
    c, s = math.cos(v.yaw), math.sin(v.yaw)
    o = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    R = np.array([[math.cos(yaw_rad), -math.sin(yaw_rad)], [math.sin(yaw_rad), math.cos(yaw_rad)]])
    p = o - R @ o
    return VehicleOffset(float(p[0]), float(p[1]), yaw_rad)


@pytest.fixture(scope="module")
def config():
    return load_config().replace(**FAST)


@pytest.fixture(scope="module")
def driver(config):
    with SimDriver(config) as drv:
        yield drv


@pytest.fixture(scope="module")
def asset():
    return mesh_asset(*wedge())


@pytest.fixture(scope="module")
def scans(config, driver, asset, tmp_path_factory):
    """One single-sweep scan and one of two sweeps (the second yawed 180 deg about the box),
    with the progress the status gave while the second ran."""
    data = tmp_path_factory.mktemp("scans")
    single, _ = run_scan(driver, config, asset, None, data)
    start = driver.truth()
    offset = yaw_about_object(driver, math.pi)
    params = ScanParams(sweeps=(SweepSpec(VehicleOffset()), SweepSpec(offset)))
    progress: list[float] = []
    fused, truth = run_scan(
        driver,
        config,
        asset,
        params,
        data,
        on_poll=lambda t: progress.append(t.record.progress),
        record=True,
    )
    return {
        "single": single,
        "fused": fused,
        "truth": truth,
        "offset": offset,
        "start": start,
        "progress": progress,
        "end": driver.truth(),
        "data": data,
    }


def test_the_far_face_in_shadow_after_one_sweep_is_lit_after_two(scans, driver) -> None:
    single, fused = scans["single"], scans["fused"]
    assert single.record.status == "done", single.record.error
    assert fused.record.status == "done", fused.record.error
    obj = scans["end"].objects[0]
    R, p = quat_wxyz_to_matrix(obj.quaternion_wxyz), np.asarray(obj.position)
    one, _ = read_ply(scans["data"] / "scans" / single.record.id / "cloud.ply")
    two, _ = read_ply(scans["data"] / "scans" / fused.record.id / "cloud.ply")
    assert sloped_face_points(one, p, R) <= 2
    assert sloped_face_points(two, p, R) >= 20
    # The fused cloud lies on the true surfaces, as a single sweep's does.
    dist = TruthSurfaces(scans["end"]).distance(two)
    assert np.median(dist) < 0.0015
    assert np.percentile(dist, 95) < 0.005
    assert len(two) == fused.record.points > len(one)


def test_the_later_sweep_registers_within_2_mm_of_the_truth(scans) -> None:
    task, truth = scans["fused"], scans["truth"]
    later = task._later[0]
    pts = np.concatenate(later.points_camk)
    T_world_cam0 = np.asarray(task.record.T_world_camera)
    T_est = T_world_cam0 @ later.T_cam0_camk
    T_true = truth.at(later.taken_s[0])  # the true camera at the sweep's first frame
    est = pts @ T_est[:3, :3].T + T_est[:3, 3]
    true = pts @ T_true[:3, :3].T + T_true[:3, 3]
    rms = float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))
    assert rms < 0.002
    # The vehicle really turned: the sweep's camera is half a turn from the first one's.
    R = np.linalg.solve(truth.at(task.record.started_robot_s), T_true)[:3, :3]
    assert math.degrees(math.acos((np.trace(R) - 1.0) / 2.0)) > 170.0


def test_status_gives_each_sweep_and_the_progress_over_all(scans) -> None:
    rec = scans["fused"].record
    assert [s["vehicle_offset"] for s in rec.sweeps] == [
        VehicleOffset().as_dict(),
        scans["offset"].as_dict(),
    ]
    first, second = rec.sweeps
    assert first["frames"] > 30 and second["frames"] > 30
    assert first["frames"] + second["frames"] == rec.frames
    assert first["points"] > 1000 and second["points"] > 1000
    assert first["points"] + second["points"] == rec.points
    assert first["residual_mm"] is None and first["reason"] is None
    assert second["reason"] is None
    assert second["residual_mm"] is not None and 0.0 < second["residual_mm"] < 2.0
    progress = scans["progress"]
    assert rec.progress == 1.0
    assert all(b >= a for a, b in zip(progress, progress[1:], strict=False))
    # The first sweep is not all of it: it ended before half the progress.
    assert any(0.05 < p < 0.4 for p in progress) and any(0.5 < p < 0.95 for p in progress)
    single = scans["single"].record
    assert single.sweeps == [
        {
            "frames": single.frames,
            "points": single.points,
            "residual_mm": None,
            "reason": None,
            "vehicle_offset": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        }
    ]


def test_the_vehicle_comes_back_and_the_floor_odometry_goes_on(scans, driver) -> None:
    start, end = scans["start"].vehicle, scans["end"].vehicle
    assert math.hypot(end.x - start.x, end.y - start.y) < 0.015
    assert abs(math.remainder(end.yaw - start.yaw, 2 * math.pi)) < 0.03
    # The floor watch's start: the first sweep's template, searched for from where the scan
    # says it is now, gives the camera's pose in cam0 (the truth's, to a few mm).
    task, truth = scans["fused"], scans["truth"]
    anchor = task.floor_anchor()
    assert anchor is not None and anchor.last_track is not None
    frame = driver.latest_frame()
    step = FloorOdometry(anchor).update(frame.rgb, frame.stamp_s, (0.0, 0.0))
    assert step.ok
    T_true = np.linalg.solve(truth.at(task.record.started_robot_s), driver.truth().T_world_camera)
    assert np.linalg.norm(step.T_cam0_camt[:3, 3] - T_true[:3, 3]) < 0.005


def test_the_recording_reprocesses_to_the_fused_cloud(scans) -> None:
    task = scans["fused"]
    path = scans["data"] / "scans" / task.record.id / RECORDING_FILE
    [later] = recorded_sweeps(path)
    assert later["index"] == 1 and later["registered"]
    assert later["vehicle_offset"] == scans["offset"].as_dict()
    np.testing.assert_array_equal(later["T_cam0_camk"], task._later[0].T_cam0_camk)
    again = reprocess(path)
    assert again.status == "done", again.error
    assert again.frames == task.record.frames
    live, _ = task.cloud()
    assert again.points_world.shape == live.shape
    # Altitude is a float32 in sensor_msgs/Range: the only rounding between live and offline.
    np.testing.assert_allclose(again.points_world, live, rtol=0, atol=1e-6)


def test_a_replay_of_the_recording_runs_every_sweep_again(config, scans, tmp_path) -> None:
    from server.drivers.replay import ReplayDriver

    task = scans["fused"]
    path = scans["data"] / "scans" / task.record.id / RECORDING_FILE
    replayed: list[ScanTask] = []
    with ReplayDriver(config, path, speed=None) as drv:

        def run_recorded(meta: dict) -> bool:
            p = meta["params"]
            params = ScanParams(
                sweep_from=p["sweep_from"],
                sweep_to=p["sweep_to"],
                speed=p["speed"],
                roi=tuple(meta["roi"]),
            )
            kin = RobotKinematics.from_robot(config.robot)
            t = ScanTask(drv, kin, config, ScanStore(tmp_path, load=False), params, replay=True)
            t.start()
            replayed.append(t)
            return True

        drv.set_scan_handler(run_recorded)
        drv.play()
        assert drv.finished.wait(300)
        [again] = replayed
        assert again.join(60)
    rec = again.record
    assert rec.status == "done", rec.error
    assert [s["points"] for s in rec.sweeps] == [s["points"] for s in task.record.sweeps], (
        rec.sweeps,
        task.record.sweeps,
    )
    assert rec.sweeps[1]["vehicle_offset"] == scans["offset"].as_dict()
    live, _ = task.cloud()
    pts, _ = again.cloud()
    assert pts.shape == live.shape
    np.testing.assert_allclose(pts, live, rtol=0, atol=1e-6)


def test_an_abort_during_the_move_keeps_the_first_sweep_and_holds_the_vehicle(
    config, driver, asset, tmp_path
) -> None:
    driver.set_stepped(True)
    driver.reset(SEED, "mesh", mesh=asset)
    offset = yaw_about_object(driver, math.pi)
    start = driver.truth().vehicle
    params = ScanParams(sweeps=(SweepSpec(VehicleOffset()), SweepSpec(offset)))

    def abort_in_the_move(task: ScanTask) -> None:
        # Well into the turn: the vehicle is moving.
        if len(task.record.sweeps) == 2 and driver.read_state().stamp_s > 12.0:
            task.stop("aborted", "aborted by the operator")

    task, _ = run_scan(driver, config, asset, params, tmp_path, on_poll=abort_in_the_move)
    rec = task.record
    assert rec.status == "aborted"
    assert rec.points > 3000 and rec.sweeps[0]["points"] == rec.points
    assert rec.sweeps[1]["points"] == 0
    # Held where it was: station keeping (soft) brings it back there within a few seconds of
    # robot time (going on to the offset it would have gone 0.1 m/s further).
    t0 = driver.truth()

    def after(s: float):
        seq = driver.latest_frame().seq
        while driver.read_state().stamp_s < t0.stamp_s + s:
            seq = driver.wait_frame(seq, 5.0).seq
        return driver.truth().vehicle

    v2, v6 = after(2.0), after(6.0)
    assert math.hypot(v2.x - t0.vehicle.x, v2.y - t0.vehicle.y) < 0.08
    assert math.hypot(v6.x - t0.vehicle.x, v6.y - t0.vehicle.y) < 0.03
    assert abs(math.remainder(v6.yaw - t0.vehicle.yaw, 2 * math.pi)) < 0.04
    # It was on its way, not there.
    away = math.hypot(v6.x - start.x, v6.y - start.y)
    assert 0.05 < away < 0.8 * math.hypot(offset.x_m, offset.y_m)


def test_auto_coverage_chooses_a_second_viewpoint_that_covers_more_of_the_amphora(
    config, driver, tmp_path
) -> None:
    from server.tasks.headless import run_sim_scan
    from tests.evaluation import covered, true_object_upper_surface

    cfg = config.replace(**{"scan.max_vehicle_offset_m": 0.5, "scan.coverage_max_sweeps": 2})
    single = run_sim_scan(cfg, "amphora", SEED, tmp_path, driver=driver)
    one, _ = single.cloud()
    truth = Truth()
    auto = run_sim_scan(
        cfg, "amphora", SEED, tmp_path, ScanParams(coverage="auto"), driver=driver, on_frame=truth
    )
    rec = auto.record
    assert rec.status == "done", rec.error
    assert rec.coverage == "auto"
    # The chooser's viewpoint, planned with its reason, run, registered.
    first, second = rec.planned_sweeps
    assert first["vehicle_offset"] == VehicleOffset().as_dict()
    assert second["reason"] and "shadow" in second["reason"]
    assert [s["vehicle_offset"] for s in rec.sweeps] == [
        first["vehicle_offset"],
        second["vehicle_offset"],
    ]
    assert second["vehicle_offset"] != first["vehicle_offset"]
    assert rec.sweeps[1]["residual_mm"] is not None and rec.sweeps[1]["residual_mm"] < 2.0
    assert rec.sweeps[1]["points"] > 1000
    later = auto._later[0]
    pts = np.concatenate(later.points_camk)
    T_est = np.asarray(rec.T_world_camera) @ later.T_cam0_camk
    T_true = truth.at(later.taken_s[0])
    err = (pts @ T_est[:3, :3].T + T_est[:3, 3]) - (pts @ T_true[:3, :3].T + T_true[:3, 3])
    assert float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) < 0.002
    # More of the amphora's upper surface has points (the ideal navigation is the truth).
    surface = true_object_upper_surface(driver.truth())
    two, _ = auto.cloud()
    assert covered(surface, two).mean() > covered(surface, one).mean() + 0.05


def test_auto_coverage_yaws_about_the_wedge_and_lights_its_far_face(
    config, driver, asset, scans, tmp_path
) -> None:
    # With the default offset limit (1.6 m) the chooser may circle the wedge: its centre is
    # about 0.77 m ahead of the vehicle's origin, so a yaw of 180 deg about it moves the
    # origin about 1.54 m. The shadowed sloped face is lit only with the laser brought round
    # to its side. (At 320 px the face and the floor it shadows are 5 % of the box's cells:
    # the scan asks for a second sweep from 2 %.)
    cfg = config.replace(
        **{
            "scan.max_vehicle_offset_m": 1.6,
            "scan.coverage_max_sweeps": 2,
            "scan.coverage_min_shadow": 0.02,
        }
    )
    task, _ = run_scan(driver, cfg, asset, ScanParams(coverage="auto"), tmp_path)
    rec = task.record
    assert rec.status == "done", rec.error
    start = driver.frame_truth(rec.started_robot_s).navigation
    obj = driver.truth().objects[0]
    _, second = rec.planned_sweeps
    x_m, y_m, yaw_rad = (second["vehicle_offset"][k] for k in ("x", "y", "yaw"))
    assert abs(math.degrees(yaw_rad)) >= 120.0, second
    assert "about the object" in second["reason"], second["reason"]
    # A yaw about the wedge: p = o - R(yaw) o, o its true centre in the start's body frame.
    d = np.array(obj.position[:2]) - [start.x, start.y]
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    o = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    p = o - np.array([[c, -s], [s, c]]) @ o
    assert np.allclose([x_m, y_m], p, atol=0.03), (x_m, y_m, p)
    # Its range and speed are planned over the box: slower than the scan's (the config's).
    assert second["speed"] < cfg.scan.speed
    assert rec.sweeps[1]["frames"] > 30 and rec.sweeps[1]["residual_mm"] < 2.0
    # The far face: no points after one sweep (the fixture's), lit after the auto sweep.
    R, pos = quat_wxyz_to_matrix(obj.quaternion_wxyz), np.asarray(obj.position)
    one, _ = read_ply(scans["data"] / "scans" / scans["single"].record.id / "cloud.ply")
    two, _ = read_ply(tmp_path / "scans" / rec.id / "cloud.ply")
    assert sloped_face_points(one, pos, R) <= 2
    assert sloped_face_points(two, pos, R) >= 20
    # The coverage of the scan counts the second sweep's swept region too: the entry keeps
    # its registration and the range it swept.
    assert rec.sweeps[1]["T_cam0_camk"] is not None and rec.sweeps[1]["swept"] is not None


def test_a_later_sweep_that_does_not_register_keeps_the_first_sweeps_cloud(
    config, driver, asset, tmp_path, monkeypatch
) -> None:
    import server.tasks.multi_sweep as multi_sweep
    from server.pipeline.sweep_fusion import Registration

    def refused(reference_cam0, points_camk, T_cam0_camk, **_):
        return Registration(np.asarray(T_cam0_camk), False, 0.2, 0.0, 5000, 1.0, "moved 200 mm")

    monkeypatch.setattr(multi_sweep, "refine_registration", refused)
    step = VehicleOffset(0.03, -0.02, 0.05)
    params = ScanParams(sweeps=(SweepSpec(VehicleOffset()), SweepSpec(step)))
    task, _ = run_scan(driver, config, asset, params, tmp_path)
    rec = task.record
    assert rec.status == "done", rec.error
    first, second = rec.sweeps
    assert second["reason"] == "not registered: moved 200 mm"
    assert second["points"] == 0 and second["residual_mm"] is None and second["frames"] > 10
    assert first["points"] == rec.points > 3000
    cloud, _ = read_ply(tmp_path / "scans" / rec.id / "cloud.ply")
    assert len(cloud) == rec.points
    assert rec.progress == 1.0


def test_a_record_keeps_its_sweeps_and_an_old_one_loads_without(tmp_path) -> None:
    from server.scans.store import ScanRecord

    rec = ScanRecord(id="x", created_utc="2026-01-01T00:00:00+00:00", coverage="auto")
    rec.sweeps = [
        {
            "frames": 3,
            "points": 2,
            "residual_mm": 0.5,
            "reason": None,
            "vehicle_offset": {"x": 0.1, "y": 0.0, "yaw": 1.0},
        }
    ]
    again = ScanRecord.from_dict(rec.as_dict())
    assert again.coverage == "auto" and again.sweeps == rec.sweeps
    old = rec.as_dict()
    del old["coverage"], old["sweeps"]
    loaded = ScanRecord.from_dict(old)
    assert loaded.coverage == "single" and loaded.sweeps == []

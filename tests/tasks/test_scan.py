"""Full sim scans against ground truth: the cloud lies on the true surfaces, the estimated
camera trajectory matches the true vehicle motion, scans survive a restart, abort keeps the
partial cloud."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.errors import InvalidInputError
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.transforms import yaw_from_rotation
from server.scans import ScanStore
from server.scans.store import read_ply
from server.tasks import ScanParams, ScanTask
from server.tasks.headless import run_sim_scan
from tests.evaluation import TruthSurfaces

# Low resolution and a fast sweep keep a full scan to a few seconds of sim time.
# The method's exact world ("ideal"): the tests check known answers.
FAST = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "ideal",
    "scan.speed": 0.3,
}


@pytest.fixture(scope="module")
def config():
    return load_config().replace(**FAST)


@pytest.fixture(scope="module")
def driver(config):
    with SimDriver(config) as drv:
        yield drv


class TruthRecorder:
    """True camera poses at every frame (read from the sim thread)."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []
        self.first = None

    def __call__(self, driver: SimDriver) -> None:
        truth = driver.truth()
        self.first = self.first or truth
        self.stamps.append(truth.stamp_s)
        self.poses.append(truth.T_world_camera)

    def at(self, stamp_s: float) -> np.ndarray:
        i = int(np.argmin(np.abs(np.asarray(self.stamps) - stamp_s)))
        assert abs(self.stamps[i] - stamp_s) < 1e-6
        return self.poses[i]


@pytest.mark.parametrize("scene", ["amphora", "urchin"])
def test_full_scan_lies_on_the_true_surfaces_and_tracks_the_vehicle(
    scene, config, driver, tmp_path
) -> None:
    truth = TruthRecorder()
    runner = run_sim_scan(config, scene, seed=3, data_dir=tmp_path, driver=driver, on_frame=truth)
    rec = runner.record
    assert rec.status == "done", rec.error
    # The package's sweep, on its sweep joint, under both names of its range.
    assert rec.params is not None and rec.params.as_dict() == {
        "elbow_from": 0.95,
        "elbow_to": 2.0,
        "speed": 0.3,
        "sweep_joint": "Elbow",
        "sweep_from": 0.95,
        "sweep_to": 2.0,
    }
    # The unpaced sim waits for the pipeline: no frame dropped, a few left queued at the end.
    assert 0 <= rec.frames_received - rec.frames <= 3
    assert rec.progress == pytest.approx(1.0)
    points, colors = read_ply(tmp_path / "scans" / rec.id / "cloud.ply")
    assert len(points) == rec.points > 3000
    surfaces = TruthSurfaces(driver.truth())
    dist = surfaces.distance(points)
    assert np.median(dist) < 0.0015
    assert np.percentile(dist, 95) < 0.005
    on_object = surfaces.object_distance(points) < 0.004
    # The stripe really crossed the object (the small urchin takes few stripes at 320x240).
    assert on_object.sum() > {"amphora": 300, "urchin": 12}[scene]
    # The estimated camera motion (0Mt) against the true one.
    T_wc0_est = np.array(rec.T_world_camera)
    T_wc0 = truth.at(rec.started_robot_s)
    np.testing.assert_allclose(T_wc0_est, T_wc0, atol=1e-6)  # exact navigation at scan start
    errors, motion = [], []
    for entry in rec.trajectory[1:]:
        T_true = np.linalg.solve(T_wc0, truth.at(rec.started_robot_s + entry.t_s))
        est = np.array([entry.x, entry.y, entry.z])
        errors.append(np.linalg.norm(est - T_true[:3, 3]))
        motion.append(np.linalg.norm(T_true[:3, 3]))
        assert abs(entry.yaw - yaw_from_rotation(T_true[:3, :3])) < 2e-3
    assert max(motion) > 0.002  # the vehicle did move during the sweep
    assert float(np.sqrt(np.mean(np.square(errors)))) < 0.003
    # Colours go with height.
    order = np.argsort(points[:, 2])
    assert not np.array_equal(colors[order[0]], colors[order[-1]])


def test_abort_keeps_the_partial_cloud_and_scans_survive_a_restart(
    config, driver, tmp_path
) -> None:
    driver.reset(2, "amphora")
    kin = RobotKinematics.from_robot(load_config().robot)
    store = ScanStore(tmp_path)
    runner = ScanTask(driver, kin, config, store, ScanParams(speed=0.1))
    runner.start()
    deadline = time.monotonic() + 120
    while runner.record.points < 300 and time.monotonic() < deadline:
        time.sleep(0.05)
    runner.stop()
    assert runner.join(30)
    rec = runner.record
    assert rec.status == "aborted" and "aborted" in rec.error
    assert 0 < rec.progress < 0.9
    points, _ = read_ply(tmp_path / "scans" / rec.id / "cloud.ply")
    assert len(points) == rec.points > 0
    # The arm holds where the scan ended instead of sweeping on.
    elbow = driver.read_state().joints["Elbow"]
    frame = driver.latest_frame()
    driver.wait_frame(frame.seq + 10, 30)
    assert abs(driver.read_state().joints["Elbow"] - elbow) < 0.01

    # A restart lists the scan again; one cut short while running comes back as failed.
    meta = tmp_path / "scans" / rec.id / "meta.json"
    crashed = json.loads(meta.read_text()) | {
        "id": "20000101T000000-dead",
        "status": "running",
        "error": None,
    }
    (tmp_path / "scans" / crashed["id"]).mkdir()
    (tmp_path / "scans" / crashed["id"] / "meta.json").write_text(json.dumps(crashed))
    again = ScanStore(tmp_path)
    ids = [r.id for r in again.list()]
    assert ids == sorted([rec.id, crashed["id"]])
    assert again.get(rec.id).status == "aborted"
    assert again.get(rec.id).points == rec.points
    assert again.get(crashed["id"]).status == "failed"
    assert "interrupted" in again.get(crashed["id"]).error


def test_bad_sweep_parameters_are_refused(config, driver, tmp_path) -> None:
    kin = RobotKinematics.from_robot(load_config().robot)
    store = ScanStore(tmp_path)
    # Each is named as it was given, with the sweep joint and its range.
    with pytest.raises(
        InvalidInputError,
        match=r"^elbow_from = 3.0 rad is outside the range of the sweep joint 'Elbow', 0..2.153 rad$",
    ):
        ScanTask(driver, kin, config, store, ScanParams(elbow_from=3.0))
    with pytest.raises(InvalidInputError, match=r"^sweep_to = -0.1 rad is outside .* 'Elbow'"):
        ScanTask(driver, kin, config, store, ScanParams(sweep_to=-0.1))
    with pytest.raises(InvalidInputError, match="sweep_from = 1.0 and elbow_from = 1.2 disagree"):
        ScanTask(driver, kin, config, store, ScanParams(sweep_from=1.0, elbow_from=1.2))
    with pytest.raises(InvalidInputError, match="sweep_to = 1.5 and elbow_to = 1.0 disagree"):
        ScanTask(driver, kin, config, store, ScanParams(elbow_to=1.0, sweep_to=1.5))
    with pytest.raises(InvalidInputError, match="sweep_to must be at least 0.05 rad away from"):
        ScanTask(driver, kin, config, store, ScanParams(sweep_from=1.0, sweep_to=1.02))
    with pytest.raises(InvalidInputError, match="speed"):
        ScanTask(driver, kin, config, store, ScanParams(speed=0.0))
    with pytest.raises(Exception, match="roi"):
        ScanTask(driver, kin, config, store, ScanParams(roi=(300, 200, 100, 100)))


def test_the_sweeps_two_names_give_the_same_sweep(config, driver, tmp_path) -> None:
    kin = RobotKinematics.from_robot(load_config().robot)
    store = ScanStore(tmp_path)
    for params in (
        ScanParams(sweep_from=1.2, sweep_to=1.6, speed=0.4),
        ScanParams(elbow_from=1.2, elbow_to=1.6, speed=0.4),
        ScanParams(sweep_from=1.2, elbow_from=1.2, sweep_to=1.6, elbow_to=1.6, speed=0.4),
    ):
        task = ScanTask(driver, kin, config, store, params)  # resolved, not started
        assert (task.sweep_from, task.sweep_to, task.speed) == (1.2, 1.6, 0.4)
        assert task.sweep_joint.name == "Elbow" and task.sweep_joint.unit == "rad"
        assert task.record.params is not None and task.record.params.joint == "Elbow"

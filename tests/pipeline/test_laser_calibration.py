"""Laser self-calibration against known answers: synthetic sweeps of a rippled floor seen
through a laser mounted off its model by a known error, from shoulder angles that differ;
the estimate must recover the error's observable part (the plane's tilt about the laser's y
and z, its offset along x) and refuse sweeps that leave it unobservable."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from server.config import load_config
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.laser_calibration import (
    CalibrationError,
    CalibrationLimits,
    SweepFrame,
    calibrate_laser,
    correction_transform,
)

WIDTH, HEIGHT = 320, 240
FOCAL_PX = (WIDTH / 2) / math.tan(math.radians(30.0))
K = np.array([[FOCAL_PX, 0.0, WIDTH / 2], [0.0, FOCAL_PX, HEIGHT / 2], [0.0, 0.0, 1.0]])
# The mount error: the true laser frame in the modelled one (the sim's convention).
ERROR_ROTATION_DEG = (0.3, 0.42, -0.35)
ERROR_OFFSET_M = (0.0016, -0.0012, 0.0018)
# 15 frames/s at 0.1 rad/s, the package's elbow sweep.
ELBOW_STEP_RAD = 0.1 / 15.0
PEAK_NOISE_PX = 0.2
# (slew, shoulder) of each sweep [rad]: the config's, its offsets from the scan posture's.
_CONFIG = load_config()
_CAL, _SCAN = _CONFIG.calibration, _CONFIG.robot.postures.scan
CONFIGURATIONS = tuple(
    (_SCAN["Slew"] + slew, _SCAN["Shoulder"] + shoulder)
    for slew, shoulder in zip(_CAL.slew_offsets_rad, _CAL.shoulder_offsets_rad, strict=True)
)
# Residuals of about a third of the points, for the tests' time.
FIT_POINTS = 20000


@pytest.fixture(scope="module")
def kin() -> RobotKinematics:
    return RobotKinematics.from_robot(load_config().robot)


def rippled_floor_z(
    x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], z0: float
) -> npt.NDArray[np.float64]:
    """World height [m] of an unknown floor: ripples of 4-10 mm over 9-23 cm."""
    return (
        z0
        + 0.010 * np.sin(2 * np.pi * x / 0.23 + 0.3)
        + 0.006 * np.sin(2 * np.pi * y / 0.17)
        + 0.004 * np.sin(2 * np.pi * (x + y) / 0.09)
    )


def sweeps(
    kin: RobotKinematics, configurations: tuple[tuple[float, float], ...], seed: int = 1
) -> list[SweepFrame]:
    """One elbow sweep per (slew, shoulder) [rad] from a still vehicle 1 m over the floor: per frame
    the true stripe's pinhole peaks (one per image row, `PEAK_NOISE_PX` of noise on the
    column), the modelled laser pose and the camera's (still) motion."""
    rng = np.random.default_rng(seed)
    E = correction_transform(ERROR_ROTATION_DEG, ERROR_OFFSET_M)
    T_wc = kin.T_world_camera(np.zeros(4))
    z0 = float(T_wc[2, 3]) - 1.0
    fan = np.radians(np.linspace(-32.0, 32.0, 1500))
    local = np.stack([np.zeros_like(fan), np.sin(fan), np.cos(fan)])
    frames = []
    for s, (slew, shoulder) in enumerate(configurations):
        for elbow in np.arange(0.95, 2.0, ELBOW_STEP_RAD):
            joints = {"Slew": slew, "Shoulder": shoulder, "Elbow": float(elbow), "JawRotate": 0.0}
            T_model = kin.T_camera_laser(joints)
            T_w_true = T_wc @ T_model @ E
            o, d = T_w_true[:3, 3], (T_w_true[:3, :3] @ local).T
            d = d[d[:, 2] < -0.05]
            t = (o[2] - z0) / -d[:, 2]
            for _ in range(30):  # the ray's first crossing of the ripples
                p = o + t[:, None] * d
                t = t + (p[:, 2] - rippled_floor_z(p[:, 0], p[:, 1], z0)) / -d[:, 2]
            p = o + t[:, None] * d
            p_cam = (np.linalg.inv(T_wc) @ np.c_[p, np.ones(len(p))].T).T[:, :3]
            uv = (K @ (p_cam / p_cam[:, 2:3]).T).T[:, :2]
            uv = uv[np.argsort(uv[:, 1])]
            rows = np.arange(math.ceil(uv[0, 1]), math.floor(uv[-1, 1]) + 1)
            rows = rows[(rows >= 0) & (rows < HEIGHT)].astype(np.float64)
            cols = np.interp(rows, uv[:, 1], uv[:, 0]) + rng.normal(0.0, PEAK_NOISE_PX, len(rows))
            inside = (cols > 0) & (cols < WIDTH - 1)
            if inside.sum() >= 10:
                peaks = np.stack([rows[inside], cols[inside]], axis=1)
                frames.append(SweepFrame(s, peaks, T_model, np.eye(4)))
    return frames


def observable_truth() -> tuple[float, float, float]:
    """The error's plane in the estimate's terms: the normal's tilts (ry, rz) [deg] and the
    plane's offset along it [m] (rx, dy, dz move the plane within itself)."""
    E = correction_transform(ERROR_ROTATION_DEG, ERROR_OFFSET_M)
    n = E[:3, 0]
    return (
        math.degrees(-math.asin(n[2])),
        math.degrees(math.atan2(n[1], n[0])),
        float(n @ E[:3, 3]) / float(n[0]),
    )


def test_the_configurations_recover_a_known_mount_error(kin: RobotKinematics) -> None:
    cal = calibrate_laser(sweeps(kin, CONFIGURATIONS), K, max_points=FIT_POINTS)
    ry, rz, dx = observable_truth()
    # The goal: tilt within 0.05 deg, offset within 0.3 mm.
    assert abs(cal.ry_deg - ry) <= 0.05
    assert abs(cal.rz_deg - rz) <= 0.05
    assert abs(cal.dx_m - dx) <= 0.0003
    # The standard deviations say how far off it is (within 4 of them, and small).
    assert abs(cal.ry_deg - ry) <= 4 * cal.sigma_ry_deg + 0.005
    assert abs(cal.rz_deg - rz) <= 4 * cal.sigma_rz_deg + 0.005
    assert abs(cal.dx_m - dx) <= 4 * cal.sigma_dx_m + 5e-5
    assert 0 < cal.sigma_rz_deg < 0.05 and 0 < cal.sigma_dx_m < 0.0005
    assert cal.rotation_deg[0] == 0.0 and cal.offset_m[1:] == (0.0, 0.0)
    assert 0.0 < cal.residual_mm < 1.5 and cal.points > 5000
    # Applied, the corrected model gives the true plane.
    C = cal.transform()
    E = correction_transform(ERROR_ROTATION_DEG, ERROR_OFFSET_M)
    assert math.degrees(math.acos(min(1.0, float(C[:3, 0] @ E[:3, 0])))) < 0.05


def test_a_sweep_with_a_bias_of_its_own_widens_the_standard_deviations(
    kin: RobotKinematics,
) -> None:
    """One sweep's peaks 0.1 px off to one side (a bias of its own, as a stripe crossing a
    part of the view differently gives on the dive): the fit moves off the truth by more than
    the residuals' scatter says, and the standard deviations (leaving each sweep out in turn)
    still cover the error."""
    frames = sweeps(kin, CONFIGURATIONS)
    biased = [
        replace(f, peaks_px=f.peaks_px + np.array([0.0, 0.1])) if f.sweep == 1 else f
        for f in frames
    ]
    loose = CalibrationLimits(max_sigma_deg=1.0, max_sigma_m=0.01, max_offset_m=0.02)
    clean = calibrate_laser(frames, K, loose, max_points=FIT_POINTS)
    cal = calibrate_laser(biased, K, loose, max_points=FIT_POINTS)
    ry, rz, dx = observable_truth()
    error = np.abs([cal.ry_deg - ry, cal.rz_deg - rz, 1e3 * (cal.dx_m - dx)])
    sigma = np.array([cal.sigma_ry_deg, cal.sigma_rz_deg, 1e3 * cal.sigma_dx_m])
    clean_sigma = np.array([clean.sigma_ry_deg, clean.sigma_rz_deg, 1e3 * clean.sigma_dx_m])
    assert error.max() > 3 * clean_sigma.max()  # the bias moved the fit
    assert np.all(error <= 3 * sigma), (error, sigma)
    assert np.all(sigma > clean_sigma)
    # Under the default limits it is refused, saying the sweeps disagree.
    with pytest.raises(
        CalibrationError, match=r"leaving each sweep out in turn.*disagree with one another"
    ):
        calibrate_laser(biased, K, max_points=FIT_POINTS)


def test_only_cells_that_two_sweeps_light_take_part() -> None:
    from server.pipeline.laser_calibration import MIN_CELL_POINTS, overlap

    cell = 0.01
    # Sweep 0 lights cells (0, 0) and (1, 0), sweep 1 cell (0, 0) and, too thinly, (1, 0).
    a = np.full((MIN_CELL_POINTS, 2), 0.005)
    b = a + [0.01, 0.0]
    view = np.concatenate([a, b, a, b[:1]])
    sweep = np.repeat([0, 0, 1, 1], [len(a), len(b), len(a), 1])
    shared = overlap(view, cell, sweep)
    assert shared.tolist() == [True] * len(a) + [False] * len(b) + [True] * len(a) + [False]
    view[0] = np.nan  # a ray that misses its plane takes no part
    assert not overlap(view, cell, sweep)[0]


def test_sweeps_from_one_configuration_are_refused(kin: RobotKinematics) -> None:
    # The same configuration three times: every correction makes them agree.
    frames = sweeps(kin, ((0.0, 0.2),) * 3)
    with pytest.raises(CalibrationError, match="unobservable"):
        calibrate_laser(frames, K, max_points=FIT_POINTS)
    with pytest.raises(CalibrationError, match="at least 2 sweeps"):
        calibrate_laser([f for f in frames if f.sweep == 0], K)


def test_sweeps_from_a_moving_camera_are_refused(kin: RobotKinematics) -> None:
    # The same sweeps with the floor tracker saying the camera was 12 mm off in the last one:
    # over the 10 mm a still vehicle keeps to, refused before any fit, naming the setting.
    frames = sweeps(kin, CONFIGURATIONS)
    last = max(f.sweep for f in frames)
    moved = np.eye(4)
    moved[:3, 3] = (0.012, 0.0, 0.0)
    frames = [replace(f, T_cam0_camt=moved) if f.sweep == last else f for f in frames]
    with pytest.raises(
        CalibrationError,
        match=r"camera moved 12 mm .*calibration\.max_motion_m = 10 mm.*calibrate landed",
    ):
        calibrate_laser(frames, K, max_points=FIT_POINTS)


def test_a_correction_over_the_limits_is_refused(kin: RobotKinematics) -> None:
    limits = CalibrationLimits(max_rotation_deg=0.2)
    with pytest.raises(CalibrationError, match="max_rotation_deg = 0.2 deg: implausible"):
        calibrate_laser(sweeps(kin, CONFIGURATIONS), K, limits, max_points=FIT_POINTS)


def test_the_kinematics_compose_the_correction_and_the_identity_changes_nothing(
    kin: RobotKinematics,
) -> None:
    joints = {"Slew": 0.1, "Shoulder": 0.3, "Elbow": 1.2, "JawRotate": 0.2}
    k = kin.copy()
    before = k.T_camera_laser(joints)
    assert np.array_equal(before, k.T_camera_laser_model(joints))  # identity: bit for bit
    C = correction_transform((0.0, 0.3, -0.2), (0.001, 0.0, 0.0))
    k.laser_correction = C
    assert np.allclose(k.T_camera_laser(joints), before @ C)
    assert np.array_equal(k.T_camera_laser_model(joints), before)
    assert np.array_equal(k.copy().laser_correction, C)
    # The plane moves by the correction: the normal tilts by its 0.36 deg, the offset by 1 mm.
    n0, n1 = before[:3, 0], k.laser_plane(joints).normal
    assert math.degrees(math.acos(float(n0 @ n1))) == pytest.approx(
        math.degrees(math.acos(math.cos(math.radians(0.3)) * math.cos(math.radians(0.2)))), abs=1e-6
    )


def test_the_calibration_task_refuses_shoulder_angles_that_do_not_differ(
    kin: RobotKinematics,
) -> None:
    from server.errors import InvalidInputError
    from server.tasks.calibration import CalibrationTask, shoulder_joint

    assert shoulder_joint(kin) == "Shoulder"
    config = load_config().replace(
        **{
            "calibration.shoulder_offsets_rad": (0.0, 0.0),
            "calibration.slew_offsets_rad": (0.1, 0.1),
        }
    )
    with pytest.raises(InvalidInputError, match="at least two configurations that differ"):
        CalibrationTask(None, kin, config)  # type: ignore[arg-type]


def test_a_scan_records_its_calibration_and_reprocesses_with_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A scan made with a laser correction carries it in its meta and recording; reprocess
    applies the recorded one (the live cloud back) unless told otherwise; `seagrasp
    calibrate` on two sweeps from one configuration refuses them and changes nothing."""
    from server.cli import main
    from server.drivers.sim import SimDriver
    from server.recording import RECORDING_FILE, ScanRecorder
    from server.recording.reprocess import read_meta, reprocess
    from server.scans import ScanStore
    from server.tasks import ScanTask
    from server.tasks.calibration import CalibrationRecord, CalibrationStore

    config = load_config().replace(
        **{
            "camera.width": 160,
            "camera.height": 120,
            "sim.realtime": False,
            "sim.realism": "ideal",
            # Still: the calibration of the two recordings below takes a still vehicle's.
            "sim.lock_vehicle": True,
            "scan.speed": 0.3,
            "server.viser_port": 0,
        }
    )
    record = CalibrationRecord(status="done", rotation_deg=(0.0, 0.4, -0.3), offset_m=(0.002, 0, 0))
    body = record.as_dict(in_use=True)
    store = ScanStore(tmp_path)
    paths = []
    with SimDriver(config) as driver:
        driver.set_stepped(True)
        for _ in range(2):
            driver.reset(3, "amphora")
            kin = RobotKinematics.from_robot(config.robot)
            kin.laser_correction = correction_transform(record.rotation_deg, record.offset_m)
            runner = ScanTask(driver, kin, config, store)
            runner.record.laser_calibration = body
            runner.recorder = ScanRecorder(
                store.dir(runner.record.id) / RECORDING_FILE, config, driver
            )
            runner.start()
            assert runner.join(300) and runner.record.status == "done", runner.record.error
            paths.append(store.dir(runner.record.id) / RECORDING_FILE)
    live, _ = runner.cloud()
    assert read_meta(paths[-1])["laser_calibration"] == body
    assert store.get(runner.record.id).laser_calibration == body
    again = reprocess(paths[-1])
    # Altitude is a float32 in the recording: the only rounding between live and offline.
    np.testing.assert_allclose(again.points_world, live, rtol=0, atol=1e-6)
    model = reprocess(paths[-1], laser_calibration=None)
    # The correction's 2 mm of plane offset and 0.5 deg of tilt move the floor by millimetres.
    shift_m = abs(float(np.median(model.points_world[:, 2]) - np.median(live[:, 2])))
    assert shift_m > 0.002, shift_m
    # Two sweeps from one configuration: refused, nothing in use, the attempt kept as failed.
    data = tmp_path / "data"
    assert main(["calibrate", *map(str, paths), "--data-dir", str(data)]) == 2
    cal_store = CalibrationStore(data, config.robot.name)
    assert cal_store.in_use() is None
    latest = cal_store.latest()
    assert (
        latest is not None and latest.status == "failed" and "unobservable" in (latest.error or "")
    )


def test_the_calibration_sweeps_recover_the_dive_sims_mount_error() -> None:
    """The task on the dive sim (a still vehicle over the amphora's rippled floor, speckled
    stripe, marine snow): the configured sweeps registered by the floor tracker give the sim's
    true mount error's observable part within the issue's goal."""
    import cv2

    from server.drivers.sim import SimDriver
    from server.tasks.calibration import CalibrationTask

    config = load_config().replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "sim.realism": "dive",
            "sim.lock_vehicle": True,
            # The lock is a landed vehicle: a hold's setpoints would move it.
            "calibration.vehicle": "landed",
            # The default configurations, twice as fast: a shorter test (at 0.15 rad/s the
            # sweeps hold too few points to observe dx, and the fit says so).
            "calibration.speed": 0.1,
            "scan.frame_timeout_s": 30.0,
        }
    )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with SimDriver(config) as driver:
            driver.set_stepped(True)
            driver.reset(3, "amphora")
            error = driver.truth().laser_mount_error
            task = CalibrationTask(driver, RobotKinematics.from_robot(config.robot), config)
            task.start()
            assert task.join(600), "the calibration did not end"
    finally:
        cv2.setNumThreads(threads)
    assert task.record.status == "done", task.record.error
    cal = task.result
    assert cal is not None
    E = correction_transform(error.rotation_deg, error.offset_m)
    n = E[:3, 0]
    ry = math.degrees(-math.asin(n[2]))
    rz = math.degrees(math.atan2(n[1], n[0]))
    dx = float(n @ E[:3, 3]) / float(n[0])
    assert abs(error.rotation_deg[1]) > 0.1 or abs(error.rotation_deg[2]) > 0.1  # a real error
    assert abs(cal.ry_deg - ry) <= 0.05, (cal, ry)
    assert abs(cal.rz_deg - rz) <= 0.05, (cal, rz)
    assert abs(cal.dx_m - dx) <= 0.0003, (cal, dx)
    assert task.record.rotation_deg == (0.0, cal.ry_deg, cal.rz_deg)
    assert task.record.sigma["dx_m"] == cal.sigma_dx_m


def test_reprocess_calibration_argument(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from server.cli import _laser_calibration_arg
    from server.errors import InvalidInputError
    from server.tasks.calibration import CalibrationRecord, CalibrationStore

    assert _laser_calibration_arg(None, None, "arm5e-g500") == "recorded"
    assert _laser_calibration_arg("none", None, "arm5e-g500") is None
    with pytest.raises(InvalidInputError, match="no laser calibration is in use"):
        _laser_calibration_arg("current", str(tmp_path), "arm5e-g500")
    record = CalibrationRecord(status="done", rotation_deg=(0.0, 0.1, 0.2), offset_m=(0.001, 0, 0))
    CalibrationStore(tmp_path, "arm5e-g500").use(record)
    current = _laser_calibration_arg("current", str(tmp_path), "arm5e-g500")
    assert isinstance(current, dict) and current["id"] == record.id
    assert current["rotation_deg"] == [0.0, 0.1, 0.2] and current["offset_m"] == [0.001, 0, 0]
    path = tmp_path / "calibration" / "arm5e-g500" / "laser.json"
    assert _laser_calibration_arg(str(path), None, "x") == current
    (tmp_path / "bad.json").write_text(json.dumps({"status": "done"}))
    with pytest.raises(InvalidInputError, match="not a laser calibration"):
        _laser_calibration_arg(str(tmp_path / "bad.json"), None, "x")

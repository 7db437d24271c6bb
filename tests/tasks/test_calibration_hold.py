"""The calibration sweeps hold a hovering vehicle by the floor tracker while the navigation
drifts: on the ideal sim (level, exact but for the injected drift) the navigation drifts off
the truth at a known velocity, which station keeping on it alone turns into as much true
motion; held by the camera, the vehicle stays where the first sweep began."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.pipeline.kinematics import RobotKinematics
from server.tasks.calibration import CalibrationTask

DRIFT_MPS = (0.004, -0.003, 0.0)


def _calibrate(vehicle: str) -> tuple[float, float, CalibrationTask]:
    """The true camera's displacement [m] over the robot time [s] the vehicle was (or would
    have been) held, from the first sweep's first frame on (the task's start when not held),
    and the task, with `calibration.vehicle` = `vehicle`."""
    config = load_config().replace(
        **{
            "camera.width": 160,
            "camera.height": 120,
            "sim.realtime": False,
            "sim.realism": "ideal",
            "calibration.vehicle": vehicle,
            # Two quick sweeps: the hold, not the fit, is under test.
            "calibration.shoulder_offsets_rad": [-0.15, 0.15],
            "calibration.slew_offsets_rad": [-0.25, 0.25],
            "calibration.speed": 0.3,
            "scan.frame_timeout_s": 30.0,
        }
    )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with SimDriver(config) as driver:
            driver.set_stepped(True)
            driver.reset(5, "amphora")
            t0 = driver.read_state().stamp_s
            start = driver.truth().T_world_camera[:3, 3].copy()
            driver.drift_navigation(DRIFT_MPS)
            task = CalibrationTask(driver, RobotKinematics.from_robot(config.robot), config)
            task.start()
            assert task.join(600), "the calibration did not end"
            end = driver.truth().T_world_camera[:3, 3]
            t_end = driver.read_state().stamp_s
            if task.hold is not None:
                t0 = task.hold.reference_stamp_s
                start = driver.frame_truth(t0).T_world_camera[:3, 3]
    finally:
        cv2.setNumThreads(threads)
    return float(np.linalg.norm(end - start)), t_end - t0, task


@pytest.mark.parametrize("vehicle", ["landed", "hovering"])
def test_the_hold_keeps_the_camera_where_the_sweeps_began(vehicle: str) -> None:
    moved, held_s, task = _calibrate(vehicle)
    drift = math.hypot(*DRIFT_MPS) * held_s
    assert drift > 0.03, f"too short a task to tell: {held_s:.1f} s"
    if vehicle == "landed":
        # No hold: station keeping on the navigation carries the vehicle along its drift.
        assert task.hold is None
        assert moved > 0.7 * drift, (moved, drift)
    else:
        # Held by the camera, through the sweeps and the arm's moves between them: what is
        # left is station keeping's lag behind a setpoint that moves at the drift's 5 mm/s
        # and the arm's reaction on the hull (about 1 cm here, against 5 cm of drift).
        assert task.hold is not None and task.hold.setpoints > 10
        assert moved < 0.4 * drift, (moved, drift)

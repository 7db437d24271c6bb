"""A scan over a marked box on the ideal sim: its sweep is the plan's, and the stripe the scan
sees starts and ends outside the box, crossing all of it at the planned step per frame."""

from __future__ import annotations

import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.errors import InvalidInputError
from server.pipeline.kinematics import RobotKinematics
from server.scans import ScanStore
from server.tasks import ScanParams, ScanTask

# 8 px a frame keeps the sweep to a few seconds of robot time at 320x240.
PX_PER_FRAME = 8.0
CONFIG = {
    "camera.width": 320,
    "camera.height": 240,
    "sim.realtime": False,
    "sim.realism": "ideal",
    "scan.plan_px_per_frame": PX_PER_FRAME,
}
# Around the amphora at seed 3, in pixels of K.
BOX = (110, 60, 140, 120)


@pytest.fixture(scope="module")
def config():
    return load_config().replace(**CONFIG)


@pytest.fixture(scope="module")
def driver(config):
    with SimDriver(config) as drv:
        drv.set_stepped(True)
        yield drv


def test_a_scan_over_a_marked_box_sweeps_the_stripe_across_it(config, driver, tmp_path) -> None:
    driver.reset(3, "amphora")
    kin = RobotKinematics.from_robot(config.robot)
    peaks: list[np.ndarray] = []
    task = ScanTask(
        driver,
        kin,
        config,
        ScanStore(tmp_path),
        ScanParams(roi_object=BOX),
        on_frame=lambda _rec, _frame, result: peaks.append(result.peaks.copy()),
    )
    planned = task.planned_sweep
    rec = task.record
    assert rec.roi_object == list(BOX)
    assert rec.planned_sweeps == [planned.as_dict()] and planned.reason is not None
    assert rec.params is not None
    assert (rec.params.sweep_from, rec.params.sweep_to, rec.params.speed) == (
        planned.sweep_from,
        planned.sweep_to,
        planned.speed,
    )
    task.start()
    assert task.join(300)
    assert rec.status == "done", rec.error
    assert len(peaks) > 20

    x, y, w, h = BOX
    margin = config.scan.plan_margin_px
    # Each frame's stripe on the box's rows [row, col].
    on_rows = [p[(p[:, 0] >= y) & (p[:, 0] <= y + h - 1)] for p in peaks]
    # The first frame's stripe lies the margin to the right of the box, the last one's (if it
    # shows at all) left of it.
    assert len(on_rows[0]) > 0.6 * h
    assert on_rows[0][:, 1].min() > x + w - 1 + margin - 2.0
    assert np.all(on_rows[-1][:, 1] < x)
    # In between it crosses every column of the box, in steps no longer than planned.
    cols = np.unique(np.round(np.concatenate(on_rows)[:, 1]))
    inside = cols[(cols >= x) & (cols <= x + w - 1)]
    assert inside.min() <= x + 1 and inside.max() >= x + w - 2
    assert np.diff(inside).max() <= PX_PER_FRAME + 1.0
    # Its leftmost peak on those rows (the floor's) steps at most the planned px per frame.
    lead = np.array([r[:, 1].min() if len(r) else np.nan for r in on_rows])
    on_box = (lead[:-1] >= x - margin) & (lead[:-1] <= x + w - 1 + margin)
    steps = np.abs(np.diff(lead))[on_box & np.isfinite(np.diff(lead))]
    assert len(steps) > 20
    assert steps.max() <= 1.15 * PX_PER_FRAME
    assert np.median(steps) > 0.3 * PX_PER_FRAME  # not needlessly slow either
    # And the stripe lit every row of the box on the way.
    rows = np.unique(np.round(np.concatenate(on_rows)[:, 0]))
    assert len(rows) >= 0.95 * h


def test_a_scan_without_a_box_has_its_sweep_as_the_plan(config, driver, tmp_path) -> None:
    kin = RobotKinematics.from_robot(config.robot)
    task = ScanTask(driver, kin, config, ScanStore(tmp_path), ScanParams(speed=0.2))
    assert task.record.roi_object is None
    assert task.record.planned_sweeps == [
        {
            "vehicle_offset": {"x": 0.0, "y": 0.0, "yaw": 0.0},
            "sweep_from": 0.95,
            "sweep_to": 2.0,
            "speed": 0.2,
            "reason": None,
        }
    ]
    # A marked box with a given speed and sweep_from: those stay, the other end is planned.
    both = ScanTask(
        driver,
        kin,
        config,
        ScanStore(tmp_path),
        ScanParams(roi_object=BOX, speed=0.2, sweep_from=1.0),
    )
    plan = ScanTask(driver, kin, config, ScanStore(tmp_path), ScanParams(roi_object=BOX))
    assert (both.sweep_from, both.speed) == (1.0, 0.2)
    assert both.sweep_to == plan.planned_sweep.sweep_to
    assert "sweep_from as given" in (both.planned_sweep.reason or "")


def test_a_bad_marked_box_is_refused_by_name(config, driver, tmp_path) -> None:
    kin = RobotKinematics.from_robot(config.robot)
    for box in ((300, 200, 30, 30), (10, 10, 15, 40)):
        with pytest.raises(InvalidInputError, match=r"roi_object \[.*\] must be at least 16x16"):
            ScanTask(driver, kin, config, ScanStore(tmp_path), ScanParams(roi_object=box))
    # The image's lower right corner: no Elbow puts the stripe there.
    with pytest.raises(InvalidInputError, match="no position of the sweep joint 'Elbow'"):
        ScanTask(
            driver, kin, config, ScanStore(tmp_path), ScanParams(roi_object=(280, 220, 30, 20))
        )

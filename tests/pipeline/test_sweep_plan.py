"""The sweep planned over a marked box on the arm5e-g500's ideal geometry, against the stripe
computed by hand: the camera looks straight down, so a level surface Z [m] below it is the
plane z = Z of the optical frame, and the laser plane n . p = n . P0 (the kinematic model's,
`RobotKinematics.laser_plane`) meets it where, at image row v,

    u = cx + fx (n.P0 / Z - n_z - n_y (v - cy) / fy) / n_x.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.config import load_config
from server.errors import InvalidInputError
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.reconstruction import in_laser_fan
from server.pipeline.sweep_plan import PlannedSweep, VehicleOffset, plan_sweep_over_box
from server.tasks.scan import SPEED_RANGE, sweep_joint

WIDTH, HEIGHT = 320, 240
# The ideal sim's camera range to the floor at the start pose (1.35 m hull, 1.02 m camera).
RANGE_M = 1.02


@pytest.fixture(scope="module")
def config():
    return load_config().replace(**{"camera.width": WIDTH, "camera.height": HEIGHT})


@pytest.fixture(scope="module")
def kin(config) -> RobotKinematics:
    return RobotKinematics.from_robot(config.robot)


@pytest.fixture(scope="module")
def K(config) -> np.ndarray:
    cam = config.camera
    return np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fx, cam.cy], [0.0, 0.0, 1.0]])


def _posture(config) -> dict[str, float]:
    return {n: v for n, v in config.robot.postures.scan.items() if n != config.robot.sweep_joint}


def _plan(config, kin, K, box, **scan) -> PlannedSweep:
    cfg = (
        config.scan
        if not scan
        else config.replace(**{f"scan.{k}": v for k, v in scan.items()}).scan
    )
    return plan_sweep_over_box(
        kin,
        K,
        (WIDTH, HEIGHT),
        box,
        RANGE_M,
        _posture(config),
        sweep_joint(kin),
        frame_rate_hz=config.camera.fps,
        cfg=cfg,
        fan_deg=config.laser.fan_deg,
    )


def _column(kin, config, K, elbow: float, depth_m: float, rows: np.ndarray) -> np.ndarray:
    """The stripe's column [px] at `rows` [px] on the level surface `depth_m` below the camera."""
    plane = kin.laser_plane({**_posture(config), "Elbow": elbow})
    n, c = plane.normal, float(plane.normal @ plane.point)
    fx, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    return cx + fx * (c / depth_m - n[2] - n[1] * (rows - cy) / fx) / n[0]


def test_the_camera_looks_straight_down_on_the_ideal_robot(kin) -> None:
    # What the hand formula assumes: the optical z is the world's down at the zero pose.
    R = kin.T_world_camera(np.zeros(4))[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-9)


@pytest.mark.parametrize("height_m", [0.0, 0.3])
def test_the_planned_range_brackets_the_box_by_the_margin(config, kin, K, height_m) -> None:
    x, y, w, h = box = (100, 80, 100, 80)
    margin = config.scan.plan_margin_px
    plan = _plan(config, kin, K, box, plan_object_height_m=height_m)
    # The config's direction (0.95 -> 2.0 rad): the stripe enters from the right.
    assert plan.sweep_from < plan.sweep_to
    assert plan.vehicle_offset == VehicleOffset() and plan.vehicle_offset.is_zero
    # The widened box's rows, on the floor and on the top of a box-high object, where the
    # laser's fan lights them.
    rows = np.linspace(y - margin, y + h - 1 + margin, 400)
    half_fan = math.radians(config.laser.fan_deg) / 2

    def lit_columns(elbow: float) -> np.ndarray:
        T = kin.T_camera_laser({**_posture(config), "Elbow": elbow})
        out = []
        for d in (RANGE_M, RANGE_M - height_m):
            us = _column(kin, config, K, elbow, d, rows)
            pts = np.stack([(us - K[0, 2]) * d / K[0, 0], (rows - K[1, 2]) * d / K[1, 1]], 1)
            lit = in_laser_fan(np.column_stack([pts, np.full(len(rows), d)]), T, half_fan)
            out.append(us[lit])
        return np.concatenate(out)

    first, last = lit_columns(plan.sweep_from), lit_columns(plan.sweep_to)
    assert len(first) > 400 and len(last) > 200
    # The first stripe touches the widened box's right edge and is nowhere inside it; the
    # last touches its left edge.
    assert first.min() == pytest.approx(x + w - 1 + margin, abs=0.1)
    assert last.max() == pytest.approx(x - margin, abs=0.1)
    assert f"rows {y}-{y + h - 1} of the box's {y}-{y + h - 1}" in plan.reason
    assert f"{margin} px outside columns {x}-{x + w - 1}" in plan.reason


def test_a_taller_object_needs_a_longer_sweep(config, kin, K) -> None:
    box = (100, 80, 100, 80)
    floor = _plan(config, kin, K, box, plan_object_height_m=0.0)
    tall = _plan(config, kin, K, box, plan_object_height_m=0.3)
    # Its top shows the stripe to the right of the floor's: it stays on the box for longer.
    assert tall.sweep_from <= floor.sweep_from + 1e-6
    assert tall.sweep_to > floor.sweep_to + 0.05


def test_the_speed_steps_the_stripe_by_px_per_frame(config, kin, K) -> None:
    x, y, w, h = box = (100, 80, 100, 80)
    margin, fps = config.scan.plan_margin_px, config.camera.fps
    plan = _plan(config, kin, K, box)
    # The stripe's step per frame over the range, where it is on the widened box.
    rows = np.array([y - margin, y + h - 1 + margin], dtype=np.float64)
    elbows = np.linspace(plan.sweep_from, plan.sweep_to, 2001)
    dq = elbows[1] - elbows[0]
    worst = 0.0
    for d in (RANGE_M, RANGE_M - 0.3):
        cols = np.array([_column(kin, config, K, e, d, rows) for e in elbows])
        on_box = (cols[:-1] >= x - margin) & (cols[:-1] <= x + w - 1 + margin)
        steps = np.abs(np.diff(cols, axis=0))[on_box]
        worst = max(worst, float(steps.max()))
    px_per_frame = worst / dq * plan.speed / fps
    assert px_per_frame == pytest.approx(config.scan.plan_px_per_frame, rel=0.02)
    assert SPEED_RANGE[0] < plan.speed < 0.5
    assert f"at most {config.scan.plan_px_per_frame:.1f} px a frame at 15 fps" in plan.reason
    # Twice the step: twice the speed.
    faster = _plan(config, kin, K, box, plan_px_per_frame=2 * config.scan.plan_px_per_frame)
    assert faster.speed == pytest.approx(2 * plan.speed, rel=1e-6)


def test_the_speed_keeps_to_the_scan_and_joint_limits(config, kin, K) -> None:
    box = (100, 80, 100, 80)
    fast = _plan(config, kin, K, box, plan_px_per_frame=50.0)
    assert fast.speed == config.robot.max_speed["Elbow"] == 0.5
    assert "the fastest the joint takes, 0.5 rad/s" in fast.reason
    slow = _plan(config, kin, K, box, plan_px_per_frame=0.01)
    assert slow.speed == SPEED_RANGE[0]
    assert "the slowest sweep" in slow.reason


def test_a_box_out_of_the_stripes_reach_is_refused(config, kin, K) -> None:
    # The image's lower right corner: the camera sits off the laser, whose fan lights that
    # part of the image on no surface from the floor to 0.3 m above it, at any Elbow.
    x, y, w, h = box = (280, 220, 30, 20)
    margin = config.scan.plan_margin_px
    rows = np.linspace(y - margin, HEIGHT - 1, 50)
    half_fan = math.radians(config.laser.fan_deg) / 2
    lo, hi = sweep_joint(kin).limits
    lit_on_box = 0
    for elbow in np.linspace(lo, hi, 400):
        T = kin.T_camera_laser({**_posture(config), "Elbow": elbow})
        for d in np.linspace(RANGE_M, RANGE_M - 0.3, 7):
            us = _column(kin, config, K, elbow, d, rows)
            pts = np.column_stack(
                [(us - K[0, 2]) * d / K[0, 0], (rows - K[1, 2]) * d / K[1, 1], np.full(50, d)]
            )
            on_box = (us >= x - margin) & (us <= WIDTH - 1)
            lit_on_box += int(np.sum(in_laser_fan(pts, T, half_fan) & on_box))
    assert lit_on_box == 0
    with pytest.raises(InvalidInputError, match="no position of the sweep joint 'Elbow'"):
        _plan(config, kin, K, box)


@pytest.mark.parametrize("box", [(300, 200, 30, 30), (10, 10, 8, 40), (-1, 10, 40, 40)])
def test_a_box_not_inside_the_image_is_refused_by_name(config, kin, K, box) -> None:
    with pytest.raises(InvalidInputError, match=r"roi_object .* at least 16x16 px inside"):
        _plan(config, kin, K, box)


def test_the_planned_sweep_json() -> None:
    sweep = PlannedSweep(VehicleOffset(0.1, -0.2, 0.5), 1.0, 1.5, 0.1, "why")
    assert sweep.as_dict() == {
        "vehicle_offset": {"x": 0.1, "y": -0.2, "yaw": 0.5},
        "sweep_from": 1.0,
        "sweep_to": 1.5,
        "speed": 0.1,
        "reason": "why",
    }
    assert not sweep.vehicle_offset.is_zero

"""The dive's vehicle against known answers: its free roll and pitch (REP 103, righted after an
arm motion), the navigation's drift (exact at reset, a random walk growing as sqrt(t), the same
for the same seed), the DVL's beams, noise and outliers, and the ideal profile left exact."""

from __future__ import annotations

import math
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from server.api.models import State
from server.config import Config, load_config
from server.drivers.sim import SimDriver
from server.drivers.sim.config import NavigationConfig
from server.drivers.sim.dvl import Dvl
from server.drivers.sim.navigation import Navigation
from server.drivers.sim.scene import VEHICLE_PITCH_JOINT, VEHICLE_ROLL_JOINT, build_scene
from server.pipeline.pose import Pose
from server.ros import _codec as codec

SMALL = {
    "camera.width": 160,
    "camera.height": 120,
    "camera.fps": 10.0,
    "sim.realtime": False,
    "sim.realism": "ideal",
}
DIVE = {**SMALL, "sim.realism": "dive"}


# --- navigation, as a unit -------------------------------------------------------------------


def test_navigation_is_exact_at_reset_and_its_walk_grows_as_the_square_root_of_time() -> None:
    cfg = NavigationConfig()
    truth = Pose(1.0, -2.0, 1.3, 0.4, roll=0.01, pitch=-0.02)
    navs = [Navigation(cfg, seed, enabled=True) for seed in range(400)]
    assert all(n.estimate(0.0, truth) == truth for n in navs)
    walk = {}
    for t in (15.0, 60.0):
        errors = np.array([_error(n.estimate(t, truth), truth) for n in navs])
        walk[t] = np.array([n.walk for n in navs])
        # The random walk alone: 3 cm per horizontal axis and 0.5 deg of yaw at 60 s, half of
        # that at 15 s (sqrt growth).
        scale = math.sqrt(t / 60.0)
        np.testing.assert_allclose(walk[t][:, :2].std(axis=0), 0.03 * scale, rtol=0.12)
        assert walk[t][:, 2].std() == pytest.approx(math.radians(0.5) * scale, rel=0.12)
        # The whole error: walk, bias (0.2 mm/s for t seconds) and white noise (5 mm, 0.2 deg)
        # in quadrature; z is the depth sensor's white noise, roll and pitch the IMU's 0.1 deg.
        horizontal = math.sqrt((0.03 * scale) ** 2 + (0.0002 * t) ** 2 + 0.005**2)
        np.testing.assert_allclose(errors[:, :2].std(axis=0), horizontal, rtol=0.12)
        assert errors[:, 2].std() == pytest.approx(0.005, rel=0.12)
        yaw = math.radians(math.hypot(0.5 * scale, 0.2))
        assert errors[:, 5].std() == pytest.approx(yaw, rel=0.12)
        np.testing.assert_allclose(errors[:, 3:5].std(axis=0), math.radians(0.1), rtol=0.12)
    # The walk is one process: its steps after 15 s are independent of its value at 15 s.
    later = walk[60.0][:, 0] - walk[15.0][:, 0]
    assert abs(np.corrcoef(walk[15.0][:, 0], later)[0, 1]) < 0.15


def test_navigation_holds_its_error_between_updates_and_follows_the_truth() -> None:
    nav = Navigation(NavigationConfig(), seed=3, enabled=True)
    a = nav.estimate(0.05, Pose(0.0, 0.0, 1.0, 0.0))  # the first update (20 Hz)
    b = nav.estimate(0.0999, Pose(0.2, 0.1, 1.0, 0.3))  # before the next: same error
    assert _error(b, Pose(0.2, 0.1, 1.0, 0.3)) == pytest.approx(_error(a, Pose(0.0, 0.0, 1.0, 0.0)))
    assert nav.estimate(0.0999, Pose(0.2, 0.1, 1.0, 0.3)) == b  # asked twice: the same
    c = nav.estimate(0.1, Pose(0.2, 0.1, 1.0, 0.3))
    assert c != b and nav.updates == 2


def test_navigation_velocity_bias_integrates_through_the_heading() -> None:
    cfg = NavigationConfig(white_position_m=0.0, walk_position_m_per_min=0.0)
    heading = 0.7
    nav = Navigation(cfg, seed=5, enabled=True)
    est = nav.estimate(40.0, Pose(0.0, 0.0, 1.0, heading))
    bx, by = nav.velocity_bias_mps
    c, s = math.cos(heading), math.sin(heading)
    assert (est.x, est.y) == pytest.approx((40.0 * (c * bx - s * by), 40.0 * (s * bx + c * by)))
    assert math.hypot(bx, by) > 0.0


def test_navigation_is_the_same_for_the_same_seed_and_off_in_ideal() -> None:
    motion = [(0.01 * k, Pose(0.001 * k, 0.0, 1.0, 0.002 * k)) for k in range(3000)]

    def run(seed: int) -> list[Pose]:
        nav = Navigation(NavigationConfig(), seed, enabled=True)
        return [nav.estimate(t, p) for t, p in motion]

    assert run(7) == run(7)
    assert run(7) != run(8)
    ideal = Navigation(NavigationConfig(), 7, enabled=False)
    assert all(ideal.estimate(t, p) is p for t, p in motion)


def _error(estimate: Pose, truth: Pose) -> tuple[float, ...]:
    """(x, y, z, roll, pitch, yaw) of estimate minus truth [m, rad]."""
    e, t = estimate.as_dict(), truth.as_dict()
    return tuple(e[k] - t[k] for k in ("x", "y", "z", "roll", "pitch", "yaw"))


# --- the DVL, as a unit ----------------------------------------------------------------------

# A vehicle body (free to pose) with a hull the beams must not see, the DVL site looking down,
# a box right under the site and one under the first beam (azimuth 45 deg) at 1 m altitude.
DVL_WORLD = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <geom name="under_site" type="box" pos="0 0 0.1" size="0.1 0.1 0.1"/>
    <geom name="under_beam" type="box" pos="0.33 0.33 0.1" size="0.1 0.1 0.1"/>
    <body name="vehicle">
      <freejoint/>
      <geom type="box" size="0.4 0.4 0.1" pos="0 0 0.15"/>
      <site name="dvl" quat="0 1 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


def _dvl_world(
    config: Config, pose: Pose, boxes: bool = False
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(DVL_WORLD)
    if not boxes:
        for name in ("under_site", "under_beam"):
            m.geom_pos[m.geom(name).id] = (0.0, 0.0, -1.0)  # below the floor, out of the way
    d = mujoco.MjData(m)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, pose.rotation().ravel())
    d.qpos[:7] = [pose.x, pose.y, pose.z, *q]
    mujoco.mj_forward(m, d)
    return m, d


def _dive(**keys: float) -> Config:
    return load_config().replace(**{"sim.realism": "dive", **keys})


def test_dvl_beams_are_at_the_beam_angle_and_give_the_height_over_a_flat_floor() -> None:
    config = _dive(**{"sim.dvl.noise_m": 0.0, "sim.dvl.outlier_fraction": 0.0})
    pose = Pose(0.3, -0.2, 1.2, 0.5, roll=math.radians(4.0), pitch=math.radians(-3.0))
    m, d = _dvl_world(config, pose)
    dvl = Dvl(m, config, seed=0)
    R_site = d.site_xmat[dvl.site].reshape(3, 3)
    beams = dvl.beams_world(d) @ R_site  # back in the site's frame
    angles = np.degrees(np.arccos(beams[:, 2]))
    np.testing.assert_allclose(angles, config.sim.dvl.beam_angle_deg, atol=1e-9)
    azimuths = np.degrees(np.arctan2(beams[:, 1], beams[:, 0])) % 360.0
    np.testing.assert_allclose(azimuths, [45.0, 135.0, 225.0, 315.0], atol=1e-9)
    # Tilted, every beam's vertical component still reaches the plane z = 0: the site height.
    assert dvl.altitude(d) == pytest.approx(d.site_xpos[dvl.site][2], abs=1e-9)
    ideal = Dvl(m, load_config().replace(**{"sim.realism": "ideal"}), seed=0)
    assert ideal.altitude(d) == pytest.approx(d.site_xpos[dvl.site][2], abs=1e-12)


def test_dvl_sees_the_object_under_a_beam_and_the_ideal_ray_sees_only_the_floor() -> None:
    config = _dive(**{"sim.dvl.noise_m": 0.0, "sim.dvl.outlier_fraction": 0.0})
    m, d = _dvl_world(config, Pose(0.0, 0.0, 1.0, 0.0), boxes=True)
    # The first beam meets the 0.2 m box under it: (1 + 1 + 1 + 0.8) / 4.
    assert Dvl(m, config, seed=0).altitude(d) == pytest.approx(0.95, abs=1e-9)
    assert Dvl(m, load_config().replace(**{"sim.realism": "ideal"}), seed=0).altitude(
        d
    ) == pytest.approx(1.0, abs=1e-12)
    # Nothing within range: no altitude.
    short = _dive(**{"sim.dvl.max_range_m": 0.5})
    assert Dvl(m, short, seed=0).altitude(d) is None


def test_dvl_noise_outliers_and_rate() -> None:
    config = _dive()
    cfg = config.sim.dvl
    m, d = _dvl_world(config, Pose(0.0, 0.0, 1.0, 0.0))
    dvl = Dvl(m, config, seed=2)
    samples = []
    for k in range(4000):
        d.time = k / cfg.rate_hz
        value = dvl.altitude(d)
        d.time = (k + 0.5) / cfg.rate_hz  # between samples the reading holds
        assert dvl.altitude(d) == value
        samples.append(value)
    err = np.array(samples, dtype=np.float64) - 1.0
    # The average of 4 beams, each with 1 cm of range noise along 25 deg from vertical.
    sigma = cfg.noise_m * math.cos(math.radians(cfg.beam_angle_deg)) / 2.0
    wild = np.abs(err) > 6 * sigma
    assert err[~wild].std() == pytest.approx(sigma, rel=0.08)
    assert abs(err[~wild].mean()) < 3 * sigma / math.sqrt((~wild).sum())
    # About 1 % of samples are spurious (a few of those land near the truth by chance).
    assert wild.sum() == pytest.approx(cfg.outlier_fraction * len(err), abs=20)
    again = Dvl(m, config, seed=2)
    d.time = 0.0
    assert again.altitude(d) == samples[0]


# --- the 6-DOF vehicle in the scene ----------------------------------------------------------


def test_dive_vehicle_turns_as_rep_103_and_ideal_has_no_tilt() -> None:
    config = load_config().replace(**DIVE)
    m = build_scene(config, seed=1, scene="urchin").model
    d = mujoco.MjData(m)
    pose = Pose(0.3, -0.2, 1.1, 0.7, roll=-0.3, pitch=0.2)
    values = {"vehicle_x": 0.3, "vehicle_y": -0.2, "vehicle_z": 1.1, "vehicle_yaw": 0.7}
    values |= {VEHICLE_PITCH_JOINT: 0.2, VEHICLE_ROLL_JOINT: -0.3}
    for name, value in values.items():
        d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(m, d)
    body = m.site_bodyid[m.site(config.robot.sites.thrusters).id]
    np.testing.assert_allclose(d.xmat[body].reshape(3, 3), pose.rotation(), atol=1e-12)
    np.testing.assert_allclose(d.xpos[body], [0.3, -0.2, 1.1], atol=1e-12)
    ideal = build_scene(load_config().replace(**SMALL), seed=1, scene="urchin").model
    for name in (VEHICLE_PITCH_JOINT, VEHICLE_ROLL_JOINT):
        assert mujoco.mj_name2id(ideal, mujoco.mjtObj.mjOBJ_JOINT, name) == -1


def test_a_tilted_odometry_message_round_trips_in_ned() -> None:
    pose = Pose(1.0, 2.0, -3.0, 0.4, roll=math.radians(2.0), pitch=math.radians(-1.5))
    data = codec.encode_odometry(1.5, pose, np.zeros(3), np.zeros(3), "ned", "world", "base")
    back = codec.decode_odometry(data, "ned").value
    for key, value in pose.as_dict().items():
        assert getattr(back, key) == pytest.approx(value, abs=1e-12)


# --- in the sim ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dive() -> Iterator[SimDriver]:
    with SimDriver(load_config().replace(**DIVE)) as drv:
        drv.set_stepped(True)
        yield drv


def _frames(driver: SimDriver, seconds: float) -> Iterator[None]:
    """Step the (stepped) sim frame by frame for `seconds` of robot time."""
    frame = driver.latest_frame()
    assert frame is not None
    end = frame.stamp_s + seconds
    while frame.stamp_s < end:
        frame = driver.wait_frame(frame.seq, timeout_s=30)
        assert frame is not None
        yield


def test_an_arm_motion_tilts_the_vehicle_by_degrees_and_it_rights_itself(
    dive: SimDriver,
) -> None:
    dive.reset(seed=0, scene="urchin")
    list(_frames(dive, 2.0))
    shoulder = dive.config.robot.arm_joints[1]
    dive.send_joint_targets({shoulder: dive.read_state().joints[shoulder] + 1.0})
    tilt_deg, imu_error_deg = [], []
    for _ in _frames(dive, 8.0):
        truth, state = dive.truth(), dive.read_state()
        assert state.stamp_s == truth.stamp_s
        tilt_deg.append(math.degrees(math.hypot(truth.vehicle.roll, truth.vehicle.pitch)))
        imu_error_deg += [
            math.degrees(state.vehicle.roll - truth.vehicle.roll),
            math.degrees(state.vehicle.pitch - truth.vehicle.pitch),
        ]
    tilt = np.array(tilt_deg)
    assert 1.0 <= tilt.max() <= 3.0
    assert tilt[-10:].max() < 0.3 * tilt.max()  # back toward level within seconds
    assert np.std(imu_error_deg) == pytest.approx(0.1, rel=0.3)  # the IMU's noise
    # /api/state carries the IMU's roll and pitch.
    api = State.of(dive).vehicle
    state = dive.read_state()
    assert (api.roll, api.pitch) == (state.vehicle.roll, state.vehicle.pitch)


def test_station_keeping_holds_the_drifting_estimate_not_the_truth(dive: SimDriver) -> None:
    dive.reset(seed=0, scene="urchin")
    truth = dive.truth()
    assert truth.navigation == truth.vehicle  # exact at reset
    start = truth.vehicle
    estimate, true = [], []
    for _ in _frames(dive, 30.0):
        t = dive.truth()
        if t.stamp_s > 27.0:
            estimate.append((t.navigation.x - start.x, t.navigation.y - start.y))
            true.append((t.vehicle.x - start.x, t.vehicle.y - start.y))
    est_offset = np.linalg.norm(np.mean(estimate, axis=0))
    true_offset = np.linalg.norm(np.mean(true, axis=0))
    error = np.array(estimate) - np.array(true)
    # After 30 s the navigation is off by centimetres (walk ~2 cm, bias, 5 mm white noise)...
    assert 0.005 < np.linalg.norm(error.mean(axis=0)) < 0.1
    assert 0.003 < error.std(axis=0).mean() < 0.008
    # ...and the vehicle holds its estimate at the setpoint, so the truth is off by that error.
    assert est_offset < 0.6 * true_offset


def test_the_same_seed_gives_the_same_navigation_and_altitude(dive: SimDriver) -> None:
    def run(seed: int) -> list[tuple[Pose, float | None]]:
        dive.reset(seed=seed, scene="urchin")
        out = []
        for _ in _frames(dive, 3.0):
            state = dive.read_state()
            out.append((state.vehicle, state.altitude_m))
        return out

    first = run(4)
    assert run(4) == first
    assert run(5) != first


def test_the_dvl_reads_the_height_over_the_floor_under_its_beams(dive: SimDriver) -> None:
    dive.reset(seed=0, scene="urchin")
    dvl = Dvl(dive.model, dive.config, seed=0)  # its beam geometry, on the sim's model
    floor = dive.truth().floor
    readings, expected = [], []
    for _ in _frames(dive, 4.0):
        d = dive.data  # held: the stepped sim waits for the next frame to be asked for
        p = d.site_xpos[dvl.site].copy()
        vertical = []
        for u in dvl.beams_world(d):
            # Where the beam meets the true floor (fixed point: the relief's slopes are small).
            t = p[2] / -u[2]
            for _ in range(30):
                q = p + t * u
                t = (p[2] - float(floor.height_at(q[0], q[1]))) / -u[2]
            vertical.append(t * -u[2])
        readings.append(dive.read_state().altitude_m)
        expected.append(np.mean(vertical))
    err = np.array(readings, dtype=np.float64) - np.array(expected)
    cfg = dive.config.sim.dvl
    sigma = cfg.noise_m * math.cos(math.radians(cfg.beam_angle_deg)) / 2.0
    ok = np.abs(err) < 6 * sigma  # an outlier may be among them
    assert ok.mean() > 0.9
    assert abs(err[ok].mean()) < 3e-3
    assert 0.5 * sigma < err[ok].std() < 2.0 * sigma
    # A new sample every 0.2 s, held between.
    assert len(set(readings)) == pytest.approx(4.0 * cfg.rate_hz, abs=3)


def test_ideal_navigation_is_the_truth_and_the_altitude_exact() -> None:
    with SimDriver(load_config().replace(**SMALL)) as ideal:
        ideal.set_stepped(True)
        ideal.reset(seed=0, scene="amphora")
        site = ideal.model.site(ideal.config.robot.sites.dvl).id
        ideal.send_joint_targets({"Shoulder": 1.0, "Slew": 0.8})
        for _ in _frames(ideal, 3.0):
            state, truth = ideal.read_state(), ideal.truth()
            assert state.vehicle == truth.vehicle == truth.navigation
            assert (truth.vehicle.roll, truth.vehicle.pitch) == (0.0, 0.0)
            # One ray straight down to the floor plane z = 0, past the arm and the object.
            assert state.altitude_m == pytest.approx(ideal.data.site_xpos[site][2], abs=1e-12)

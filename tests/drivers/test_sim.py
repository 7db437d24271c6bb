"""The simulated robot against its own ground truth: camera geometry, laser stripe, determinism,
drift and station keeping, and pinocchio's kinematics against MuJoCo's."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from server.config import load_config
from server.drivers.sim import SimDriver
from server.drivers.sim.render import CameraRenderer, T_world_site
from server.drivers.sim.scene import build_scene
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.pose import Pose
from tests.drivers.packages import renamed_package

# The method's exact world ("ideal"): the tests check known answers.
SMALL = {"camera.width": 320, "camera.height": 240, "sim.realtime": False, "sim.realism": "ideal"}


@pytest.fixture(scope="module")
def kin() -> RobotKinematics:
    return RobotKinematics.from_robot(load_config().robot)


def _posed(config, scene: str, joints: dict[str, float]):
    built = build_scene(config, seed=1, scene=scene)
    m = built.model
    d = mujoco.MjData(m)
    for i, v in enumerate(("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")):
        d.qpos[m.joint(v).qposadr[0]] = config.sim.start_pose[i]
    for name, q in joints.items():
        d.qpos[m.joint(name).qposadr[0]] = q
    mujoco.mj_forward(m, d)
    return m, d


def _backproject(depth, rows, cols, cfg):
    z = depth[rows, cols].astype(np.float64)
    return np.stack([(cols - cfg.cx) / cfg.fx * z, (rows - cfg.cy) / cfg.fy * z, z], axis=1)


@pytest.mark.parametrize("scene", ["amphora", "urchin"])
def test_stripe_pixels_lie_on_the_laser_plane_from_kinematics(
    scene: str, kin: RobotKinematics
) -> None:
    config = load_config().replace(**SMALL, **{"sim.water.noise_sigma": 0.0})
    joints = {"Slew": 0.0, "Shoulder": 0.2, "Elbow": 1.55, "JawRotate": 0.0, "JawOpening": 0.0}
    m, d = _posed(config, scene, joints)
    lit = CameraRenderer(m, config, seed=1).render(d)
    dark = CameraRenderer(m, config.replace(**{"sim.laser.power": 0.0}), seed=1).render(d)
    added = lit.rgb.astype(int) - dark.rgb.astype(int)
    # Stripe pixels: clearly more green, by at least a third of the stripe's peak.
    green = added[..., 1]
    rows, cols = np.nonzero(green > 0.33 * green.max())
    assert green.max() > 60
    assert rows.size > 0.5 * config.camera.height  # the stripe crosses most rows
    points = _backproject(lit.depth_m, rows, cols, config.camera)
    plane = kin.laser_plane(joints)
    dist = (points - plane.point) @ plane.normal
    sigma = config.sim.laser.sheet_sigma_m
    # A third of the peak is within 1.5 sigma of the sheet's centre.
    assert np.abs(dist).max() < 1.6 * sigma
    assert abs(np.median(dist)) < 0.3 * sigma


def test_depth_buffer_and_camera_model_put_the_floor_at_z0(kin: RobotKinematics) -> None:
    config = load_config().replace(**SMALL)
    joints = {"Shoulder": 0.2, "Elbow": 0.95}
    m, d = _posed(config, "amphora", joints)
    frame = CameraRenderer(m, config, seed=1).render(d)
    T_wc = T_world_site(m, d, config.robot.sites.camera)
    np.testing.assert_allclose(T_wc, kin.T_world_camera(config.sim.start_pose), atol=1e-9)
    # The top-left corner region sees bare floor (object and arm are elsewhere).
    rows, cols = np.mgrid[0:40, 0:60]
    p_cam = _backproject(frame.depth_m, rows.ravel(), cols.ravel(), config.camera)
    p_world = p_cam @ T_wc[:3, :3].T + T_wc[:3, 3]
    np.testing.assert_allclose(p_world[:, 2], 0.0, atol=2e-3)


def test_pinocchio_frames_match_mujoco_sites(kin: RobotKinematics) -> None:
    config = load_config().replace(**SMALL)
    rng = np.random.default_rng(7)
    m, d = _posed(config, "amphora", {})
    names = ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening")
    sites = config.robot.sites
    for _ in range(20):
        vehicle = rng.uniform([-1, -1, 0.5, -math.pi], [1, 1, 2, math.pi])
        joints = {n: float(rng.uniform(*m.jnt_range[m.joint(n).id])) for n in names}
        for i, v in enumerate(("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")):
            d.qpos[m.joint(v).qposadr[0]] = vehicle[i]
        for n, q in joints.items():
            d.qpos[m.joint(n).qposadr[0]] = q
        d.qpos[m.joint("JawMimic").qposadr[0]] = joints["JawOpening"]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        poses = kin.frame_poses(kin.configuration(vehicle, joints))
        for site in (sites.camera, sites.laser, sites.hand):
            np.testing.assert_allclose(poses[site], T_world_site(m, d, site), atol=1e-9)
        # The camera the sim renders from is the camera site turned by pi about x.
        cam = m.camera("seagrasp_camera").id
        R_cam = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        np.testing.assert_allclose(R_cam, poses[sites.camera][:3, :3], atol=1e-9)
        np.testing.assert_allclose(d.cam_xpos[cam], poses[sites.camera][:3, 3], atol=1e-9)


@pytest.fixture(scope="module")
def driver():
    with SimDriver(load_config().replace(**SMALL)) as drv:
        yield drv


def test_reset_with_the_same_seed_gives_the_same_frames(driver: SimDriver) -> None:
    first = driver.reset(seed=3, scene="urchin")
    later = driver.wait_frame(first.seq + 5, timeout_s=30)
    again = driver.reset(seed=3, scene="urchin")
    again_later = driver.wait_frame(again.seq + 5, timeout_s=30)
    other = driver.reset(seed=4, scene="urchin")
    assert np.array_equal(first.rgb, again.rgb)
    assert later.seq - first.seq == again_later.seq - again.seq
    assert np.array_equal(later.rgb, again_later.rgb)
    assert not np.array_equal(first.rgb, other.rgb)
    truth = driver.truth()
    assert truth.objects[0].name == "urchin"


def _run_for(driver: SimDriver, seconds: float) -> None:
    start = driver.read_state().stamp_s
    frame = driver.latest_frame()
    while driver.read_state().stamp_s < start + seconds:
        frame = driver.wait_frame(frame.seq, timeout_s=30)
        assert frame is not None


def test_vehicle_drifts_under_current_and_holds_station_when_asked(driver: SimDriver) -> None:
    driver.reset(seed=0, scene="amphora")
    start = driver.truth().vehicle
    driver.set_station_keeping(False)
    _run_for(driver, 8.0)
    drifted = driver.truth().vehicle
    moved, _ = drifted.distance_to(start)
    assert moved > 0.02  # the current carries a floating vehicle away
    # Station keeping brings it back to the setpoint and holds it there.
    driver.set_station_keeping(True)
    driver.send_vehicle_setpoint(start)
    _run_for(driver, 25.0)
    held, dyaw = driver.truth().vehicle.distance_to(start)
    assert held < 0.01 and dyaw < 0.01
    # A push moves it, and it comes back.
    driver.disturb((60.0, -40.0, 0.0), 8.0, 1.0)
    _run_for(driver, 1.5)
    pushed, pushed_yaw = driver.truth().vehicle.distance_to(start)
    assert pushed > 0.01 and pushed_yaw > 0.005
    _run_for(driver, 30.0)
    back, back_yaw = driver.truth().vehicle.distance_to(start)
    # Soft gains under a gusty current: back within a centimetre and a half.
    assert back < 0.015 and back_yaw < 0.01


def test_navigation_is_the_true_pose_and_altitude_is_the_floor_range(
    driver: SimDriver, kin: RobotKinematics
) -> None:
    driver.reset(seed=0, scene="amphora")
    state = driver.read_state()
    truth = driver.truth()
    assert state.vehicle == truth.vehicle or state.vehicle.distance_to(truth.vehicle)[0] < 1e-3
    # The altitude is the DVL site's height over the (flat) floor.
    v = truth.vehicle
    dvl = driver.config.robot.sites.dvl
    q = kin.configuration([v.x, v.y, v.z, v.yaw], state.joints)
    assert state.altitude_m == pytest.approx(kin.named_poses(q, (dvl,))[dvl][2, 3], abs=2e-3)


def test_arm_moves_at_the_commanded_speed_and_respects_limits(driver: SimDriver) -> None:
    driver.reset(seed=0, scene="amphora")
    sent = driver.send_joint_targets({"Elbow": 9.0}, {"Elbow": 0.2})
    assert sent["Elbow"] == pytest.approx(2.153)
    q0 = driver.read_state()
    _run_for(driver, 2.0)
    q1 = driver.read_state()
    speed = (q1.joints["Elbow"] - q0.joints["Elbow"]) / (q1.stamp_s - q0.stamp_s)
    assert speed == pytest.approx(0.2, rel=0.1)
    with pytest.raises(Exception, match="allowed Slew"):
        driver.send_joint_targets({"Wrist": 0.0})


def test_vehicle_setpoint_moves_the_vehicle(driver: SimDriver) -> None:
    driver.reset(seed=0, scene="amphora")
    x, y, z, yaw = driver.config.sim.start_pose
    goal = Pose(x + 0.1, y - 0.05, z - 0.05, yaw + 0.1)
    driver.send_vehicle_setpoint(goal)
    _run_for(driver, 25.0)
    d, dyaw = driver.truth().vehicle.distance_to(goal)
    assert d < 0.01 and dyaw < 0.01


def test_the_sim_is_the_configs_robot_its_joints_exactly(tmp_path: Path) -> None:
    renamed_package(tmp_path)
    config = load_config(robot="renamed-arm", robot_dirs=[tmp_path]).replace(**SMALL)
    names = config.robot.joint_names
    assert names == ("base_yaw", "upper_pitch", "fore_pitch", "wrist_roll", "grip")
    with SimDriver(config) as drv:
        frame = drv.wait_frame(0, timeout_s=60)
        assert frame is not None
        state = drv.read_state()
        # Exactly the package's joints, in its order, at its start posture.
        assert tuple(state.joints) == names
        assert tuple(state.joint_velocities) == tuple(state.joint_efforts) == names
        start = config.robot.postures.start
        for name in names:
            assert state.joints[name] == pytest.approx(start[name], abs=0.02)
        # The mimic finger follows the jaw from the start (the MJCF's joint equality).
        m, d = drv.model, drv.data
        mimic = d.qpos[m.joint("grip_follower").qposadr[0]]
        assert mimic == pytest.approx(state.joints["grip"], abs=0.02) and mimic > 0.3
        assert drv.joint_limits.keys() == set(names)
        with pytest.raises(Exception, match="unknown joint 'Elbow': allowed base_yaw, upper_pitch"):
            drv.send_joint_targets({"Elbow": 1.0})
        # The camera is the package's camera site, though its MJCF has no MuJoCo camera.
        truth = drv.truth()
        kin = RobotKinematics.from_robot(config.robot)
        v = truth.vehicle
        np.testing.assert_allclose(
            truth.T_world_camera, kin.T_world_camera((v.x, v.y, v.z, v.yaw)), atol=1e-9
        )

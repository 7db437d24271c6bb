"""A third robot, made up here as a URDF package (tests/robot/urdf-arm/), loads, scans and plans
through the console's code unchanged: nothing in server/ knows its joints, its sizes or its
sweep. It is a 60 kg box-hulled vehicle with a 3-joint arm (turret, shoulder, elbow: no wrist
rotation, the vehicle's yaw turns the jaw) and a hinged two-finger jaw; see its robot.urdf.

Also: every robot package's MuJoCo and pinocchio forward kinematics agree on the frames the
console reads (the sim moves the robot with one and the pipeline plans with the other).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from server.config import Config, load_config
from server.drivers.sim import SimDriver
from server.errors import PipelineError
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import plan_grasp_motion
from server.robot.fk_check import fk_disagreement_m
from server.robot.model import read_description
from server.robot.package import ROBOTS_DIR
from server.scans.store import read_ply
from server.tasks.headless import run_sim_scan
from tests.evaluation import GRASP_PARTS, TruthSurfaces, clicks_from_truth, part_in_world

HERE = Path(__file__).resolve().parent
# The package's name is its folder's: tests/robot/urdf-arm, found through robot_dirs=[HERE].
NAME = "urdf-arm"
PACKAGE = HERE / NAME
# The numbers of robot.urdf and robot.toml the known answers below are worked out from [m, rad].
START_POSE = (0.0, 0.0, 1.15, 0.0)
TURRET_XYZ = (0.65, 0.0, -0.2)  # in the hull's frame
SHOULDER_DROP_M = 0.08  # below the turret
UPPER_ARM_M = 0.35
HAND_REACH_M = 0.4  # from the elbow along the forearm: forearm 0.3 + wrist to H 0.1
EQUILIBRIUM = {"turret": 0.0, "shoulder": 0.6, "elbow": math.pi / 2 - 0.6}


def _config(**overrides: object) -> Config:
    return load_config(robot=NAME, robot_dirs=[HERE]).replace(
        **{"sim.realism": "ideal", **overrides}
    )


@pytest.fixture(scope="module")
def config() -> Config:
    return _config()


@pytest.fixture(scope="module")
def kinematics(config: Config) -> RobotKinematics:
    return RobotKinematics.from_robot(config.robot)


def test_the_package_loads_with_its_roles_and_numbers(config: Config) -> None:
    robot = config.robot
    assert robot.name == NAME and Path(robot.package_dir) == PACKAGE
    assert robot.joint_names == ("turret", "shoulder", "elbow", "jaw")
    assert (robot.sweep_joint, robot.jaw_joint, robot.wrist_rotate_joint) == ("elbow", "jaw", "")
    assert robot.role_of("elbow") == "arm" and robot.role_of("jaw") == "jaw"
    # The description is compiled from the URDF (and its extras) into one MJCF.
    mjcf = robot.description_path
    assert mjcf.is_file() and mjcf != PACKAGE / "robot.urdf"
    desc = read_description(mjcf)
    assert desc.mimics == {"jaw_follower": "jaw"}
    assert (desc.joints["elbow"].lower, desc.joints["elbow"].upper) == (0.0, 2.4)
    assert desc.joints["vehicle_x"].type == "prismatic"
    assert {"surge", "sway", "heave", "yaw", "turret", "shoulder", "elbow", "jaw"} <= desc.actuators
    # The package's tables are over default.toml's.
    assert (config.scan.sweep_from, config.scan.sweep_to, config.scan.speed) == (0.15, 1.35, 0.1)
    assert config.camera.hfov_deg == 66.0 and config.laser.fan_deg == 70.0
    assert config.sim.start_pose == START_POSE
    assert config.grasp.max_opening_m == 0.16 and config.ik.min_altitude_m == 0.6


def test_kinematics_at_hand_computed_poses(config: Config, kinematics: RobotKinematics) -> None:
    """At the start pose the camera is 0.5 m ahead, 0.1 m to port and 0.19 m under the hull's
    origin, looking down (x forward, y to starboard). In the equilibrium posture the upper arm
    is pitched 0.6 rad down and the forearm straight down, so H is at
    x = 0.65 + 0.35 cos 0.6, z = 1.15 - 0.2 - 0.08 - 0.35 sin 0.6 - 0.4, its z (approach) down
    and its y (closing) across the arm's plane."""
    T_wc = kinematics.T_world_camera(START_POSE)
    np.testing.assert_allclose(T_wc[:3, 3], [0.5, 0.1, 0.96], atol=1e-12)
    np.testing.assert_allclose(T_wc[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)

    q = kinematics.configuration(START_POSE, EQUILIBRIUM)
    hand = kinematics.frame_poses(q)["hand"]
    x = TURRET_XYZ[0] + UPPER_ARM_M * math.cos(0.6)
    z = START_POSE[2] + TURRET_XYZ[2] - SHOULDER_DROP_M - UPPER_ARM_M * math.sin(0.6)
    np.testing.assert_allclose(hand[:3, 3], [x, 0.0, z - HAND_REACH_M], atol=1e-9)
    np.testing.assert_allclose(hand[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-9)

    # The hinged jaw's fingers, read from the compiled MJCF: 0.09 m long, 0.064 m apart parallel.
    assert kinematics.jaw is not None
    assert kinematics.jaw.finger_length_m == pytest.approx(0.09)
    assert kinematics.jaw.parallel_gap_m == pytest.approx(0.064)
    assert kinematics.jaw_opening_m(0.75) == pytest.approx(0.064 + 0.18 * math.sin(0.75))
    assert kinematics.jaw_value_for_opening(0.1) == pytest.approx(math.asin(0.036 / 0.18))
    assert kinematics.joint_limits("shoulder") == (-0.3, 1.6)


def test_mujoco_and_pinocchio_agree_on_the_urdf_robot(config: Config) -> None:
    """MuJoCo on the compiled MJCF against pinocchio on the URDF itself (what the compilation
    may have changed) and against pinocchio on the compiled MJCF (what the pipeline loads)."""
    sites = config.robot.sites
    frames = (sites.camera, sites.laser, sites.hand, sites.thrusters)
    mjcf = config.robot.description_path
    for reference in (PACKAGE / "robot.urdf", None):
        result = fk_disagreement_m(mjcf, frames, samples=50, reference_urdf_path=reference)
        assert result.worst_position_m < 1e-6, reference
        assert result.worst_rotation_rad < 1e-6, reference


def test_ik_reaches_a_hand_pose_under_the_camera(
    config: Config, kinematics: RobotKinematics
) -> None:
    ik = VehicleArmIK.from_robot(config.robot, config.ik)
    T_wc = kinematics.T_world_camera(START_POSE)
    for yaw in (0.0, 0.7, -2.5):
        # G 0.08 m over the floor under the camera, approach down, closing turned by yaw.
        c, s = math.cos(yaw), math.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1, -1, -1])
        T[:3, 3] = [T_wc[0, 3], T_wc[1, 3], 0.08]
        result = ik.solve(T, 0.0, q_vehicle_seed=START_POSE)
        assert result.converged, yaw
        assert result.position_error_m < 1e-5 and result.orientation_error_rad < 1e-4
        assert result.q_vehicle[2] >= config.ik.min_altitude_m
        # Independently: the forward kinematics of the answer put H on G (turned by pi about
        # its Z if the IK took the symmetric jaw's other way).
        target = T @ np.diag([-1.0, -1.0, 1.0, 1.0]) if result.flipped else T
        q = kinematics.configuration(result.q_vehicle, result.arm_joints)
        np.testing.assert_allclose(kinematics.frame_poses(q)["hand"], target, atol=1e-4)

    # The arm alone, the vehicle held, back to a pose its own forward kinematics gave.
    arm = {"turret": 0.4, "shoulder": 0.9, "elbow": 0.5}
    T = kinematics.frame_poses(kinematics.configuration(START_POSE, arm))["hand"]
    result = ik.solve_arm(T, START_POSE)
    assert result.converged
    assert result.arm_joints == pytest.approx(arm, abs=1e-4)


def test_a_headless_scan_of_the_amphora_gives_a_cloud_that_plans_a_grasp(
    tmp_path: Path,
) -> None:
    config = _config(**{"camera.width": 160, "camera.height": 120, "sim.realtime": False})
    kinematics = RobotKinematics.from_robot(config.robot)
    ik = VehicleArmIK.from_robot(config.robot, config.ik)
    cam = config.camera
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    with SimDriver(config) as driver:
        runner = run_sim_scan(config, "amphora", seed=5, data_dir=tmp_path, driver=driver)
        truth = driver.truth()
        vehicle = driver.read_state().vehicle
    rec = runner.record
    assert rec.status == "done", rec.error
    points, _ = read_ply(tmp_path / "scans" / rec.id / "cloud.ply")
    assert len(points) == rec.points > 3000
    surfaces = TruthSurfaces(truth)
    assert np.median(surfaces.distance(points)) < 0.002
    assert (surfaces.object_distance(points) < 0.004).sum() > 200  # the stripe crossed it

    # The operator clicks the amphora's lip or neck, another part after a refusal.
    T_wc0 = np.array(rec.T_world_camera)
    reasons = []
    for part in range(len(GRASP_PARTS["amphora"])):
        p1, p2 = clicks_from_truth(truth, T_wc0, K, part=part)
        try:
            planned = plan_grasp_motion(
                points,
                T_wc0,
                K,
                (cam.width, cam.height),
                p1,
                p2,
                None,
                (vehicle.x, vehicle.y, vehicle.z, vehicle.yaw),
                ik=ik,
                kinematics=kinematics,
                grasp=config.grasp,
                approach=config.execution,
            )
        except PipelineError as exc:
            reasons.append(str(exc))
            continue
        break
    else:
        raise AssertionError(f"no part of the amphora could be planned: {reasons}")
    assert planned.ik.converged and planned.ik.position_error_m < 1e-4
    assert planned.plan.points_used >= config.grasp.min_points
    # G is on the clicked part, and the planned vehicle pose and arm put H on it.
    part_world, _ = part_in_world(truth.objects[0], part)
    assert np.linalg.norm(planned.T_world_grasp[:2, 3] - part_world[:2]) < 0.03
    q = kinematics.configuration(planned.ik.q_vehicle, planned.ik.arm_joints)
    np.testing.assert_allclose(kinematics.frame_poses(q)["hand"], planned.T_world_grasp, atol=1e-4)
    # The jaw opens past the part, within its range.
    assert kinematics.jaw_opening_m(planned.jaw_open_rad) > planned.plan.width_m
    assert planned.jaw_open_rad <= config.robot.jaw.open


def _packages() -> list[str]:
    return [*sorted(p.parent.name for p in ROBOTS_DIR.glob("*/robot.toml")), NAME]


@pytest.mark.parametrize("name", _packages())
def test_every_package_agrees_between_mujoco_and_pinocchio(name: str) -> None:
    """The camera, laser and hand sites of each package, MuJoCo against pinocchio on the MJCF
    the console loads, and for a URDF package also against pinocchio on the URDF."""
    robot = load_config(robot=name, robot_dirs=[HERE]).robot
    frames = (robot.sites.camera, robot.sites.laser, robot.sites.hand)
    references = [None] + ([Path(robot.package_dir) / robot.urdf] if robot.urdf else [])
    for reference in references:
        result = fk_disagreement_m(
            robot.description_path, frames, samples=30, reference_urdf_path=reference
        )
        assert result.worst_position_m < 1e-6, (name, reference, result)
        assert result.worst_rotation_rad < 1e-6, (name, reference, result)

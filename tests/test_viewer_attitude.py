"""The 3D view draws the vehicle with its roll and pitch: the tilt about the vehicle's origin
against hand-computed rotations, and the robot's live camera where the console puts the
camera of a tilted vehicle (`camera_in_world`)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from server.config import load_config
from server.drivers.base import RobotState
from server.pipeline.attitude import camera_in_world
from server.pipeline.pose import Pose
from server.pipeline.transforms import quat_wxyz_to_matrix
from server.viewer import RobotPoser, SceneViewer, vehicle_tilt

JOINTS = {"Slew": 0.3, "Shoulder": 0.7, "Elbow": 1.2, "JawRotate": -0.4, "JawOpening": 0.2}


def _apply(T: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    return T[:3, :3] @ np.asarray(p, float) + T[:3, 3]


def test_a_level_vehicle_is_not_tilted() -> None:
    assert np.array_equal(vehicle_tilt((0.4, -0.3, 1.2, 0.7), 0.0, 0.0), np.eye(4))


def test_roll_turns_the_body_about_its_forward_axis() -> None:
    # Vehicle at (1, 2, 3) heading +y (yaw 90 deg), rolled 90 deg (REP 103: right side down).
    # A point 1 m above its origin, body (0, 0, 1), is at world (1, 2, 4) when level. Rolled,
    # body z becomes Rx(90) (0, 0, 1) = (0, -1, 0), which the heading turns to world (1, 0, 0):
    # the point is at (2, 2, 3).
    T = vehicle_tilt((1.0, 2.0, 3.0, math.pi / 2), math.pi / 2, 0.0)
    np.testing.assert_allclose(_apply(T, (1.0, 2.0, 4.0)), (2.0, 2.0, 3.0), atol=1e-12)
    # The origin itself stays put.
    np.testing.assert_allclose(_apply(T, (1.0, 2.0, 3.0)), (1.0, 2.0, 3.0), atol=1e-12)


def test_pitch_puts_the_nose_down() -> None:
    # Heading +x, pitched 90 deg: body x, Ry(90) (1, 0, 0) = (0, 0, -1). The point 1 m ahead
    # of the origin, world (2, 2, 3) when level, goes to (1, 2, 2).
    T = vehicle_tilt((1.0, 2.0, 3.0, 0.0), 0.0, math.pi / 2)
    np.testing.assert_allclose(_apply(T, (2.0, 2.0, 3.0)), (1.0, 2.0, 2.0), atol=1e-12)


def test_small_roll_and_pitch_by_hand() -> None:
    # Yaw 0, roll 10 deg, pitch 5 deg: R = Ry(5) Rx(10), written out.
    r, p = math.radians(10.0), math.radians(5.0)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = vehicle_tilt((0.5, 0.0, 1.0, 0.0), r, p)
    np.testing.assert_allclose(T[:3, :3], Ry @ Rx, atol=1e-12)
    # A hull point 0.3 m to port and 0.2 m below the origin.
    body = np.array([0.0, 0.3, -0.2])
    np.testing.assert_allclose(
        _apply(T, tuple(body + [0.5, 0.0, 1.0])), Ry @ Rx @ body + [0.5, 0.0, 1.0], atol=1e-12
    )


def test_the_robot_is_drawn_with_the_consoles_camera_of_a_tilted_vehicle() -> None:
    robot = load_config().robot
    poser = RobotPoser(robot)
    camera = robot.sites.camera
    vehicle, attitude = (0.2, -0.1, 1.3, 0.6), (math.radians(4.0), math.radians(-3.0))
    # The camera's mount on the hull, as the console reads it (vehicle at the world origin).
    poser.pose((0.0, 0.0, 0.0, 0.0), JOINTS)
    T_vehicle_camera = poser.site_T(camera)
    hull_level = {g: poser.geom_T(g) for g in poser.meshes}
    poser.pose(vehicle, JOINTS, attitude)
    np.testing.assert_allclose(
        poser.site_T(camera), camera_in_world(vehicle, attitude, T_vehicle_camera), atol=1e-9
    )
    # Every geom is the level one at the origin, carried by the tilted vehicle's pose.
    T6 = Pose(*vehicle, roll=attitude[0], pitch=attitude[1]).as_matrix()
    for g, T0 in hull_level.items():
        np.testing.assert_allclose(poser.geom_T(g), T6 @ T0, atol=1e-9)
    # And the tilt is there to see: the camera turned by 5 deg from the level vehicle's.
    level_camera = camera_in_world(vehicle, (0.0, 0.0), T_vehicle_camera)
    cos = (np.trace(level_camera[:3, :3].T @ poser.site_T(camera)[:3, :3]) - 1.0) / 2.0
    assert math.degrees(math.acos(cos)) > 4.9


def test_the_viewer_follows_the_states_roll_and_pitch() -> None:
    robot = load_config().robot
    viewer = SceneViewer("127.0.0.1", 0, robot=robot)
    try:
        vehicle = Pose(0.1, -0.2, 1.3, 0.25, roll=math.radians(6.0), pitch=math.radians(2.0))
        console = SimpleNamespace(current_scan=lambda: None, grasps=SimpleNamespace(list=list))
        viewer.update(console, RobotState(stamp_s=1.0, vehicle=vehicle, joints=dict(JOINTS)))
        poser = RobotPoser(robot)
        poser.pose((0.0, 0.0, 0.0, 0.0), JOINTS)
        g = poser.geom_names.index("hull_port")
        want = vehicle.as_matrix() @ poser.geom_T(g)
        pos, wxyz = viewer.robot_geom_pose("hull_port")
        np.testing.assert_allclose(pos, want[:3, 3], atol=1e-6)
        np.testing.assert_allclose(quat_wxyz_to_matrix(wxyz), want[:3, :3], atol=1e-6)
    finally:
        viewer.close()

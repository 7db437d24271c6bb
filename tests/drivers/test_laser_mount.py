"""The dive's laser mount error: the sim's laser sits where the error puts it, not where the
kinematic model (pinocchio, reading the package) says; the truth reports the error, and the
stripe lands on the errored plane."""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from server.config import Config, load_config
from server.drivers.sim import SimDriver
from server.drivers.sim.driver import LaserMountError
from server.drivers.sim.render import CameraRenderer, T_world_site
from server.drivers.sim.scene import build_scene, start_vehicle_qpos
from server.pipeline.kinematics import RobotKinematics

SMALL = {"camera.width": 160, "camera.height": 120, "sim.realtime": False}
# Dive with a flat floor (no relief, stones or shells), no marine snow (its specks would
# light up off the stripe) and a pinhole lens (back-projection with K alone).
FLAT_DIVE = SMALL | {
    "sim.realism": "dive",
    "sim.floor.ripple_height_m": (0.0, 0.0),
    "sim.floor.max_slope_deg": 0.0,
    "sim.floor.stones_per_m2": 0.0,
    "sim.floor.shells_per_m2": 0.0,
    "sim.water.snow_per_m3": 0.0,
    "sim.camera.distortion": (0.0, 0.0, 0.0, 0.0, 0.0),
}


def _error_transform(rotation_deg: tuple[float, ...], offset_m: tuple[float, ...]) -> npt.NDArray:
    """The true laser frame in the modelled one, from scipy's extrinsic x-y-z Euler angles."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rotation_deg, degrees=True).as_matrix()
    T[:3, 3] = offset_m
    return T


def _posed_at_start(config: Config, built) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = built.model
    d = mujoco.MjData(m)
    for name, value in (start_vehicle_qpos(config) | dict(config.robot.postures.start)).items():
        d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_forward(m, d)
    return m, d


def _modelled_T_world_laser(config: Config) -> npt.NDArray:
    """Pinocchio's laser frame (the package's, unmoved) at the start pose and posture."""
    kin = RobotKinematics.from_robot(config.robot)
    x, y, z, yaw = config.sim.start_pose
    q = kin.configuration(np.array([x, y, z, yaw]), dict(config.robot.postures.start))
    return kin.frame_poses(q)[config.robot.sites.laser]


def test_the_sim_moves_its_laser_site_by_the_mount_error_within_its_bounds() -> None:
    config = load_config().replace(**FLAT_DIVE)
    built = build_scene(config, seed=5, scene="urchin")
    error = built.laser_mount_error
    bounds = config.sim.laser
    assert all(abs(a) <= bounds.mount_error_rotation_deg for a in error.rotation_deg)
    assert all(abs(o) <= bounds.mount_error_offset_m for o in error.offset_m)
    # Drawn, not zero: each component is a uniform draw within its bound.
    assert min(abs(a) for a in error.rotation_deg) > 0.0
    assert min(abs(o) for o in error.offset_m) > 0.0
    m, d = _posed_at_start(config, built)
    modelled = _modelled_T_world_laser(config)
    expected = modelled @ _error_transform(error.rotation_deg, error.offset_m)
    np.testing.assert_allclose(T_world_site(m, d, config.robot.sites.laser), expected, atol=1e-9)
    # The camera, which the error must not touch, stays the model's.
    kin = RobotKinematics.from_robot(config.robot)
    np.testing.assert_allclose(
        T_world_site(m, d, config.robot.sites.camera),
        kin.T_world_camera(config.sim.start_pose),
        atol=1e-9,
    )
    # The same seed, the same error; another seed, another.
    assert build_scene(config, seed=5, scene="urchin").laser_mount_error == error
    assert build_scene(config, seed=6, scene="urchin").laser_mount_error != error


def test_the_ideal_laser_is_the_modelled_one() -> None:
    config = load_config().replace(**SMALL, **{"sim.realism": "ideal"})
    built = build_scene(config, seed=5, scene="urchin")
    assert built.laser_mount_error.rotation_deg == (0.0, 0.0, 0.0)
    assert built.laser_mount_error.offset_m == (0.0, 0.0, 0.0)
    m, d = _posed_at_start(config, built)
    np.testing.assert_allclose(
        T_world_site(m, d, config.robot.sites.laser), _modelled_T_world_laser(config), atol=1e-12
    )


def test_the_truth_reports_the_mount_error_under_dive_and_zeros_under_ideal() -> None:
    config = load_config().replace(**FLAT_DIVE)
    with SimDriver(config) as sim:
        assert sim.wait_frame(-1, timeout_s=60.0) is not None
        dive = sim.truth().laser_mount_error
        built = build_scene(config, seed=sim.seed, scene=sim.scene)
        assert dive == LaserMountError(*built.laser_mount_error)
        assert dive != LaserMountError()
        sim.reset(seed=0, scene="amphora", realism="ideal")
        assert sim.realism == "ideal"
        assert sim.truth().laser_mount_error == LaserMountError()
        assert sim.truth().as_dict()["laser_mount_error"] == {
            "rotation_deg": [0.0, 0.0, 0.0],
            "offset_m": [0.0, 0.0, 0.0],
        }
        sim.reset(seed=0, scene="amphora", realism="dive")
        assert sim.truth().laser_mount_error == dive


def test_the_stripe_lands_on_the_errored_plane_not_the_modelled_one() -> None:
    # Larger bounds than the default so the two planes are apart by several sheet sigmas on
    # the floor, even at 160x120 (about 6 mm of floor per pixel).
    config = load_config().replace(
        **FLAT_DIVE,
        **{"sim.laser.mount_error_rotation_deg": 1.5, "sim.laser.mount_error_offset_m": 0.005},
    )
    seed = 3
    built = build_scene(config, seed=seed, scene="urchin")
    m, d = _posed_at_start(config, built)
    lit = CameraRenderer(m, config, seed).render(d)
    dark = CameraRenderer(m, config.replace(**{"sim.laser.power": 0.0}), seed).render(d)
    # The renderers share the seed: the same sensor noise, so the difference is the stripe.
    green = lit.rgb[..., 1].astype(np.float64) - dark.rgb[..., 1].astype(np.float64)
    rows, cols = np.nonzero(green > 8.0)
    assert rows.size > 0.5 * config.camera.height, "no stripe across the frame"
    fx, fy, cx, cy = (getattr(config.camera, k) for k in ("fx", "fy", "cx", "cy"))
    z = lit.depth_m[rows, cols].astype(np.float64)
    p_cam = np.column_stack([(cols - cx) / fx * z, (rows - cy) / fy * z, z])
    T_wc = T_world_site(m, d, config.robot.sites.camera)
    p = p_cam @ T_wc[:3, :3].T + T_wc[:3, 3]
    on_floor = np.abs(p[:, 2] - built.floor.height_at(p[:, 0], p[:, 1])) < 0.003
    assert on_floor.sum() > 0.5 * config.camera.height, "the stripe is not on the floor"
    p, weight = p[on_floor], green[rows, cols][on_floor]

    modelled = _modelled_T_world_laser(config)
    error = built.laser_mount_error
    errored = modelled @ _error_transform(error.rotation_deg, error.offset_m)

    def distances(T: npt.NDArray) -> npt.NDArray:
        return (p - T[:3, 3]) @ T[:3, 0]  # the laser frame's x axis is the plane's normal

    to_errored, to_modelled = distances(errored), distances(modelled)
    sigma = config.sim.laser.sheet_sigma_m
    # The stripe's light-weighted centre lies on the errored plane ...
    assert abs(np.average(to_errored, weights=weight)) < 0.3 * sigma
    # ... and off the modelled one by what the error predicts there: the distance to the
    # modelled plane of those floor points' feet on the errored plane.
    feet = p - to_errored[:, None] * errored[:3, 0]
    predicted = float(np.average((feet - modelled[:3, 3]) @ modelled[:3, 0], weights=weight))
    assert abs(predicted) > 2.0 * sigma, "the error leaves the planes too close for the test"
    assert abs(np.average(to_modelled, weights=weight) - predicted) < 0.3 * sigma
    assert np.mean(np.abs(to_modelled)) > np.mean(np.abs(to_errored)) + 0.5 * sigma

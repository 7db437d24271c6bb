"""The dive's seafloor against its truth: the height field the camera's depth buffer and
MuJoCo's rays see, its ripples, slope, stones and shells, the object resting on it, the
algae in its texture; and the ideal floor, still the plane z = 0."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest
from scipy import ndimage

from server.config import Config, load_config
from server.drivers.sim import SimDriver, assets
from server.drivers.sim.floor import (
    MEAN_RADIUS_M,
    SHELL_HEIGHT_M,
    STONE_HEIGHT_M,
    FloorTruth,
    dive_floor,
    hfield_factor,
)
from server.drivers.sim.render import SIM_CAMERA, CameraRenderer, T_world_site
from server.drivers.sim.scene import (
    BuiltScene,
    build_scene,
    camera_floor_point,
    start_vehicle_qpos,
)

SMALL = {"camera.width": 160, "camera.height": 120, "sim.realtime": False, "sim.realism": "ideal"}
# A pinhole output frame, so that the depth of an output pixel back-projects with K alone.
PINHOLE = {"sim.camera.distortion": (0.0,) * 5}
DIVE = {"sim.realism": "dive"}
NO_RELIEF = {
    "sim.floor.ripple_height_m": (0.0, 0.0),
    "sim.floor.max_slope_deg": 0.0,
    "sim.floor.stones_per_m2": 0.0,
    "sim.floor.shells_per_m2": 0.0,
}


def _config(**overrides: object) -> Config:
    return load_config().replace(**{**SMALL, **overrides})


@pytest.fixture(scope="module")
def dive_scene() -> tuple[Config, BuiltScene]:
    config = _config(**DIVE, **PINHOLE)
    return config, build_scene(config, seed=0, scene="amphora")


@pytest.fixture(scope="module")
def ideal_scene() -> tuple[Config, BuiltScene]:
    config = _config()
    return config, build_scene(config, seed=0, scene="amphora")


def _plane_fit(floor: FloorTruth) -> tuple[float, npt.NDArray[np.float64]]:
    """Slope of the least-squares plane through the field [deg], and the residual."""
    x, y = floor.grid()
    a = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    coef, *_ = np.linalg.lstsq(a, floor.z.ravel(), rcond=None)
    residual = (floor.z.ravel() - a @ coef).reshape(floor.z.shape)
    return math.degrees(math.atan(math.hypot(coef[0], coef[1]))), residual


def _posed(config: Config, built: BuiltScene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The built model with the vehicle at the start pose, the arm in its start posture."""
    m = built.model
    d = mujoco.MjData(m)
    for name, q in (start_vehicle_qpos(config) | dict(config.robot.postures.start)).items():
        d.qpos[m.joint(name).qposadr[0]] = q
    mujoco.mj_forward(m, d)
    return m, d


def _floor_texture(model: mujoco.MjModel) -> npt.NDArray[np.uint8]:
    tex = model.texture("seafloor")
    h, w = int(tex.height[0]), int(tex.width[0])
    adr = int(model.tex_adr[tex.id])
    return model.tex_data[adr : adr + h * w * 3].reshape(h, w, 3)


def _laser_like(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
    """Pixels whose colour a green-stripe detector could take for the laser's: green well
    above red and blue."""
    c = rgb.astype(np.int32)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    return (g > 60) & (g > 1.5 * r) & (g > 1.5 * b)


def test_the_depth_buffer_and_the_rays_see_the_true_height_field(
    dive_scene: tuple[Config, BuiltScene],
) -> None:
    config, built = dive_scene
    m, d = _posed(config, built)
    floor = built.floor
    frame = CameraRenderer(m, config, seed=0).render(d)
    T_wc = T_world_site(m, d, config.robot.sites.camera)
    cam = config.camera
    rows, cols = np.mgrid[0 : cam.height, 0 : cam.width]
    rays_cam = np.stack(
        [(cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy, np.ones(rows.shape)], axis=-1
    ).reshape(-1, 3)
    # Which pixels see the floor (not the object, the arm): MuJoCo's rays through them.
    rays_world = rays_cam @ T_wc[:3, :3].T
    n = rays_world.shape[0]
    geom = np.zeros(n, np.int32)
    dist = np.zeros(n)
    mujoco.mj_multiRay(
        m, d, T_wc[:3, 3].copy(), rays_world.ravel().copy(), None, 1, -1, geom, dist, None, n, 50.0
    )
    on_floor = geom == m.geom("floor").id
    assert on_floor.mean() > 0.5
    # The rays' hits lie on the truth's triangles (same samples, rows, diagonal): the physics
    # and DVL see the truth.
    hits = T_wc[:3, 3] + rays_world[on_floor] * dist[on_floor, None]
    np.testing.assert_allclose(hits[:, 2], floor.height_at(hits[:, 0], hits[:, 1]), atol=1e-4)
    # The depth buffer back-projected with the true camera pose lies on the truth too.
    depth = frame.depth_m.reshape(-1).astype(np.float64)[on_floor]
    points = T_wc[:3, 3] + (rays_cam[on_floor] * depth[:, None]) @ T_wc[:3, :3].T
    error = points[:, 2] - floor.height_at(points[:, 0], points[:, 1])
    relief = floor.height_at(points[:, 0], points[:, 1])
    assert np.median(np.abs(error)) < 1.5e-3
    assert np.percentile(np.abs(error), 95) < 5e-3
    # The relief is there to be seen: a flat floor at its mean would be far off.
    assert np.median(np.abs(relief - np.median(relief))) > 5 * np.median(np.abs(error))


def test_the_dive_floor_has_ripples_of_the_configured_height_and_wavelength() -> None:
    cfg = dataclasses.replace(
        _config(**NO_RELIEF).sim.floor,
        ripple_height_m=(0.012, 0.018),
        ripple_wavelength_m=(0.11, 0.16),
    )
    heights, wavelengths = [], []
    for seed in range(4):
        floor = dive_floor(cfg, seed, (0.3, -0.2))
        slope_deg, residual = _plane_fit(floor)
        assert slope_deg < 0.05
        x, y = floor.grid()
        central = (x - 0.3) ** 2 + (y + 0.2) ** 2 <= MEAN_RADIUS_M**2
        assert abs(floor.z[central].mean()) < 1e-4
        lo, hi = np.percentile(residual, [2, 98])
        heights.append(hi - lo)
        spectrum = np.abs(np.fft.fft2(residual))
        spectrum[0, 0] = 0.0
        i, j = np.unravel_index(np.argmax(spectrum), spectrum.shape)
        freq = np.fft.fftfreq(floor.z.shape[0], floor.spacing_m)
        wavelengths.append(1.0 / math.hypot(freq[i], freq[j]))
    # Crest to trough the main set's height, the weaker cross set and the meandering on it.
    assert all(0.8 * 0.012 < h < 1.35 * 0.018 for h in heights), heights
    assert all(0.9 * 0.11 < w < 1.1 * 0.16 for w in wavelengths), wavelengths
    assert len({round(w, 3) for w in wavelengths}) > 1  # drawn per seed


def test_the_dive_floor_slopes_by_at_most_the_configured_angle() -> None:
    cfg = dataclasses.replace(_config(**NO_RELIEF).sim.floor, max_slope_deg=5.0)
    slopes, directions = [], []
    for seed in range(8):
        floor = dive_floor(cfg, seed, (0.0, 0.0))
        slope_deg, residual = _plane_fit(floor)
        assert np.abs(residual).max() < 1e-6  # a plane and nothing else
        gy, gx = np.gradient(floor.z, floor.spacing_m)
        slopes.append(slope_deg)
        directions.append(math.atan2(gy.mean(), gx.mean()))
    assert max(slopes) <= 5.0
    assert max(slopes) > 2.5 and min(slopes) < max(slopes) - 1.0
    assert np.ptp(directions) > 1.0  # a direction per seed


@pytest.mark.parametrize(
    ("key", "height_m"), [("stones_per_m2", STONE_HEIGHT_M), ("shells_per_m2", SHELL_HEIGHT_M)]
)
def test_stones_and_shells_are_bumps_of_their_size_and_density(
    key: str, height_m: tuple[float, float]
) -> None:
    cfg = dataclasses.replace(_config(**NO_RELIEF).sim.floor, **{key: 3.0})
    counts = []
    for seed in range(3):
        floor = dive_floor(cfg, seed, (0.0, 0.0))
        z = floor.z - np.median(floor.z)  # flat but for the bumps
        labels, count = ndimage.label(z > 1e-4)
        peaks = np.asarray(ndimage.maximum(z, labels, np.arange(1, count + 1)))
        counts.append(count)
        # Overlapping bumps add up; lone ones stay within their class's height range.
        assert np.median(peaks) > 0.8 * height_m[0]
        assert np.median(peaks) < height_m[1]
    expected = 3.0 * cfg.extent_m**2
    assert all(0.5 * expected < c < 1.3 * expected for c in counts), counts


def test_the_default_dive_floor_stays_within_its_configured_ranges() -> None:
    cfg = _config().sim.floor
    for seed in range(4):
        floor = dive_floor(cfg, seed, (0.75, 0.15)).resampled(hfield_factor(cfg))
        slope_deg, residual = _plane_fit(floor)
        assert slope_deg <= cfg.max_slope_deg + 0.2
        # Ripples (std of a crest-to-trough H: about 0.35 H) with stones and shells on them.
        assert 0.25 * cfg.ripple_height_m[0] < residual.std() < 0.6 * cfg.ripple_height_m[1]
        assert residual.max() < 1.5 * cfg.ripple_height_m[1] + STONE_HEIGHT_M[1]
        assert abs(floor.z_mean) < 2e-3
        assert floor.spacing_m <= 0.01 and floor.z.shape[0] * floor.spacing_m >= 2.0


def test_the_truth_samples_the_height_fields_triangles_exactly() -> None:
    cfg = _config(**DIVE).sim.floor
    relief = dive_floor(cfg, 3, (0.2, 0.4))
    factor = hfield_factor(cfg)
    truth = relief.resampled(factor)
    assert factor == 2 and truth.spacing_m == pytest.approx(cfg.spacing_m)
    assert truth.origin_xy == relief.origin_xy
    np.testing.assert_array_equal(truth.z[::factor, ::factor], relief.z)
    rng = np.random.default_rng(1)
    x = rng.uniform(truth.origin_xy[0], truth.origin_xy[0] + 3.0, 20000)
    y = rng.uniform(truth.origin_xy[1], truth.origin_xy[1] + 3.0, 20000)
    np.testing.assert_allclose(truth.height_at(x, y), relief.height_at(x, y), atol=1e-12)


def test_the_same_seed_gives_the_same_floor(dive_scene: tuple[Config, BuiltScene]) -> None:
    config, built = dive_scene
    again = build_scene(config, seed=0, scene="amphora")
    other = build_scene(config, seed=1, scene="amphora")
    assert np.array_equal(again.floor.z, built.floor.z)
    assert np.array_equal(again.model.hfield_data, built.model.hfield_data)
    assert np.array_equal(_floor_texture(again.model), _floor_texture(built.model))
    assert np.array_equal(again.object_pos_world, built.object_pos_world)
    assert not np.allclose(other.floor.z, built.floor.z, atol=1e-3)


def test_the_dive_texture_has_algae_close_to_the_laser_colour(
    dive_scene: tuple[Config, BuiltScene], ideal_scene: tuple[Config, BuiltScene]
) -> None:
    config, built = dive_scene
    algae = _laser_like(_floor_texture(built.model))
    assert 0.005 < algae.mean() < 0.1
    assert ndimage.label(algae)[1] > 10  # patches, not one blob
    # Darker and less saturated than the laser itself.
    green = _floor_texture(built.model)[algae].astype(np.int32)
    laser = np.asarray(config.laser.color_rgb)
    assert np.percentile(green[:, 1], 99) < 0.85 * laser[1]
    assert np.median(green[:, 1] - green[:, [0, 2]].max(axis=1)) < 0.7 * (laser[1] - laser[2])
    assert not _laser_like(_floor_texture(ideal_scene[1].model)).any()
    none = assets.add_algae_patches(_floor_texture(ideal_scene[1].model), 0, 0.0, 5.0, laser)
    assert not _laser_like(none).any()


def test_the_ideal_floor_is_todays_plane(ideal_scene: tuple[Config, BuiltScene]) -> None:
    config, built = ideal_scene
    m = built.model
    assert m.geom_type[m.geom("floor").id] == mujoco.mjtGeom.mjGEOM_PLANE
    assert m.nhfield == 0
    np.testing.assert_array_equal(m.geom_pos[m.geom("floor").id], [0.0, 0.0, 0.0])
    assert built.object_pos_world[2] == 0.0
    assert built.floor.z_mean == 0.0 and not built.floor.z.any()
    assert np.array_equal(_floor_texture(m), assets.floor_texture(0, _floor_texture(m).shape[0]))


def test_a_dive_floor_without_relief_renders_as_the_ideal_plane(
    ideal_scene: tuple[Config, BuiltScene],
) -> None:
    """The height field carries the texture at the plane's scale and place."""
    config, ideal = ideal_scene
    flat = _config(**DIVE, **NO_RELIEF, **{"sim.floor.algae_patches_per_m2": 0.0})
    dive = build_scene(flat, seed=0, scene="amphora")
    ideal_fovy = ideal.model.cam_fovy[ideal.model.camera(SIM_CAMERA).id]
    images = []
    for cfg, built in ((config, ideal), (flat, dive)):
        m, d = _posed(cfg, built)
        # The same pinhole for both (the dive's renderer may draw a wider one).
        m.cam_fovy[m.camera(SIM_CAMERA).id] = ideal_fovy
        with mujoco.Renderer(m, 240, 320) as r:
            r.update_scene(d, camera=SIM_CAMERA)
            images.append(r.render().astype(np.int32))
    diff = np.abs(images[0] - images[1]).max(axis=2)
    assert np.mean(diff > 12) < 0.005


@pytest.fixture(scope="module")
def dive_driver():
    with SimDriver(_config(**DIVE)) as drv:
        yield drv


def _object_gap_m(truth_floor: FloorTruth, scene: str, seed: int, position, quat) -> float:
    """Lowest collision vertex of the object at its true pose over the floor under it [m]."""
    vertices = np.concatenate([p.vertices for p in assets.make_object(scene, seed).collision])
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, dtype=np.float64))
    world = vertices @ rot.reshape(3, 3).T + np.asarray(position)
    return float(np.min(world[:, 2] - truth_floor.height_at(world[:, 0], world[:, 1])))


@pytest.mark.parametrize("scene", ["amphora", "urchin", "sea_cucumber"])
def test_the_object_rests_on_the_relief(dive_driver: SimDriver, scene: str) -> None:
    seed = 0  # its floor slopes by more than 4 deg
    first = dive_driver.reset(seed=seed, scene=scene)
    truth = dive_driver.truth()
    slope_deg, _ = _plane_fit(truth.floor)
    assert slope_deg > 4.0
    assert len(truth.objects) == 1 and truth.objects[0].name == scene
    assert truth.floor_z == truth.floor.z_mean
    fx, fy = camera_floor_point(dive_driver.config)
    assert truth.floor.origin_xy[0] < fx - 1.0 and truth.floor.origin_xy[1] < fy - 1.0
    obj = truth.objects[0]
    gap = _object_gap_m(truth.floor, scene, seed, obj.position, obj.quaternion_wxyz)
    assert -0.005 < gap < 0.01
    # Still at rest a few seconds of the robot's clock later (not sliding down the slope).
    frame = first
    while dive_driver.read_state().stamp_s < truth.stamp_s + 3.0:
        frame = dive_driver.wait_frame(frame.seq, timeout_s=30)
        assert frame is not None
    later = dive_driver.truth().objects[0]
    assert np.linalg.norm(np.subtract(later.position, obj.position)) < 0.002

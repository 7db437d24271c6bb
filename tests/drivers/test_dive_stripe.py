"""The dive's stripe and water against their models: the sheet's width with range and incidence,
speckle, saturation, marine snow and turbidity.

The compositing runs on synthetic depth buffers (a plane at a known pose seen by a pinhole),
where the width the model predicts and the particles' true positions are known exactly; the
renderer-level tests check that a dive frame has them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import cv2
import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from server.config import load_config
from server.drivers.sim.config import SimLaserConfig
from server.drivers.sim.render import CameraRenderer, RenderedFrame
from server.drivers.sim.scene import build_scene
from server.drivers.sim.stripe import DiveStripe, Sheet, composite_saturating
from server.drivers.sim.water import LAMP_RADIANCE, LAMP_REF_M, MarineSnow, SnowInView, water_optics

LASER_RGB = np.array([40, 255, 60], dtype=np.float32) / 255.0
# The emitter 0.15 m to the camera's right, its sheet through the optical axis at 1 m.
EMITTER = np.array([0.15, 0.0, 0.0])


class Pinhole:
    """A pinhole of `width` x `height` with a 60 deg horizontal field of view."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.fx = self.fy = (width / 2) / math.tan(math.radians(30.0))
        self.cx, self.cy = (width - 1) / 2, (height - 1) / 2
        self.rx = ((np.arange(width) - self.cx) / self.fx).astype(np.float32)
        self.ry = ((np.arange(height) - self.cy) / self.fy).astype(np.float32)
        self.ray_norm = np.sqrt(1.0 + self.rx[None, :] ** 2 + self.ry[:, None] ** 2).astype(
            np.float32
        )

    def plane(self, normal: npt.ArrayLike, point: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Depth along the optical axis of the plane through `point` with `normal`."""
        n = np.asarray(normal, dtype=np.float64)
        den = n[0] * self.rx[None, :] + n[1] * self.ry[:, None] + n[2]
        z = float(n @ np.asarray(point)) / np.where(np.abs(den) > 1e-9, den, 1e-9)
        return np.where((z > 0) & (z < 50), z, 50.0).astype(np.float32)


def sheet_through(point: npt.ArrayLike) -> Sheet:
    """A vertical sheet (its fan along the camera's y) from EMITTER through `point`."""
    along = np.asarray(point, dtype=np.float64) - EMITTER
    along /= np.linalg.norm(along)
    across = np.array([0.0, 1.0, 0.0])
    normal = np.cross(across, along)
    return Sheet(EMITTER, normal, across, along, math.radians(32.0))


def laser(**keys: float) -> SimLaserConfig:
    return dataclasses.replace(SimLaserConfig(), **keys)


def draw_stripe(
    cam: Pinhole,
    depth: npt.NDArray[np.float32],
    sheet: Sheet,
    cfg: SimLaserConfig,
    *,
    base: int,
    seed: int = 0,
    frames: int = 1,
) -> npt.NDArray[np.uint8]:
    """The last of `frames` frames of the stripe on a uniform grey surface of level `base`."""
    stripe = DiveStripe(cfg, cam.width, cam.height, seed)
    rgb = np.empty(0, dtype=np.uint8)
    for _ in range(frames):
        stripe.begin_frame()
        rgb = np.full((cam.height, cam.width, 3), base, dtype=np.uint8)
        stripe.add(
            rgb,
            depth,
            sheet=sheet,
            rx=cam.rx,
            ry=cam.ry,
            max_ray_norm=float(cam.ray_norm.max()),
            power=cfg.power,
            laser_rgb=LASER_RGB,
            attenuation_per_m=0.12,
            far_m=100.0,
        )
    return rgb


def row_width_px(green: npt.NDArray[np.float64]) -> tuple[float, float]:
    """(sigma [px], centre [px]) of one row's light from its second moment."""
    u = np.arange(green.size)
    total = green.sum()
    centre = float((green * u).sum() / total)
    return math.sqrt(float((green * (u - centre) ** 2).sum() / total)), centre


# A Gaussian cut at +/- 3 sigma has 0.987 of its sigma (second moment).
_CUT_SIGMA = 0.987


@pytest.mark.parametrize("depth_m", [0.5, 1.5])
def test_the_sheet_widens_with_range_as_the_model_says(depth_m: float) -> None:
    cam = Pinhole(640, 480)
    depth = cam.plane([0, 0, 1], [0, 0, depth_m])
    sheet = sheet_through([0, 0, depth_m])
    # Bright enough for 8 bits to resolve the profile's tails, dim enough not to saturate.
    cfg = laser(speckle_contrast=0.0, power=1000.0)
    green = draw_stripe(cam, depth, sheet, cfg, base=0)[..., 1].astype(np.float64)
    widths = [row_width_px(green[row])[0] for row in range(100, 380, 20)]
    measured_px = float(np.median(widths))
    # The model: sigma(r) / cos(incidence) across the plane, 1 / cos(sheet tilt) along x.
    r = math.hypot(0.15, depth_m)
    cos_tilt = depth_m / r  # both the sheet's tilt and the beam's incidence on the floor
    sigma_m = (cfg.sheet_sigma_m + cfg.sigma_growth_per_m * r) / cos_tilt / cos_tilt
    expected_px = _CUT_SIGMA * sigma_m * cam.fx / depth_m
    assert measured_px == pytest.approx(expected_px, rel=0.04)
    # The ideal stripe's width on the same floor, sheet_sigma_m across the plane.
    ideal_px = _CUT_SIGMA * cfg.sheet_sigma_m / cos_tilt * cam.fx / depth_m
    assert measured_px > (1.25 if depth_m < 1 else 1.8) * ideal_px


@pytest.mark.parametrize("tilt_deg", [0.0, 60.0, 80.0])
def test_the_sheet_widens_with_incidence_down_to_its_floor(tilt_deg: float) -> None:
    # The floor tilted about the camera's x axis: depth changes down the image, not along a
    # row, and the beam meets it at about the tilt (80 deg: beyond the cosine's floor).
    cam = Pinhole(640, 480)
    b = math.radians(tilt_deg)
    normal = np.array([0.0, math.sin(b), math.cos(b)])
    depth = cam.plane(normal, [0, 0, 1.0])
    sheet = sheet_through([0, 0, 1.0])
    cfg = laser(speckle_contrast=0.0, min_incidence_cos=0.25, power=1000.0)
    green = draw_stripe(cam, depth, sheet, cfg, base=0)[..., 1].astype(np.float64)
    row = int(round(cam.cy))
    measured_px, centre = row_width_px(green[row])
    z = float(depth[row, int(round(centre))])
    point = np.array([cam.rx[int(round(centre))] * z, cam.ry[row] * z, z])
    beam = (point - EMITTER) / np.linalg.norm(point - EMITTER)
    cos_incidence = abs(float(beam @ normal))
    sigma_m = (cfg.sheet_sigma_m + cfg.sigma_growth_per_m * np.linalg.norm(point - EMITTER)) / max(
        cos_incidence, cfg.min_incidence_cos
    )
    # Along the row the distance to the plane grows by |n_sheet . d(point)/du| per pixel.
    slope_m_per_px = abs(float(sheet.normal[0])) * z / cam.fx
    expected_px = _CUT_SIGMA * sigma_m / slope_m_per_px
    assert measured_px == pytest.approx(expected_px, rel=0.05)
    if tilt_deg == 80.0:
        assert cos_incidence < cfg.min_incidence_cos  # the floor holds


def _centre_line(cam: Pinhole, depth_m: float, rgb: npt.NDArray[np.uint8], base: int):
    """The stripe's light at its centre column in every row (the sheet meets the floor at
    x = 0 there, so its column is the principal point's)."""
    col = int(round(cam.cx))
    return rgb[40:-40, col, 1].astype(np.float64) - base


def test_speckle_varies_the_stripe_by_its_contrast_where_the_ideal_is_smooth() -> None:
    cam = Pinhole(640, 480)
    depth = cam.plane([0, 0, 1], [0, 0, 0.8])
    sheet = sheet_through([0, 0, 0.8])
    contrast = 0.35
    # A dark floor and a dim laser: the speckle's peaks stay below saturation.
    smooth = _centre_line(
        cam,
        0.8,
        draw_stripe(cam, depth, sheet, laser(speckle_contrast=0.0, power=300), base=20),
        20,
    )
    speckled_rgb = draw_stripe(
        cam, depth, sheet, laser(speckle_contrast=contrast, power=300), base=20, seed=5
    )
    speckled = _centre_line(cam, 0.8, speckled_rgb, 20)
    # The ideal-like line changes only slowly along the stripe (range, incidence): its
    # second difference from row to row is 8-bit rounding.
    assert smooth.min() > 40
    assert np.abs(smooth[2:] - 2 * smooth[1:-1] + smooth[:-2]).mean() / smooth.mean() < 0.02
    factor = speckled / smooth
    assert factor.std() / factor.mean() == pytest.approx(contrast, rel=0.2)
    assert factor.mean() == pytest.approx(1.0, abs=0.06)
    # Grains of a pixel or two: neighbours along the stripe agree, 4 px apart they do not.
    f = factor - factor.mean()
    lag = [float((f[:-k] * f[k:]).mean() / (f * f).mean()) for k in (1, 4)]
    assert lag[0] > 0.4
    assert abs(lag[1]) < 0.15
    # Deterministic per seed, fresh every frame.
    again = draw_stripe(
        cam, depth, sheet, laser(speckle_contrast=contrast, power=300), base=20, seed=5
    )
    assert np.array_equal(again, speckled_rgb)
    second = draw_stripe(
        cam, depth, sheet, laser(speckle_contrast=contrast, power=300), base=20, seed=5, frames=2
    )
    f2 = _centre_line(cam, 0.8, second, 20) / smooth
    assert abs(np.corrcoef(f2, factor)[0, 1]) < 0.3


def test_saturated_light_spills_along_the_row_by_the_bloom_shares() -> None:
    rgb = np.full((3, 9, 3), 200, dtype=np.uint8)
    rows = np.array([1, 1])
    cols = np.array([4, 0])
    light = np.array([[0.0, 100.0, 10.0], [0.0, 20.0, 0.0]])
    composite_saturating(rgb, rows, cols, light, saturation_level=235.0)
    # Green at (1, 4): 300 -> 235 kept, 65 spilled: 0.3 to each neighbour, 0.2 two away.
    # (1, 0): 220, below the level, no spill. Blue: 210 nowhere near it.
    expected = np.full(9, 200.0)
    expected[4] = 235.0
    expected[[3, 5]] += 0.3 * 65
    expected[[2, 6]] += 0.2 * 65
    expected[0] += 20.0
    np.testing.assert_array_equal(rgb[1, :, 1], expected.astype(np.uint8))
    assert rgb[1, 4, 2] == 210 and rgb[1, 4, 0] == 200
    assert (rgb[[0, 2]] == 200).all()


def test_on_a_bright_floor_the_stripe_is_flat_topped_and_blooms() -> None:
    cam = Pinhole(640, 480)
    depth = cam.plane([0, 0, 1], [0, 0, 0.6])
    sheet = sheet_through([0, 0, 0.6])
    cfg = laser(speckle_contrast=0.0, power=600.0)
    bright = draw_stripe(cam, depth, sheet, cfg, base=210)[100:380, :, 1].astype(float)
    # The same light on a black floor (albedo 0.35 instead of 0.35 + 0.65 * 210 / 255): a
    # clean Gaussian, far from saturating.
    dark = draw_stripe(cam, depth, sheet, cfg, base=0)[100:380, :, 1].astype(float)
    assert dark.max() < 200
    clean = np.minimum(210 + dark * (0.35 + 0.65 * 210 / 255) / 0.35, 255)
    assert ((clean > 235) & (clean < 255)).sum(axis=1).min() >= 2  # the Gaussian's shoulders
    # Flat-topped: the light past the level spills, so the core clips at 255 wider than the
    # clean profile reaches 255, and the shoulders next to it are brighter than it.
    flat = (bright >= 254).sum(axis=1)
    assert (flat >= 3).all()
    assert (flat > (clean >= 254).sum(axis=1)).all()
    assert ((bright - clean) > 5).sum(axis=1).min() >= 2
    # Light is never lost from a pixel below the level, only moved.
    assert (bright >= np.floor(np.minimum(clean, 235)) - 1).all()


# -- marine snow -------------------------------------------------------------------------


def _snow(cam: Pinhole, seed: int = 0, **water: object) -> MarineSnow:
    sim = load_config().replace(**{f"sim.water.{k}": v for k, v in water.items()}).sim
    return MarineSnow(
        sim,
        seed,
        fx=cam.fx,
        fy=cam.fy,
        cx=cam.cx,
        cy=cam.cy,
        width=cam.width,
        height=cam.height,
        ray_norm=cam.ray_norm,
        attenuation_per_m=(0.55, 0.12, 0.09),
        laser_rgb=LASER_RGB,
        fan_deg=64.0,
    )


def _laser_pose(sheet: Sheet) -> npt.NDArray[np.float64]:
    """The laser's 4x4 pose for a camera at the world origin (T_world_camera = I)."""
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = sheet.normal, sheet.across, sheet.along, sheet.origin
    return T


def _unproject(cam: Pinhole, seen: SnowInView) -> npt.NDArray[np.float64]:
    """The drawn particles' centres in the camera frame [m]."""
    x = (seen.uv[:, 0] - cam.cx) / cam.fx
    y = (seen.uv[:, 1] - cam.cy) / cam.fy
    return np.stack([x, y, np.ones_like(x)], axis=1) * seen.depth_m[:, None]


def test_snow_in_view_matches_its_density() -> None:
    cam = Pinhole(160, 120)
    density = 2000.0
    snow = _snow(cam, snow_per_m3=density)
    floor_m = 1.0
    depth = cam.plane([0, 0, 1], [0, 0, floor_m])
    rgb = np.zeros((cam.height, cam.width, 3), dtype=np.uint8)
    seen = snow.draw(rgb, depth, np.eye(4), _laser_pose(sheet_through([0, 0, 1])), 0.0)
    u, v = seen.uv[:, 0], seen.uv[:, 1]
    inside = (u >= -0.5) & (u < cam.width - 0.5) & (v >= -0.5) & (v < cam.height - 0.5)
    # The frustum between the nearest drawn depth and the floor.
    near = 0.08
    area_per_z2 = (cam.width / cam.fx) * (cam.height / cam.fy)
    expected = density * area_per_z2 * (floor_m**3 - near**3) / 3
    assert abs(int(inside.sum()) - expected) < 4 * math.sqrt(expected)
    assert (seen.depth_m < floor_m).all()
    # None: nothing drawn.
    empty = np.zeros_like(rgb)
    none = _snow(cam, snow_per_m3=0.0).draw(empty, depth, np.eye(4), np.eye(4), 0.0)
    assert none.uv.shape[0] == 0 and not empty.any()


def test_snow_brightens_pixels_where_it_is_and_hides_behind_nearer_surfaces() -> None:
    cam = Pinhole(160, 120)
    snow = _snow(cam, snow_per_m3=3000.0)
    depth = cam.plane([0, 0, 1], [0, 0, 1.2])
    depth[:, : cam.width // 2] = 0.3  # a surface close in front of the left half
    rgb = np.zeros((cam.height, cam.width, 3), dtype=np.uint8)
    seen = snow.draw(rgb, depth, np.eye(4), _laser_pose(sheet_through([0, 0, 1])), 0.0)
    u = np.rint(seen.uv[:, 0]).astype(int)
    v = np.rint(seen.uv[:, 1]).astype(int)
    on = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    # Drawn where the truth puts them: every blob the lamp model makes visible lights its
    # centre pixel (lamp light falls with the square of the distance from the camera).
    z = seen.depth_m
    p = _unproject(cam, seen)
    sigma_px = np.maximum(seen.radius_px / math.sqrt(2), 0.5)
    peak = (
        LAMP_RADIANCE
        * (LAMP_REF_M / np.linalg.norm(p, axis=1)) ** 2
        * seen.radius_px**2
        / (2 * sigma_px**2)
    )
    visible = on & (peak > 3)
    assert visible.sum() > 20
    assert (rgb[v[visible], u[visible]].min(axis=1) > 0).all()
    # Left of the near surface only particles in front of it.
    left = on & (u < cam.width // 2 - 2)
    assert left.any() and (z[left] < 0.3).all()
    assert (z[on & (u > cam.width // 2 + 2)] > 0.3).any()
    # Off the blobs nothing changed: the lit pixels lie within a few sigma of some particle.
    lit_v, lit_u = np.nonzero(rgb.max(axis=2) > 0)
    d2 = (lit_u[:, None] - seen.uv[None, :, 0]) ** 2 + (lit_v[:, None] - seen.uv[None, :, 1]) ** 2
    reach = (np.ceil(2.5 * np.maximum(seen.radius_px / math.sqrt(2), 0.5)) + 1) ** 2
    assert (d2 <= 2 * reach[None, :]).any(axis=1).all()


def test_snow_in_the_sheet_is_lit_bright_green() -> None:
    cam = Pinhole(640, 480)
    snow = _snow(cam, snow_per_m3=2000.0)
    depth = cam.plane([0, 0, 1], [0, 0, 1.5])
    sheet = sheet_through([0, 0, 1.0])
    rgb = np.zeros((cam.height, cam.width, 3), dtype=np.uint8)
    seen = snow.draw(rgb, depth, np.eye(4), _laser_pose(sheet), 0.0)
    # Lit: exactly those inside the fan within 3 sheet sigmas (+ their radius) of the plane.
    to_p = _unproject(cam, seen) - EMITTER
    r = np.linalg.norm(to_p, axis=1)
    cfg = SimLaserConfig()
    sigma = cfg.sheet_sigma_m + cfg.sigma_growth_per_m * r
    radius_m = seen.radius_px * seen.depth_m / cam.fx
    d = to_p @ sheet.normal
    fan = np.abs(np.arctan2(to_p @ sheet.across, to_p @ sheet.along)) <= math.radians(32)
    np.testing.assert_array_equal(seen.lit, (np.abs(d) < 3 * sigma + radius_m) & fan)
    assert seen.lit.sum() >= 10
    # Those in the sheet's core are bright laser green at their centre pixel; the lamps alone
    # light the others white, here pre-scaled for the water pass to come (which takes more red
    # over the floor's path than over the particle's): never greener than red.
    u = np.rint(seen.uv[:, 0]).astype(int)
    v = np.rint(seen.uv[:, 1]).astype(int)
    on = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height) & (seen.radius_px > 0.5)
    core = rgb[v[on & (np.abs(d) < sigma)], u[on & (np.abs(d) < sigma)]].astype(int)
    assert len(core) >= 3
    assert (core[:, 1] > 60).all()
    assert (core[:, 1] >= core[:, [0, 2]].max(axis=1) + 40).all()
    grey = rgb[v[on & ~seen.lit], u[on & ~seen.lit]].astype(int)
    assert (grey[:, 1] <= grey[:, 0] + 1).mean() > 0.95


def _in_image(
    cam: Pinhole,
    index: npt.NDArray[np.intp],
    p_world: npt.NDArray[np.float64],
    p_cam: npt.NDArray[np.float64],
    radius_m: npt.NDArray[np.float64],
) -> tuple[
    npt.NDArray[np.intp], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]
]:
    """The particles whose centre projects inside the image."""
    u = cam.fx * p_cam[:, 0] / p_cam[:, 2] + cam.cx
    v = cam.fy * p_cam[:, 1] / p_cam[:, 2] + cam.cy
    k = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    return index[k], p_world[k], p_cam[k], radius_m[k]


def test_snow_stays_in_the_water_as_the_camera_moves_and_drifts_with_it() -> None:
    cam = Pinhole(160, 120)
    snow = _snow(cam, snow_per_m3=1000.0)
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, 3] = [0.1, -0.05, 0.02]
    i0, w0, c0, _ = _in_image(cam, *snow.particles_camera(T0, 0.0))
    i1, w1, c1, _ = _in_image(cam, *snow.particles_camera(T1, 0.0))
    # The particles both views hold are the same points of the world, seen shifted.
    both, a, b = np.intersect1d(i0, i1, return_indices=True)
    assert both.size > 0.7 * i1.size
    np.testing.assert_allclose(w1[b], w0[a], atol=1e-9)
    np.testing.assert_allclose(c1[b], c0[a] - T1[:3, 3], atol=1e-9)
    # Later, each has moved with the mean current and sunk at its own slow speed.
    current = np.asarray(load_config().sim.current.mean_mps)
    t = 2.0
    it, wt, _, _ = _in_image(cam, *snow.particles_camera(T0, t))
    both, a, b = np.intersect1d(i0, it, return_indices=True)
    assert both.size > 0.7 * i0.size
    shift = wt[b] - w0[a]
    np.testing.assert_allclose(shift[:, :2], np.broadcast_to(current[:2] * t, (both.size, 2)))
    sink_mps = -(shift[:, 2] - current[2] * t) / t
    assert (sink_mps >= 0.0003 - 1e-9).all() and (sink_mps <= 0.0015 + 1e-9).all()
    # Same seed, same snow; another seed, other snow.
    _, first, _, _ = snow.particles_camera(T0, 0.0)
    _, again, _, _ = _snow(cam, snow_per_m3=1000.0).particles_camera(T0, 0.0)
    _, other, _, _ = _snow(cam, seed=1, snow_per_m3=1000.0).particles_camera(T0, 0.0)
    assert np.array_equal(again, first)
    assert other.shape != first.shape or not np.array_equal(other, first)


def test_turbidity_scales_the_dive_water_only() -> None:
    config = load_config().replace(**{"sim.realism": "ideal"})
    base = config.sim
    assert water_optics(base) == (base.water.attenuation_per_m, base.water.backscatter_rgb)
    ideal_turbid = config.replace(**{"sim.water.turbidity": "turbid"}).sim
    assert water_optics(ideal_turbid) == water_optics(base)
    for level, k in {"clear": 0.5, "coastal": 1.0, "turbid": 2.5}.items():
        dive = config.replace(**{"sim.realism": "dive", "sim.water.turbidity": level}).sim
        att, back = water_optics(dive)
        np.testing.assert_allclose(att, np.asarray(base.water.attenuation_per_m) * k)
        expected = np.minimum(np.asarray(base.water.backscatter_rgb) * k, 255)
        np.testing.assert_allclose(back, expected)


# -- the renderer ------------------------------------------------------------------------

SMALL = {"camera.width": 160, "camera.height": 120, "sim.realtime": False, "sim.realism": "ideal"}
DIVE = {**SMALL, "sim.realism": "dive", "sim.water.noise_sigma": 0.0}
Scene = tuple[mujoco.MjModel, mujoco.MjData]


@pytest.fixture(scope="module")
def dive_scene() -> Scene:
    """The amphora scene under dive, the arm holding the stripe across the view."""
    config = load_config().replace(**DIVE)
    built = build_scene(config, seed=2, scene="amphora")
    m, d = built.model, mujoco.MjData(built.model)
    d.qpos[m.joint("vehicle_z").qposadr[0]] = config.sim.start_pose[2]
    d.qpos[m.joint("Shoulder").qposadr[0]] = 0.2
    d.qpos[m.joint("Elbow").qposadr[0]] = 1.5
    mujoco.mj_forward(m, d)
    return m, d


def _dive_frames(
    scene: Scene, overrides: Mapping[str, object], frames: int = 1
) -> list[RenderedFrame]:
    """`frames` successive frames of a fresh renderer (seed 2) of `scene` under these keys."""
    m, d = scene
    config = load_config().replace(**DIVE, **overrides)
    renderer = CameraRenderer(m, config, seed=2)
    try:
        return [renderer.render(d) for _ in range(frames)]
    finally:
        renderer.close()


def test_dive_frames_have_snow_off_the_stripe_and_repeat_per_seed(dive_scene: Scene) -> None:
    dense = {"sim.water.snow_per_m3": 3000.0}
    with_snow, later = _dive_frames(dive_scene, dense, frames=2)
    (without,) = _dive_frames(dive_scene, {"sim.water.snow_per_m3": 0.0})
    (dark,) = _dive_frames(dive_scene, {"sim.water.snow_per_m3": 0.0, "sim.laser.power": 0.0})
    again, again_later = _dive_frames(dive_scene, dense, frames=2)
    assert np.array_equal(with_snow.rgb, again.rgb)
    assert np.array_equal(later.rgb, again_later.rgb)
    assert not np.array_equal(with_snow.rgb, later.rgb)  # the speckle is fresh each frame
    diff = with_snow.rgb.astype(int) - without.rgb.astype(int)
    specks = (diff.max(axis=2) > 12).astype(np.uint8)
    n, _ = cv2.connectedComponents(specks)
    assert n - 1 >= 10
    # Most of them off the stripe: away from the columns its green light takes.
    stripe = (without.rgb[..., 1].astype(int) - dark.rgb[..., 1].astype(int)) > 20
    assert stripe.any(axis=1).sum() > 0.4 * stripe.shape[0]
    off = cv2.dilate(stripe.astype(np.uint8), np.ones((3, 7), np.uint8)) == 0
    assert (specks.astype(bool) & off).sum() > 0.7 * specks.sum()


def test_turbid_water_is_darker_and_bluer_than_clear(dive_scene: Scene) -> None:
    quiet = {"sim.water.snow_per_m3": 0.0, "sim.laser.power": 0.0}
    (clear,) = _dive_frames(dive_scene, {**quiet, "sim.water.turbidity": "clear"})
    (turbid,) = _dive_frames(dive_scene, {**quiet, "sim.water.turbidity": "turbid"})
    np.testing.assert_array_equal(clear.depth_m, turbid.depth_m)
    c = clear.rgb.reshape(-1, 3).astype(float).mean(axis=0)
    t = turbid.rgb.reshape(-1, 3).astype(float).mean(axis=0)
    assert t.sum() < 0.9 * c.sum()
    assert t[2] / t[0] > 1.5 * (c[2] / c[0])


def test_ideal_frames_do_not_depend_on_the_dive_keys() -> None:
    config = load_config().replace(**SMALL)
    built = build_scene(config, seed=1, scene="amphora")
    m, d = built.model, mujoco.MjData(built.model)
    d.qpos[m.joint("vehicle_z").qposadr[0]] = config.sim.start_pose[2]
    d.qpos[m.joint("Elbow").qposadr[0]] = 1.5
    mujoco.mj_forward(m, d)
    dive_keys = {
        "sim.water.turbidity": "turbid",
        "sim.water.snow_per_m3": 5000.0,
        "sim.laser.speckle_contrast": 0.9,
        "sim.laser.sigma_growth_per_m": 0.01,
        "sim.laser.saturation_level": 60.0,
    }
    frames = []
    for cfg in (config, config.replace(**dive_keys)):
        renderer = CameraRenderer(m, cfg, seed=1)
        frames.append(renderer.render(d).rgb)
        renderer.close()
    assert np.array_equal(frames[0], frames[1])

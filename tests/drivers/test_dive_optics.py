"""The dive camera's optics against known answers: the rendered lens against OpenCV's model
with the advertised calibration, motion blur from the camera's velocity, the lamps' cone and
vignetting, the same seed giving the same frames, and the calibration following the profile."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import cv2
import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from server.api.routes.camera import camera_info as camera_route
from server.config import Config, load_config
from server.drivers.sim import SimDriver
from server.drivers.sim.optics import check_lens, line_kernel, render_camera
from server.drivers.sim.render import SIM_CAMERA, CameraRenderer, RenderedFrame, T_world_site
from server.drivers.sim.scene import build_scene
from server.errors import ConfigError

SMALL_DIVE = {
    "camera.width": 160,
    "camera.height": 120,
    "sim.realtime": False,
    "sim.realism": "dive",
}
# Every effect off but the one under test: no water (and so no noise), no stripe, no snow.
BARE = {
    "sim.water.enabled": False,
    "sim.water.snow_per_m3": 0.0,
    "sim.laser.power": 0.0,
    "sim.camera.exposure_s": 0.0,
    "sim.camera.lamp_hotspot_gain": 1.0,
    "sim.camera.vignetting_corner": 1.0,
}
NO_LENS = {"sim.camera.distortion": [0.0, 0.0, 0.0, 0.0, 0.0]}
JOINTS = {"Slew": 0.0, "Shoulder": 0.2, "Elbow": 1.45}


def _dive(*layers: dict[str, object]) -> Config:
    """The small dive config with `layers` of changes on top, later ones winning."""
    changes: dict[str, object] = dict(SMALL_DIVE)
    for layer in layers:
        changes.update(layer)
    return load_config().replace(**changes)


def _posed(config: Config, seed: int = 1) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The scene of `seed` with the vehicle at its start pose and the arm in `JOINTS`."""
    m = build_scene(config, seed=seed, scene="amphora").model
    d = mujoco.MjData(m)
    for i, v in enumerate(("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")):
        d.qpos[m.joint(v).qposadr[0]] = config.sim.start_pose[i]
    for name, q in JOINTS.items():
        d.qpos[m.joint(name).qposadr[0]] = q
    mujoco.mj_forward(m, d)
    return m, d


@contextmanager
def _renderer(m: mujoco.MjModel, config: Config, seed: int = 1) -> Iterator[CameraRenderer]:
    r = CameraRenderer(m, config, seed)
    try:
        yield r
    finally:
        r.close()


def _gray(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
    return cv2.GaussianBlur(g, (0, 0), 1.0)


def _shift_px(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    """How far patch `b` is displaced from patch `a` [px] (phase correlation)."""
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, win)
    return math.hypot(dx, dy)


def _opencv_rays(
    ref_K: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    distortion: tuple[float, ...],
    size: tuple[int, int],
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Where each output pixel's ray falls in a pinhole reference with matrix `ref_K`: the ray
    cv2.undistortPoints gives it, checked against cv2.projectPoints (the forward model)."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uv = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    D = np.asarray(distortion, dtype=np.float64)
    xy = cv2.undistortPoints(uv, K, D, criteria=criteria).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, D)
    assert np.abs(back.reshape(-1, 2) - uv.reshape(-1, 2)).max() < 1e-3
    map_x = (ref_K[0, 0] * xy[:, 0] + ref_K[0, 2]).reshape(h, w).astype(np.float32)
    map_y = (ref_K[1, 1] * xy[:, 1] + ref_K[1, 2]).reshape(h, w).astype(np.float32)
    return map_x, map_y


def _opencv_expected(
    reference: npt.NDArray[np.uint8],
    ref_K: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    distortion: tuple[float, ...],
    size: tuple[int, int],
) -> npt.NDArray[np.uint8]:
    """The output frame OpenCV's lens model predicts from a pinhole `reference` of the same
    scene: each output pixel takes the reference at the ray cv2.undistortPoints gives it
    (checked against cv2.projectPoints, the model's forward direction)."""
    map_x, map_y = _opencv_rays(ref_K, K, distortion, size)
    # The reference has about 2.5 times the output's resolution: smooth it to the output's.
    smooth = cv2.GaussianBlur(reference, (0, 0), 1.0)
    return cv2.remap(smooth, map_x, map_y, cv2.INTER_LINEAR)  # type: ignore[return-value]


def test_the_rendered_lens_is_opencvs_model_with_the_advertised_calibration() -> None:
    config = _dive(BARE)
    info = SimDriver(config).camera_info  # what the driver advertises (no need to connect)
    assert info.distortion == config.sim.camera.distortion
    assert any(info.distortion)
    m, d = _posed(config)
    with _renderer(m, config) as r:
        frame = r.render(d)
    assert frame.rgb.shape == (120, 160, 3) and frame.depth_m.shape == (120, 160)
    # A pinhole reference of the same scene from the same pose at 480x360, 70 deg wide (it
    # holds every ray of the output's corners), rendered by the same GL camera re-aimed.
    ref_config = load_config().replace(
        **BARE,
        **{
            "camera.width": 480,
            "camera.height": 360,
            "camera.hfov_deg": 70.0,
            "sim.realism": "ideal",
            "sim.realtime": False,
        },
    )
    m.cam_fovy[m.camera(SIM_CAMERA).id] = ref_config.camera.fovy_deg
    with _renderer(m, ref_config) as r:
        ref_frame = r.render(d)
    reference = ref_frame.rgb
    ref_K = np.array(
        [
            [ref_config.camera.fx, 0.0, ref_config.camera.cx],
            [0.0, ref_config.camera.fy, ref_config.camera.cy],
            [0.0, 0.0, 1.0],
        ]
    )
    size = (info.width, info.height)
    expected = _opencv_expected(reference, ref_K, info.K, info.distortion, size)
    flipped = tuple(-k for k in info.distortion)
    wrong_sign = _opencv_expected(reference, ref_K, info.K, flipped, size)
    pinhole = _opencv_expected(reference, ref_K, info.K, (0.0,) * 5, size)
    got, want, bad, flat = (_gray(x) for x in (frame.rgb, expected, wrong_sign, pinhole))
    # Patches at the four corners (where the lens moves things most) and the top centre.
    n = 40
    patches = {
        "top-left": np.s_[:n, :n],
        "top-right": np.s_[:n, -n:],
        "bottom-left": np.s_[-n:, :n],
        "bottom-right": np.s_[-n:, -n:],
        "top-centre": np.s_[:n, 60:100],
    }
    for name, sl in patches.items():
        shift = _shift_px(want[sl], got[sl])
        assert shift < 0.3, f"{name}: the frame is {shift:.2f} px off OpenCV's model"
        error = np.abs(got[sl] - want[sl]).mean()  # 8-bit levels
        assert error < 2.5, name
        if name != "top-centre":
            # The test tells lenses apart: the pinhole and the flipped lens put the corners
            # 3 to 6 px away, and the frame matches neither.
            assert np.abs(got[sl] - flat[sl]).mean() > 4.0 * error, name
            assert np.abs(got[sl] - bad[sl]).mean() > 4.0 * error, name
    # The depth is the output pixels' (warped nearest-neighbour): it matches the reference's
    # depth at the same rays (nearest too) but where the two sample across an edge.
    map_x, map_y = _opencv_rays(ref_K, info.K, info.distortion, size)
    ref_depth = cv2.remap(ref_frame.depth_m, map_x, map_y, cv2.INTER_NEAREST)
    gap = np.abs(frame.depth_m - ref_depth)
    assert np.median(gap) < 0.002 and np.mean(gap < 0.01) > 0.95


def test_the_default_lens_is_monotonic_and_a_folding_one_is_refused() -> None:
    cam = load_config().camera
    check_lens(cam, load_config().sim.camera.distortion)
    with pytest.raises(ConfigError, match="sim.camera.distortion"):
        check_lens(cam, (-0.4, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="sim.camera.distortion"):
        load_config().replace(**{"sim.camera.distortion": [-0.4, 0.0, 0.0, 0.0, 0.0]})
    # Under dive the render is wider than the output (it must hold the corners' rays).
    config = _dive()
    view = render_camera(config)
    assert view.fx < 0.95 * config.camera.fx
    ideal = load_config().replace(
        **{"camera.width": 160, "camera.height": 120, "sim.realism": "ideal"}
    )
    assert render_camera(ideal).fovy_deg == ideal.camera.fovy_deg


def _moving(m: mujoco.MjModel, d: mujoco.MjData, speed_x_mps: float) -> None:
    d.qvel[:] = 0.0
    d.qvel[m.joint("vehicle_x").dofadr[0]] = speed_x_mps
    mujoco.mj_forward(m, d)


def test_motion_blur_follows_the_cameras_velocity_and_is_absent_when_still() -> None:
    exposure_s = 0.02
    config = _dive(BARE, NO_LENS, {"sim.camera.exposure_s": exposure_s})
    m, d = _posed(config)
    with _renderer(m, config) as r, _renderer(m, _dive(BARE, NO_LENS)) as sharp:
        still = sharp.render(d)
        # Still: the frame is the sharp one, bit for bit.
        np.testing.assert_array_equal(r.render(d).rgb, still.rgb)
        _moving(m, d, 1.0)
        moving = r.render(d)
        optics = r._optics
        assert optics is not None and optics.blur is not None
        du, dv = optics.blur.last_displacement_px
    # By hand: the camera moves at v = (1, 0, 0) m/s in the world; a static point at depth Z
    # on the axis moves at fx (-v_x / Z), fy (-v_y / Z) in the image (camera frame velocity).
    T_wc = T_world_site(m, d, config.robot.sites.camera)
    v_cam = T_wc[:3, :3].T @ np.array([1.0, 0.0, 0.0])
    z = float(np.median(still.depth_m[::8, ::8]))
    fx = fy = config.camera.fx  # no lens: the render is the output's pinhole
    want = (exposure_s * fx * -v_cam[0] / z, exposure_s * fy * -v_cam[1] / z)
    assert math.hypot(*want) > 2.0  # a blur worth testing
    np.testing.assert_allclose((du, dv), want, rtol=1e-6, atol=1e-9)
    # The moving frame is the still one smeared along that line, and it is less sharp along
    # the motion than the still frame.
    smeared = cv2.filter2D(still.rgb, -1, line_kernel(*want), borderType=cv2.BORDER_REFLECT)
    assert np.abs(moving.rgb.astype(int) - smeared.astype(int)).max() <= 1
    axis = 1 if abs(want[0]) > abs(want[1]) else 0
    g_still = np.abs(np.diff(still.rgb.astype(float), axis=axis)).mean()
    g_moving = np.abs(np.diff(moving.rgb.astype(float), axis=axis)).mean()
    assert g_moving < 0.7 * g_still
    # The depth is geometry: no blur.
    np.testing.assert_array_equal(moving.depth_m, still.depth_m)


def test_the_lamps_and_vignetting_darken_the_corners_as_modelled() -> None:
    lamps = {"sim.camera.lamp_hotspot_gain": 1.6, "sim.camera.vignetting_corner": 0.7}
    lamp_cone_deg = 70.0
    config = _dive(BARE, NO_LENS, lamps, {"sim.camera.lamp_cone_deg": lamp_cone_deg})
    m, d = _posed(config)
    with _renderer(m, config) as r, _renderer(m, _dive(BARE, NO_LENS)) as flat:
        lit = r.render(d)
        unlit = flat.render(d)
    cam = config.camera
    h, w = cam.height, cam.width
    # By hand, at a corner pixel: the lamp's Gaussian cone (1 / 1.6 at the cone's edge,
    # 35 deg off the axis) times the vignetting (0.7 at the corners) times the lamps' fall
    # with depth, (z_ref / z)^2, z_ref the first frame's median depth.
    z_ref = float(np.median(lit.depth_m[::8, ::8]))
    ratios = {}
    for name, (v, u) in {"top-left": (1, 1), "bottom-left": (h - 2, 1)}.items():
        x, y = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
        theta = math.atan(math.hypot(x, y))
        corner = math.hypot(cam.cx / cam.fx, cam.cy / cam.fy)
        a = (0.7**-0.5 - 1.0) / corner**2
        lamp = 1.6 ** -((theta / math.radians(lamp_cone_deg / 2)) ** 2)
        vignetting = (1.0 + a * (x * x + y * y)) ** -2
        falloff = (z_ref / float(lit.depth_m[v, u])) ** 2
        want = lamp * vignetting * falloff
        sl = np.s_[v - 1 : v + 2, u - 1 : u + 2]
        got = lit.rgb[sl].astype(float).sum() / unlit.rgb[sl].astype(float).sum()
        assert got == pytest.approx(want, abs=0.03), name
        assert want < 0.5  # the corner gets less than half the centre's light
        ratios[name] = got
    # On the axis the lamps' gain is the fall with depth alone.
    c = (h // 2, w // 2)
    on_axis = (z_ref / float(lit.depth_m[c])) ** 2
    sl = np.s_[c[0] - 1 : c[0] + 2, c[1] - 1 : c[1] + 2]
    got_centre = lit.rgb[sl].astype(float).sum() / unlit.rgb[sl].astype(float).sum()
    assert got_centre == pytest.approx(min(on_axis, 255 / 128), abs=0.03)
    assert max(ratios.values()) < 0.6 * got_centre


def _frames(config: Config, seed: int, n: int = 3) -> list[RenderedFrame]:
    m, d = _posed(config, seed)
    out = []
    with _renderer(m, config, seed) as r:
        for i in range(n):
            _moving(m, d, 0.5 + 0.5 * i)  # blur on, and changing
            out.append(r.render(d))
    return out


def test_the_same_seed_gives_the_same_dive_frames() -> None:
    config = _dive({"sim.camera.exposure_s": 0.03})
    a, b, other = _frames(config, 5), _frames(config, 5), _frames(config, 6)
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.depth_m, fb.depth_m)
    assert any(not np.array_equal(fa.rgb, fo.rgb) for fa, fo in zip(a, other, strict=True))


@pytest.fixture(scope="module")
def driver() -> Iterator[SimDriver]:
    with SimDriver(load_config().replace(**SMALL_DIVE)) as drv:
        yield drv


def test_the_advertised_calibration_follows_the_profile(driver: SimDriver) -> None:
    lens = driver.config.sim.camera.distortion
    assert driver.camera_info.distortion == lens
    assert camera_route(driver).distortion == lens  # GET /api/camera
    first = driver.reset(seed=3, scene="urchin", realism="ideal")
    assert driver.camera_info.distortion == driver.config.camera.distortion == (0.0,) * 5
    assert camera_route(driver).distortion == (0.0,) * 5
    assert first.rgb.shape == (120, 160, 3)
    again = driver.reset(seed=3, scene="urchin", realism="dive")
    assert camera_route(driver).distortion == lens
    assert again.rgb.shape == (120, 160, 3)
    # The same seed under dive: the same frames (the driver's own streams included).
    later = driver.wait_frame(again.seq + 3, timeout_s=30)
    repeat = driver.reset(seed=3, scene="urchin", realism="dive")
    repeat_later = driver.wait_frame(repeat.seq + 3, timeout_s=30)
    assert later is not None and repeat_later is not None
    np.testing.assert_array_equal(again.rgb, repeat.rgb)
    assert later.stamp_s == repeat_later.stamp_s
    np.testing.assert_array_equal(later.rgb, repeat_later.rgb)

"""Headless camera rendering for the sim: one GL pass for RGB and depth, then the laser stripe
and the water composited on the CPU.

MuJoCo cannot project light, so the stripe is composited: pixels whose surface (from the depth
buffer) lies on the laser plane, inside the fan and visible from the emitter (ray casts), get a
Gaussian cross-profile of green light. The water then attenuates every channel with the camera
path length and veils it with backscatter, and sensor noise is added. Under the dive profile
the GL pass renders a wider pinhole than the output, and the lamps, motion blur and the lens's
warp to the output camera (`server.drivers.sim.optics`) come in between; stages before the
warp work in that render camera (`fx`, `fy`, `cx`, `cy`, `width`, `height` are its).

Frames: OpenCV camera convention (x right, y down, z along the optical axis). The robot's camera
is its camera site (`robot.sites.camera`, an OpenCV optical frame); MuJoCo's cameras look along
-z with y up, so the scene renders from a camera it adds at that site, turned by
diag(1, -1, -1) (`SIM_CAMERA`, see `server.drivers.sim.scene`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import cast

import cv2
import mujoco
import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.sim.config import SimLaserConfig, WaterConfig
from server.drivers.sim.optics import DiveOptics, PinholeCamera, render_camera
from server.drivers.sim.stripe import DiveStripe, Sheet, stripe_candidates
from server.drivers.sim.water import MarineSnow, water_optics
from server.errors import RenderBackendError
from server.pipeline.laser import LaserConfig

# The camera the scene adds at the robot's camera site, which the renderer draws from.
SIM_CAMERA = "seagrasp_camera"
# Pixels within this many sheet sigmas of the plane are candidates for the stripe.
_STRIPE_SIGMAS = 4.0
# Groups of geoms the emitter's rays can hit: visual surfaces, not the invisible convex pieces.
# Every GL call of every renderer in this process goes through this lock: tests and tools run
# two sims side by side, and the software GL stack is not safe with contexts in two threads
# at once.
_GL_LOCK = threading.RLock()
# Columns of the stripe that share one shadow ray cast from the emitter [px].
_SHADOW_BIN_PX = 6
_RAY_GEOMGROUP = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)


def T_world_site(model: mujoco.MjModel, data: mujoco.MjData, site: str) -> npt.NDArray[np.float64]:
    """4x4 pose of a site in the world, from `data` (after forward or kinematics): the camera
    site is the camera's OpenCV optical frame, the laser site has its x axis along the light
    plane's normal and z along the beam's centre."""
    i = model.site(site).id
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[i].reshape(3, 3)
    T[:3, 3] = data.site_xpos[i]
    return T


@dataclass(frozen=True)
class RenderedFrame:
    """RGB uint8 (H, W, 3) top row first, depth along the optical axis [m] (H, W) float32."""

    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]


class CameraRenderer:
    """Renders the downward camera of one compiled model. Must be used from one thread only
    (the one that created it: the GL context is current there)."""

    def __init__(self, model: mujoco.MjModel, config: Config, seed: int) -> None:
        # The GL pass renders `view` (the render buffer: the output camera in the ideal profile,
        # a wider pinhole under dive, see `server.drivers.sim.optics`); the frame it returns is
        # `self.output`, the config's camera. Every stage before the lens warp works in `view`.
        view = render_camera(config)
        self.output = PinholeCamera.of(config.camera)
        self.width, self.height = view.width, view.height
        self._laser: SimLaserConfig = config.sim.laser  # how the stripe renders
        self._emitter: LaserConfig = config.laser  # the robot's laser: its fan and colour
        self._water: WaterConfig = config.sim.water
        self._model = model
        self._camera_site = config.robot.sites.camera
        self._laser_site = config.robot.sites.laser
        try:
            with _GL_LOCK:
                self._gl = mujoco.GLContext(max(self.width, 640), max(self.height, 480))
                self._gl.make_current()
                self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        except Exception as exc:  # the GL bindings raise several types for a missing backend
            raise RenderBackendError(
                f"no OpenGL backend for headless rendering ({exc}); install Mesa's EGL "
                "(Debian: libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl"
            ) from None
        self._scn = mujoco.MjvScene(model, maxgeom=2000)
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = model.camera(SIM_CAMERA).id
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb_buf = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth_buf = np.empty((self.height, self.width), dtype=np.float32)
        extent = model.stat.extent
        self._near = float(model.vis.map.znear * extent)
        self._far = float(model.vis.map.zfar * extent)
        # Per-pixel ray directions in the OpenCV camera frame (z = 1) and their lengths.
        self.fx, self.fy, self.cx, self.cy = view.fx, view.fy, view.cx, view.cy
        self._rx = ((np.arange(self.width) - self.cx) / self.fx).astype(np.float32)
        self._ry = ((np.arange(self.height) - self.cy) / self.fy).astype(np.float32)
        self._ray_norm = np.sqrt(1.0 + self._rx[None, :] ** 2 + self._ry[:, None] ** 2).astype(
            np.float32
        )
        # The dive's lamps, motion blur and lens (None under ideal: the pinhole is the output).
        self._optics = DiveOptics(config, view, self._rx, self._ry) if config.sim.dive else None
        self._camera_site_id = int(model.site(self._camera_site).id)
        self._laser_rgb = np.asarray(self._emitter.color_rgb, dtype=np.float32) / 255.0
        # The emitter's rays start inside the body that carries it: they skip that body.
        self._laser_body = int(model.site_bodyid[model.site(self._laser_site).id])
        # Water look as lookup tables over the camera path length in centimetres (0..2.55 m):
        # out = in * T(r) + B * (1 - T(r)), T = exp(-attenuation * r) per channel.
        # Under dive the turbidity scales both (`water_optics`); under ideal they are the config's.
        r_m = np.arange(256, dtype=np.float64) / 100.0
        self._attenuation_per_m, backscatter_rgb = water_optics(config.sim)
        att = np.asarray(self._attenuation_per_m)
        trans = np.exp(-np.outer(r_m, att))  # (256, 3)
        self._trans_lut = (
            np.clip(np.round(trans * 255.0), 0, 255).astype(np.uint8).reshape(1, 256, 3)
        )
        veil = np.asarray(backscatter_rgb) * (1.0 - trans)
        self._veil_lut = np.clip(np.round(veil), 0, 255).astype(np.uint8).reshape(1, 256, 3)
        rng = np.random.default_rng([seed, 0x5EA])
        self._noise_rng = np.random.default_rng([seed, 0xA015E])
        sigma = self._water.noise_sigma
        # Sensor noise is the output's (added after the lens warp).
        out_h, out_w = self.output.height, self.output.width
        noise = np.round(rng.normal(0.0, sigma, size=(2 * out_h, 2 * out_w, 3)))
        self._noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        # The dive's stripe (speckle, widening, saturation) and marine snow, in the render
        # buffer; None under ideal (today's Gaussian stripe, clear water column).
        self._stripe: DiveStripe | None = None
        self._snow: MarineSnow | None = None
        if config.sim.dive:
            self._stripe = DiveStripe(self._laser, self.width, self.height, seed)
            if self._water.enabled and self._water.snow_per_m3 > 0:
                self._snow = MarineSnow(
                    config.sim,
                    seed,
                    fx=self.fx,
                    fy=self.fy,
                    cx=self.cx,
                    cy=self.cy,
                    width=self.width,
                    height=self.height,
                    ray_norm=self._ray_norm,
                    attenuation_per_m=self._attenuation_per_m,
                    laser_rgb=self._laser_rgb,
                    fan_deg=self._emitter.fan_deg,
                )

    def close(self) -> None:
        with _GL_LOCK:
            self._gl.make_current()
            self._con.free()
            self._gl.free()

    # -- passes ---------------------------------------------------------------------------

    def _draw(self, data: mujoco.MjData, depth: bool) -> None:
        """Render and read back RGB (and depth) into the buffers, holding the GL lock."""
        mujoco.mjv_updateScene(
            self._model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scn
        )
        with _GL_LOCK:
            self._gl.make_current()
            mujoco.mjr_render(self._viewport, self._scn, self._con)
            mujoco.mjr_readPixels(
                self._rgb_buf, self._depth_buf if depth else None, self._viewport, self._con
            )

    def render_bare(self, data: mujoco.MjData) -> npt.NDArray[np.uint8]:
        """RGB only: no depth read, no laser, no water (the benchmark's reference)."""
        self._draw(data, depth=False)
        return cast(npt.NDArray[np.uint8], cv2.flip(self._rgb_buf, 0))

    def render(self, data: mujoco.MjData) -> RenderedFrame:
        """The camera frame, `data` after mj_forward: the GL pass, the stripe, (dive: marine
        snow, lamps), the water, (dive: motion blur, the lens warp to the output camera),
        sensor noise. `depth_m` is the output pixels' depth."""
        self._draw(data, depth=True)
        # OpenCV's stubs type every output as "any numeric"; flip keeps the input's dtype.
        rgb = cast(npt.NDArray[np.uint8], cv2.flip(self._rgb_buf, 0))
        zbuf = cast(npt.NDArray[np.float32], cv2.flip(self._depth_buf, 0))
        # OpenGL's non-linear depth buffer to metres along the optical axis.
        depth = zbuf
        depth *= np.float32(self._near / self._far - 1.0)
        depth += np.float32(1.0)
        np.divide(np.float32(self._near), depth, out=depth)
        self._add_laser(rgb, depth, data)
        if self._snow is not None:
            self._add_snow(rgb, depth, data)
        optics = self._optics
        if optics is not None and optics.light is not None:
            rgb = optics.light(rgb, depth)
        if self._water.enabled:
            rgb = self._add_water(rgb, depth)
        if optics is not None:
            if optics.blur is not None:
                rgb = optics.blur(rgb, depth, *self.camera_velocity(data))
            if optics.warp is not None:
                rgb, depth = optics.warp(rgb, depth)
        if self._water.enabled and self._water.noise_sigma > 0:
            rgb = self._add_noise(rgb)
        return RenderedFrame(rgb=rgb, depth_m=depth)

    def camera_velocity(
        self, data: mujoco.MjData
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(angular [rad/s], linear [m/s]) velocity of the camera site in its own (OpenCV)
        frame, from `data` after mj_forward."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(
            self._model, data, mujoco.mjtObj.mjOBJ_SITE, self._camera_site_id, vel, 1
        )
        return vel[:3], vel[3:]

    # -- effects --------------------------------------------------------------------------

    def laser_plane_camera(
        self, data: mujoco.MjData
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(P0, n): the laser plane in the OpenCV camera frame, from the sim's own laser site."""
        T_wc = T_world_site(self._model, data, self._camera_site)
        T_wl = T_world_site(self._model, data, self._laser_site)
        R_cw = T_wc[:3, :3].T
        return R_cw @ (T_wl[:3, 3] - T_wc[:3, 3]), R_cw @ T_wl[:3, 0]

    def _add_laser(
        self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32], data: mujoco.MjData
    ) -> None:
        cfg = self._laser
        if self._stripe is not None:
            self._stripe.begin_frame()
        if cfg.power <= 0:
            return
        if self._stripe is not None:
            self._add_dive_stripe(rgb, depth, data, self._stripe)
            return
        p0, n = self.laser_plane_camera(data)
        rows, cols, dist = self._stripe_candidates(depth, p0, n)
        if rows.size == 0:
            return
        z = depth[rows, cols].astype(np.float64)
        far = z > 0.98 * self._far
        p_cam = np.stack([self._rx[cols] * z, self._ry[rows] * z, z], axis=1)
        T_wc = T_world_site(self._model, data, self._camera_site)
        T_wl = T_world_site(self._model, data, self._laser_site)
        p_world = p_cam @ T_wc[:3, :3].T + T_wc[:3, 3]
        emitter = T_wl[:3, 3]
        to_point = p_world - emitter
        r = np.linalg.norm(to_point, axis=1)
        direction = to_point / r[:, None]
        # Inside the fan: the angle from the beam centre (z) within the plane (y-z).
        along = direction @ T_wl[:3, 2]
        across = direction @ T_wl[:3, 1]
        in_fan = (
            (along > 0)
            & (np.abs(np.arctan2(across, along)) <= math.radians(self._emitter.fan_deg) / 2)
            & ~far
        )
        idx = np.nonzero(in_fan)[0]
        if idx.size == 0:
            return
        idx = idx[self._visible_from_emitter(data, emitter, direction, r, rows, cols, idx)]
        if idx.size == 0:
            return
        rr, cc = rows[idx], cols[idx]
        profile = np.exp(-0.5 * (dist[idx] / cfg.sheet_sigma_m) ** 2)
        # Spreading of the fan with range (normalised at 0.5 m) and absorption on the way in.
        falloff = np.minimum(1.0, 0.5 / r[idx])
        if self._water.enabled:
            falloff *= np.exp(-self._water.attenuation_per_m[1] * r[idx])
        base = rgb[rr, cc].astype(np.float32)
        albedo = 0.35 + 0.65 * base.mean(axis=1, keepdims=True) / 255.0
        add = (cfg.power * profile * falloff)[:, None] * albedo * self._laser_rgb[None, :]
        rgb[rr, cc] = np.clip(base + add, 0, 255).astype(np.uint8)

    def _add_dive_stripe(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        data: mujoco.MjData,
        stripe: DiveStripe,
    ) -> None:
        """The dive's stripe (`server.drivers.sim.stripe`): the ideal stripe's plane, fan and
        shadows, with a sheet that widens with range and incidence, speckle and saturation."""
        T_wc = T_world_site(self._model, data, self._camera_site)
        T_wl = T_world_site(self._model, data, self._laser_site)
        sheet = Sheet.from_poses(T_wc, T_wl, self._emitter.fan_deg)

        def emitter_sees(
            rows: npt.NDArray[np.intp],
            cols: npt.NDArray[np.intp],
            beam: npt.NDArray[np.float64],
            r: npt.NDArray[np.float64],
        ) -> npt.NDArray[np.bool_]:
            direction = beam @ T_wc[:3, :3].T  # to the world frame
            every = np.arange(r.size)
            return self._visible_from_emitter(data, T_wl[:3, 3], direction, r, rows, cols, every)

        stripe.add(
            rgb,
            depth,
            sheet=sheet,
            rx=self._rx,
            ry=self._ry,
            max_ray_norm=float(self._ray_norm.max()),
            power=self._laser.power,
            laser_rgb=self._laser_rgb,
            attenuation_per_m=self._attenuation_per_m[1] if self._water.enabled else None,
            far_m=self._far,
            emitter_sees=emitter_sees,
        )

    def _add_snow(
        self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32], data: mujoco.MjData
    ) -> None:
        """Marine snow (`server.drivers.sim.water`) into the render buffer, lit by the lamps
        and, inside the sheet where the emitter's rays reach, by the laser."""
        assert self._snow is not None

        def emitter_sees(
            emitter: npt.NDArray[np.float64],
            direction: npt.NDArray[np.float64],
            r: npt.NDArray[np.float64],
        ) -> npt.NDArray[np.bool_]:
            hit = np.full(r.size, -1.0)
            geomid = np.zeros(r.size, dtype=np.int32)
            mujoco.mj_multiRay(
                self._model,
                data,
                emitter,
                np.ascontiguousarray(direction).ravel(),
                _RAY_GEOMGROUP,
                1,
                self._laser_body,
                geomid,
                hit,
                None,
                r.size,
                10.0,
            )
            return cast(npt.NDArray[np.bool_], (hit < 0) | (hit > r))

        T_wc = T_world_site(self._model, data, self._camera_site)
        T_wl = T_world_site(self._model, data, self._laser_site)
        self._snow.draw(rgb, depth, T_wc, T_wl, float(data.time), emitter_sees)

    def _visible_from_emitter(
        self,
        data: mujoco.MjData,
        emitter: npt.NDArray[np.float64],
        direction: npt.NDArray[np.float64],
        r: npt.NDArray[np.float64],
        rows: npt.NDArray[np.intp],
        cols: npt.NDArray[np.intp],
        idx: npt.NDArray[np.intp],
    ) -> npt.NDArray[np.bool_]:
        """Which candidates `idx` the emitter sees: the first surface its ray meets is theirs.

        Shadows change slowly along the stripe, so one ray is cast per bin of
        `_SHADOW_BIN_PX` columns in each row and its answer holds for the whole bin.
        """
        key = rows[idx] * (self.width // _SHADOW_BIN_PX + 1) + cols[idx] // _SHADOW_BIN_PX
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        rep = idx[first]
        hit = np.full(rep.size, -1.0)
        geomid = np.zeros(rep.size, dtype=np.int32)
        mujoco.mj_multiRay(
            self._model,
            data,
            emitter,
            np.ascontiguousarray(direction[rep]).ravel(),
            _RAY_GEOMGROUP,
            1,
            self._laser_body,
            geomid,
            hit,
            None,
            rep.size,
            10.0,
        )
        tolerance = 0.004 + 0.01 * r[rep]
        lit = (hit >= 0) & (hit > r[rep] - tolerance)
        return lit[inverse]

    def _stripe_candidates(
        self,
        depth: npt.NDArray[np.float32],
        p0: npt.NDArray[np.float64],
        n: npt.NDArray[np.float64],
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64]]:
        """Pixels within `_STRIPE_SIGMAS` sheet sigmas of the plane, and their signed distance
        to it [m] (`server.drivers.sim.stripe.stripe_candidates`). Overlapping search windows
        repeat a pixel, which is harmless here (the ideal stripe is written, not accumulated)."""
        band = _STRIPE_SIGMAS * self._laser.sheet_sigma_m
        return stripe_candidates(depth, self._rx, self._ry, p0, n, band)

    def _add_water(
        self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.uint8]:
        # Camera path length in cm as a LUT index (1 cm steps change transmission by < 0.6 %).
        idx = cv2.convertScaleAbs(depth * self._ray_norm, alpha=100.0)
        idx3 = cv2.merge([idx, idx, idx])
        trans = cv2.LUT(idx3, self._trans_lut)
        veil = cv2.LUT(idx3, self._veil_lut)
        out = cv2.multiply(rgb, trans, scale=1.0 / 255.0)
        out = cv2.add(out, veil)
        # Saturating uint8 arithmetic on uint8 images stays uint8.
        return cast(npt.NDArray[np.uint8], out)

    def _add_noise(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Sensor noise on the output frame: a random window of the precomputed noise."""
        h, w = self.output.height, self.output.width
        oy = int(self._noise_rng.integers(0, h))
        ox = int(self._noise_rng.integers(0, w))
        sl = np.s_[oy : oy + h, ox : ox + w]
        out = cv2.subtract(cv2.add(rgb, self._noise_pos[sl]), self._noise_neg[sl])
        return cast(npt.NDArray[np.uint8], out)

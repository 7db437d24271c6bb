"""The dive's water: turbidity, and marine snow drifting through the camera's view.

Turbidity scales the water's beam attenuation and backscatter (`sim.water.turbidity`); the
renderer bakes the result into its lookup tables at construction. Marine snow is a world of
particles that moves with the water (the mean current, and a slow sink): each frame projects
them with the render camera, hides those behind the surface the depth buffer holds, and adds
each as a small blob of light, faint where only the vehicle's lamps light it, bright laser
green where it lies inside the laser's sheet and fan.

Frames: world z up; camera frames are OpenCV's (x right, y down, z along the optical axis); the
laser frame has x along the light plane's normal and z along the beam's centre.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.drivers.sim.config import SimConfig

# Turbidity's factor on attenuation and backscatter.
TURBIDITY_GAIN: dict[str, float] = {"clear": 0.5, "coastal": 1.0, "turbid": 2.5}
# Random stream of the snow's particles (own stream per effect, drawn once at construction).
_SNOW_TAG = 0x50A0
# Snow is drawn out to this depth along the optical axis [m]: beyond it a 2 mm particle is
# under two pixels across at 640 px and the water veils it.
SNOW_RANGE_M = 1.3
# Nearest a particle is drawn [m] (closer ones would fill the frame, and are rare).
_SNOW_NEAR_M = 0.08
# Sinking speed range [m/s]: flocs of a few millimetres sink at tens of metres a day.
_SINK_MPS = (0.0003, 0.0015)
# Radiance of a lamp-lit particle at `LAMP_REF_M` from the camera [8-bit units], falling off
# with the square of its distance (the lamps sit by the camera).
LAMP_RADIANCE = 60.0
LAMP_REF_M = 0.5
# A particle inside the sheet scatters the laser this much more than a white surface would.
_SNOW_LASER_GAIN = 2.5
# A particle is lit by the sheet out to this many sheet sigmas (plus its radius) of the plane.
_SHEET_SIGMAS = 3.0
# Smallest blob drawn: a Gaussian of this sigma [px] carries the light of sub-pixel particles.
_MIN_BLOB_SIGMA_PX = 0.5
# A blob's stamp reaches this many sigmas from its centre (under 10 % of its light beyond).
_STAMP_SIGMAS = 2.0
# Largest stamp radius [px]: a blob this close is a blur across the frame's corner anyway.
_MAX_STAMP_HALF_PX = 32


def water_optics(
    sim: SimConfig,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(attenuation_per_m (r, g, b) [1/m], backscatter_rgb (8-bit)): the config's own under
    `ideal`, scaled by the turbidity's factor under `dive` (backscatter capped at 255)."""
    water = sim.water
    if not sim.dive:
        return water.attenuation_per_m, water.backscatter_rgb
    k = TURBIDITY_GAIN[water.turbidity]
    a = water.attenuation_per_m
    b = water.backscatter_rgb
    return (
        (a[0] * k, a[1] * k, a[2] * k),
        (min(b[0] * k, 255.0), min(b[1] * k, 255.0), min(b[2] * k, 255.0)),
    )


@dataclass(frozen=True)
class SnowInView:
    """The particles one frame draws (not occluded at their centre), in the render camera.

    `uv` (N, 2) pixel centre (x right, y down) [px], `depth_m` (N,) along the optical axis,
    `radius_px` (N,) projected radius, `lit` (N,) bool inside the laser's sheet and fan and
    seen by the emitter."""

    uv: npt.NDArray[np.float64]
    depth_m: npt.NDArray[np.float64]
    radius_px: npt.NDArray[np.float64]
    lit: npt.NDArray[np.bool_]


# (emitter position (3,), unit directions (N, 3), ranges (N,)) in the world -> (N,) bool: the
# emitter's ray reaches that far unobstructed.
EmitterSight = Callable[
    [npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]],
    npt.NDArray[np.bool_],
]


class MarineSnow:
    """Particles in the water column around the camera, drawn into the render buffer.

    The particles fill a cube of side `period_m` that tiles the world (periodic): each frame
    takes every particle's copy nearest a point ahead of the camera, so the cube always covers
    the view out to `SNOW_RANGE_M` whatever the camera's orientation, while each particle
    stays put in the water (it moves with the mean current and sinks slowly). `snow_per_m3 =
    0` draws nothing.
    """

    def __init__(
        self,
        sim: SimConfig,
        seed: int,
        *,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        width: int,
        height: int,
        ray_norm: npt.NDArray[np.float32],
        attenuation_per_m: tuple[float, float, float],
        laser_rgb: npt.NDArray[np.float32],
        fan_deg: float,
    ) -> None:
        water = sim.water
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy
        self.width, self.height = width, height
        self._ray_norm_flat = np.ascontiguousarray(ray_norm).reshape(-1)
        self._power = sim.laser.power
        self._sheet_sigma_m = sim.laser.sheet_sigma_m
        self._sigma_growth = sim.laser.sigma_growth_per_m
        self._laser_rgb = laser_rgb.astype(np.float64)
        self._half_fan_rad = math.radians(fan_deg) / 2
        self._water_on = water.enabled
        self._att = np.asarray(attenuation_per_m, dtype=np.float64)
        self._drift_mps = np.asarray(sim.current.mean_mps, dtype=np.float64)
        # The cube must hold the frustum out to SNOW_RANGE_M: the sphere about the frustum's
        # middle point that reaches its far corners.
        tan_x = max(cx, width - cx) / fx
        tan_y = max(cy, height - cy) / fy
        self._ahead_m = SNOW_RANGE_M / 2
        self.period_m = 2.0 * SNOW_RANGE_M * math.sqrt(0.25 + tan_x**2 + tan_y**2)
        count = int(round(water.snow_per_m3 * self.period_m**3))
        rng = np.random.default_rng([seed, _SNOW_TAG])
        self._pos0 = rng.uniform(0.0, self.period_m, size=(count, 3))
        lo, hi = water.snow_radius_m
        self._radius_m = rng.uniform(min(lo, hi), max(lo, hi), size=count)
        self._sink_mps = rng.uniform(*_SINK_MPS, size=count)

    @property
    def count(self) -> int:
        """Particles in one period cube."""
        return int(self._radius_m.size)

    def particles_camera(
        self, T_world_camera: npt.NDArray[np.float64], time_s: float
    ) -> tuple[
        npt.NDArray[np.intp],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
    ]:
        """(index (N,), p_world (N, 3), p_cam (N, 3), radius_m (N,)) of the particles in front
        of the camera, nearer than `SNOW_RANGE_M` along its axis, at sim time `time_s` [s]."""
        R_wc = T_world_camera[:3, :3]
        cam = T_world_camera[:3, 3]
        centre = cam + R_wc[:, 2] * self._ahead_m
        drift = self._drift_mps * time_s
        pos = self._pos0 + drift
        pos[:, 2] -= self._sink_mps * time_s
        half = self.period_m / 2
        rel = np.mod(pos - centre + half, self.period_m) - half
        # Depth along the axis first (most particles are behind or beside the view), then the
        # camera coordinates of the rest; row vectors: R_cw v = v @ R_wc.
        z = rel @ R_wc[:, 2] + self._ahead_m
        ahead = np.nonzero((z > _SNOW_NEAR_M) & (z < SNOW_RANGE_M))[0]
        rel = rel[ahead]
        p_cam = (rel + (centre - cam)) @ R_wc
        return ahead, rel + centre, p_cam, self._radius_m[ahead]

    def draw(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        T_world_camera: npt.NDArray[np.float64],
        T_world_laser: npt.NDArray[np.float64],
        time_s: float,
        emitter_sees: EmitterSight | None = None,
    ) -> SnowInView:
        """Add the particles' light to `rgb` (H, W, 3) in place, behind nothing `depth` (H, W)
        [m along the optical axis] holds nearer; returns what was drawn.

        `emitter_sees` says which lit particles the emitter's rays reach (shadows); without it
        every particle inside the sheet and fan is lit."""
        empty = SnowInView(np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0, bool))
        if self.count == 0:
            return empty
        _, p_world, p_cam, radius_m = self.particles_camera(T_world_camera, time_s)
        z = p_cam[:, 2]
        u = self.fx * p_cam[:, 0] / z + self.cx
        v = self.fy * p_cam[:, 1] / z + self.cy
        rad_px = self.fx * radius_m / z
        sigma_px = np.maximum(rad_px / math.sqrt(2.0), _MIN_BLOB_SIGMA_PX)
        margin = np.minimum(np.ceil(_STAMP_SIGMAS * sigma_px), _MAX_STAMP_HALF_PX)
        on = (u > -margin) & (u < self.width + margin) & (v > -margin) & (v < self.height + margin)
        # Hidden behind the surface at its centre pixel (the surface's depth there).
        ui = np.clip(np.rint(u), 0, self.width - 1).astype(np.intp)
        vi = np.clip(np.rint(v), 0, self.height - 1).astype(np.intp)
        on &= depth[vi, ui] > z
        keep = np.nonzero(on)[0]
        if keep.size == 0:
            return empty
        p_world, p_cam, radius_m = p_world[keep], p_cam[keep], radius_m[keep]
        z, u, v = z[keep], u[keep], v[keep]
        rad_px, sigma_px = rad_px[keep], sigma_px[keep]

        # Lamp light: grey, with the inverse square of the distance from the camera.
        dist_cam = np.linalg.norm(p_cam, axis=1)
        lamp = LAMP_RADIANCE * (LAMP_REF_M / dist_cam) ** 2
        light = np.repeat(lamp[:, None], 3, axis=1)
        lit = self._in_sheet(p_world, radius_m, T_world_laser, emitter_sees)
        if lit.any():
            emitter = T_world_laser[:3, 3]
            r = np.linalg.norm(p_world[lit] - emitter, axis=1)
            d_plane = (p_world[lit] - emitter) @ T_world_laser[:3, 0]
            sigma = self._sheet_sigma_m + self._sigma_growth * r + radius_m[lit]
            profile = np.exp(-0.5 * (d_plane / sigma) ** 2)
            falloff = np.minimum(1.0, 0.5 / r)
            if self._water_on:
                falloff *= np.exp(-self._att[1] * r)
            green = _SNOW_LASER_GAIN * self._power * profile * falloff
            light[lit] += green[:, None] * self._laser_rgb[None, :]
        # A blob of the particle's energy: peak * 2 pi sigma^2 = radiance * pi radius^2.
        peak = light * (rad_px**2 / (2.0 * sigma_px**2))[:, None]
        self._splat(rgb, depth, u, v, z, dist_cam, sigma_px, peak)
        return SnowInView(np.stack([u, v], axis=1), z, rad_px, lit)

    def _in_sheet(
        self,
        p_world: npt.NDArray[np.float64],
        radius_m: npt.NDArray[np.float64],
        T_world_laser: npt.NDArray[np.float64],
        emitter_sees: EmitterSight | None,
    ) -> npt.NDArray[np.bool_]:
        """Which particles lie inside the fan and within `_SHEET_SIGMAS` of the sheet."""
        emitter = T_world_laser[:3, 3]
        to_p = p_world - emitter
        r = np.linalg.norm(to_p, axis=1)
        d_plane = to_p @ T_world_laser[:3, 0]
        along = to_p @ T_world_laser[:3, 2]
        across = to_p @ T_world_laser[:3, 1]
        sigma = self._sheet_sigma_m + self._sigma_growth * r
        lit = (
            (np.abs(d_plane) < _SHEET_SIGMAS * sigma + radius_m)
            & (along > 0)
            & (np.abs(np.arctan2(across, along)) <= self._half_fan_rad)
        )
        idx = np.nonzero(lit)[0]
        if idx.size and emitter_sees is not None:
            lit[idx] = emitter_sees(emitter, to_p[idx] / r[idx, None], r[idx])
        return lit

    def _splat(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        u: npt.NDArray[np.float64],
        v: npt.NDArray[np.float64],
        z: npt.NDArray[np.float64],
        dist_cam: npt.NDArray[np.float64],
        sigma_px: npt.NDArray[np.float64],
        peak: npt.NDArray[np.float64],
    ) -> None:
        """Add Gaussian blobs of peak `peak` (N, 3) and sigma `sigma_px` at (u, v), pixel by
        pixel behind nothing nearer than `z`. Blobs share a round stamp of a power-of-two
        radius (`_STAMP_SIGMAS`, at most `_MAX_STAMP_HALF_PX`), one vectorised pass per
        size."""
        need = np.minimum(np.ceil(_STAMP_SIGMAS * sigma_px), _MAX_STAMP_HALF_PX)
        half_px = (2 ** np.ceil(np.log2(np.maximum(need, 1.0)))).astype(np.intp)
        cu = np.rint(u).astype(np.intp)
        cv = np.rint(v).astype(np.intp)
        depth_flat = np.ascontiguousarray(depth).reshape(-1)
        flat_all, add_all = [], []
        for h in np.unique(half_px):
            sel = np.nonzero(half_px == h)[0]
            ox, oy = _stamp(int(h))
            px = cu[sel, None] + ox[None, :]
            py = cv[sel, None] + oy[None, :]
            ok = (px >= 0) & (px < self.width) & (py >= 0) & (py < self.height)
            blob, tap = np.nonzero(ok)
            flat = py[blob, tap] * self.width + px[blob, tap]
            surface = np.take(depth_flat, flat)
            front = np.nonzero(surface > z[sel[blob]])[0]
            blob, tap, flat = blob[front], tap[front], flat[front]
            i = sel[blob]
            du = cu[i] + ox[tap] - u[i]
            dv = cv[i] + oy[tap] - v[i]
            add = np.exp(-0.5 * (du * du + dv * dv) / sigma_px[i] ** 2)[:, None] * peak[i]
            if self._water_on:
                # The water pass attenuates each pixel over the surface's path; the particle's
                # light travels only its own: pre-scale it by the difference (LUT span 2.55 m).
                path_s = np.minimum(surface[front] * np.take(self._ray_norm_flat, flat), 2.55)
                path_p = np.minimum(dist_cam[i], 2.55)
                add *= np.exp(np.outer(path_s - path_p, self._att))
            flat_all.append(flat)
            add_all.append(add)
        flat = np.concatenate(flat_all)
        if flat.size:
            add_light(rgb, flat, np.concatenate(add_all))


@functools.cache
def _stamp(half: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Column and row offsets of a round stamp of radius `half` (+ 0.5) [px]."""
    off = np.arange(-half, half + 1)
    ox, oy = np.meshgrid(off, off)
    round_ = ox * ox + oy * oy <= (half + 0.5) ** 2
    return ox[round_], oy[round_]


def pixel_rows(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """`rgb` (H, W, 3) as (H * W, 3) without a copy (pixel index row * W + col): flat
    indexing is several times faster than indexing by (row, col) pairs."""
    pix = rgb.reshape(-1, 3)
    if not np.shares_memory(pix, rgb):
        raise ValueError("the image must be C-contiguous to be written through a flat view")
    return pix


def add_light(
    rgb: npt.NDArray[np.uint8], flat: npt.NDArray[np.intp], light: npt.NDArray[np.float64]
) -> None:
    """Add `light` (N, 3) [8-bit units] to the pixels `flat` (N,) (row * width + col) of `rgb`
    (H, W, 3, C-contiguous) in place, summing repeats and clipping at 255."""
    targets, inverse = np.unique(flat, return_inverse=True)
    total = np.stack(
        [np.bincount(inverse, weights=light[:, ch], minlength=targets.size) for ch in range(3)],
        axis=1,
    )
    pix = pixel_rows(rgb)
    pix[targets] = np.minimum(np.take(pix, targets, axis=0) + total, 255.0).astype(np.uint8)

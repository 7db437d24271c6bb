"""The dive's laser stripe: the light a real sheet leaves on the seafloor, not the detector's
clean Gaussian.

- Width. The sheet's 1-sigma half-thickness grows with the range r from the emitter (beam
  divergence), sigma(r) = sheet_sigma_m + sigma_growth_per_m * r, and with the incidence i
  between the beam and the surface normal, sigma(r) / max(cos i, min_incidence_cos). The
  slab geometry (the profile is taken over the distance to the plane) already widens the
  footprint by 1 / cos i on an inclined surface; this term is the further spread of the light
  into a rough surface at oblique incidence (`min_incidence_cos = 1` turns it off). The same
  light spread over a wider line has a lower peak: the profile's height scales with
  sigma(0.5 m) / sigma (0.5 m: the reference range of the fan's spreading).
- Speckle. The light is multiplied by a log-normal field of mean 1 and contrast (std / mean)
  `speckle_contrast`, correlated over about a pixel (subjective speckle: its grain is the
  camera's, so the field lives in the image), at a fresh offset each frame.
- Saturation. Where a pixel's value would pass `saturation_level`, the stripe's light beyond
  it spills into the neighbouring pixels along the row (blooming), and every pixel clips at
  255: a flat-topped, widened profile on bright surfaces.

Frames: OpenCV camera frame (x right, y down, z along the optical axis) of the render buffer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from server.drivers.sim.config import SimLaserConfig
from server.drivers.sim.water import add_light, pixel_rows

# Column step of the coarse search for the stripe [px].
_COARSE_STEP = 8
# Widest half-window the dive's search evaluates either side of a crossing [px].
_MAX_HALF_WINDOW_PX = 32
# Random streams: the speckle field (once, at construction) and its per-frame offsets.
_SPECKLE_FIELD_TAG = 0x5BEC
_SPECKLE_FRAME_TAG = 0x5BED
# Pixels within this many (dive) sigmas of the plane get light: under 1.2 % of the peak beyond.
DIVE_STRIPE_SIGMAS = 3.0
# Correlation of the speckle grains in the image: Gaussian blur of a white field [px].
_SPECKLE_GRAIN_PX = 0.8
# The field is this much larger than the image each way; each frame reads it at its own
# shift, at least this step away from the last frame's in each direction [px].
_SPECKLE_SHIFT_PX = 64
_SPECKLE_MIN_STEP_PX = 8
# Range at which the sheet's peak is the ideal stripe's (the fan's falloff is 1 there) [m].
_REFERENCE_RANGE_M = 0.5
# Share of a saturated pixel's excess light spilled to each side, 1 and 2 columns away (the
# pixel keeps none of it: it is full).
_BLOOM_SHARE = (0.3, 0.2)


@dataclass(frozen=True)
class Sheet:
    """The laser's light sheet in the render camera's frame (OpenCV): the emitter `origin` [m],
    the plane's unit `normal` (the laser frame's x), the fan's in-plane unit axes `across` (y)
    and `along` (z, the beam's centre), and half the fan's angle [rad]."""

    origin: npt.NDArray[np.float64]
    normal: npt.NDArray[np.float64]
    across: npt.NDArray[np.float64]
    along: npt.NDArray[np.float64]
    half_fan_rad: float

    @classmethod
    def from_poses(
        cls,
        T_world_camera: npt.NDArray[np.float64],
        T_world_laser: npt.NDArray[np.float64],
        fan_deg: float,
    ) -> Sheet:
        """From the camera's and the laser's 4x4 poses in the world."""
        R_cw = T_world_camera[:3, :3].T
        return cls(
            origin=R_cw @ (T_world_laser[:3, 3] - T_world_camera[:3, 3]),
            normal=R_cw @ T_world_laser[:3, 0],
            across=R_cw @ T_world_laser[:3, 1],
            along=R_cw @ T_world_laser[:3, 2],
            half_fan_rad=math.radians(fan_deg) / 2,
        )


class StripePixels(NamedTuple):
    """Pixels of the dive's stripe (`DiveStripe.candidates`): rows, cols, signed distance to
    the plane `dist` [m] and widened sheet sigma there [m], the index of the search window
    each came from, and each window's row and centre column (where the surface crosses the
    plane)."""

    rows: npt.NDArray[np.intp]
    cols: npt.NDArray[np.intp]
    dist: npt.NDArray[np.float64]
    sigma: npt.NDArray[np.float64]
    window: npt.NDArray[np.intp]
    window_rows: npt.NDArray[np.intp]
    window_cols: npt.NDArray[np.intp]


# (rows (N,), cols (N,), unit beam directions (N, 3) and ranges (N,) from the emitter, in the
# camera frame) -> (N,) bool: the emitter's first hit along the beam is that pixel's surface.
StripeSight = Callable[
    [
        npt.NDArray[np.intp],
        npt.NDArray[np.intp],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
    ],
    npt.NDArray[np.bool_],
]


class DiveStripe:
    """The dive's stripe model for one render buffer of `width` x `height` pixels."""

    def __init__(self, laser: SimLaserConfig, width: int, height: int, seed: int) -> None:
        self.width, self.height = width, height
        self.sheet_sigma_m = laser.sheet_sigma_m
        self.sigma_growth_per_m = laser.sigma_growth_per_m
        self.min_incidence_cos = laser.min_incidence_cos
        self.saturation_level = laser.saturation_level
        self.speckle_contrast = laser.speckle_contrast
        self._frame_rng = np.random.default_rng([seed, _SPECKLE_FRAME_TAG])
        self._offset = (0, 0)
        self._speckle: npt.NDArray[np.float32] | None = None
        if self.speckle_contrast > 0:
            rng = np.random.default_rng([seed, _SPECKLE_FIELD_TAG])
            shape = (height + _SPECKLE_SHIFT_PX, width + _SPECKLE_SHIFT_PX)
            white = rng.standard_normal(shape, dtype=np.float32)
            blurred = cv2.GaussianBlur(white, (0, 0), _SPECKLE_GRAIN_PX)
            g = (blurred / np.float32(blurred.std())).astype(np.float32)
            # Log-normal of mean 1 and std / mean = contrast.
            s = math.sqrt(math.log1p(self.speckle_contrast**2))
            self._speckle = np.exp(np.float32(s) * g - np.float32(0.5 * s * s))

    def begin_frame(self) -> None:
        """Draw this frame's speckle offset (once per frame, whether a stripe shows or not)."""
        # Each shift moves on from the last by at least `_SPECKLE_MIN_STEP_PX` (modulo the
        # margin) in both directions, so consecutive frames never share a grain pattern.
        n = _SPECKLE_SHIFT_PX + 1
        lo, hi = _SPECKLE_MIN_STEP_PX, n - _SPECKLE_MIN_STEP_PX
        oy = (self._offset[0] + int(self._frame_rng.integers(lo, hi + 1))) % n
        ox = (self._offset[1] + int(self._frame_rng.integers(lo, hi + 1))) % n
        self._offset = (oy, ox)

    def sigma_m(
        self, r_m: npt.NDArray[np.float64], cos_incidence: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """The sheet's 1-sigma half-thickness [m] at range `r_m` from the emitter, widened by
        the incidence (cosine `cos_incidence`)."""
        sigma_r = self.sheet_sigma_m + self.sigma_growth_per_m * r_m
        return sigma_r / np.maximum(cos_incidence, self.min_incidence_cos)

    def peak(self, sigma_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Relative height of the profile of half-thickness `sigma_m` (the same light over a
        wider line), 1 at the reference range at normal incidence."""
        return (self.sheet_sigma_m + self.sigma_growth_per_m * _REFERENCE_RANGE_M) / sigma_m

    def speckle(
        self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.intp]
    ) -> npt.NDArray[np.float32] | float:
        """The speckle factor (mean 1) at pixels (rows, cols) in this frame."""
        if self._speckle is None:
            return 1.0
        oy, ox = self._offset
        field = self._speckle
        return np.take(field.reshape(-1), (rows + oy) * field.shape[1] + (cols + ox))

    def add(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        *,
        sheet: Sheet,
        rx: npt.NDArray[np.float32],
        ry: npt.NDArray[np.float32],
        max_ray_norm: float,
        power: float,
        laser_rgb: npt.NDArray[np.float32],
        attenuation_per_m: float | None,
        far_m: float,
        emitter_sees: StripeSight | None = None,
    ) -> None:
        """Add the stripe to `rgb` (H, W, 3) in place, where the surface `depth` (H, W) [m along
        the optical axis] crosses `sheet`.

        Args:
            rx, ry: the render camera's ray slopes per column and row (the ray is (rx, ry, 1)).
            max_ray_norm: the longest ray |(rx, ry, 1)| of the buffer.
            power: `sim.laser.power`; laser_rgb: the laser's colour, 0..1 per channel.
            attenuation_per_m: the water's green attenuation on the way in (None: no water).
            far_m: the far clip; pixels at it are empty water.
            emitter_sees: shadows, asked once per search window at its crossing (None: every
                pixel in the fan is lit).
        """
        found = self.candidates(depth, rx, ry, sheet, max_ray_norm)
        rows, cols, dist, sigma = found.rows, found.cols, found.dist, found.sigma
        if rows.size == 0:
            return
        z = depth[rows, cols].astype(np.float64)
        o = sheet.origin
        x, y, zz = rx[cols] * z - o[0], ry[rows] * z - o[1], z - o[2]
        r = np.sqrt(x * x + y * y + zz * zz)
        a, b = sheet.along, sheet.across
        along = x * a[0] + y * a[1] + zz * a[2]
        across = x * b[0] + y * b[1] + zz * b[2]
        keep = (
            (along > 0)
            & (np.abs(across) <= math.tan(sheet.half_fan_rad) * along)
            & (z <= 0.98 * far_m)
        )
        if emitter_sees is not None and keep.any():
            # One shadow ray per window, from its crossing: a window spans one surface.
            wr, wc = found.window_rows, found.window_cols
            wz = depth[wr, wc].astype(np.float64)
            to_w = np.stack([rx[wc] * wz, ry[wr] * wz, wz], axis=1) - o
            w_r = np.linalg.norm(to_w, axis=1)
            keep &= emitter_sees(wr, wc, to_w / w_r[:, None], w_r)[found.window]
        k = np.nonzero(keep)[0]
        if k.size == 0:
            return
        rows, cols, dist, r, sigma = rows[k], cols[k], dist[k], r[k], sigma[k]
        profile = self.peak(sigma) * np.exp(-0.5 * (dist / sigma) ** 2)
        # As the ideal stripe: the fan's spreading (1 at 0.5 m) and absorption on the way in.
        falloff = np.minimum(1.0, 0.5 / r)
        if attenuation_per_m is not None:
            falloff *= np.exp(-attenuation_per_m * r)
        base = np.take(pixel_rows(rgb), rows * rgb.shape[1] + cols, axis=0).astype(np.float64)
        albedo = 0.35 + (0.65 / 3 / 255.0) * (base[:, 0] + base[:, 1] + base[:, 2])
        amplitude = power * profile * falloff * albedo * self.speckle(rows, cols)
        light = amplitude[:, None] * laser_rgb.astype(np.float64)[None, :]
        self.composite(rgb, rows, cols, light)

    def candidates(
        self,
        depth: npt.NDArray[np.float32],
        rx: npt.NDArray[np.float32],
        ry: npt.NDArray[np.float32],
        sheet: Sheet,
        max_ray_norm: float,
    ) -> StripePixels:
        """The distinct pixels within `DIVE_STRIPE_SIGMAS` of the sheet, their signed distance
        to its plane and the sheet's widened sigma there, and the windows they were found in.

        The signed distance is evaluated on every `_COARSE_STEP`-th column. Where it changes
        sign between two samples the surface crosses the plane: the normal and the range there
        give the crossing's sigma, and its slope along the row (m per px) how many columns
        either side the band spans. Samples already within the unwidened band with no crossing
        next to them (a surface grazing the sheet) are crossings of their own. Only those
        windows are evaluated at full resolution, so the cost follows the stripe's width, not
        the widest band the incidence floor allows.
        """
        h, w = depth.shape
        step = _COARSE_STEP
        n, p0 = sheet.normal, sheet.origin
        c = float(n @ p0)
        zc = depth[:, ::step]
        coarse = zc * ((n[0] * rx[::step])[None, :] + (n[1] * ry)[:, None] + n[2]) - c
        pos = coarse > 0
        cross = pos[:, :-1] != pos[:, 1:]
        r_x, j_x = np.nonzero(cross)
        d0, d1 = coarse[r_x, j_x], coarse[r_x, j_x + 1]
        # (A non-finite depth, which a GL read should never give, puts it mid-way.)
        u_x = (j_x + np.clip(np.nan_to_num(d0 / (d0 - d1), nan=0.5), 0.0, 1.0)) * step
        slope_x = np.abs(d1 - d0) / step
        # The range from the emitter is at most the pixel's own plus the camera-emitter baseline.
        reach = zc * np.float32(max_ray_norm) + np.float32(np.linalg.norm(p0))
        near = np.abs(coarse) < DIVE_STRIPE_SIGMAS * (
            self.sheet_sigma_m + self.sigma_growth_per_m * reach
        )
        near[:, :-1] &= ~cross
        near[:, 1:] &= ~cross
        r_n, j_n = np.nonzero(near)
        wc = coarse.shape[1]
        here = coarse[r_n, j_n]
        left = np.abs(here - coarse[r_n, np.maximum(j_n - 1, 0)])
        right = np.abs(coarse[r_n, np.minimum(j_n + 1, wc - 1)] - here)
        rows_e = np.concatenate([r_x, r_n])
        if rows_e.size == 0:
            empty = np.empty(0, dtype=np.intp)
            return StripePixels(empty, empty, np.empty(0), np.empty(0), empty, empty, empty)
        u_e = np.concatenate([u_x, (j_n * step).astype(np.float64)])
        slope_e = np.concatenate([slope_x, np.maximum(left, right) / step])
        cu = np.clip(np.rint(u_e), 0, w - 1).astype(np.intp)
        z = depth[rows_e, cu].astype(np.float64)
        good = np.nonzero(np.isfinite(z) & np.isfinite(slope_e))[0]
        rows_e, cu, z, slope_e = rows_e[good], cu[good], z[good], slope_e[good]
        to_point = np.stack([rx[cu] * z, ry[rows_e] * z, z], axis=1) - p0
        r = np.linalg.norm(to_point, axis=1)
        beam = to_point / r[:, None]
        sigma_e = self.sigma_m(r, incidence_cos(depth, rows_e, cu, rx, ry, beam))
        half = np.minimum(
            np.ceil(DIVE_STRIPE_SIGMAS * sigma_e / np.maximum(slope_e, 1e-9)), _MAX_HALF_WINDOW_PX
        ).astype(np.intp)
        half = np.maximum(half, 1)
        # Each window's columns, clipped to the image; in a row a window starts past the end of
        # every earlier one (sorted by row, then start), so no pixel comes twice.
        start = np.maximum(cu - half, 0)
        end = np.minimum(cu + half, w - 1)
        order = np.lexsort((start, rows_e))
        rows_e, start, end, sigma_e = rows_e[order], start[order], end[order], sigma_e[order]
        cu = cu[order]
        line = rows_e * (2 * w)  # rows apart by more than a row's width
        reached = np.maximum.accumulate(line + end)
        start = np.maximum(line + start, np.concatenate([[-1], reached[:-1] + 1])) - line
        length = np.maximum(end - start + 1, 0)
        entry = np.repeat(np.arange(rows_e.size), length)
        offset = np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)
        cols = start[entry] + offset
        rows = rows_e[entry]
        zz = depth[rows, cols].astype(np.float64)
        dist = zz * (n[0] * rx[cols] + n[1] * ry[rows] + n[2]) - c
        sigma = sigma_e[entry]
        keep = np.nonzero(np.abs(dist) < DIVE_STRIPE_SIGMAS * sigma)[0]
        return StripePixels(
            rows[keep], cols[keep], dist[keep], sigma[keep], entry[keep], rows_e, cu
        )

    def composite(
        self,
        rgb: npt.NDArray[np.uint8],
        rows: npt.NDArray[np.intp],
        cols: npt.NDArray[np.intp],
        light: npt.NDArray[np.float64],
    ) -> None:
        """Add the stripe's `light` (N, 3) [8-bit units] at the distinct pixels (rows, cols) of
        `rgb` (H, W, 3) in place: light that would take a pixel past the saturation level
        spills into its row's neighbours; every pixel clips at 255."""
        composite_saturating(rgb, rows, cols, light, self.saturation_level)


def composite_saturating(
    rgb: npt.NDArray[np.uint8],
    rows: npt.NDArray[np.intp],
    cols: npt.NDArray[np.intp],
    light: npt.NDArray[np.float64],
    saturation_level: float,
) -> None:
    """See `DiveStripe.composite`; (rows, cols) must be distinct. Only the added light spills
    (the scene under it is the renderer's, already clipped)."""
    width = rgb.shape[1]
    flat = rows * width + cols
    pix = pixel_rows(rgb)
    base = np.take(pix, flat, axis=0).astype(np.float64)
    excess = np.clip(base + light - saturation_level, 0.0, light)
    # The stripe's own pixels are distinct: written at once; then the spill, which may land
    # on them or twice on one pixel, is added (clipping twice at 255 equals clipping once).
    pix[flat] = np.minimum(base + light - excess, 255.0).astype(np.uint8)
    spill = np.nonzero(excess.max(axis=1) > 0)[0]
    if spill.size == 0:
        return
    parts_flat, parts_light = [], []
    c_spill, f_spill, e_spill = cols[spill], flat[spill], excess[spill]
    for step, share in enumerate(_BLOOM_SHARE, start=1):
        for side in (-step, step):
            c = c_spill + side
            ok = (c >= 0) & (c < width)
            parts_flat.append(f_spill[ok] + side)
            parts_light.append(share * e_spill[ok])
    add_light(rgb, np.concatenate(parts_flat), np.concatenate(parts_light))


def incidence_cos(
    depth: npt.NDArray[np.float32],
    rows: npt.NDArray[np.intp],
    cols: npt.NDArray[np.intp],
    rx: npt.NDArray[np.float32],
    ry: npt.NDArray[np.float32],
    beam_cam: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """|cos| of the angle between the unit beam directions `beam_cam` (N, 3) and the surface
    normal at pixels (rows, cols), the normal from the depth buffer's gradient.

    Each tangent is the difference to the neighbour (left or right, up or down) whose depth is
    closer to the pixel's, so a depth edge next to the pixel does not tilt its normal. `rx`,
    `ry` are the render camera's ray slopes per column and row (the ray is (rx, ry, 1)).
    """
    h, w = depth.shape
    z = depth[rows, cols].astype(np.float64)

    def nearer(
        a: npt.NDArray[np.intp],
        b: npt.NDArray[np.intp],
        z_a: npt.NDArray[np.float32],
        z_b: npt.NDArray[np.float32],
        at: npt.NDArray[np.intp],
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.float64]]:
        """The neighbour index (a or b) whose depth is closer to the pixel's, and its depth;
        one clipped at the border (equal to `at`) is never taken."""
        d_a = np.where(a == at, np.inf, np.abs(z_a - z))
        d_b = np.where(b == at, np.inf, np.abs(z_b - z))
        take_b = d_b <= d_a
        return np.where(take_b, b, a), np.where(take_b, z_b, z_a).astype(np.float64)

    cl, cr = np.maximum(cols - 1, 0), np.minimum(cols + 1, w - 1)
    ru, rd = np.maximum(rows - 1, 0), np.minimum(rows + 1, h - 1)
    c2, zc = nearer(cl, cr, depth[rows, cl], depth[rows, cr], cols)
    r2, zr = nearer(ru, rd, depth[ru, cols], depth[rd, cols], rows)
    # Tangents to the neighbours along the row (a) and the column (b), camera frame.
    x0, y0 = rx[cols] * z, ry[rows] * z
    ax, ay, az = rx[c2] * zc - x0, y0 * (zc / z) - y0, zc - z
    bx, by, bz = x0 * (zr / z) - x0, ry[r2] * zr - y0, zr - z
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    dot = np.abs(nx * beam_cam[:, 0] + ny * beam_cam[:, 1] + nz * beam_cam[:, 2])
    return np.where(norm > 0, np.minimum(dot / np.maximum(norm, 1e-300), 1.0), 1.0)


def stripe_candidates(
    depth: npt.NDArray[np.float32],
    rx: npt.NDArray[np.float32],
    ry: npt.NDArray[np.float32],
    p0: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    band_m: float,
    band_per_m: float = 0.0,
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64]]:
    """Pixels within `band_m` + `band_per_m` * depth of the plane (P0 `p0`, unit normal `n`, in
    the camera frame), and their signed distance to it [m]; `rx`, `ry` are the camera's ray
    slopes per column and row. A pixel may come more than once.

    The signed distance z * (n . ray) - n . P0 is smooth along a row except at depth edges, so
    it is evaluated on every `_COARSE_STEP`-th column first; only windows around a sign change
    (or a coarse sample already in the band) are evaluated at full resolution.
    """
    band = band_m
    step = _COARSE_STEP
    width = depth.shape[1]
    c = float(n @ p0)
    rx_c = rx[::step]
    coarse = depth[:, ::step] * ((n[0] * rx_c)[None, :] + (n[1] * ry)[:, None] + n[2]) - c
    pos = coarse > 0
    near = np.abs(coarse) < (band if band_per_m == 0 else band + band_per_m * depth[:, ::step])
    near[:, :-1] |= pos[:, :-1] != pos[:, 1:]
    rows_c, cols_c = np.nonzero(near)
    if rows_c.size == 0:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty, np.empty(0)
    # The sign change lies between samples j and j + 1; a sample in the band may have
    # neighbours in it on both sides. Overlapping windows repeat a pixel.
    offsets = np.arange(-step // 2, step + step // 2 + 1)
    cols = (cols_c[:, None] * step + offsets[None, :]).ravel()
    rows = np.repeat(rows_c, offsets.size)
    keep = (cols >= 0) & (cols < width)
    rows, cols = rows[keep], cols[keep]
    z = depth[rows, cols].astype(np.float64)
    dist = z * (n[0] * rx[cols] + n[1] * ry[rows] + n[2]) - c
    inside = np.abs(dist) < (band if band_per_m == 0 else band + band_per_m * z)
    return rows[inside], cols[inside], dist[inside]

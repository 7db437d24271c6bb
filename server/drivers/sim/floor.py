"""The simulated seafloor's shape: the flat plane z = 0 of the ideal profile, or the dive's
relief, as height samples that MuJoCo's height field and the truth share.

World frame, z up, metres. `z[i][j]` is the floor's height at x = x0 + j d, y = y0 + i d.

The dive floor (`dive_floor`) is sand ripples (crests meandering, sharper than their
troughs, a weaker cross set over them), a plane slope, and stones and shells as bumps, drawn
from the seed. MuJoCo draws and collides a height field as two triangles per grid cell, split
along the diagonal from sample (i, j) to (i + 1, j + 1); `FloorTruth.height_at` interpolates
the same triangles, so the truth is the surface the camera, the DVL and the physics see. The
height field's cells are `hfield_factor` truth samples wide (a software GL pays for every
triangle in view); the truth samples its triangles exactly (`FloorTruth.resampled`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from server.drivers.sim.config import FloorConfig

# The floor's own random stream: np.random.default_rng([seed, FLOOR_STREAM]).
FLOOR_STREAM = 0xF1002
# The floor's mean height is 0 over this disc around the floor point under the start pose [m],
# so the start altitude stays the robot package's.
MEAN_RADIUS_M = 0.5
# Stones: width (diameter of their footprint) and height ranges [m]; they sit partly buried.
STONE_WIDTH_M = (0.04, 0.10)
STONE_HEIGHT_M = (0.015, 0.04)
# Shells: a shallow dome about 1 cm high and a few cm across [m].
SHELL_WIDTH_M = (0.03, 0.06)
SHELL_HEIGHT_M = (0.006, 0.012)
# The cross ripple set: amplitude relative to the main set, turn from it [rad], and its
# wavelength relative to the main one.
CROSS_RIPPLE_GAIN = 0.2
CROSS_RIPPLE_TURN_RAD = (0.3, 0.7)
CROSS_RIPPLE_WAVELENGTH = (0.8, 1.3)
# Meandering of the crests: a phase warp [rad] and amplitude modulation (fraction) made of
# plane waves whose wavelengths lie in this range [m].
RIPPLE_WARP_RAD = 1.2
RIPPLE_MODULATION = 0.25
RIPPLE_IRREGULARITY_WAVELENGTH_M = (0.4, 1.5)
# Thickness of the height field's solid below its lowest sample (MuJoCo's base) [m].
HFIELD_BASE_M = 0.1
# The plane that carries the floor on beyond the height field lies this far under its lowest
# sample, so it never shows through the relief [m].
OUTSIDE_DROP_M = 0.002


@dataclass(frozen=True)
class FloorTruth:
    """The true seafloor: its mean height and a height field over the area around the start
    pose (world frame, z up) [m]."""

    z_mean: float
    origin_xy: tuple[float, float]  # (x0, y0) of sample z[0][0] [m]
    spacing_m: float
    z: npt.NDArray[np.float64]  # (rows along y, columns along x) heights [m]

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Floor height at world (x, y) [m], interpolated on MuJoCo's triangles (each cell
        split along its diagonal from sample (i, j) to (i + 1, j + 1)); points outside the
        field take the nearest edge's heights."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        rows, cols = self.z.shape
        u = np.clip((x - self.origin_xy[0]) / self.spacing_m, 0.0, cols - 1.0)
        v = np.clip((y - self.origin_xy[1]) / self.spacing_m, 0.0, rows - 1.0)
        j0 = np.minimum(np.floor(u).astype(np.intp), cols - 2)
        i0 = np.minimum(np.floor(v).astype(np.intp), rows - 2)
        fu, fv = u - j0, v - i0
        z = self.z
        z00, z11 = z[i0, j0], z[i0 + 1, j0 + 1]
        # Below the diagonal (fu >= fv): triangle (0,0) (1,0) (1,1); above: (0,0) (0,1) (1,1).
        lower = z00 + fu * (z[i0, j0 + 1] - z00) + fv * (z11 - z[i0, j0 + 1])
        upper = z00 + fv * (z[i0 + 1, j0] - z00) + fu * (z11 - z[i0 + 1, j0])
        return np.asarray(np.where(fu >= fv, lower, upper))

    @property
    def centre_xy(self) -> tuple[float, float]:
        """World (x, y) of the field's centre [m]."""
        rows, cols = self.z.shape
        return (
            self.origin_xy[0] + 0.5 * (cols - 1) * self.spacing_m,
            self.origin_xy[1] + 0.5 * (rows - 1) * self.spacing_m,
        )

    def grid(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """World x and y of every sample, each shaped like `z` [m]."""
        rows, cols = self.z.shape
        x = self.origin_xy[0] + self.spacing_m * np.arange(cols)
        y = self.origin_xy[1] + self.spacing_m * np.arange(rows)
        return np.broadcast_to(x[None, :], (rows, cols)), np.broadcast_to(y[:, None], (rows, cols))

    def resampled(self, factor: int) -> FloorTruth:
        """The same surface sampled `factor` times as densely (spacing / factor), on the same
        origin and square: exact, each new sample lying on this field's triangles (their
        diagonals run the same way at both spacings)."""
        if factor == 1:
            return self
        rows, cols = self.z.shape
        fine = self.spacing_m / factor
        x = self.origin_xy[0] + fine * np.arange((cols - 1) * factor + 1)
        y = self.origin_xy[1] + fine * np.arange((rows - 1) * factor + 1)
        z = self.height_at(x[None, :], y[:, None])
        z[::factor, ::factor] = self.z  # the shared samples as they are, not re-interpolated
        return FloorTruth(z_mean=float(z.mean()), origin_xy=self.origin_xy, spacing_m=fine, z=z)

    def as_dict(self) -> dict[str, object]:
        return {
            "z_mean": self.z_mean,
            "heightfield": {
                "origin_xy": list(self.origin_xy),
                "spacing_m": self.spacing_m,
                "z": np.round(self.z, 6).tolist(),
            },
        }


@dataclass(frozen=True)
class KeepClear:
    """A disc of the floor where no stone or shell lies (where the object is laid) [m]."""

    x: float
    y: float
    radius_m: float


def flat_floor(centre_xy: tuple[float, float], extent_m: float, spacing_m: float) -> FloorTruth:
    """The ideal floor, the plane z = 0, sampled over a square of side `extent_m` [m]."""
    n = int(round(extent_m / spacing_m)) + 1
    half = (n - 1) * spacing_m / 2
    return FloorTruth(
        z_mean=0.0,
        origin_xy=(centre_xy[0] - half, centre_xy[1] - half),
        spacing_m=spacing_m,
        z=np.zeros((n, n)),
    )


def _plane_waves(
    rng: np.random.Generator,
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    count: int,
    wavelength_m: tuple[float, float],
) -> npt.NDArray[np.float64]:
    """Smooth random field of unit standard deviation: `count` plane waves of random
    direction, phase and wavelength in `wavelength_m`, at world (x, y) [m]."""
    angle = rng.uniform(0.0, 2.0 * math.pi, count)
    k = 2.0 * math.pi / rng.uniform(*wavelength_m, count)
    phase = rng.uniform(0.0, 2.0 * math.pi, count)
    field = np.zeros_like(x)
    for a, kk, p in zip(angle, k, phase, strict=True):
        field += np.sin(kk * (math.cos(a) * x + math.sin(a) * y) + p)
    return field * math.sqrt(2.0 / count)


def _ripple_profile(phase: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A sand ripple's cross-section over its phase [rad]: crests sharper than troughs, from
    -1 (trough) to +1 (crest)."""
    return np.sin(phase) - 0.2 * np.cos(2.0 * phase) - 0.2


def _add_bumps(
    z: npt.NDArray[np.float64],
    rng: np.random.Generator,
    origin_xy: tuple[float, float],
    spacing_m: float,
    count: int,
    width_m: tuple[float, float],
    height_m: tuple[float, float],
    exponent: float,
    keep_clear: Sequence[KeepClear],
) -> int:
    """Add `count` elliptic bumps at uniform random places: a footprint of semi-axes drawn
    from `width_m` / 2, turned at random, height from `height_m`, profile
    h (1 - r^2)^exponent (0.5: a half ellipsoid, a stone; 1: a shallow dome, a shell). Bumps
    whose footprint reaches into a keep-clear disc are dropped (after their draw, so the
    stream stays the same). Returns how many were laid."""
    rows, cols = z.shape
    x0, y0 = origin_xy
    cx = rng.uniform(x0, x0 + (cols - 1) * spacing_m, count)
    cy = rng.uniform(y0, y0 + (rows - 1) * spacing_m, count)
    a = 0.5 * rng.uniform(*width_m, count)
    b = a * rng.uniform(0.55, 1.0, count)
    turn = rng.uniform(0.0, math.pi, count)
    h = rng.uniform(*height_m, count)
    laid = 0
    for k in range(count):
        if any(math.hypot(cx[k] - c.x, cy[k] - c.y) < c.radius_m + a[k] for c in keep_clear):
            continue
        j0 = max(0, int(math.floor((cx[k] - a[k] - x0) / spacing_m)))
        j1 = min(cols, int(math.ceil((cx[k] + a[k] - x0) / spacing_m)) + 1)
        i0 = max(0, int(math.floor((cy[k] - a[k] - y0) / spacing_m)))
        i1 = min(rows, int(math.ceil((cy[k] + a[k] - y0) / spacing_m)) + 1)
        if j0 >= j1 or i0 >= i1:
            continue
        dx = x0 + spacing_m * np.arange(j0, j1)[None, :] - cx[k]
        dy = y0 + spacing_m * np.arange(i0, i1)[:, None] - cy[k]
        c, s = math.cos(turn[k]), math.sin(turn[k])
        r2 = ((c * dx + s * dy) / a[k]) ** 2 + ((-s * dx + c * dy) / b[k]) ** 2
        z[i0:i1, j0:j1] += h[k] * np.maximum(1.0 - r2, 0.0) ** exponent
        laid += 1
    return laid


def hfield_factor(cfg: FloorConfig) -> int:
    """How many truth samples span one cell of MuJoCo's height field (>= 1)."""
    return max(1, round(cfg.hfield_spacing_m / cfg.spacing_m))


def dive_floor(
    cfg: FloorConfig,
    seed: int,
    centre_xy: tuple[float, float],
    keep_clear: Sequence[KeepClear] = (),
) -> FloorTruth:
    """The dive's seafloor as MuJoCo's height field samples: every `hfield_factor(cfg)`
    times `cfg.spacing_m` over a square of side about `cfg.extent_m` centred on `centre_xy`
    (the floor point under the camera at the start pose) [m], deterministic from `seed`
    (`.resampled(hfield_factor(cfg))` gives the truth's samples of the same surface).

    Sand ripples of crest-to-trough height and wavelength drawn in `cfg.ripple_height_m` and
    `cfg.ripple_wavelength_m`, in a direction drawn per seed, their crests meandering; a
    plane slope of up to `cfg.max_slope_deg` in a random direction; stones and shells
    (`cfg.stones_per_m2`, `cfg.shells_per_m2`, Poisson counts) as bumps, none in the
    `keep_clear` discs. The mean height over `MEAN_RADIUS_M` around `centre_xy` is 0.
    """
    rng = np.random.default_rng([seed, FLOOR_STREAM])
    d = cfg.spacing_m * hfield_factor(cfg)
    n = int(round(cfg.extent_m / d)) + 1
    half = (n - 1) * d / 2
    origin = (centre_xy[0] - half, centre_xy[1] - half)
    rel = d * np.arange(n) - half  # sample coordinates relative to the centre [m]
    x, y = np.meshgrid(rel, rel)  # x along columns, y along rows

    # Every draw happens whatever the magnitudes, in this order: a key at 0 switches its
    # effect off without changing what the others draw.
    ripple_h = rng.uniform(*cfg.ripple_height_m)
    wavelength = rng.uniform(*cfg.ripple_wavelength_m)
    direction = rng.uniform(0.0, math.pi)
    phase0 = rng.uniform(0.0, 2.0 * math.pi)
    cross_turn = rng.uniform(*CROSS_RIPPLE_TURN_RAD) * rng.choice([-1.0, 1.0])
    cross_wavelength = wavelength * rng.uniform(*CROSS_RIPPLE_WAVELENGTH)
    cross_phase0 = rng.uniform(0.0, 2.0 * math.pi)
    slope_rad = math.radians(rng.uniform(0.0, cfg.max_slope_deg))
    slope_dir = rng.uniform(0.0, 2.0 * math.pi)
    warp = _plane_waves(rng, x, y, 6, RIPPLE_IRREGULARITY_WAVELENGTH_M)
    modulation = _plane_waves(rng, x, y, 6, RIPPLE_IRREGULARITY_WAVELENGTH_M)
    area = cfg.extent_m**2
    n_stones = int(rng.poisson(cfg.stones_per_m2 * area))
    n_shells = int(rng.poisson(cfg.shells_per_m2 * area))

    z = np.zeros((n, n))
    if ripple_h > 0.0:
        along = math.cos(direction) * x + math.sin(direction) * y
        phase = 2.0 * math.pi * along / wavelength + phase0 + RIPPLE_WARP_RAD * warp
        amplitude = 0.5 * ripple_h * np.clip(1.0 + RIPPLE_MODULATION * modulation, 0.4, 1.4)
        z += amplitude * _ripple_profile(phase)
        c_dir = direction + cross_turn
        c_along = math.cos(c_dir) * x + math.sin(c_dir) * y
        c_phase = 2.0 * math.pi * c_along / cross_wavelength + cross_phase0 + RIPPLE_WARP_RAD * warp
        z += CROSS_RIPPLE_GAIN * amplitude * np.sin(c_phase)
    z += math.tan(slope_rad) * (math.cos(slope_dir) * x + math.sin(slope_dir) * y)
    _add_bumps(z, rng, origin, d, n_stones, STONE_WIDTH_M, STONE_HEIGHT_M, 0.5, keep_clear)
    _add_bumps(z, rng, origin, d, n_shells, SHELL_WIDTH_M, SHELL_HEIGHT_M, 1.0, keep_clear)
    z -= z[x**2 + y**2 <= MEAN_RADIUS_M**2].mean()
    # The heights MuJoCo will hold: normalised to [0, 1] in float32, scaled back.
    z_min, span = float(z.min()), float(z.max() - z.min())
    if span > 0.0:
        z = z_min + span * ((z - z_min) / span).astype(np.float32).astype(np.float64)
    return FloorTruth(z_mean=float(z.mean()), origin_xy=origin, spacing_m=d, z=z)


def add_floor_hfield(spec: mujoco.MjSpec, floor: FloorTruth, material: str) -> None:
    """Add `floor` to `spec` as MuJoCo's height field "floor" (hfield asset and geom named
    "floor", with `material`), plus the plane "floor_outside" a little under its lowest
    sample, which carries the floor on beyond the field.

    MuJoCo's hfield: rows along +y from the field's -y edge, columns along +x, elevation
    normalised to [0, 1] times size[2] above the geom's origin: that origin sits at the
    lowest sample."""
    rows, cols = floor.z.shape
    z_min = float(floor.z.min())
    span = float(floor.z.max()) - z_min
    data = (floor.z - z_min) / span if span > 0.0 else np.zeros_like(floor.z)
    hfield = spec.add_hfield(
        name="floor",
        nrow=rows,
        ncol=cols,
        size=[
            0.5 * (cols - 1) * floor.spacing_m,
            0.5 * (rows - 1) * floor.spacing_m,
            max(span, 1e-6),
            HFIELD_BASE_M,
        ],
    )
    hfield.userdata = data.astype(np.float32).ravel().tolist()
    cx, cy = floor.centre_xy
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="floor",
        pos=[cx, cy, z_min],
        material=material,
        friction=[1.0, 0.01, 0.001],
        condim=3,
    )
    spec.worldbody.add_geom(
        name="floor_outside",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[10, 10, 0.1],
        pos=[cx, cy, z_min - OUTSIDE_DROP_M],
        material=material,
        friction=[1.0, 0.01, 0.001],
        condim=3,
    )


def texture_period_m(texrepeat: float) -> float:
    """Side of the floor square one tile of a 2D texture covers [m], for a material with
    `texuniform` and `texrepeat` [1/m], on the plane and on a height field alike (MuJoCo maps
    s = texrepeat x / 2 on both)."""
    return 2.0 / texrepeat


def align_texture(
    texture: npt.NDArray[np.uint8], centre_xy: tuple[float, float], period_m: float
) -> npt.NDArray[np.uint8]:
    """The tileable `texture` shifted so that a height field centred at world `centre_xy`
    shows it where the plane at the world origin shows it (to within half a texel).

    MuJoCo maps texture coordinates (s, t) from the geom's own frame: on the plane
    s = x / P, t = -y / P (mod 1) from the world origin; on a height field
    s = (x - cx) / P - 1/2, t = -(y - cy) / P - 1/2 from its centre, P the period."""
    rows, cols = texture.shape[:2]
    shift_cols = round((centre_xy[0] / period_m + 0.5) * cols)
    shift_rows = round((-centre_xy[1] / period_m + 0.5) * rows)
    return np.roll(texture, (-shift_rows, -shift_cols), axis=(0, 1))


def resting_height(
    floor: FloorTruth,
    vertices_world_xy: npt.NDArray[np.float64],
    vertices_z: npt.NDArray[np.float64],
) -> float:
    """The height [m] to lift a body by so that its lowest point over the floor just touches
    it: max over vertices of (floor height under the vertex - the vertex's z), the vertices
    at their horizontal place in the world (N, 2) and their height in the body (N,)."""
    under = floor.height_at(vertices_world_xy[:, 0], vertices_world_xy[:, 1])
    return float(np.max(under - vertices_z))


def compile_with_plane_statistics(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """Compile a spec whose floor is `add_floor_hfield`'s with the statistics the ideal
    plane floor gives it (`stat.extent`, which scales the renderer's near and far clipping
    planes): the height field's bounding sphere would enlarge the extent, so that the near
    plane would cut into what the camera sees of the vehicle and the arm."""
    saved = []
    for name in ("floor", "floor_outside"):
        geom = spec.geom(name)
        saved.append((geom, geom.type, geom.hfieldname, list(geom.size), list(geom.pos)))
        geom.type, geom.hfieldname = mujoco.mjtGeom.mjGEOM_PLANE, ""
        geom.size, geom.pos = [10.0, 10.0, 0.1], [0.0, 0.0, 0.0]
    spec.stat.extent = spec.compile().stat.extent
    for geom, kind, hfield, size, pos in saved:
        geom.type, geom.hfieldname, geom.size, geom.pos = kind, hfield, size, pos
    return spec.compile()

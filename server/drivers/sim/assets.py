"""Generated sim assets: amphora, sea-urchin and sea-cucumber meshes (visual + convex collision) and the seafloor texture.

Everything here is a pure function of its parameters and a seed (numpy, scipy, OpenCV; no MuJoCo),
so a scene is reproducible from its seed. Lengths are metres, object frames are z up with the
object resting on the floor plane z = 0 in its natural pose.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, cast

import cv2
import numpy as np
import numpy.typing as npt
from scipy.interpolate import PchipInterpolator
from scipy.spatial import ConvexHull

from server.errors import InvalidInputError

__all__ = [
    "OBJECT_NAMES",
    "ObjectAsset",
    "TriMesh",
    "amphora",
    "floor_texture",
    "make_object",
    "sea_cucumber",
    "urchin",
]


@dataclass(frozen=True)
class TriMesh:
    """A triangle mesh; faces are counter-clockwise seen from outside (outward normals)."""

    vertices: npt.NDArray[np.float64]  # (N, 3) [m], object frame
    faces: npt.NDArray[np.int32]  # (M, 3) vertex indices

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def volume_m3(self) -> float:
        """Signed enclosed volume [m^3]; positive when the normals point outward."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


@dataclass(frozen=True)
class ObjectAsset:
    """One graspable object: what is rendered, what collides, and how heavy it is."""

    name: str  # one of OBJECT_NAMES
    visual: TriMesh  # true visual surface; every closed part has outward normals
    collision: tuple[TriMesh, ...]  # convex hulls following the visual surface, <= 64 pieces
    density_kg_m3: float  # MuJoCo computes mass from the collision pieces' volume
    rgba: tuple[float, float, float, float]


OBJECT_NAMES: tuple[str, ...] = ("amphora", "urchin", "sea_cucumber")

_MAX_PIECES = 64
_MAX_PIECE_VERTICES = 64


# --------------------------------------------------------------------------- mesh helpers


def _ring_mesh(
    pole_a: npt.NDArray[np.float64],
    rings: npt.NDArray[np.float64],
    pole_b: npt.NDArray[np.float64],
) -> TriMesh:
    """Close a stack of vertex rings between two poles into one watertight, outward mesh.

    Args:
        pole_a: (3,) first pole.
        rings: (k, n, 3) rings, consecutive rings connected vertex-to-vertex.
        pole_b: (3,) last pole.
    """
    k, n, _ = rings.shape
    vertices = np.vstack([pole_a[None], rings.reshape(-1, 3), pole_b[None]])
    idx = 1 + np.arange(k * n).reshape(k, n)
    nxt = np.roll(idx, -1, axis=1)
    last = k * n + 1
    fan_a = np.column_stack([np.zeros(n, int), nxt[0], idx[0]])
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    quads = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    fan_b = np.column_stack([np.full(n, last), idx[-1], nxt[-1]])
    faces = np.vstack([fan_a, quads, fan_b])
    mesh = TriMesh(vertices, faces)
    if mesh.volume_m3 < 0.0:
        mesh = TriMesh(vertices, faces[:, ::-1])
    return mesh


def _merge(meshes: Sequence[TriMesh]) -> TriMesh:
    """Concatenate meshes into one (parts stay separate closed surfaces)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return TriMesh(
        np.vstack([m.vertices for m in meshes]),
        np.vstack([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
    )


def _translated(mesh: TriMesh, offset: npt.NDArray[np.float64]) -> TriMesh:
    return TriMesh(mesh.vertices + offset, mesh.faces)


def convex_piece(points: npt.NDArray[np.float64]) -> TriMesh:
    """The convex hull of `points` (n, 3) as a mesh of its extreme points, faces outward."""
    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    vertices = points[used]
    faces = remap[hull.simplices]
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, hull.equations[:, :3]) < 0.0
    faces[inward] = faces[inward][:, ::-1]
    return TriMesh(vertices, faces)


def _fibonacci_band(n: int, uz_lo: float, uz_hi: float, phase: float) -> npt.NDArray[np.float64]:
    """n near-uniform unit vectors (n, 3) on the sphere band uz in [uz_lo, uz_hi]."""
    i = np.arange(n) + 0.5
    uz = uz_hi - i / n * (uz_hi - uz_lo)
    phi = phase + i * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(np.clip(1.0 - uz**2, 0.0, None))
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), uz])


def _uniform(rng: np.random.Generator | None, nominal: float, lo: float, hi: float) -> float:
    """A seeded variation in [lo, hi], or the nominal value without a generator."""
    return nominal if rng is None else float(rng.uniform(lo, hi))


# --------------------------------------------------------------------------- amphora

# Outer profile of the nominal amphora as (s, r) knots [m]: s along the axis from the foot,
# r the radius. A monotone cubic (PCHIP) through them never overshoots, so equal neighbours
# give exactly straight runs: the foot stub, the cylindrical belly and the lip band.
_AMPHORA_KNOTS: tuple[tuple[float, float], ...] = (
    (0.004, 0.020),  # foot stub (after the 4 mm fillet of the flat foot)
    (0.028, 0.020),
    (0.050, 0.016),  # waist above the foot
    (0.080, 0.030),
    (0.120, 0.062),
    (0.160, 0.092),
    (0.195, 0.110),  # belly: a straight generator from here ...
    (0.265, 0.110),  # ... to here, on which the amphora rests (holds the centre of mass)
    (0.300, 0.104),
    (0.325, 0.088),  # shoulder
    (0.345, 0.060),
    (0.362, 0.036),
    (0.395, 0.030),  # neck
    (0.424, 0.029),
    (0.436, 0.037),  # lip band
    (0.456, 0.037),
)
_AMPHORA_BELLY_KNOTS = (6, 7)
_AMPHORA_FILLET_M = 0.004
_AMPHORA_LENGTH_M = 0.460
_AMPHORA_MOUTH_R_M = 0.021
_AMPHORA_MOUTH_DEPTH_M = 0.050
# Handle centre line, cubic Bezier in (s, r): from inside the shoulder, up along the neck,
# elbow under the lip, back into the neck below the mouth cavity.
_AMPHORA_HANDLE_BEZIER: tuple[tuple[float, float], ...] = (
    (0.318, 0.078),
    (0.352, 0.080),
    (0.418, 0.080),
    (0.395, 0.016),
)
_AMPHORA_HANDLE_R_M = 0.0085
_AROUND_VISUAL = 64  # vertices per body ring of the visual mesh
_AROUND_COLLISION = 32  # every other visual ring vertex, so collision vertices lie on the surface
_HANDLE_RINGS = 26
_HANDLE_AROUND = 10
_HANDLE_PIECES = 5  # per handle: 6 rings of 10 vertices each
_PROFILE_STEP_M = 0.005


@dataclass(frozen=True)
class _AmphoraShape:
    knots: tuple[tuple[float, float], ...]  # outer profile knots (s, r) [m], nominal frame
    length_scale: float  # s multiplier
    radius_scale: float  # r multiplier
    handle_bezier: tuple[tuple[float, float], ...]
    handle_roll_rad: float  # angle of the first handle about the axis, from +z toward -y


def _amphora_shape(rng: np.random.Generator | None) -> _AmphoraShape:
    """Nominal shape, or a small seeded variation of it (always a valid, stable amphora)."""
    length_scale = _uniform(rng, 1.0, 0.92, 1.06)
    radius_scale = _uniform(rng, 1.0, 0.93, 1.05)
    neck = _uniform(rng, 1.0, 0.9, 1.1)
    shoulder_ds = _uniform(rng, 0.0, -0.006, 0.006)
    roll = _uniform(rng, 0.0, -0.35, 0.35)
    knots = []
    for i, (s, r) in enumerate(_AMPHORA_KNOTS):
        if i in (8, 9, 10):
            s += shoulder_ds
        if i in (11, 12, 13):
            r *= neck
        knots.append((s, r))
    handle = list(_AMPHORA_HANDLE_BEZIER)
    handle[0] = (handle[0][0] + shoulder_ds, handle[0][1])
    return _AmphoraShape(tuple(knots), length_scale, radius_scale, tuple(handle), roll)


class _Profile(NamedTuple):
    s: npt.NDArray[np.float64]  # (P,) [m] along the axis; r[0] = r[-1] = 0 are the poles
    r: npt.NDArray[np.float64]  # (P,) [m] radius
    outer: tuple[int, int]  # first and last index of the outer wall (flat foot edge .. lip top)
    belly: tuple[int, int]  # indices of the straight belly generator's ends


def _arc(centre: tuple[float, float], radius: float, t0: float, t1: float, n: int) -> list:
    t = np.linspace(t0, t1, n + 1)[1:]
    return list(zip(centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t), strict=True))


def _line(p0: tuple[float, float], p1: tuple[float, float], step: float) -> list:
    n = max(1, math.ceil(math.dist(p0, p1) / step))
    t = np.linspace(0.0, 1.0, n + 1)[1:]
    return [(p0[0] + (p1[0] - p0[0]) * u, p0[1] + (p1[1] - p0[1]) * u) for u in t]


def _amphora_profile(shape: _AmphoraShape) -> _Profile:
    """The closed meridian of the amphora: foot pole, outer wall, lip, mouth cavity, inner pole."""
    ks = np.array(shape.knots)
    rho = _AMPHORA_FILLET_M
    foot_r, lip_r = ks[0, 1], ks[-1, 1]
    pts: list[tuple[float, float]] = [(0.0, 0.0)]
    pts += _line((0.0, 0.0), (0.0, foot_r - rho), 0.006)
    outer_lo = len(pts) - 1
    pts += _arc((rho, foot_r - rho), rho, math.pi, math.pi / 2, 4)
    f = PchipInterpolator(ks[:, 0], ks[:, 1])
    belly = []
    for k in range(len(ks) - 1):
        dense = np.linspace(ks[k, 0], ks[k + 1, 0], 65)
        rd = f(dense)
        arclen = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(dense), np.diff(rd)))])
        n = max(1, math.ceil(arclen[-1] / _PROFILE_STEP_M))
        s_new = np.interp(np.linspace(0.0, arclen[-1], n + 1)[1:], arclen, dense)
        s_new[-1] = ks[k + 1, 0]
        pts += list(zip(s_new, f(s_new), strict=True))
        if k + 1 in _AMPHORA_BELLY_KNOTS:
            belly.append(len(pts) - 1)
    top = _AMPHORA_LENGTH_M
    pts += _arc((top - rho, lip_r - rho), rho, math.pi / 2, 0.0, 4)
    outer_hi = len(pts) - 1
    mouth_r, bottom = _AMPHORA_MOUTH_R_M, top - _AMPHORA_MOUTH_DEPTH_M
    pts += _line((top, lip_r - rho), (top, mouth_r), 0.006)
    pts += _line((top, mouth_r), (bottom, mouth_r), 0.008)
    pts += _line((bottom, mouth_r), (bottom, 0.0), 0.008)
    p = np.array(pts)
    s = p[:, 0] * shape.length_scale
    r = p[:, 1] * shape.radius_scale
    r[0] = r[-1] = 0.0
    return _Profile(s, r, (outer_lo, outer_hi), (belly[0], belly[1]))


def _chord_error(s: npt.NDArray[np.float64], r: npt.NDArray[np.float64], i: int, j: int) -> float:
    """Largest distance [m] of profile points i+1..j-1 from the chord i-j."""
    if j - i < 2:
        return 0.0
    p0 = np.array([s[i], r[i]])
    d = np.array([s[j], r[j]]) - p0
    q = np.column_stack([s[i + 1 : j], r[i + 1 : j]]) - p0
    t = np.clip(q @ d / (d @ d), 0.0, 1.0)
    return float(np.max(np.linalg.norm(q - t[:, None] * d, axis=1)))


def _slice_rings(profile: _Profile, max_slices: int) -> list[int]:
    """Profile indices of the collision rings: as few as keep every chord within a tolerance.

    The belly ends are always kept so the collision geometry touches the floor exactly where
    the visual surface does. The tolerance grows until the slices fit the piece budget.
    """
    lo, hi = profile.outer
    breaks = sorted({lo, hi, *profile.belly})
    tol = 0.0004
    while True:
        keep = [lo]
        for b0, b1 in zip(breaks[:-1], breaks[1:], strict=True):
            i = b0
            while i < b1:
                j = i + 1
                while j < b1 and _chord_error(profile.s, profile.r, i, j + 1) <= tol:
                    j += 1
                keep.append(j)
                i = j
        if len(keep) - 1 <= max_slices:
            return keep
        tol *= 1.25


def _bezier(ctrl: npt.NDArray[np.float64], t: npt.NDArray[np.float64]) -> tuple:
    """Points and derivatives (len(t), 2) of a cubic Bezier curve."""
    t = t[:, None]
    u = 1.0 - t
    p = u**3 * ctrl[0] + 3 * u**2 * t * ctrl[1] + 3 * u * t**2 * ctrl[2] + t**3 * ctrl[3]
    dp = (
        3 * u**2 * (ctrl[1] - ctrl[0])
        + 6 * u * t * (ctrl[2] - ctrl[1])
        + 3 * t**2 * (ctrl[3] - ctrl[2])
    )
    return p, dp


def _handle_rings(shape: _AmphoraShape, phi: float) -> npt.NDArray[np.float64]:
    """Tube rings (_HANDLE_RINGS, _HANDLE_AROUND, 3) of one handle at angle phi about the axis."""
    scale = np.array([shape.length_scale, shape.radius_scale])
    ctrl = np.array(shape.handle_bezier) * scale
    dense = np.linspace(0.0, 1.0, 400)
    p, _ = _bezier(ctrl, dense)
    arclen = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    t = np.interp(np.linspace(0.0, arclen[-1], _HANDLE_RINGS), arclen, dense)
    p, dp = _bezier(ctrl, t)
    x_hat = np.array([1.0, 0.0, 0.0])
    e_r = np.array([0.0, math.cos(phi), math.sin(phi)])  # radial direction of the handle plane
    binormal = np.cross(x_hat, e_r)  # constant: the centre line is planar
    centre = p[:, :1] * x_hat + p[:, 1:] * e_r  # (k, 3)
    tangent = dp[:, :1] * x_hat + dp[:, 1:] * e_r
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(binormal, tangent)
    a = 2.0 * math.pi * np.arange(_HANDLE_AROUND) / _HANDLE_AROUND
    radius = _AMPHORA_HANDLE_R_M * shape.radius_scale
    return (
        centre[:, None]
        + radius * np.cos(a)[None, :, None] * normal[:, None]
        + radius * np.sin(a)[None, :, None] * binormal[None, None]
    )


def amphora(rng: np.random.Generator | None = None) -> ObjectAsset:
    """A transport amphora lying on its side, axis along local x, two handles neck-to-shoulder.

    Args:
        rng: source of the small shape variations; None gives the nominal amphora
            (0.46 m long, 0.11 m maximum radius).

    Returns:
        The asset in its object frame: z up, resting on its cylindrical belly with the lowest
        collision point at z = 0, axis at y = 0, x origin at the middle of its length.
    """
    shape = _amphora_shape(rng)
    prof = _amphora_profile(shape)
    # Ring angles measured from +y toward +z; one vertex at -pi/2 is the line on the floor.
    phi_v = -math.pi / 2 + 2.0 * math.pi * np.arange(_AROUND_VISUAL) / _AROUND_VISUAL
    phi_c = phi_v[:: _AROUND_VISUAL // _AROUND_COLLISION]

    def ring(i: int, phi: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        r = prof.r[i]
        return np.column_stack([np.full_like(phi, prof.s[i]), r * np.cos(phi), r * np.sin(phi)])

    inner = range(1, len(prof.s) - 1)
    body = _ring_mesh(
        np.array([prof.s[0], 0.0, 0.0]),
        np.stack([ring(i, phi_v) for i in inner]),
        np.array([prof.s[-1], 0.0, 0.0]),
    )
    handle_phi = (math.pi / 2 + shape.handle_roll_rad, -math.pi / 2 + shape.handle_roll_rad)
    handles = [_handle_rings(shape, phi) for phi in handle_phi]
    handle_meshes = [_ring_mesh(h[0].mean(axis=0), h, h[-1].mean(axis=0)) for h in handles]

    cuts = np.round(np.linspace(0, _HANDLE_RINGS - 1, _HANDLE_PIECES + 1)).astype(int)
    handle_pieces = [
        convex_piece(h[c0 : c1 + 1].reshape(-1, 3))
        for h in handles
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True)
    ]
    slices = _slice_rings(prof, _MAX_PIECES - len(handle_pieces))
    body_pieces = [
        convex_piece(np.vstack([ring(i, phi_c), ring(j, phi_c)]))
        for i, j in zip(slices[:-1], slices[1:], strict=True)
    ]
    pieces = body_pieces + handle_pieces

    visual = _merge([body, *handle_meshes])
    z_floor = min(float(p.vertices[:, 2].min()) for p in pieces)
    x_mid = 0.5 * (float(visual.vertices[:, 0].min()) + float(visual.vertices[:, 0].max()))
    offset = np.array([-x_mid, 0.0, -z_floor])
    tint = _uniform(rng, 1.0, 0.92, 1.06)
    return ObjectAsset(
        name="amphora",
        visual=_translated(visual, offset),
        collision=tuple(_translated(p, offset) for p in pieces),
        density_kg_m3=1900.0,  # fired clay; MuJoCo treats the collision pieces as solid
        rgba=(min(1.0, 0.70 * tint), 0.42 * tint, 0.28 * tint, 1.0),
    )


# --------------------------------------------------------------------------- urchin

_URCHIN_FLAT = 0.93  # the oral side is cut flat at this fraction of the lower half-height
_URCHIN_LATITUDES = 22
_URCHIN_AROUND = 48
_URCHIN_HULL_RING = 12  # vertices on the flat-bottom edge of the lower collision half
_URCHIN_HULL_EQUATOR = 20  # vertices on the equator, shared by both collision halves
_SPINE_SIDES = 6
_SPINE_SINK_M = 0.003  # spine bases start inside the body so they look rooted
_SPINE_LIFT = 0.3  # spines lean upward: direction = normalise(u + lift * z)
_SPINE_TIP_RADIUS_M = 0.070  # no spine tip further from the vertical axis (0.14 m across)
_SPINE_TIP_CLEARANCE_M = 0.006  # lowest spine tip above the floor
# Only spines that stay inside this radius collide; the others are long and movable on a real
# urchin, yield to the fingers, and a rigid one would keep a 0.1 m jaw from closing on the body.
_SPINE_RIGID_RADIUS_M = 0.046


def _urchin_surface(
    lat: npt.NDArray[np.float64],
    lon: npt.NDArray[np.float64],
    radius: float,
    c_top: float,
    c_bot: float,
    lobes: float,
    lobe_phase: float,
) -> npt.NDArray[np.float64]:
    """Points (n, 3) of the test (shell): flattened spheroid, lower half flatter, 5 faint lobes.

    The centre is at the origin; latitude lat [rad], longitude lon [rad].
    """
    m = 1.0 + lobes * np.cos(5.0 * lon + lobe_phase) * np.cos(lat) ** 2
    c = np.where(lat >= 0.0, c_top, c_bot)
    return np.column_stack(
        [
            radius * m * np.cos(lat) * np.cos(lon),
            radius * m * np.cos(lat) * np.sin(lon),
            c * np.sin(lat),
        ]
    )


def urchin(rng: np.random.Generator | None = None) -> ObjectAsset:
    """A sea urchin resting on its flat oral side, with thin conical spines.

    Args:
        rng: source of the small variations; None gives the nominal urchin (0.084 m body,
            90 spines standing 0.028-0.038 m out of it).

    Returns:
        The asset in its object frame: z up, flat bottom on z = 0, centred on the z axis.
    """
    radius = _uniform(rng, 0.042, 0.039, 0.045)
    c_top = radius * _uniform(rng, 0.78, 0.72, 0.84)
    c_bot = radius * _uniform(rng, 0.62, 0.56, 0.66)
    lobes = _uniform(rng, 0.02, 0.012, 0.028)
    lobe_phase = _uniform(rng, 0.0, 0.0, 2.0 * math.pi)
    n_spines = 90 if rng is None else int(rng.integers(70, 111))
    spine_len = _uniform(rng, 0.038, 0.034, 0.044)
    spine_base_r = _uniform(rng, 0.0015, 0.0013, 0.0018)
    fib_phase = _uniform(rng, 0.0, 0.0, 2.0 * math.pi)
    noise = np.zeros(n_spines) if rng is None else rng.uniform(-1.0, 1.0, n_spines)
    shell = (radius, c_top, c_bot, lobes, lobe_phase)

    lat_flat = -math.asin(_URCHIN_FLAT)
    z_flat = c_bot * math.sin(lat_flat)
    lat = lat_flat + (math.pi / 2 - lat_flat) * np.arange(_URCHIN_LATITUDES) / _URCHIN_LATITUDES
    lon = 2.0 * math.pi * np.arange(_URCHIN_AROUND) / _URCHIN_AROUND
    grid_lat, grid_lon = np.meshgrid(lat, lon, indexing="ij")
    rings = _urchin_surface(grid_lat.ravel(), grid_lon.ravel(), *shell).reshape(
        _URCHIN_LATITUDES, _URCHIN_AROUND, 3
    )
    body = _ring_mesh(np.array([0.0, 0.0, z_flat]), rings, np.array([0.0, 0.0, c_top]))

    # Collision: the body as two convex halves meeting at the equator (one 64-vertex hull
    # would stray ~3 mm from the surface where it turns fast around the equator).
    def on_shell(u: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return _urchin_surface(np.arcsin(u[:, 2]), np.arctan2(u[:, 1], u[:, 0]), *shell)

    def ring(lat_rad: float, n: int) -> npt.NDArray[np.float64]:
        lon_k = 2.0 * math.pi * np.arange(n) / n
        return _urchin_surface(np.full(n, lat_rad), lon_k, *shell)

    equator = ring(0.0, _URCHIN_HULL_EQUATOR)
    n_upper = _MAX_PIECE_VERTICES - _URCHIN_HULL_EQUATOR - 1
    upper = np.vstack(
        [equator, on_shell(_fibonacci_band(n_upper, 0.08, 1.0, 0.0)), [[0.0, 0.0, c_top]]]
    )
    n_lower = _MAX_PIECE_VERTICES - _URCHIN_HULL_EQUATOR - _URCHIN_HULL_RING
    uz_flat = math.sin(lat_flat)
    lower = np.vstack(
        [
            equator,
            ring(lat_flat, _URCHIN_HULL_RING),
            on_shell(_fibonacci_band(n_lower, uz_flat + 0.05, -0.05, 0.0)),
        ]
    )
    pieces = [convex_piece(upper), convex_piece(lower)]

    # Spines: Fibonacci directions over the upper body, none pointing much into the floor.
    u = _fibonacci_band(n_spines, -0.35, 1.0, fib_phase)
    base = on_shell(u)
    d = u + np.array([0.0, 0.0, _SPINE_LIFT])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    length = spine_len * (1.0 + 0.15 * noise)
    d_xy = np.linalg.norm(d[:, :2], axis=1)
    reach = _SPINE_TIP_RADIUS_M - np.linalg.norm(base[:, :2], axis=1)
    length = np.minimum(length, reach / np.maximum(d_xy, 1e-9))
    drop = base[:, 2] - z_flat - _SPINE_TIP_CLEARANCE_M  # height of the base above the floor
    length = np.where(d[:, 2] < 0.0, np.minimum(length, drop / np.maximum(-d[:, 2], 1e-9)), length)
    spines = []
    ref = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(d, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(d, e1)
    a = 2.0 * math.pi * np.arange(_SPINE_SIDES) / _SPINE_SIDES
    for k in range(n_spines):
        foot = base[k] - _SPINE_SINK_M * d[k]
        rim = foot + spine_base_r * (np.cos(a)[:, None] * e1[k] + np.sin(a)[:, None] * e2[k])
        tip = base[k] + length[k] * d[k]
        spine = _ring_mesh(foot, rim[None], tip)
        spines.append(spine)
        outreach = float(np.linalg.norm(spine.vertices[:, :2], axis=1).max())
        if outreach <= _SPINE_RIGID_RADIUS_M and len(pieces) < _MAX_PIECES:
            pieces.append(convex_piece(np.vstack([rim, tip[None]])))

    offset = np.array([0.0, 0.0, -z_flat])
    tint = _uniform(rng, 1.0, 0.85, 1.15)
    return ObjectAsset(
        name="urchin",
        visual=_translated(_merge([body, *spines]), offset),
        collision=tuple(_translated(p, offset) for p in pieces),
        density_kg_m3=1100.0,  # calcite test full of sea water
        rgba=(0.30 * tint, 0.10, 0.24 * tint, 1.0),
    )


# --------------------------------------------------------------------------- sea cucumber

_CUCUMBER_AROUND = 48  # vertices per ring of the visual mesh; index 0 is the sole's midline
_CUCUMBER_AROUND_COLLISION = 24  # every other visual ring vertex
_CUCUMBER_RINGS = 110  # rings between the two end poles, evenly spaced along the meridian
_CUCUMBER_MAX_PIECES = 16
_CUCUMBER_SOLE_EXPONENT = 4.0  # superellipse exponent of the lower half: a flat, wide sole
_CUCUMBER_END_LIFT_M = 0.004  # the tapering ends curl this far up off the floor
_PAPILLA_MAX_HEIGHT_M = 0.002
# Papillae stand on the back and upper flanks only: section angles from the widest line
# (0 = the +y flank, pi/2 = the top), so the width where the fingers close grows by little.
_PAPILLA_ANGLES_RAD = (0.3, math.pi - 0.3)


@dataclass(frozen=True)
class _CucumberShape:
    length_m: float
    width_m: float  # body width at mid-length, without papillae
    height_m: float  # body height at mid-length, without papillae
    sole_fraction: float  # share of the height below the widest line
    taper_front: float  # profile exponents of the two ends (larger: blunter)
    taper_back: float
    bend_m: float  # the ends swing this far sideways (+y) from the mid-length axis
    papillae: tuple[tuple[float, float, float, float], ...]  # (t, angle, height, sigma) each


def _cucumber_shape(rng: np.random.Generator | None) -> _CucumberShape:
    """Nominal shape, or a seeded variation of it (always fitting a 0.045 m jaw)."""
    length = _uniform(rng, 0.16, 0.13, 0.19)
    width = _uniform(rng, 0.031, 0.028, 0.034)
    height = width * _uniform(rng, 0.78, 0.70, 0.85)
    sole = _uniform(rng, 0.40, 0.36, 0.44)
    front = _uniform(rng, 2.4, 2.2, 2.7)
    back = _uniform(rng, 2.8, 2.6, 3.2)
    bend = _uniform(rng, 0.0, -0.012, 0.012)
    if rng is None:
        gen = np.random.default_rng(0)  # the nominal animal has its own fixed papillae
        count = 40
    else:
        gen = rng
        count = int(rng.integers(30, 56))
    papillae = tuple(
        (
            float(gen.uniform(-0.85, 0.85)),
            float(gen.uniform(*_PAPILLA_ANGLES_RAD)),
            float(gen.uniform(0.001, _PAPILLA_MAX_HEIGHT_M)),
            float(gen.uniform(0.0022, 0.0035)),
        )
        for _ in range(count)
    )
    return _CucumberShape(length, width, height, sole, front, back, bend, papillae)


def _cucumber_meridian(shape: _CucumberShape, n: int) -> npt.NDArray[np.float64]:
    """n stations t in (-1, 1) along the body (-1 the front end), evenly spaced along the
    outline seen from the side, so the rounded ends are as finely resolved as the middle."""
    phi = np.linspace(-math.pi / 2, math.pi / 2, 4001)
    p = np.where(phi < 0.0, shape.taper_front, shape.taper_back)
    t = np.sign(phi) * np.abs(np.sin(phi)) ** (2.0 / p)
    m = np.abs(np.cos(phi)) ** (2.0 / p)
    x, r = 0.5 * shape.length_m * t, 0.5 * shape.height_m * m
    arclen = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(r)))])
    return np.interp(np.linspace(0.0, arclen[-1], n + 2)[1:-1], arclen, t)


def _cucumber_scale(shape: _CucumberShape, t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Section scale m(t) in [0, 1]: superellipse ends, 1 at mid-length."""
    p = np.where(t < 0.0, shape.taper_front, shape.taper_back)
    return np.clip(1.0 - np.abs(t) ** p, 0.0, 1.0) ** (1.0 / p)


def _cucumber_rings(
    shape: _CucumberShape, t: npt.NDArray[np.float64], papillae: bool
) -> npt.NDArray[np.float64]:
    """Body rings (len(t), _CUCUMBER_AROUND, 3), optionally with the papillae raised.

    Each section is two half superellipses meeting at the widest line: a rounded back and a
    flat sole (z of the sole's midline is the floor at mid-length, rising toward the ends).
    """
    m = _cucumber_scale(shape, t)[:, None]  # (k, 1)
    a = 0.5 * shape.width_m * m
    b_top = shape.height_m * (1.0 - shape.sole_fraction) * m
    b_bot = shape.height_m * shape.sole_fraction * m
    z_mid = _CUCUMBER_END_LIFT_M * (1.0 - m) + b_bot
    y_mid = shape.bend_m * t[:, None] ** 2
    theta = -math.pi / 2 + 2.0 * math.pi * np.arange(_CUCUMBER_AROUND) / _CUCUMBER_AROUND
    c, s = np.cos(theta)[None], np.sin(theta)[None]
    ex = np.where(s < 0.0, 2.0 / _CUCUMBER_SOLE_EXPONENT, 1.0)  # upper half: an ellipse
    y = y_mid + a * np.sign(c) * np.abs(c) ** ex
    z = z_mid + np.where(s < 0.0, b_bot, b_top) * np.sign(s) * np.abs(s) ** ex
    x = np.broadcast_to(0.5 * shape.length_m * t[:, None], y.shape)
    rings = np.stack([x, y, z], axis=-1)
    if papillae and shape.papillae:
        # Blunt Gaussian domes, raised along the section's outward direction (from its centre).
        centre = np.stack(
            [x, np.broadcast_to(y_mid, y.shape), np.broadcast_to(z_mid, z.shape)], axis=-1
        )
        out = rings - centre
        out /= np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
        half = 0.5 * shape.length_m
        arc_r = 0.25 * (shape.width_m + shape.height_m) * m  # mean section radius (k, 1)
        lift = np.zeros(y.shape)
        for tk, ak, hk, sk in shape.papillae:
            mk = float(_cucumber_scale(shape, np.array([tk]))[0])
            d_along = half * (t[:, None] - tk)
            d_angle = np.angle(np.exp(1j * (theta[None] - ak)))  # wrapped to (-pi, pi]
            d_around = arc_r * d_angle
            lift += hk * mk * np.exp(-(d_along**2 + d_around**2) / (2.0 * sk**2))
        rings = rings + np.minimum(lift, _PAPILLA_MAX_HEIGHT_M)[..., None] * out
    return rings


def _cucumber_slices(shape: _CucumberShape, t: npt.NDArray[np.float64], keep: int) -> list[int]:
    """Ring indices where collision pieces meet: as few as keep the side outline within a
    tolerance of its chords, with the widest ring (the lowest one) always among them."""
    s = 0.5 * shape.length_m * t
    r = 0.5 * shape.height_m * _cucumber_scale(shape, t)
    tol = 0.0003
    while True:
        breaks = [0]
        for b0, b1 in ((0, keep), (keep, len(t) - 1)):
            i = b0
            while i < b1:
                j = i + 1
                while j < b1 and _chord_error(s, r, i, j + 1) <= tol:
                    j += 1
                breaks.append(j)
                i = j
        if len(breaks) - 1 <= _CUCUMBER_MAX_PIECES - 2:  # two end caps come on top
            return breaks
        tol *= 1.25


def sea_cucumber(rng: np.random.Generator | None = None) -> ObjectAsset:
    """A sea cucumber (holothurian) lying on its flat sole: an elongated, slightly flattened,
    gently bent body with blunt papillae on its back and upper flanks.

    Args:
        rng: source of the variations; None gives the nominal animal (0.16 m long, 0.031 m
            wide and 0.024 m high at mid-length, papillae up to 2 mm).

    Returns:
        The asset in its object frame: z up, sole on z = 0, the body along local x with its
        middle at the origin (the ends bend toward +y or -y by the seed), front end at -x.
    """
    shape = _cucumber_shape(rng)
    t = _cucumber_meridian(shape, _CUCUMBER_RINGS)
    rings = _cucumber_rings(shape, t, papillae=True)
    half = 0.5 * shape.length_m
    y_end = shape.bend_m
    z_end = _CUCUMBER_END_LIFT_M
    # The poles sit on the section centre line where it ends (m = 0 there).
    front, back = np.array([-half, y_end, z_end]), np.array([half, y_end, z_end])
    body = _ring_mesh(front, rings, back)

    # Collision: convex slices between rings (every other ring vertex, so they lie on the
    # visual surface), and a cap from each end ring to its pole.
    widest = int(np.argmin(np.abs(t)))
    breaks = _cucumber_slices(shape, t, widest)
    step = _CUCUMBER_AROUND // _CUCUMBER_AROUND_COLLISION
    col = rings[:, ::step]
    pieces = [
        convex_piece(np.vstack([col[i], col[j]]))
        for i, j in zip(breaks[:-1], breaks[1:], strict=True)
    ]
    pieces.insert(0, convex_piece(np.vstack([front[None], col[0]])))
    pieces.append(convex_piece(np.vstack([col[-1], back[None]])))

    z_floor = min(float(p.vertices[:, 2].min()) for p in pieces)
    offset = np.array([0.0, 0.0, -z_floor])
    tint = _uniform(rng, 1.0, 0.85, 1.12)
    return ObjectAsset(
        name="sea_cucumber",
        visual=_translated(body, offset),
        collision=tuple(_translated(p, offset) for p in pieces),
        density_kg_m3=1050.0,  # muscle and body-wall collagen, a little denser than sea water
        rgba=(min(1.0, 0.52 * tint), 0.33 * tint, 0.20 * tint, 1.0),
    )


_FACTORIES: dict[str, Callable[[np.random.Generator | None], ObjectAsset]] = {
    "amphora": amphora,
    "urchin": urchin,
    "sea_cucumber": sea_cucumber,
}


def make_object(name: str, seed: int) -> ObjectAsset:
    """The named object with small shape variations drawn from `seed`.

    Raises:
        InvalidInputError: `name` is not one of OBJECT_NAMES.
    """
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise InvalidInputError(
            f"unknown object {name!r}; allowed objects: {', '.join(OBJECT_NAMES)}"
        ) from None
    return factory(np.random.default_rng(seed))


# --------------------------------------------------------------------------- floor texture

_SAND_RGB = np.array([0.74, 0.69, 0.60], dtype=np.float32)
_HUE_RGB = np.array([-1.0, 0.0, 1.0], dtype=np.float32)  # large-scale grey-green vs. ochre shift
_GREY_RGB = np.array([0.50, 0.49, 0.47], dtype=np.float32)  # pebble colours run grey -> brown
_BROWN_RGB = np.array([0.56, 0.45, 0.33], dtype=np.float32)
_SHELL_RGB = np.array([0.90, 0.87, 0.80], dtype=np.float32)
_LIGHT = np.array([-0.45, -0.35, 0.82]) / np.linalg.norm([-0.45, -0.35, 0.82])
# Pebble size classes: (Gaussian sigma [px at 2048], pebbles per px^2); larger ones lie on top.
_PEBBLE_CLASSES = ((1.2, 5e-3), (2.4, 1.2e-3), (5.0, 1.6e-4), (10.0, 2.2e-5))
_SHELLS_PER_PX2 = 400 / 2048**2


def _upsample_periodic(img: npt.NDArray[np.float32], n: int) -> npt.NDArray[np.float32]:
    """Bicubic upsampling of a periodic (k, k) image to (n, n), staying periodic.

    k must divide n; large factors go in steps of at most 8 so the wrap padding stays small.
    """
    while img.shape[0] < n:
        k = img.shape[0]
        f = min(8, n // k)
        big = cv2.resize(
            np.pad(img, 2, mode="wrap"), ((k + 4) * f, (k + 4) * f), interpolation=cv2.INTER_CUBIC
        )
        # resize keeps the float32 dtype (OpenCV's stubs say only "numeric").
        img = cast(npt.NDArray[np.float32], big[2 * f : 2 * f + k * f, 2 * f : 2 * f + k * f])
    return np.ascontiguousarray(img)


def _blur_periodic(img: npt.NDArray[np.float32], sigma: float) -> npt.NDArray[np.float32]:
    """Gaussian blur [sigma in px] with wrap-around borders."""
    p = int(math.ceil(3.0 * sigma)) + 1
    blurred = cast(
        npt.NDArray[np.float32], cv2.GaussianBlur(np.pad(img, p, mode="wrap"), (0, 0), sigma)
    )
    return blurred[p:-p, p:-p]


def _fractal(
    rng: np.random.Generator, m: int, c0: int, c1: int, slope: float, period_scale: float
) -> npt.NDArray[np.float32]:
    """Periodic fractal noise (m, m): octaves of c0, 2 c0, ..., c1 cells per side, built as a
    pyramid (upsample x2, add the next octave) so it costs about one pass at the final size.

    Each octave's amplitude is proportional to its period, so every scale has about the same
    relief steepness `slope` (height per px, the period of c cells being period_scale / c px).
    """
    img = np.zeros((c0, c0), np.float32)
    c = c0
    while True:
        amp = np.float32(slope * period_scale / c / (2.0 * math.pi) * 3.46)  # 3.46: unit variance
        img = img + amp * (rng.random((c, c), dtype=np.float32) - np.float32(0.5))
        if c >= c1:
            break
        c *= 2
        img = _upsample_periodic(img, c)
    return _upsample_periodic(img, m)


def _normalised(img: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    return (img - np.float32(img.mean())) / np.float32(max(float(img.std()), 1e-6))


def _fold(canvas: npt.NDArray[np.float32], p: int) -> npt.NDArray[np.float32]:
    """Wrap a canvas drawn with a margin p back onto the periodic (n, n) tile (additively)."""
    n = canvas.shape[0] - 2 * p
    out = canvas[p : p + n, p : p + n].copy()
    out[-p:, :] += canvas[:p, p : p + n]
    out[:p, :] += canvas[p + n :, p : p + n]
    out[:, -p:] += canvas[p : p + n, :p]
    out[:, :p] += canvas[p : p + n, p + n :]
    out[-p:, -p:] += canvas[:p, :p]
    out[-p:, :p] += canvas[:p, p + n :]
    out[:p, -p:] += canvas[p + n :, :p]
    out[:p, :p] += canvas[p + n :, p + n :]
    return out


def _ramp(e0: float, e1: float, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """0 below e0, 1 above e1, linear between."""
    t = x - np.float32(e0)
    t *= np.float32(1.0 / (e1 - e0))
    return np.clip(t, 0.0, 1.0, out=t)


def _smoothstep(e0: float, e1: float, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """0 below e0, 1 above e1, a C1 cubic between."""
    t = _ramp(e0, e1, x)
    t2 = t * t
    t *= np.float32(-2.0)
    t += np.float32(3.0)
    t *= t2
    return t


def _pebble_layer(
    rng: np.random.Generator, n: int, sigma: float, count: int
) -> list[npt.NDArray[np.float32]]:
    """Gaussian-dome pebbles of one size class as planes (n, n): [coverage weight (1 at an
    isolated centre), luminance, warmth (0 grey .. 1 brown)], each of the latter two times the
    weight. A pebble's dome height [px] is sigma * 1.3 * its luminance (pale ones stand taller).

    Splats at a reduced resolution where sigma stays >= ~1.5 px, then upsamples: the planes
    are smooth, and crisp edges come later from thresholding the weight.
    """
    step = 1
    while sigma / (2 * step) >= 1.2 and n // (2 * step) >= 64:
        step *= 2
    m, s = n // step, sigma / step
    ys, xs = rng.integers(0, m, (2, count))
    values = (np.ones(count), rng.uniform(0.55, 1.4, count), rng.uniform(0.0, 1.0, count))
    gain = np.float32(2.0 * math.pi * s * s)  # an isolated splat peaks at its value
    planes = []
    for v in values:
        imp = np.zeros((m, m), np.float32)
        imp[ys, xs] = v * gain  # coincident centres are rare; the last one wins
        planes.append(_upsample_periodic(_blur_periodic(imp, s), n))
    return planes


def floor_texture(seed: int, size_px: int = 2048) -> npt.NDArray[np.uint8]:
    """A seafloor of rippled sand, gravel, pebbles and shell fragments, tileable, from a seed.

    Made for a floor ~2.5 m square (texel ~1.2 mm at 2048 px): relief and colour vary at every
    scale from ~2 px to a few hundred px without a repeating pattern, so a template tracker
    finds strong gradients everywhere. The colour is dry sand; the water tint comes later.

    Args:
        seed: the texture is a pure function of the seed.
        size_px: side [px], a power of two >= 256.

    Returns:
        (size_px, size_px, 3) uint8 RGB.
    """
    if size_px < 256 or size_px & (size_px - 1):
        raise InvalidInputError(f"size_px must be a power of two >= 256, not {size_px}")
    n = size_px
    q = n / 2048.0  # feature sizes are given in px of a 2048 px texture
    rng = np.random.default_rng(seed)
    f32 = np.float32

    # Large scales (periods >= 16 px) at a quarter of the resolution, then upsampled.
    m = n // 4
    warp = f32(2.4) * _normalised(_fractal(rng, m, 2, 8, 1.0, m))  # [rad]
    modulation = np.tanh(_normalised(_fractal(rng, m, 2, 4, 1.0, m)))
    x = np.arange(m, dtype=np.float32)[None, :] * f32(2.0 * math.pi / m)
    y = np.arange(m, dtype=np.float32)[:, None] * f32(2.0 * math.pi / m)
    relief = np.zeros((m, m), np.float32)
    for ripple_weight in (1.0, 0.45):
        waves = rng.uniform(20.0, 27.0)  # ripple wavelength n / waves px, ~10 cm of floor
        theta = rng.uniform(0.0, math.pi)
        kx, ky = round(waves * math.cos(theta)), round(waves * math.sin(theta))
        phase = kx * x + ky * y + f32(ripple_weight) * warp
        ripple = np.sin(phase) + f32(0.3) * np.sin(f32(2.0) * phase + f32(0.9))
        relief += f32(ripple_weight * 2.6 * q) * ripple * (f32(0.6) + f32(0.4) * modulation)
        warp = np.roll(warp, m // 3, axis=1)
    relief += _fractal(rng, m, 8, min(128, m // 4), 0.12, n)
    tone = _normalised(_fractal(rng, m, 4, min(128, m // 4), 1.0, m))
    hue = _normalised(_fractal(rng, m, 2, 32, 1.0, m))
    height = _upsample_periodic(relief, n)
    tone = _upsample_periodic(tone, n)
    hue = _upsample_periodic(hue, n)
    del relief, warp, modulation, phase, ripple

    # Fine scales (2-8 px) at full resolution: sand relief, grain, mineral speckle. The
    # full-size passes below work in place where they can: fresh 16 MB temporaries cost more
    # than the arithmetic.
    height += _fractal(rng, n, n // 8, n // 2, 0.12, n)
    grain = rng.random((n, n), dtype=np.float32)
    height += f32(0.9) * _blur_periodic(grain, 0.7)
    speck = rng.random((n, n), dtype=np.float32)
    lum = tone
    lum *= f32(0.10)
    lum += f32(1.0)
    lum *= f32(0.18) * speck + f32(0.91)
    dark = _ramp(0.96, 0.995, speck)  # dark mineral grains
    dark *= f32(-0.5)
    dark += f32(1.0)
    lum *= dark
    glint = _ramp(0.985, 1.0, grain)  # glinting grains
    glint *= f32(0.3)
    lum += glint
    del dark, glint
    del speck, grain

    # Pebbles composited smallest to largest (larger ones lie on top) into coverage,
    # luminance, warmth and a contact-shadow factor; coloured once at the end.
    cover_all = np.zeros((n, n), np.float32)
    p_lum = np.zeros((n, n), np.float32)
    p_warm = np.zeros((n, n), np.float32)
    rim = np.ones((n, n), np.float32)
    for sigma, density in _PEBBLE_CLASSES:
        weight, lum_k, warm_k = _pebble_layer(rng, n, sigma * q, int(density * n * n))
        cover = _smoothstep(0.42, 0.58, weight)
        halo = _smoothstep(0.05, 0.35, weight)  # a dark ring just outside: crisp edges
        halo -= cover
        np.clip(halo, 0.0, 1.0, out=halo)
        halo *= f32(-0.3)
        halo += f32(1.0)
        rim *= halo
        dome = lum_k * cover
        dome *= f32(1.3 * sigma * q)
        height += dome
        np.maximum(weight, f32(1e-3), out=weight)
        for value, acc in ((lum_k, p_lum), (warm_k, p_warm)):
            value /= weight
            value -= acc
            value *= cover
            acc += value
        free = f32(1.0) - cover_all
        free *= cover
        cover_all += free
        del weight, dome, lum_k, warm_k, cover, halo, free

    # Shell fragments: pale arcs and flakes, drawn with a margin and folded back for tiling.
    margin = int(40 * q) + 4
    canvas = np.zeros((n + 2 * margin, n + 2 * margin), np.float32)
    for _ in range(int(_SHELLS_PER_PX2 * n * n)):
        cx, cy = (int(v) for v in rng.uniform(margin, n + margin, 2))
        ax = rng.uniform(3.0, 14.0) * q + 1.0
        axes = (int(ax), int(ax * rng.uniform(0.35, 0.9)) + 1)
        angle = float(rng.uniform(0.0, 360.0))
        if rng.random() < 0.5:
            start = float(rng.uniform(0.0, 360.0))
            end = start + float(rng.uniform(90.0, 220.0))
            thick = max(1, round(2 * q))
            cv2.ellipse(canvas, (cx, cy), axes, angle, start, end, 1.0, thick, cv2.LINE_AA)
        else:
            cv2.ellipse(canvas, (cx, cy), axes, angle, 0.0, 360.0, 1.0, -1, cv2.LINE_AA)
    shell = np.clip(_fold(canvas, margin), 0.0, 1.0)
    del canvas
    height += f32(1.5 * q + 0.5) * _blur_periodic(shell, 0.8)

    # Shading: Lambert under a high oblique light, times cavity darkening and contact shadows.
    gx = np.roll(height, -1, axis=1)
    gx -= np.roll(height, 1, axis=1)
    gx *= f32(0.5)
    gy = np.roll(height, -1, axis=0)
    gy -= np.roll(height, 1, axis=0)
    gy *= f32(0.5)
    lx, ly, lz = (f32(v) for v in _LIGHT)
    norm = gx * gx
    norm += gy * gy
    norm += f32(1.0)
    np.sqrt(norm, out=norm)
    gx *= -lx
    gx -= ly * gy
    gx += lz
    gx /= norm
    shade = np.clip(gx, 0.0, 1.0, out=gx)
    shade *= f32(0.85)
    shade += f32(0.3)
    del gy, norm
    cavity = _blur_periodic(height, 6.0 * q + 1.0)
    np.subtract(height, cavity, out=cavity)
    cavity *= f32(0.05)
    cavity += f32(1.0)
    shade *= np.clip(cavity, 0.75, 1.15, out=cavity)
    shade *= rim
    shade *= f32(255.0)
    del cavity, rim, height

    channels = []
    for c in range(3):
        out = _SAND_RGB[c] * lum
        out += (f32(0.02) * _HUE_RGB[c]) * hue
        pebble = (_BROWN_RGB[c] - _GREY_RGB[c]) * p_warm
        pebble += _GREY_RGB[c]
        pebble *= p_lum
        pebble -= out
        pebble *= cover_all
        out += pebble
        del pebble
        tint = _SHELL_RGB[c] - out
        tint *= shell
        out += tint
        del tint
        out *= shade
        channels.append(cv2.convertScaleAbs(out))
    return cv2.merge(channels)


# Algae patches (dive): their stream, footprint radius [m], the outline's waviness, and how far
# their colour is from the laser's (desaturation toward grey, then darkening).
_ALGAE_STREAM = 0xA16AE
_ALGAE_RADIUS_M = (0.03, 0.12)
_ALGAE_OUTLINE_VERTICES = 40
_ALGAE_DESATURATION = (0.3, 0.6)
_ALGAE_BRIGHTNESS = (0.45, 0.7)


def add_algae_patches(
    texture: npt.NDArray[np.uint8],
    seed: int,
    patches_per_m2: float,
    tile_m: float,
    laser_rgb: Sequence[int],
) -> npt.NDArray[np.uint8]:
    """A copy of a tileable floor texture with green algae patches laid on it: irregular
    blotchy patches whose colour is the laser's, desaturated and darkened (what a stripe
    detector may mistake for the stripe), keeping the sand's shading under them.

    Args:
        texture: (n, n, 3) uint8 RGB, tileable, one tile covering `tile_m` of floor.
        seed: the patches are a pure function of the seed (their own stream).
        patches_per_m2: mean patches per square metre of floor (Poisson count per tile).
        tile_m: side of the floor square one tile of the texture covers [m].
        laser_rgb: the laser's colour, 8-bit (r, g, b).

    Returns:
        (n, n, 3) uint8 RGB, tileable.
    """
    n = texture.shape[0]
    rng = np.random.default_rng([seed, _ALGAE_STREAM])
    count = int(rng.poisson(patches_per_m2 * tile_m * tile_m))
    texel_m = tile_m / n
    f32 = np.float32
    if count == 0:
        return texture.copy()
    # Outlines: polygons whose radius wanders with a few angular harmonics, drawn with a
    # margin and folded back so the texture still tiles; each patch has its own colour.
    r_max_px = 1.5 * _ALGAE_RADIUS_M[1] / texel_m
    margin = int(r_max_px) + 4
    canvas = np.zeros((n + 2 * margin, n + 2 * margin), np.float32)
    tint_canvas = np.zeros((3, n + 2 * margin, n + 2 * margin), np.float32)
    theta = np.linspace(0.0, 2.0 * math.pi, _ALGAE_OUTLINE_VERTICES, endpoint=False)
    grey_weights = np.array([0.30, 0.59, 0.11])
    laser = np.asarray(laser_rgb, dtype=np.float64)
    for _ in range(count):
        cx, cy = rng.uniform(margin, n + margin, 2)
        radius_px = rng.uniform(*_ALGAE_RADIUS_M) / texel_m
        k = np.arange(2, 6)
        amp = rng.uniform(0.0, 0.3, k.size) / k * 2.0
        phase = rng.uniform(0.0, 2.0 * math.pi, k.size)
        wobble = 1.0 + (amp[:, None] * np.cos(k[:, None] * theta + phase[:, None])).sum(0)
        r = radius_px * np.clip(wobble, 0.4, 1.5)
        pts = np.stack([cx + r * np.cos(theta), cy + r * np.sin(theta)], axis=1)
        desat = rng.uniform(*_ALGAE_DESATURATION)
        bright = rng.uniform(*_ALGAE_BRIGHTNESS)
        colour = bright * ((1.0 - desat) * laser + desat * float(laser @ grey_weights))
        # Drawn in the patch's bounding box only.
        x0, y0 = (int(v) for v in np.floor(pts.min(axis=0)) - 1)
        x1, y1 = (int(v) for v in np.ceil(pts.max(axis=0)) + 2)
        mask = np.zeros((y1 - y0, x1 - x0), np.float32)
        local = np.round((pts - (x0, y0)) * 16).astype(np.int32)
        cv2.fillPoly(mask, [local], 1.0, cv2.LINE_AA, shift=4)
        box = canvas[y0:y1, x0:x1]
        np.maximum(box, mask, out=box)
        inside = mask > 0
        for c in range(3):
            # The later patch's colour where patches overlap.
            tint_canvas[c, y0:y1, x0:x1][inside] = colour[c]
    cover = np.clip(_fold(canvas, margin), 0.0, 1.0)
    tints = [np.clip(_fold(tint_canvas[c], margin), 0.0, 255.0) for c in range(3)]
    del canvas, tint_canvas
    # Blotches: the patch breaks into clumps and thins out toward its rim.
    m = n // 4
    clumps = _upsample_periodic(_normalised(_fractal(rng, m, 8, min(128, m // 4), 1.0, m)), n)
    density = _smoothstep(-0.6, 0.4, clumps)
    cover *= density
    cover = _blur_periodic(cover, 1.0)
    fine = _upsample_periodic(rng.random((m, m), dtype=np.float32), n)
    # The sand's shading (its relief) carries over onto the algae.
    lum = texture.astype(np.float32) @ np.array([0.30, 0.59, 0.11], np.float32)
    shade = np.clip(lum / f32(max(float(lum.mean()), 1.0)), 0.6, 1.3)
    shade *= f32(0.85) + f32(0.3) * fine
    out = []
    for c in range(3):
        base = texture[..., c].astype(np.float32)
        algae = tints[c] * shade
        algae -= base
        algae *= cover
        algae += base
        out.append(cv2.convertScaleAbs(algae))
    return cv2.merge(out)

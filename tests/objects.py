"""Everyday seafloor objects as triangle meshes for the sim's scene "mesh", with where an
operator grasps each (for the mission benchmark and tests; not installed).

Each mesh is in its object frame: z up, metres, the origin at the middle of its base (the
lowest point at z = 0), its long side along x, so the jaw takes it across y. `GRASP_PARTS`
gives, per object and best first, the grasp point in that frame and the half-distance of
the two clicks across y (the clicks land just outside the object, as an operator's would).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

Mesh = tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]


def _revolve(profile: list[tuple[float, float]], axis: str = "z", segments: int = 32) -> Mesh:
    """A closed solid of revolution of `profile` [(radius, height) from one end to the other
    [m], radius > 0 except at the ends] about the object's `axis` ("z": standing, "x": lying
    with its axis along x, its lowest point at z = 0)."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    rings = []
    for r, h in profile:
        rings.append(np.stack([r * np.cos(angles), r * np.sin(angles), np.full(segments, h)], 1))
    v = np.concatenate(rings)
    n_rings = len(profile)
    faces = []
    for i in range(n_rings - 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, b, d), (a, d, c)]
    bottom, top = len(v), len(v) + 1
    v = np.concatenate([v, [[0.0, 0.0, profile[0][1]], [0.0, 0.0, profile[-1][1]]]])
    for j in range(segments):
        faces.append((bottom, (j + 1) % segments, j))
        last = (n_rings - 1) * segments
        faces.append((top, last + j, last + (j + 1) % segments))
    f = np.array(faces, dtype=np.int64)
    if axis == "x":
        # Lying: the profile's height runs along x, centred; the side rests at z = 0.
        length = profile[-1][1] - profile[0][1]
        v = np.stack([v[:, 2] - profile[0][1] - 0.5 * length, v[:, 1], v[:, 0]], 1)
        f = f[:, ::-1]  # the swap of x and z mirrors the solid: faces turn outward again
        v[:, 2] -= v[:, 2].min()
    return v, f


def box(size_m: tuple[float, float, float] = (0.08, 0.05, 0.045)) -> Mesh:
    """A closed box (x, y, z sides [m]) standing on its base."""
    sx, sy, sz = 0.5 * size_m[0], 0.5 * size_m[1], size_m[2]
    v = np.array(
        [[x, y, z] for z in (0.0, sz) for y in (-sy, sy) for x in (-sx, sx)], dtype=np.float64
    )
    f = np.array(
        [
            (0, 2, 3), (0, 3, 1),  # bottom (z = 0), facing down
            (4, 5, 7), (4, 7, 6),  # top
            (0, 1, 5), (0, 5, 4),  # y = -sy
            (2, 6, 7), (2, 7, 3),  # y = +sy
            (0, 4, 6), (0, 6, 2),  # x = -sx
            (1, 3, 7), (1, 7, 5),  # x = +sx
        ],
        dtype=np.int64,
    )  # fmt: skip
    return v, f


def bottle() -> Mesh:
    """A bottle lying on its side: a 0.07 m body 0.15 m long, a shoulder and a neck, along x."""
    profile = [
        (0.030, 0.0),
        (0.035, 0.004),
        (0.035, 0.15),
        (0.024, 0.175),
        (0.013, 0.19),
        (0.013, 0.225),
        (0.015, 0.228),
    ]
    return _revolve(profile, axis="x")


def can() -> Mesh:
    """A drink can standing: 0.066 m across, 0.09 m tall, rims a little narrower."""
    return _revolve([(0.026, 0.0), (0.033, 0.008), (0.033, 0.082), (0.027, 0.09)], axis="z")


def pipe() -> Mesh:
    """A short piece of pipe lying on its side along x: 0.06 m across, 0.12 m long, a
    0.008 m wall (hollow: a concave body, cut into convex pieces by the sim)."""
    outer, inner, length, n = 0.03, 0.022, 0.12, 32
    angles = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    rings = []
    for r in (outer, inner):
        for x in (-0.5 * length, 0.5 * length):
            rings.append(np.stack([np.full(n, x), r * np.cos(angles), r * np.sin(angles)], 1))
    v = np.concatenate(rings)  # rings: outer -x, outer +x, inner -x, inner +x
    o0, o1, i0, i1 = (k * n for k in range(4))
    faces = []
    for j in range(n):
        k = (j + 1) % n
        faces += [(o0 + j, o0 + k, o1 + k), (o0 + j, o1 + k, o1 + j)]  # outside
        faces += [(i0 + j, i1 + k, i0 + k), (i0 + j, i1 + j, i1 + k)]  # bore
        faces += [(o0 + j, i0 + k, o0 + k), (o0 + j, i0 + j, i0 + k)]  # -x end
        faces += [(o1 + j, o1 + k, i1 + k), (o1 + j, i1 + k, i1 + j)]  # +x end
    v[:, 2] += outer
    return v, np.array(faces, dtype=np.int64)


def _subdivide(
    f: npt.NDArray[np.int64], verts: list[npt.NDArray[np.float64]]
) -> npt.NDArray[np.int64]:
    """Each face of a unit-sphere mesh cut in four, the new vertices (appended to `verts`)
    pushed out onto the sphere."""
    mid: dict[tuple[int, int], int] = {}

    def middle(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in mid:
            p = verts[a] + verts[b]
            verts.append(p / np.linalg.norm(p))
            mid[key] = len(verts) - 1
        return mid[key]

    new = []
    for a, b, c in f:
        ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
        new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    return np.array(new, dtype=np.int64)


def rock(seed: int = 3) -> Mesh:
    """A rounded, lumpy stone about 0.09 x 0.07 x 0.05 m: an icosphere pushed in and out by
    a few smooth bumps (fixed by `seed`), flattened, resting on its lowest point."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = np.array(
        [
            [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
            [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
            [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [
            (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
            (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
            (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
            (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
        ],
        dtype=np.int64,
    )  # fmt: skip
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(3):  # subdivide: 1280 faces
        f = _subdivide(f, verts)
    u = np.array(verts)
    rng = np.random.default_rng(seed)
    bumps = rng.normal(size=(6, 3))
    bumps /= np.linalg.norm(bumps, axis=1, keepdims=True)
    radius = 1.0 + sum(
        a * np.exp(-(1.0 - u @ d) / 0.25)
        for a, d in zip(rng.uniform(-0.12, 0.12, 6), bumps, strict=True)
    )
    p = u * radius[:, None] * np.array([0.045, 0.035, 0.026])
    p[:, 2] -= p[:, 2].min()
    return p, f


# name: (the mesh's builder, its grasp parts: (point in the object frame [m], half-distance
# of the clicks across y [m]), best first).
MESHES: dict[
    str, tuple[Callable[[], Mesh], tuple[tuple[tuple[float, float, float], float], ...]]
] = {
    "box": (box, (((0.0, 0.0, 0.03), 0.04), ((0.015, 0.0, 0.03), 0.045))),
    "bottle": (bottle, (((-0.04, 0.0, 0.04), 0.045), ((-0.07, 0.0, 0.04), 0.045))),
    "can": (can, (((0.0, 0.0, 0.06), 0.045), ((0.0, 0.0, 0.06), 0.05))),
    "pipe": (pipe, (((0.0, 0.0, 0.04), 0.04), ((0.02, 0.0, 0.04), 0.045))),
    "rock": (rock, (((0.0, 0.0, 0.03), 0.045), ((0.01, 0.0, 0.03), 0.05))),
}

"""Scene "mesh": a caller's triangle mesh made into a sim object (`assets.ObjectAsset`).

The mesh comes in the object frame (z up, metres). `mesh_asset` checks it (`check_mesh`: every
problem an `InvalidInputError` naming it), keeps it as the visual surface (the truth reports
these very vertices), and gives it collision geometry: MuJoCo collides one convex hull per
geom, so a concave object is cut into convex pieces by CoACD (fixed seed, its own manifold
remeshing of a decimated copy), whose hulls are then fitted back onto the true surface and
merged down to `MAX_HULLS`. That takes seconds: callers run it off the sim thread, and the
pieces are cached by the mesh's hash (in memory, and on disk when given a directory).

Mass: `mass_kg` when given (the density follows from the pieces' volume, as MuJoCo weighs
them), else `DEFAULT_DENSITY_KG_M3` times that volume; the scene buoys it by the water it
displaces.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from server.drivers.sim.assets import ObjectAsset, TriMesh, convex_piece
from server.errors import InvalidInputError

log = logging.getLogger(__name__)

MESH_NAME = "mesh"
MAX_FACES = 100_000
# Size is the largest side of the bounding box [m].
MIN_SIZE_M = 0.02
MAX_SIZE_M = 0.6
DEFAULT_DENSITY_KG_M3 = 1500.0
# An object must sink in any water a robot package models (fresh 1000, sea 1025 kg/m^3) and
# be no denser than the densest metals.
MIN_DENSITY_KG_M3 = 1100.0
MAX_DENSITY_KG_M3 = 23_000.0
MAX_HULLS = 16
# Over this many faces, CoACD gets a vertex-clustered copy (cells of size / _CLUSTER_CELLS):
# its remeshing is far coarser, and its cost grows with the input.
_DECIMATE_ABOVE_FACES = 20_000
_CLUSTER_CELLS = 64
# CoACD: its manifold remeshing at a coarse voxel grid (the decimated copy it cuts), a loose
# concavity threshold and a short tree search keep one mug-sized object to a few seconds on
# two cores; merging is ours (`_merge_pieces`), far cheaper than CoACD's.
_COACD = {
    "threshold": 0.15,
    "preprocess_mode": "on",
    "preprocess_resolution": 20,
    "resolution": 500,
    "mcts_nodes": 10,
    "mcts_iterations": 40,
    "mcts_max_depth": 2,
    "merge": False,
    "seed": 0,
}
# Surface samples the fitted hulls are made of: one per cell of size / _SAMPLE_CELLS.
_SAMPLE_CELLS = 64
# Bump when the decomposition changes: it is part of the cache key.
_VERSION = "coacd-1"
_MEMORY_CACHE_ENTRIES = 32
_RGBA = (0.72, 0.70, 0.66, 1.0)

_cache: OrderedDict[str, tuple[TriMesh, ...]] = OrderedDict()
_cache_lock = threading.Lock()


# --------------------------------------------------------------------------- checks


def check_mesh(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> TriMesh:
    """The caller's mesh as a `TriMesh`, its faces turned outward if they all faced in.

    Args:
        vertices: (N, 3) object frame (z up) [m].
        faces: (M, 3) vertex indices.

    Raises:
        InvalidInputError: naming the problem: not (N, 3) / (M, 3), fewer than 4 vertices or
            faces, over `MAX_FACES` faces, non-finite values, out-of-range indices, a face
            repeating a vertex, a flat shape (no volume), a size (largest bounding-box side)
            outside [`MIN_SIZE_M`, `MAX_SIZE_M`].
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError("mesh.vertices: must be a list of [x, y, z] numbers") from None
    try:
        f = np.asarray(faces)
    except (TypeError, ValueError):
        raise InvalidInputError("mesh.faces: must be a list of [i, j, k] indices") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError("mesh.vertices: must be a list of [x, y, z] numbers")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise InvalidInputError("mesh.faces: must be a list of [i, j, k] integer indices")
    if len(f) > MAX_FACES:
        raise InvalidInputError(f"mesh.faces: {len(f)} faces, at most {MAX_FACES} are taken")
    if len(v) < 4 or len(f) < 4:
        raise InvalidInputError(
            f"mesh: {len(v)} vertices and {len(f)} faces are no solid: at least 4 of each"
        )
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise InvalidInputError(f"mesh.vertices[{bad[0]}]: {v[bad[0]].tolist()} is not finite")
    out = np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))
    if out.size:
        raise InvalidInputError(
            f"mesh.faces[{out[0]}]: {f[out[0]].tolist()} has an index outside "
            f"0..{len(v) - 1} (the vertices' count is {len(v)})"
        )
    f = f.astype(np.int64)
    repeated = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2]))
    if repeated.size:
        raise InvalidInputError(
            f"mesh.faces[{repeated[0]}]: {f[repeated[0]].tolist()} repeats a vertex "
            "(a degenerate triangle)"
        )
    used = v[np.unique(f)]
    size_m = float(np.ptp(used, axis=0).max())
    if size_m < MIN_SIZE_M:
        raise InvalidInputError(
            f"mesh: size {size_m:.4g} m (largest bounding-box side) is under {MIN_SIZE_M} m"
        )
    if size_m > MAX_SIZE_M:
        raise InvalidInputError(
            f"mesh: size {size_m:.4g} m (largest bounding-box side) is over {MAX_SIZE_M} m"
        )
    if _hull_volume(used) <= (1e-3 * size_m) ** 3:
        raise InvalidInputError("mesh: degenerate shape: its vertices are flat (no volume)")
    mesh = TriMesh(v, f)
    if mesh.volume_m3 < 0.0:  # wound inside out throughout: the visual wants outward normals
        mesh = TriMesh(v, f[:, ::-1])
    return mesh


def _hull_volume(points: npt.NDArray[np.float64]) -> float:
    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0


# --------------------------------------------------------------------------- the asset


def mesh_asset(
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    mass_kg: float | None = None,
    cache_dir: Path | None = None,
) -> ObjectAsset:
    """The caller's mesh as the object of scene "mesh" (checked, decomposed, weighed).

    Args:
        vertices: (N, 3) object frame (z up) [m]; they are the visual surface as given.
        faces: (M, 3) vertex indices.
        mass_kg: the object's mass [kg]; None: `DEFAULT_DENSITY_KG_M3` times its volume.
        cache_dir: where decompositions are kept across runs (None: memory only).

    Raises:
        InvalidInputError: the mesh (see `check_mesh`) or the mass (its density would float
            or be denser than any metal) is invalid.
    """
    visual = check_mesh(vertices, faces)
    if mass_kg is not None and not (math.isfinite(mass_kg) and mass_kg > 0.0):
        raise InvalidInputError(f"mass_kg: {mass_kg} is not a positive mass")
    pieces = convex_pieces(visual, cache_dir)
    volume_m3 = sum(p.volume_m3 for p in pieces)
    density = DEFAULT_DENSITY_KG_M3 if mass_kg is None else mass_kg / volume_m3
    if not MIN_DENSITY_KG_M3 <= density <= MAX_DENSITY_KG_M3:
        raise InvalidInputError(
            f"mass_kg: {mass_kg} kg over the object's {volume_m3:.4g} m^3 is {density:.4g} "
            f"kg/m^3: give a density within [{MIN_DENSITY_KG_M3:.0f}, "
            f"{MAX_DENSITY_KG_M3:.0f}] kg/m^3 (it must sink)"
        )
    return ObjectAsset(
        name=MESH_NAME, visual=visual, collision=pieces, density_kg_m3=density, rgba=_RGBA
    )


def mesh_key(mesh: TriMesh) -> str:
    """Hex digest identifying a mesh's decomposition (vertices, faces, method version)."""
    h = hashlib.sha256(_VERSION.encode())
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


def convex_pieces(mesh: TriMesh, cache_dir: Path | None = None) -> tuple[TriMesh, ...]:
    """Convex pieces (at most `MAX_HULLS`) covering `mesh`, each with outward faces and its
    vertices on the mesh's surface; from the cache when this mesh was decomposed before."""
    key = mesh_key(mesh)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    pieces = _load(cache_dir, key) if cache_dir is not None else None
    if pieces is None:
        pieces = decompose(mesh)
        if cache_dir is not None:
            _store(cache_dir, key, pieces)
    with _cache_lock:
        _cache[key] = pieces
        while len(_cache) > _MEMORY_CACHE_ENTRIES:
            _cache.popitem(last=False)
    return pieces


def _load(cache_dir: Path, key: str) -> tuple[TriMesh, ...] | None:
    path = cache_dir / f"{key}.npz"
    try:
        with np.load(path) as data:
            n = int(data["count"])
            return tuple(TriMesh(data[f"v{i}"], data[f"f{i}"]) for i in range(n))
    except FileNotFoundError:
        return None
    except Exception as exc:  # a damaged file is decomposed again
        log.warning("mesh cache %s unreadable (%s): decomposing again", path, exc)
        return None


def _store(cache_dir: Path, key: str, pieces: tuple[TriMesh, ...]) -> None:
    arrays: dict[str, npt.NDArray[np.generic]] = {"count": np.array(len(pieces))}
    for i, p in enumerate(pieces):
        arrays[f"v{i}"] = np.asarray(p.vertices)
        arrays[f"f{i}"] = np.asarray(p.faces)
    path = cache_dir / f"{key}.npz"
    tmp = cache_dir / f".{key}.{os.getpid()}.{threading.get_ident()}.npz"
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        with tmp.open("wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        tmp.replace(path)  # readers see the whole file or none
    except OSError as exc:
        log.warning("cannot keep the mesh decomposition in %s: %s", cache_dir, exc)
        tmp.unlink(missing_ok=True)


# --------------------------------------------------------------------------- decomposition


def decompose(mesh: TriMesh) -> tuple[TriMesh, ...]:
    """Cut `mesh` into at most `MAX_HULLS` convex pieces (no cache).

    CoACD cuts a decimated copy (its manifold remeshing on a coarse voxel grid, after a vertex
    clustering of a large mesh). Its hulls follow that copy, which is fatter than the surface
    (by a good part of a voxel); so each hull is replaced by the hull of the true surface's
    samples it holds, and the pieces are merged pairwise, cheapest volume first, down to
    `MAX_HULLS`.

    Raises:
        InvalidInputError: no solid piece came out (an open sheet, say).
    """
    import coacd  # a compiled library, loaded only when a mesh comes

    coacd.set_log_level("error")
    size_m = float(np.ptp(mesh.vertices[np.unique(mesh.faces)], axis=0).max())
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    if len(f) > _DECIMATE_ABOVE_FACES:
        v, f = _cluster_vertices(v, f, size_m / _CLUSTER_CELLS)
    parts = coacd.run_coacd(coacd.Mesh(v, f.astype(np.int32)), **_COACD)
    hulls = [np.asarray(p[0], dtype=np.float64) for p in parts if len(p[0]) >= 4]
    cell_m = size_m / _SAMPLE_CELLS
    samples = _surface_samples(mesh, cell_m)
    # Half a sample spacing: the pieces on either side of a cut share the samples along it,
    # so they overlap instead of leaving a gap.
    point_sets = _fit_to_surface(hulls, samples, tol_m=0.5 * cell_m)
    pieces = _merge_pieces(point_sets, MAX_HULLS, gap_m=cell_m)
    if not pieces:
        raise InvalidInputError("mesh: degenerate shape: no solid part (is its surface closed?)")
    return tuple(convex_piece(p) for p in pieces)


def _cluster_vertices(
    v: npt.NDArray[np.float64], f: npt.NDArray[np.int64], cell_m: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Vertex clustering: one vertex (the mean) per grid cell of side `cell_m`, faces remapped,
    the ones that collapse dropped."""
    cells = np.floor((v - v.min(axis=0)) / cell_m).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, v)
    out_v = sums / counts[:, None]
    out_f = inverse[f]
    keep = (
        (out_f[:, 0] != out_f[:, 1]) & (out_f[:, 1] != out_f[:, 2]) & (out_f[:, 0] != out_f[:, 2])
    )
    out_f = out_f[keep]
    _, first = np.unique(np.sort(out_f, axis=1), axis=0, return_index=True)
    return out_v, out_f[np.sort(first)]


def _surface_samples(mesh: TriMesh, cell_m: float) -> npt.NDArray[np.float64]:
    """Points on the surface no further than about `cell_m` apart: the vertices plus a
    barycentric grid on every larger triangle, thinned to one per cell (the lowest, so the
    point the object rests on is kept)."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    tri = v[f]  # (M, 3, 3)
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    steps = np.ceil(edge / cell_m).astype(np.int64)
    points = [v[np.unique(f)]]
    for k in np.unique(steps[steps > 1]):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        inside = i + j <= k
        a = (i[inside] / k)[:, None]
        b = (j[inside] / k)[:, None]
        w = np.hstack([1.0 - a - b, a, b])  # (S, 3) barycentric weights
        t = tri[steps == k]  # (T, 3, 3)
        points.append(np.einsum("sk,tkd->tsd", w, t).reshape(-1, 3))
    p = np.vstack(points)
    cells = np.floor((p - p.min(axis=0)) / cell_m).astype(np.int64)
    order = np.lexsort((p[:, 2], cells[:, 2], cells[:, 1], cells[:, 0]))
    c = cells[order]
    first = np.ones(len(c), dtype=bool)
    first[1:] = (c[1:] != c[:-1]).any(axis=1)
    return p[order[first]]


def _fit_to_surface(
    hulls: list[npt.NDArray[np.float64]], samples: npt.NDArray[np.float64], tol_m: float
) -> list[npt.NDArray[np.float64]]:
    """Per CoACD hull, the surface samples inside it (within `tol_m`): the piece it stands for,
    on the true surface. A sample no hull holds goes to the one it is least outside of."""
    if not hulls:
        return []
    outside = np.empty((len(samples), len(hulls)))
    for h, pts in enumerate(hulls):
        try:
            eq = ConvexHull(pts).equations  # unit outward normals n, offsets d: n.x + d <= 0
        except (QhullError, ValueError):
            outside[:, h] = np.inf
            continue
        outside[:, h] = (samples @ eq[:, :3].T + eq[:, 3]).max(axis=1)
    held = outside <= tol_m
    lost = ~held.any(axis=1)
    held[np.flatnonzero(lost), np.argmin(outside[lost], axis=1)] = True
    sets = [samples[held[:, h]] for h in range(len(hulls))]
    return [s for s in sets if _hull_volume(s) > 0.0] if len(sets) else []


def _merge_pieces(
    point_sets: list[npt.NDArray[np.float64]], max_pieces: int, gap_m: float
) -> list[npt.NDArray[np.float64]]:
    """Merge pieces pairwise until at most `max_pieces` remain, each time the pair whose
    merged hull adds the least volume, among pairs whose boxes touch (within `gap_m`) when
    there are any."""
    sets = [s[ConvexHull(s).vertices] for s in point_sets]
    if len(sets) <= max_pieces:
        return sets
    vols = [_hull_volume(s) for s in sets]
    lo = [s.min(axis=0) for s in sets]
    hi = [s.max(axis=0) for s in sets]
    cost: dict[tuple[int, int], float] = {}

    def pair_cost(i: int, j: int) -> float:
        return _hull_volume(np.vstack([sets[i], sets[j]])) - vols[i] - vols[j]

    def touching(i: int, j: int) -> bool:
        return bool(np.all(lo[i] <= hi[j] + gap_m) and np.all(lo[j] <= hi[i] + gap_m))

    alive = set(range(len(sets)))
    for i in alive:
        for j in alive:
            if i < j:
                cost[(i, j)] = pair_cost(i, j)
    while len(alive) > max_pieces:
        pairs = [p for p in cost if touching(*p)] or list(cost)
        i, j = min(pairs, key=lambda p: (cost[p], p))
        merged = np.vstack([sets[i], sets[j]])
        hull = ConvexHull(merged)
        sets[i] = merged[hull.vertices]
        vols[i] = float(hull.volume)
        lo[i], hi[i] = sets[i].min(axis=0), sets[i].max(axis=0)
        alive.discard(j)
        cost = {p: c for p, c in cost.items() if j not in p and i not in p}
        for k in alive:
            if k != i:
                cost[(min(i, k), max(i, k))] = pair_cost(i, k)
    return [sets[i] for i in sorted(alive)]

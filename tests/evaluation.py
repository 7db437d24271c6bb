"""Scoring against the sim's ground truth, for tests and benchmarks only (not installed: never the pipeline).

Distances from reconstructed points to the true surfaces: the object's visual mesh (sampled
densely, point-to-plane at the nearest sample) and the floor's height field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.drivers.sim.driver import ObjectTruth, SimTruth
from server.drivers.sim.floor import FloorTruth

# Spacing of the surface samples [m]; point-to-plane at the nearest sample makes the error
# second order in it.
SAMPLE_SPACING_M = 0.0015


def _sample_mesh(
    vertices: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int32],
    spacing_m: float,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(2 * area, 1e-18)[:, None]
    counts = np.maximum(1, np.ceil(area / spacing_m**2).astype(int))
    tri = np.repeat(np.arange(len(faces)), counts)
    u, v = rng.random(tri.size), rng.random(tri.size)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    pts = a[tri] + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]
    return np.concatenate([pts, vertices]), np.concatenate(
        [normals[tri], _vertex_normals(vertices, faces, normals)]
    )


def _vertex_normals(
    vertices: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int32],
    face_normals: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], face_normals)
    return n / np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]


class TruthSurfaces:
    """The true surfaces of a sim scene at one instant."""

    def __init__(self, truth: SimTruth, spacing_m: float = SAMPLE_SPACING_M) -> None:
        rng = np.random.default_rng(0)
        self.floor = truth.floor
        pts, normals = [], []
        for obj in truth.objects:
            p, n = _sample_mesh(obj.vertices_world, obj.faces, spacing_m, rng)
            pts.append(p)
            normals.append(n)
        self._samples = np.concatenate(pts)
        self._normals = np.concatenate(normals)
        self._tree = cKDTree(self._samples)

    def object_distance(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Unsigned distance [m] of each point (N, 3) to the objects' surfaces."""
        d, i = self._tree.query(points, k=1)
        plane = np.abs(np.einsum("ij,ij->i", points - self._samples[i], self._normals[i]))
        # Past an edge or a sample gap the plane distance underestimates: never below the
        # sample distance minus half the spacing.
        return np.where(d > 3 * SAMPLE_SPACING_M, d, plane)

    def distance(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Unsigned distance [m] of each point (N, 3) to the nearest true surface (objects, floor)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.minimum(self.object_distance(points), self.floor_distance(points))

    def floor_distance(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Vertical distance [m] of each point (N, 3) to the true floor (its height field):
        within 0.4 % of the distance along the normal on the dive's slopes of up to 5 deg."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.abs(points[:, 2] - self.floor.height_at(points[:, 0], points[:, 1]))


# Where an operator would grasp each scene's object, best first, in its object frame [m], with
# the half-width of the two clicks across it: the amphora by the lip band or the neck (the jaw
# cannot span the belly and the foot lies in the laser's shadow; the handles, rolled by the
# seed, may be in the way of one of them), the urchin and the sea cucumber across their bodies.
# The points are the nominal shape's; a seeded one's come from `part_in_world`.
GRASP_PARTS: dict[str, tuple[tuple[tuple[float, float, float], float], ...]] = {
    "amphora": (
        ((0.216, 0.0, 0.11), 0.05),  # the lip band's middle (it spans 0.206-0.226)
        ((0.211, 0.0, 0.11), 0.045),
        ((0.19, 0.0, 0.11), 0.045),
        ((0.17, 0.0, 0.11), 0.05),
    ),
    "urchin": (((0.0, 0.0, 0.045), 0.05), ((0.0, 0.0, 0.045), 0.06), ((0.0, 0.0, 0.045), 0.075)),
    # Across the body at mid-length (its widest, lowest part), then a little toward each end.
    "sea_cucumber": (
        ((0.0, 0.0, 0.012), 0.03),
        ((-0.02, 0.0, 0.012), 0.03),
        ((0.02, 0.0, 0.012), 0.03),
    ),
}


# The nominal half-length along x [m] of the objects whose seeded shapes are longer or shorter
# (the amphora by 0.92-1.06): a part given for the nominal shape is that share of the way
# along a seeded one (the amphora's lip band stays the last 20 mm of its length, scaled; at
# the nominal x, a short amphora's part would be off its mouth, in the water).
NOMINAL_HALF_LENGTH_M: dict[str, float] = {"amphora": 0.23}  # `assets.amphora(None)`


def part_in_world(
    obj: ObjectTruth,
    part: int = 0,
    parts: tuple[tuple[tuple[float, float, float], float], ...] | None = None,
) -> tuple[npt.NDArray[np.float64], float]:
    """(the centre of `obj`'s grasp part `part` in the world [m] (3,), the clicks' half-width
    across it [m]): `GRASP_PARTS[obj.name]` (or `parts`), scaled along x with a seeded shape's
    length (`NOMINAL_HALF_LENGTH_M`)."""
    from server.pipeline.transforms import quat_wxyz_to_matrix

    centre_obj, half = (parts or GRASP_PARTS[obj.name])[part]
    R = quat_wxyz_to_matrix(obj.quaternion_wxyz)
    p = np.asarray(obj.position)
    local = np.array(centre_obj, dtype=np.float64)
    nominal = NOMINAL_HALF_LENGTH_M.get(obj.name)
    if nominal is not None:
        half_length = float(((obj.vertices_world - p) @ R[:, 0]).max())
        local[0] *= half_length / nominal
    return p + R @ local, half


def object_box_px(
    truth: SimTruth, K: npt.NDArray[np.float64], size: tuple[int, int], margin_px: int = 8
) -> tuple[int, int, int, int] | None:
    """The box (x, y, w, h) [px of K] an operator would drag around the object on the live
    view now: the true object meshes projected through the true camera (pinhole pixels of K,
    as `roi_object` takes them), widened by `margin_px` and clipped to the image; None when
    the object is not in view (under 16 px a side)."""
    T_cw = np.linalg.inv(truth.T_world_camera)
    pts = np.concatenate([o.vertices_world for o in truth.objects])
    pc = pts @ T_cw[:3, :3].T + T_cw[:3, 3]
    pc = pc[pc[:, 2] > 0.01]
    if not len(pc):
        return None
    uv = (pc[:, :2] / pc[:, 2:3]) @ K[:2, :2].T + K[:2, 2]
    w, h = size
    x0, y0 = np.clip(np.floor(uv.min(axis=0)) - margin_px, 0, [w, h]).astype(int)
    x1, y1 = np.clip(np.ceil(uv.max(axis=0)) + margin_px, 0, [w, h]).astype(int)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


# The scenes each robot package's jaw can take (the Alpha 5's opens 0.05 m: only the sea
# cucumber fits it), for the mission tests and benchmarks.
GRASPABLE_SCENES: dict[str, tuple[str, ...]] = {
    "arm5e-g500": ("amphora", "urchin", "sea_cucumber"),
    "bluerov2-alpha5": ("sea_cucumber",),
}


def clicks_from_truth(
    truth: SimTruth,
    T_world_camera: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
    part: int = 0,
    distortion: npt.ArrayLike | None = None,
    parts: tuple[tuple[tuple[float, float, float], float], ...] | None = None,
    image_size: tuple[int, int] | None = None,
) -> tuple[list[float], list[float]]:
    """The two antipodal clicks [u, v] an operator would make on the scan's 2D view, from the
    true object pose (tests and benchmarks stand in for the operator with this). `part`
    indexes `GRASP_PARTS` (an operator whose plan is refused clicks another part).

    `T_world_camera` is the camera that took the view: the true one at the scan's first frame
    wherever the navigation is not the truth. With `distortion` (OpenCV k1 k2 p1 p2 k3) the
    clicks are where the lens shows the points on a raw view (the scan's view is undistorted:
    its clicks take none). `parts` stands for `GRASP_PARTS[name]` of an object with none
    there (scene "mesh": `tests.objects.MESHES`). With `image_size` (width, height) [px] a
    click beyond the view is made on its edge, as an operator's would be (the part's other
    side is in view, or the plan refuses the pair and the operator tries another part)."""
    from server.pipeline.transforms import quat_wxyz_to_matrix

    obj = truth.objects[0]
    centre, half = part_in_world(obj, part, parts)
    R = quat_wxyz_to_matrix(obj.quaternion_wxyz)
    # Across the part as the operator sees it from above: the object's y made horizontal. An
    # object that rolled (a bottle on its side rolls freely about its axis, most seeds by
    # over 60 deg) or fell over (a can lying on its side) may have its y near upright, which
    # would put both clicks near the part's middle: then the clicks go across its body, the
    # horizontal perpendicular to the longer of its x and z (the bottle's x, the can's z).
    across = np.array([R[0, 1], R[1, 1], 0.0])
    if np.linalg.norm(across) < 0.5:
        local = (obj.vertices_world - np.asarray(obj.position)) @ R
        extent = local.max(axis=0) - local.min(axis=0)
        axis = R[:, 0] if extent[0] >= extent[2] else R[:, 2]
        across = np.cross([0.0, 0.0, 1.0], axis)
    across /= np.linalg.norm(across)
    out = []
    for sign in (1.0, -1.0):
        w = centre + sign * half * across
        pc = np.linalg.solve(T_world_camera, np.append(w, 1.0))[:3]
        if distortion is None:
            uv = (K @ (pc / pc[2]))[:2]
        else:
            import cv2

            uv = cv2.projectPoints(
                pc.reshape(1, 3), np.zeros(3), np.zeros(3), K, np.asarray(distortion, float)
            )[0].reshape(2)
        if noise_px and rng is not None:
            uv = uv + rng.uniform(-noise_px, noise_px, size=2)
        if image_size is not None:
            uv = np.clip(uv, 0.0, np.asarray(image_size, dtype=np.float64) - 1.0)
        out.append([float(uv[0]), float(uv[1])])
    return out[0], out[1]


def grasped_point_rise(
    before: SimTruth,
    after: SimTruth,
    part: int = 0,
    parts: tuple[tuple[tuple[float, float, float], float], ...] | None = None,
) -> float:
    """How far the grasped part of the object rose between two instants [m] (`parts`: as
    for `clicks_from_truth`)."""
    from server.pipeline.transforms import quat_wxyz_to_matrix

    o0, o1 = before.objects[0], after.objects[0]
    centre0, _ = part_in_world(o0, part, parts)
    # The same material point later: the object's motion since, applied to it.
    R0, R1 = quat_wxyz_to_matrix(o0.quaternion_wxyz), quat_wxyz_to_matrix(o1.quaternion_wxyz)
    centre1 = np.asarray(o1.position) + R1 @ R0.T @ (centre0 - np.asarray(o0.position))
    return float(centre1[2] - centre0[2])


# The upper surface of an object (coverage): faces whose outward normal has a world z above
# this (steeper than about 72.5 deg from the vertical), which a camera looking down can see.
UPPER_NORMAL_Z = 0.3
# A true surface sample counts as covered with a cloud point within this [m].
COVERED_WITHIN_M = 0.003


@dataclass(frozen=True)
class SurfaceSamples:
    """Points spread uniformly by area over part of a true surface, world frame [m].

    Each sample stands for `area_m2 / len(points)` of the surface, so the fraction of samples
    with some property is the fraction of the area that has it."""

    points: npt.NDArray[np.float64]  # (N, 3) [m]
    normals: npt.NDArray[np.float64]  # (N, 3) outward unit normals of their faces
    area_m2: float  # the area the samples cover [m^2]


def upper_surface_samples(
    vertices_world: npt.ArrayLike,
    faces: npt.ArrayLike,
    spacing_m: float = 0.001,
    *,
    min_normal_z: float = UPPER_NORMAL_Z,
    floor: FloorTruth | None = None,
    seed: int = 0,
) -> SurfaceSamples:
    """Samples of a closed mesh's upper surface (faces with outward normal z >
    `min_normal_z` in the world), area-weighted: about one per `spacing_m`^2 of area, each
    face chosen with probability proportional to its area, uniform inside it.

    `floor` (the true seafloor): samples below it are
    dropped (a face sunk into the sediment cannot be seen) and `area_m2` shrinks in
    proportion."""
    v = np.asarray(vertices_world, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a, b, c = (v[f[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    double_area = np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(double_area, 1e-18)[:, None]
    upper = (normals[:, 2] > min_normal_z) & (double_area > 0)
    area = 0.5 * double_area[upper]
    total = float(area.sum())
    n = int(round(total / spacing_m**2))
    if n == 0:
        return SurfaceSamples(np.empty((0, 3)), np.empty((0, 3)), 0.0)
    rng = np.random.default_rng(seed)
    tri = rng.choice(np.flatnonzero(upper), size=n, p=area / total)
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    pts = a[tri] + u[:, None] * (b - a)[tri] + w[:, None] * (c - a)[tri]
    nrm = normals[tri]
    if floor is not None:
        above = pts[:, 2] >= floor.height_at(pts[:, 0], pts[:, 1])
        total *= float(np.mean(above))
        pts, nrm = pts[above], nrm[above]
    return SurfaceSamples(pts, nrm, total)


def true_object_upper_surface(
    truth: SimTruth, spacing_m: float = 0.001, *, seed: int = 0
) -> SurfaceSamples:
    """`upper_surface_samples` of every object of a sim truth (their visual meshes in the
    world), above the true floor."""
    parts = [
        upper_surface_samples(o.vertices_world, o.faces, spacing_m, floor=truth.floor, seed=seed)
        for o in truth.objects
    ]
    if not parts:
        return SurfaceSamples(np.empty((0, 3)), np.empty((0, 3)), 0.0)
    return SurfaceSamples(
        np.concatenate([s.points for s in parts]),
        np.concatenate([s.normals for s in parts]),
        sum(s.area_m2 for s in parts),
    )


def covered(
    samples: SurfaceSamples | npt.ArrayLike,
    cloud_world: npt.ArrayLike,
    within_m: float = COVERED_WITHIN_M,
) -> npt.NDArray[np.bool_]:
    """Per surface sample: whether a cloud point (N, 3), in the same (true) world frame [m],
    lies within `within_m` of it. `covered(...).mean()` is the covered fraction of the area."""
    pts = samples.points if isinstance(samples, SurfaceSamples) else np.asarray(samples, float)
    cloud = np.asarray(cloud_world, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or len(cloud) == 0:
        return np.zeros(len(pts), dtype=bool)
    d, _ = cKDTree(cloud).query(pts.reshape(-1, 3), k=1, distance_upper_bound=within_m)
    return np.isfinite(d)


def navigation_to_truth(
    T_true_world_cam0: npt.ArrayLike, T_est_world_cam0: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The (4, 4) map from the console's (navigation's) world to the true world through a
    scan's first frame: the true camera there and the scan's WMC0 (`T_world_camera`), so
    that a cloud point p maps as `T_true_wc0 @ inv(T_est_wc0) @ p`."""
    return np.asarray(T_true_world_cam0, dtype=np.float64) @ np.linalg.inv(
        np.asarray(T_est_world_cam0, dtype=np.float64)
    )

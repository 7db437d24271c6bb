"""Scoring against the sim's ground truth, for tests and benchmarks only (not installed: never the pipeline).

Distances from reconstructed points to the true surfaces: the object's visual mesh (sampled
densely, point-to-plane at the nearest sample) and the floor's height field.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.drivers.sim.driver import SimTruth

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
GRASP_PARTS: dict[str, tuple[tuple[tuple[float, float, float], float], ...]] = {
    "amphora": (
        ((0.222, 0.0, 0.11), 0.05),
        ((0.215, 0.0, 0.11), 0.045),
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
) -> tuple[list[float], list[float]]:
    """The two antipodal clicks [u, v] an operator would make on the scan's 2D view, from the
    true object pose (tests and benchmarks stand in for the operator with this). `part`
    indexes `GRASP_PARTS` (an operator whose plan is refused clicks another part).

    `T_world_camera` is the camera that took the view: the true one at the scan's first frame
    wherever the navigation is not the truth. With `distortion` (OpenCV k1 k2 p1 p2 k3) the
    clicks are where the lens shows the points on a raw view (the scan's view is undistorted:
    its clicks take none). `parts` stands for `GRASP_PARTS[name]` of an object with none
    there (scene "mesh": `tests.objects.MESHES`)."""
    from server.pipeline.transforms import quat_wxyz_to_matrix

    obj = truth.objects[0]
    centre_obj, half = (parts or GRASP_PARTS[obj.name])[part]
    R = quat_wxyz_to_matrix(obj.quaternion_wxyz)
    p = np.asarray(obj.position)
    centre = p + R @ np.asarray(centre_obj)
    out = []
    for sign in (1.0, -1.0):
        w = centre + sign * half * R[:, 1]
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
    p_object = np.asarray((parts or GRASP_PARTS[o0.name])[part][0])
    z0 = (np.asarray(o0.position) + quat_wxyz_to_matrix(o0.quaternion_wxyz) @ p_object)[2]
    z1 = (np.asarray(o1.position) + quat_wxyz_to_matrix(o1.quaternion_wxyz) @ p_object)[2]
    return float(z1 - z0)

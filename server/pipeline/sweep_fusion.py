"""A later sweep of a multi-sweep scan in the first sweep's camera frame: the floor odometry's
pose refined on the surfaces both sweeps saw, the sweep's residual, and the vehicle's path.

A later sweep's points come in its own first camera frame (camk0); the floor odometry
(`server.pipeline.floor_odometry`) gives that frame's pose in the first sweep's cam0,
T_cam0_camk0, to within the drift of its keyframe chain. `refine_registration` corrects it by
a robust point-to-plane ICP of the sweep's points (the floor and whatever of the object both
saw) against the first sweep's surface: small corrections only, a larger one is refused (the
odometry's pose stands). Over a level floor alone the fit fixes height, roll and pitch; the
object's faces fix the rest; a direction neither constrains keeps the odometry's value (the
step leaves it alone). `floor_residual_mm` is the RMS distance of the sweep's floor points to the
first sweep's floor surface where the two overlap.

`arc_waypoints` lays intermediate vehicle setpoints along the screw motion of an offset, so
that a large yaw turns the vehicle about the point that stays put (the object) and the floor
under the camera stays in view; `template_pose` predicts where the first sweep's floor
template shows at a camera pose (the floor odometry's start there).

Frames: cam0 the first sweep's first camera frame, camk0 the later sweep's first (OpenCV
optical frames, m); the vehicle offset (x, y, yaw) is in the body frame at the scan's first
frame (x forward, y left, z up), m and rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

__all__ = [
    "Registration",
    "arc_waypoints",
    "floor_residual_mm",
    "refine_registration",
    "template_pose",
    "transform_points",
]

# The ICP's correspondences: nearest first-sweep point within this, first and last [m].
MATCH_START_M = 0.012
MATCH_END_M = 0.004
ICP_ITERATIONS = 20
# Neighbours for the first sweep's surface normals; a neighbourhood gives one when it is flat
# (its smallest spread, an eigenvalue of its scatter, at most this fraction of the sum) and
# two-dimensional (its middle one at least this fraction: the points along one stripe are a
# line, whose normal is any direction across it).
NORMAL_NEIGHBOURS = 30
NORMAL_FLATNESS = 0.05
NORMAL_SPREAD = 0.1
# Huber's threshold on the point-to-plane distance [m].
HUBER_M = 0.0015
# A direction of the 6-DOF step counts as constrained by the surfaces when its information
# is at least this fraction of the best constrained one's and that of this many points
# whose normals lie along it (a handful of grazing points on an object's flank, or the
# spread of a floor's normals, is no constraint).
CONSTRAINED = 0.01
MIN_INFORMATION = 100.0
# The fewest matches a refinement takes, and the largest correction it may make [m, rad].
MIN_MATCHES = 60
MAX_SHIFT_M = 0.03
MAX_TURN_RAD = math.radians(3.0)
# Floor overlap for the residual: a first-sweep floor point within this [m] of the sweep's,
# and the fewest such points that make an overlap.
OVERLAP_M = 0.006
MIN_OVERLAP = 20


@dataclass(frozen=True)
class Registration:
    """The outcome of `refine_registration`.

    Attributes:
        T_cam0_camk: (4, 4) the sweep's first camera in cam0 [m]: refined, or the odometry's.
        refined: the refinement was taken.
        shift_m, turn_rad: the size of the correction found (taken or not) [m, rad].
        matches: correspondences of the last iteration.
        rms_mm: their RMS point-to-plane distance after the fit [mm] (None: none).
        reason: why no refinement was taken (None when it was).
    """

    T_cam0_camk: npt.NDArray[np.float64]
    refined: bool
    shift_m: float
    turn_rad: float
    matches: int
    rms_mm: float | None
    reason: str | None


def transform_points(
    T: npt.ArrayLike,  # noqa: N803
    points: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Points (N, 3) through the (4, 4) transform T."""
    M = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ M[:3, :3].T + M[:3, 3]


def _normals(
    points: npt.NDArray[np.float64], tree: cKDTree
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Unit normals (N, 3) by PCA of each point's neighbours, and which are well defined."""
    k = min(NORMAL_NEIGHBOURS, len(points))
    _, idx = tree.query(points, k=k)
    nb = points[np.atleast_2d(idx)]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    w, v = np.linalg.eigh(cov)
    normals = v[:, :, 0]
    total = np.maximum(w.sum(axis=1), 1e-18)
    flat = (w[:, 0] <= NORMAL_FLATNESS * total) & (w[:, 1] >= NORMAL_SPREAD * total)
    return normals, flat


def _rotation(w: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Rodrigues: the rotation of the rotation vector w [rad]."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * Kx + (1.0 - math.cos(theta)) * Kx @ Kx


def refine_registration(
    reference_cam0: npt.NDArray[np.float64],
    points_camk: npt.NDArray[np.float64],
    T_cam0_camk: npt.NDArray[np.float64],  # noqa: N803
    *,
    max_shift_m: float = MAX_SHIFT_M,
    max_turn_rad: float = MAX_TURN_RAD,
) -> Registration:
    """T_cam0_camk refined by a robust point-to-plane ICP of `points_camk` (N, 3) [m, camk]
    against the first sweep's `reference_cam0` (M, 3) [m, cam0] (module docstring). A
    correction beyond `max_shift_m` or `max_turn_rad`, or one on fewer than `MIN_MATCHES`
    correspondences, is refused: the result then keeps `T_cam0_camk` with the reason."""
    T0 = np.asarray(T_cam0_camk, dtype=np.float64)
    ref = np.asarray(reference_cam0, dtype=np.float64).reshape(-1, 3)
    mov = np.asarray(points_camk, dtype=np.float64).reshape(-1, 3)
    if len(ref) < MIN_MATCHES or len(mov) < MIN_MATCHES:
        return Registration(T0, False, 0.0, 0.0, 0, None, "too few points to register")
    tree = cKDTree(ref)
    normals, flat = _normals(ref, tree)
    T = T0.copy()
    matches, rms = 0, None
    for it in range(ICP_ITERATIONS):
        radius = MATCH_START_M + (MATCH_END_M - MATCH_START_M) * min(1.0, it / (ICP_ITERATIONS / 2))
        p = transform_points(T, mov)
        d, i = tree.query(p, k=1, distance_upper_bound=radius)
        ok = np.isfinite(d)
        ok[ok] &= flat[i[ok]]
        matches = int(ok.sum())
        if matches < MIN_MATCHES:
            return Registration(
                T0,
                False,
                0.0,
                0.0,
                matches,
                None,
                f"the sweep overlaps the first one in {matches} points (fewer than {MIN_MATCHES})",
            )
        q, n, pm = ref[i[ok]], normals[i[ok]], p[ok]
        r = np.einsum("ij,ij->i", pm - q, n)
        # Huber weights on the point-to-plane distance.
        a = np.abs(r)
        wt = np.where(a <= HUBER_M, 1.0, HUBER_M / np.maximum(a, 1e-12))
        # Linearised about the current pose: a small rotation w and shift t of the cam0 points.
        J = np.hstack([np.cross(pm, n), n])
        H = (J * wt[:, None]).T @ J
        g = (J * wt[:, None]).T @ r
        # Only the directions the surfaces constrain move (a level floor alone fixes height,
        # roll and pitch): the step in the eigenvectors of H whose eigenvalue is at least
        # `CONSTRAINED` of the largest and `MIN_INFORMATION`; the others keep the odometry's.
        lam, V = np.linalg.eigh(H)
        keep = lam >= max(CONSTRAINED * float(lam[-1]), MIN_INFORMATION)
        x = -(V[:, keep] @ ((V[:, keep].T @ g) / lam[keep]))
        dT = np.eye(4)
        dT[:3, :3] = _rotation(x[:3])
        dT[:3, 3] = x[3:]
        T = dT @ T
        rms = float(np.sqrt(np.mean(np.square(r)))) * 1e3
        if np.linalg.norm(x[3:]) < 1e-6 and np.linalg.norm(x[:3]) < 1e-6:
            break
    D = T @ np.linalg.inv(T0)
    shift = float(np.linalg.norm(D[:3, 3]))
    turn = float(math.acos(max(-1.0, min(1.0, (np.trace(D[:3, :3]) - 1.0) / 2.0))))
    if shift > max_shift_m or turn > max_turn_rad:
        return Registration(
            T0,
            False,
            shift,
            turn,
            matches,
            rms,
            f"the refinement on the overlap would move the sweep {shift * 1e3:.0f} mm and "
            f"{math.degrees(turn):.1f} deg (more than {max_shift_m * 1e3:.0f} mm or "
            f"{math.degrees(max_turn_rad):.0f} deg): the floor odometry's pose kept",
        )
    return Registration(T, True, shift, turn, matches, rms, None)


def floor_residual_mm(
    reference_floor_cam0: npt.NDArray[np.float64],
    floor_cam0: npt.NDArray[np.float64],
) -> float | None:
    """RMS [mm] of the distances of a sweep's floor points (N, 3) [m, cam0] to the first
    sweep's floor surface (its floor points (M, 3), their local planes), over the points
    within `OVERLAP_M` of it; None with fewer than `MIN_OVERLAP` such points."""
    ref = np.asarray(reference_floor_cam0, dtype=np.float64).reshape(-1, 3)
    pts = np.asarray(floor_cam0, dtype=np.float64).reshape(-1, 3)
    if len(ref) < NORMAL_NEIGHBOURS or len(pts) < MIN_OVERLAP:
        return None
    tree = cKDTree(ref)
    normals, flat = _normals(ref, tree)
    d, i = tree.query(pts, k=1, distance_upper_bound=OVERLAP_M)
    ok = np.isfinite(d)
    ok[ok] &= flat[i[ok]]
    if int(ok.sum()) < MIN_OVERLAP:
        return None
    r = np.einsum("ij,ij->i", pts[ok] - ref[i[ok]], normals[i[ok]])
    return float(np.sqrt(np.mean(np.square(r)))) * 1e3


def arc_waypoints(
    x_m: float, y_m: float, yaw_rad: float, step_rad: float = math.radians(10.0)
) -> list[tuple[float, float, float]]:
    """Offsets (x [m], y [m], yaw [rad]) from zero to (x_m, y_m, yaw_rad), the last that one:
    along the screw motion that turns about the one point the offset keeps in place (the
    vehicle yawed about the object stays over it), one every `step_rad` of yaw; a small yaw,
    one step."""
    n = max(1, math.ceil(abs(yaw_rad) / step_rad))
    if n == 1 or abs(yaw_rad) < 1e-9:
        return [(float(x_m), float(y_m), float(yaw_rad))]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    # p = (I - R) c  ->  the fixed point c.
    A = np.array([[1.0 - c, s], [-s, 1.0 - c]])
    centre = np.linalg.solve(A, [x_m, y_m])
    out = []
    for k in range(1, n + 1):
        a = yaw_rad * k / n
        ca, sa = math.cos(a), math.sin(a)
        R = np.array([[ca, -sa], [sa, ca]])
        p = centre - R @ centre
        out.append((float(p[0]), float(p[1]), float(a)))
    out[-1] = (float(x_m), float(y_m), float(yaw_rad))
    return out


def template_pose(
    roi: tuple[int, int, int, int],
    K: npt.NDArray[np.float64],  # noqa: N803
    n0: npt.NDArray[np.float64],
    h0_m: float,
    T_cam0_camt: npt.NDArray[np.float64],  # noqa: N803
) -> tuple[float, float, float, float] | None:
    """Where the first frame's floor template `roi` (x, y, w, h) [px] shows with the camera at
    `T_cam0_camt`: its (x, y [px], theta [rad], scale) as `TemplateTracker` gives a pose, the
    floor the plane n0 . P = h0_m of cam0 [m]. None when it is not in front of the camera."""
    x, y, w, h = roi
    cx, cy = x + (w - 1) / 2.0, y + (h - 1) / 2.0
    uv = np.array([[cx, cy], [cx - (w - 1) / 2.0, cy], [cx + (w - 1) / 2.0, cy]])
    rays = np.column_stack([uv, np.ones(3)]) @ np.linalg.inv(K).T
    along = rays @ n0
    if np.any(along <= 1e-9):
        return None
    P0 = rays * (h0_m / along)[:, None]
    T_t0 = np.linalg.inv(T_cam0_camt)
    Pt = transform_points(T_t0, P0)
    if np.any(Pt[:, 2] <= 0.05):
        return None
    px = (Pt[:, :2] / Pt[:, 2:3]) @ K[:2, :2].T + K[:2, 2]
    edge = px[2] - px[1]
    theta = math.atan2(float(edge[1]), float(edge[0]))
    scale = float(np.linalg.norm(edge)) / max(w - 1.0, 1.0)
    return float(px[0, 0]), float(px[0, 1]), theta, scale

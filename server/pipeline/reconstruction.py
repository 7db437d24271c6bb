"""Laser triangulation (paper section IV): the laser plane in the camera frame and ray/plane points.

Frames: the camera frame is OpenCV's optical frame (x right, y down, z along the optical
axis, metres); the laser frame has its x axis normal to the plane of light.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.transforms import checked_camera_matrix

__all__ = ["LaserPlane", "in_laser_fan", "laser_plane_in_camera", "transform_points", "triangulate"]

# Rays closer than this to the plane (|cos| of the angle between ray and plane normal, i.e. a
# grazing angle under 0.6 deg) are dropped: depth error grows as 1/cos of that angle.
MIN_RAY_PLANE_COS = 1e-2


class LaserPlane(NamedTuple):
    """The plane of laser light in the camera frame: (P - point) . normal = 0."""

    point: npt.NDArray[np.float64]  # (3,) P0 [m], camera frame
    normal: npt.NDArray[np.float64]  # (3,) unit normal n, camera frame


def laser_plane_in_camera(T_cam_laser: npt.ArrayLike) -> LaserPlane:
    """The laser plane in the camera frame from the laser pose (after the paper's CML).

    The paper composes CML = CMB * BMF(q) * FML; this takes that product and returns
    n = CRL (1 0 0)^T and P0 = CtL.

    Args:
        T_cam_laser: (4, 4) pose of the laser frame in the camera frame [m].

    Returns:
        LaserPlane(point (3,) [m], normal (3,) unit), both in the camera frame.
    """
    T = np.asarray(T_cam_laser, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(
            f"T_cam_laser must be a finite (4, 4) transform, got shape {T.shape}"
        )
    normal = T[:3, 0].copy()
    norm = np.linalg.norm(normal)
    if norm < 1e-9:
        raise InvalidInputError(
            "T_cam_laser has a zero x axis; its rotation part must be a rotation"
        )
    return LaserPlane(point=T[:3, 3].copy(), normal=normal / norm)


def triangulate(
    peaks: npt.ArrayLike,
    camera_matrix: npt.ArrayLike,
    plane_point: npt.ArrayLike,
    plane_normal: npt.ArrayLike,
    *,
    min_ray_plane_cos: float = MIN_RAY_PLANE_COS,
) -> npt.NDArray[np.float64]:
    """Intersect the camera rays through laser peaks with the laser plane (eqs. 1-2).

    Each peak (r, c) defines the ray l = K^-1 (c, r, 1)^T; the point on the plane is P = lambda l
    with lambda = P0.n / l.n. Peaks whose ray is nearly parallel to the plane, or whose
    intersection lies behind the camera (lambda <= 0), are dropped, so the output is always
    finite. The image must be undistorted.

    Args:
        peaks: (N, 2) [row, col] pixel coordinates (integer = pixel centre).
        camera_matrix: (3, 3) K, OpenCV convention.
        plane_point: (3,) P0, a point of the laser plane in the camera frame [m].
        plane_normal: (3,) n, the plane normal in the camera frame (any non-zero length).
        min_ray_plane_cos: rays with |l.n| / |l| at or below this are dropped.

    Returns:
        (M, 3) float64 points in the camera frame [m], M <= N, in the order of the kept peaks.
    """
    rc = np.asarray(peaks, dtype=np.float64)
    if rc.ndim != 2 or rc.shape[1] != 2:
        raise InvalidInputError(f"peaks must have shape (N, 2) [row, col], got {rc.shape}")
    K = checked_camera_matrix(camera_matrix, "camera_matrix")
    p0 = np.asarray(plane_point, dtype=np.float64).reshape(-1)
    n = np.asarray(plane_normal, dtype=np.float64).reshape(-1)
    if p0.shape != (3,) or n.shape != (3,):
        raise InvalidInputError("plane_point and plane_normal must each have 3 elements")
    n_norm = float(np.sqrt(n @ n))
    if not n_norm > 0.0:
        raise InvalidInputError(f"plane_normal must be non-zero and finite, got {n.tolist()}")
    n = n / n_norm

    fx, skew, cx = (float(v) for v in K[0])
    fy, cy = float(K[1, 1]), float(K[1, 2])
    nx, ny, nz = (float(v) for v in n)
    p0_dot_n = float(p0 @ n)
    # l = K^-1 (c, r, 1): y first, since x depends on it through the skew.
    ly = (rc[:, 0] - cy) * (1.0 / fy)
    lx = (rc[:, 1] - cx - skew * ly) * (1.0 / fx) if skew else (rc[:, 1] - cx) * (1.0 / fx)
    l_dot_n = lx * nx + ly * ny + nz
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = p0_dot_n / l_dot_n  # lambda, which is also z since l_z = 1 [m]
    # Comparisons with nan are False, so non-finite peaks drop out here as well.
    keep = (l_dot_n * l_dot_n > min_ray_plane_cos**2 * (lx * lx + ly * ly + 1.0)) & (depth > 0.0)
    depth = depth[keep]
    return np.stack((lx[keep] * depth, ly[keep] * depth, depth), axis=1)


def in_laser_fan(
    points: npt.ArrayLike, T_cam_laser: npt.ArrayLike, half_fan_rad: float
) -> npt.NDArray[np.bool_]:
    """Which points (N, 3) [m, camera frame] the laser can light: in front of the emitter
    (along the beam's centre, the laser frame's z) and inside the fan (the angle from that
    axis toward the laser frame's y, within `half_fan_rad`). A point of the plane outside
    them (a green speck or patch the stripe is not on) was not lit by the laser.

    Args:
        points: (N, 3) points in the camera frame [m] (on the laser plane).
        T_cam_laser: (4, 4) pose of the laser frame in the camera frame [m].
        half_fan_rad: half the fan's opening angle [rad].

    Returns:
        bool (N,).
    """
    T = np.asarray(T_cam_laser, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(
            f"T_cam_laser must be a finite (4, 4) transform, got shape {T.shape}"
        )
    local = (p - T[:3, 3]) @ T[:3, :3]  # rows: R^T (p - t), the laser frame
    along, across = local[:, 2], local[:, 1]
    return (along > 0.0) & (np.abs(across) <= np.tan(half_fan_rad) * along)


def transform_points(T_ab: npt.ArrayLike, points_b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Map points from frame b to frame a: p_a = R_ab p_b + t_ab (e.g. 0P = 0Mt tP).

    Args:
        T_ab: (4, 4) transform of frame b in frame a.
        points_b: (N, 3) points in frame b [m].

    Returns:
        (N, 3) float64 points in frame a [m].
    """
    T = np.asarray(T_ab, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64)
    if T.shape != (4, 4):
        raise InvalidInputError(f"T_ab must have shape (4, 4), got {T.shape}")
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"points_b must have shape (N, 3), got {p.shape}")
    return p @ T[:3, :3].T + T[:3, 3]

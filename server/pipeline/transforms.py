"""Rigid-transform helpers: 4x4 homogeneous matrices, z rotations, quaternions (wxyz), yaw and
the one angle wrap.

Quaternions are wxyz everywhere in seagrasp (MuJoCo, viser); pinocchio's xyzw order is
reached only through `quat_wxyz_to_xyzw` / `quat_xyzw_to_wxyz`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from server.errors import InvalidInputError

__all__ = [
    "invert_transform",
    "make_transform",
    "matrix_to_quat_wxyz",
    "quat_wxyz_to_matrix",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "rot_z",
    "wrap_angle",
    "yaw_from_rotation",
]


def _as_array(value: npt.ArrayLike, shape: tuple[int, ...], name: str) -> npt.NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} must be finite, got {array.tolist()}")
    return array


def make_transform(
    rotation: npt.ArrayLike | None = None, translation: npt.ArrayLike | None = None
) -> npt.NDArray[np.float64]:
    """The 4x4 homogeneous transform T_ab = [R t; 0 1] (identity parts where omitted).

    Args:
        rotation: (3, 3) rotation matrix R_ab (frame b's axes in frame a).
        translation: (3,) origin of frame b in frame a [m].

    Returns:
        (4, 4) float64 T_ab, so that p_a = T_ab @ [p_b, 1].
    """
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = _as_array(rotation, (3, 3), "rotation")
    if translation is not None:
        T[:3, 3] = _as_array(translation, (3,), "translation")
    return T


def invert_transform(T_ab: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """T_ba from T_ab, using R^T rather than a general matrix inverse.

    Args:
        T_ab: (4, 4) rigid transform.

    Returns:
        (4, 4) float64 T_ba.
    """
    T = _as_array(T_ab, (4, 4), "T_ab")
    R_t = T[:3, :3].T
    out = np.eye(4)
    out[:3, :3] = R_t
    out[:3, 3] = -R_t @ T[:3, 3]
    return out


def rot_z(angle_rad: float) -> npt.NDArray[np.float64]:
    """(3, 3) rotation of `angle_rad` [rad] about +z (right-handed, x toward y)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def checked_camera_matrix(K: npt.ArrayLike, name: str = "K") -> npt.NDArray[np.float64]:
    """`K` as a (3, 3) float64 OpenCV camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] [px].

    Raises:
        InvalidInputError: naming `name`, when it is not one (shape, finite, fx, fy > 0).
    """
    k = np.asarray(K, dtype=np.float64)
    if (
        k.shape != (3, 3)
        or not np.all(np.isfinite(k))
        or k[0, 0] <= 0.0
        or k[1, 1] <= 0.0
        or np.any(k[1:, 0] != 0.0)
        or k[2, 1] != 0.0
        or k[2, 2] != 1.0
    ):
        raise InvalidInputError(
            f"{name} must be an OpenCV camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
            f"with fx, fy > 0, got {k.tolist()}"
        )
    return k


def wrap_angle(angle_rad: float) -> float:
    """`angle_rad` [rad] wrapped into (-pi, pi]: the one wrap every yaw difference goes through.

    `math.remainder` is exact (no rounding, unlike `(a + pi) % (2 pi) - pi` or
    `atan2(sin a, cos a)`), so an angle already in range comes back unchanged, bit for bit.
    """
    wrapped = math.remainder(float(angle_rad), 2.0 * math.pi)
    # remainder rounds half-way to even, so odd multiples of pi can land on -pi: take +pi.
    return math.pi if wrapped == -math.pi else wrapped


def yaw_from_rotation(rotation: npt.ArrayLike) -> float:
    """Yaw [rad, in (-pi, pi]] of a rotation: the heading of its x axis about +z.

    For a rotation Rz(yaw) @ R_tilt with small tilt this is the z-y-x Euler yaw.
    """
    R = _as_array(rotation, (3, 3), "rotation")
    return math.atan2(R[1, 0], R[0, 0])


def quat_wxyz_to_matrix(quat_wxyz: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(3, 3) rotation matrix of a quaternion (w, x, y, z); it is normalised first."""
    q = _as_array(quat_wxyz, (4,), "quat_wxyz")
    if np.linalg.norm(q) < 1e-12:
        raise InvalidInputError("quat_wxyz must be a non-zero quaternion (w, x, y, z)")
    return Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_matrix()


def matrix_to_quat_wxyz(rotation: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Unit quaternion (w, x, y, z), w >= 0, of a (3, 3) rotation matrix."""
    R = _as_array(rotation, (3, 3), "rotation")
    q = quat_xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())
    return -q if q[0] < 0 else q


def quat_wxyz_to_xyzw(quat_wxyz: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Reorder a quaternion from (w, x, y, z) (MuJoCo, viser) to pinocchio's (x, y, z, w)."""
    return np.roll(_as_array(quat_wxyz, (4,), "quat_wxyz"), -1)


def quat_xyzw_to_wxyz(quat_xyzw: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Reorder a quaternion from pinocchio's (x, y, z, w) to (w, x, y, z)."""
    return np.roll(_as_array(quat_xyzw, (4,), "quat_xyzw"), 1)

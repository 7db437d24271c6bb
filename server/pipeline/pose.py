"""`Pose`: one 6-DOF rigid pose (x, y, z [m]; roll, pitch, yaw [rad]), from driver to store.

REP 103: the world is z up, the body x forward, y left, z up (FLU), and the orientation is
R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (z-y-x intrinsic Euler angles, as ROS's
`tf2::Quaternion::setRPY`). The console's vehicle keeps roll and pitch at zero for now, so the
API still serialises the 4-DOF `{x, y, z, yaw}` (`as_xyz_yaw_dict`) where it did.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.transforms import rot_z, wrap_angle

__all__ = ["Pose", "interpolate_pose"]

# |cos(pitch)| below this is gimbal lock: roll and yaw turn about the same axis.
_GIMBAL_COS = 1e-9
# How far from a rotation a matrix may be and still be read as one (max |R^T R - I|).
_ROTATION_TOL = 1e-6


@dataclass(frozen=True)
class Pose:
    """A rigid pose in the world frame: position [m] and REP 103 roll, pitch, yaw [rad].

    `Pose(x, y, z, yaw)` is the 4-DOF pose of a level vehicle; roll and pitch are keyword-only
    (`Pose(x, y, z, yaw, roll=r, pitch=p)`) so that no positional call can mistake the order.
    """

    x: float
    y: float
    z: float
    yaw: float
    _: KW_ONLY
    roll: float = 0.0
    pitch: float = 0.0

    # -- matrices --------------------------------------------------------------------------

    def rotation(self) -> npt.NDArray[np.float64]:
        """(3, 3) R_world_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
        if self.roll == 0.0 and self.pitch == 0.0:
            # Level: exactly Rz(yaw), without the -0.0 entries the products below would leave,
            # so that a level vehicle's messages keep the bytes they had.
            return rot_z(self.yaw)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        return np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )

    def as_matrix(self) -> npt.NDArray[np.float64]:
        """(4, 4) homogeneous T_world_body, so that p_world = T @ [p_body, 1]."""
        T = np.eye(4)
        T[:3, :3] = self.rotation()
        T[:3, 3] = (self.x, self.y, self.z)
        return T

    @classmethod
    def from_rotation(cls, position: npt.ArrayLike, rotation: npt.ArrayLike) -> Pose:
        """The pose of a body at `position` (3,) [m] with orientation R_world_body (3, 3).

        Yaw and roll come back in (-pi, pi], pitch in [-pi/2, pi/2]. At gimbal lock
        (pitch = +-pi/2) roll is 0 and the whole turn about z is yaw.
        """
        p = np.asarray(position, dtype=np.float64)
        R = np.asarray(rotation, dtype=np.float64)
        if p.shape != (3,) or R.shape != (3, 3):
            raise InvalidInputError(
                f"a pose needs a (3,) position and a (3, 3) rotation, got {p.shape} and {R.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            raise InvalidInputError("a pose's position and rotation must be finite")
        error = float(np.abs(R.T @ R - np.eye(3)).max())
        if error > _ROTATION_TOL or np.linalg.det(R) < 0:
            raise InvalidInputError(
                f"not a rotation matrix (|R^T R - I| = {error:.2g}, det = "
                f"{np.linalg.det(R):.3g}): expected orthonormal with det +1"
            )
        cos_pitch = math.hypot(R[0, 0], R[1, 0])
        pitch = math.atan2(-R[2, 0], cos_pitch)
        if cos_pitch > _GIMBAL_COS:
            roll = math.atan2(R[2, 1], R[2, 2])
            yaw = math.atan2(R[1, 0], R[0, 0])
        else:
            roll = 0.0
            yaw = math.atan2(-R[0, 1], R[1, 1])
        # (+ 0.0 turns a -0.0 from atan2 into 0.0, so that a level pose prints as one.)
        return cls(
            float(p[0]),
            float(p[1]),
            float(p[2]),
            wrap_angle(yaw),
            roll=wrap_angle(roll) + 0.0,
            pitch=pitch + 0.0,
        )

    @classmethod
    def from_matrix(cls, T: npt.ArrayLike) -> Pose:  # noqa: N803 - the usual name of the matrix
        """The pose of a (4, 4) rigid transform T_world_body (see `from_rotation`)."""
        M = np.asarray(T, dtype=np.float64)
        if M.shape != (4, 4):
            raise InvalidInputError(f"T must have shape (4, 4), got {M.shape}")
        return cls.from_rotation(M[:3, 3], M[:3, :3])

    # -- dicts -----------------------------------------------------------------------------

    def as_dict(self) -> dict[str, float]:
        """All six values: x, y, z [m], roll, pitch, yaw [rad]."""
        return {
            "x": self.x,
            "y": self.y,
            "z": self.z,
            "roll": self.roll,
            "pitch": self.pitch,
            "yaw": self.yaw,
        }

    def as_xyz_yaw_dict(self) -> dict[str, float]:
        """The API's 4-DOF `{x, y, z, yaw}` (roll and pitch left out: the vehicle keeps them at 0)."""
        return {"x": self.x, "y": self.y, "z": self.z, "yaw": self.yaw}

    @classmethod
    def from_dict(cls, values: Mapping[str, float]) -> Pose:
        """From `as_dict` or `as_xyz_yaw_dict` values (roll and pitch default to 0)."""
        missing = [k for k in ("x", "y", "z", "yaw") if k not in values]
        unknown = sorted(set(values) - {"x", "y", "z", "roll", "pitch", "yaw"})
        if missing or unknown:
            raise InvalidInputError(
                f"a pose needs x, y, z, yaw and may have roll, pitch; got {sorted(values)}"
            )
        return cls(
            float(values["x"]),
            float(values["y"]),
            float(values["z"]),
            float(values["yaw"]),
            roll=float(values.get("roll", 0.0)),
            pitch=float(values.get("pitch", 0.0)),
        )

    # -- comparisons -----------------------------------------------------------------------

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v) for v in (self.x, self.y, self.z, self.roll, self.pitch, self.yaw)
        )

    def distance_to(self, other: Pose) -> tuple[float, float]:
        """(translation distance [m], absolute yaw difference [rad, in [0, pi]]) to `other`.

        Heading only, as the vehicle's station keeping holds it; roll and pitch do not count.
        """
        d = math.dist((self.x, self.y, self.z), (other.x, other.y, other.z))
        return d, abs(wrap_angle(self.yaw - other.yaw))


def interpolate_pose(a: Pose, b: Pose, s: float) -> Pose:
    """The pose a fraction `s` (clipped to [0, 1]) of the way from `a` to `b`.

    Position linearly; each angle along its shorter way round (wrapped), which for poses a
    navigation update apart (small angle steps, far from gimbal lock) is the rotation's own
    path to within its second order.
    """
    s = min(max(float(s), 0.0), 1.0)

    def angle(u: float, v: float) -> float:
        return wrap_angle(u + s * wrap_angle(v - u))

    return Pose(
        a.x + s * (b.x - a.x),
        a.y + s * (b.y - a.y),
        a.z + s * (b.z - a.z),
        angle(a.yaw, b.yaw),
        roll=angle(a.roll, b.roll),
        pitch=a.pitch + s * (b.pitch - a.pitch),
    )

"""Camera motion since the scan start from the tracked floor patch (paper section II, made exact).

Model: the camera looks straight down at a flat floor (its optical axis is the floor
normal, as on the 4-DOF vehicle that keeps roll and pitch at 0), and between the scan start
and time t it turns by psi about its optical axis and translates by T. Frames are OpenCV
optical frames: x right, y down, z along the optical axis toward the floor.

A floor point P_0 = Z0 m_0 seen at normalised image point m_0 = K^-1 (u_0, v_0, 1) at the
start is P_t = Zt m_t in the camera at t, and P_0 = Rz(psi) P_t + T. The tracked template
centroid is one such floor point, and the template's image rotation is -psi, so

    psi = -(theta_t - theta_0)            (angles measured in normalised coordinates)
    T_xy = Z0 m_0 - Zt Rz(psi) m_t        (rotation about the optical centre, not the patch)
    T_z  = Z0 - Zt                        (the change of altitude, not the altitude)

with Zt = Z0 * scale_0 / scale_t when no altitude is measured at t. For fx = fy, small
motions and the template at the principal point this reduces to the paper's
X = (x0 - xt) Z / px, Y = (y0 - yt) Z / py, theta = theta0 - theta_t.

A vehicle that rolls and pitches (`floor_motion`): its IMU gives the camera's tilt at 0 and
at t, so the rotation R = 0Rt = Rg0^T Rz(dpsi) Rgt leaves one unknown angle, the turn dpsi
about the vertical (Rg: the camera in a heading-free gravity frame, z up). The floor is a
plane n . P = h in cam0 (n the unit normal toward the floor; level by default, the gravity
down). Its point under the template, P_0 = d0 m_0 (d0 = h / (n . m_0), the template's depth),
is P_t = zt m_t at t, and P_0 = R P_t + T:

    T = d0 m_0 - zt R m_t,      zt / d0 = (s0 / st) sqrt((n_t . m_t) / (n . m_0)),  n_t = R^T n

(a floor patch's image area goes as (n . m) / depth^2 per unit of floor, the similarity's
scale as its square root). The floor's homography H = R^T (I - T n^T / h), whose local
similarity at m_0 is what the tracker fits, gives the template's turn; dpsi is the angle at
which that turn is the tracked one. Everything but the scale d0 comes from the tracks and
the attitude; d0 from the altitude readings (`server.pipeline.altitude`). With no tilt, a
level floor and fx = fy this is `camera_motion` with zt from the scale.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError, PipelineError
from server.pipeline.pose import Pose
from server.pipeline.transforms import checked_camera_matrix, yaw_from_rotation

__all__ = [
    "FloorMotion",
    "TemplatePose",
    "TiltedFloor",
    "TrajectorySample",
    "altitude_from_scale",
    "camera_motion",
    "euler_xyz",
    "floor_motion",
    "vehicle_trajectory_world",
]


def euler_xyz(R: npt.ArrayLike) -> tuple[float, float, float]:  # noqa: N803
    """(roll, pitch, yaw) [rad] of a rotation, extrinsic x-y-z: R = Rz(yaw) Ry(pitch) Rx(roll).

    Yaw is `yaw_from_rotation`'s, roll and yaw in (-pi, pi], pitch in [-pi/2, pi/2]; a turn
    about z alone gives roll = pitch = 0.0 exactly (never -0.0).
    """
    M = np.asarray(R, dtype=np.float64)
    pitch = math.atan2(-M[2, 0], math.hypot(M[0, 0], M[1, 0])) + 0.0
    roll = math.atan2(M[2, 1], M[2, 2]) + 0.0
    return roll, pitch, float(yaw_from_rotation(M))


@dataclass(frozen=True)
class TrajectorySample:
    """One pose of a path at one time: `t_s` [s], position x, y, z [m], heading `yaw` [rad] and
    tilt `roll`, `pitch` [rad] (extrinsic x-y-z angles: R = Rz(yaw) Ry(pitch) Rx(roll)).

    A scan's trajectory holds the camera's displacement 0Mt since the start (t since the
    scan's first frame, in the start camera's frame); `vehicle_trajectory_world` gives the
    vehicle's in the world (t robot time). JSON `{t, x, y, z, roll, pitch, yaw}` (the API's and
    the files'); records written before the tilt was estimated have no roll and pitch, which
    read as 0.
    """

    t_s: float
    x: float
    y: float
    z: float
    yaw: float
    roll: float = 0.0
    pitch: float = 0.0

    @classmethod
    def from_transform(cls, t_s: float, T: npt.ArrayLike) -> TrajectorySample:  # noqa: N803
        """The sample of a (4, 4) transform: its translation and the x-y-z angles of its rotation."""
        M = np.asarray(T, dtype=np.float64)
        roll, pitch, yaw = euler_xyz(M[:3, :3])
        return cls(t_s, float(M[0, 3]), float(M[1, 3]), float(M[2, 3]), yaw, roll=roll, pitch=pitch)

    def matrix(self) -> npt.NDArray[np.float64]:
        """(4, 4) transform of the sample: [Rz(yaw) Ry(pitch) Rx(roll), (x, y, z)]."""
        return Pose(self.x, self.y, self.z, self.yaw, roll=self.roll, pitch=self.pitch).as_matrix()

    def as_dict(self) -> dict[str, float]:
        return {
            "t": self.t_s,
            "x": self.x,
            "y": self.y,
            "z": self.z,
            "roll": self.roll,
            "pitch": self.pitch,
            "yaw": self.yaw,
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, float]) -> TrajectorySample:
        """From `as_dict`'s JSON, or an older one without roll and pitch (then 0); any other
        set of keys is InvalidInputError."""
        keys = sorted(values)
        if keys == ["t", "x", "y", "yaw", "z"]:
            return cls(values["t"], values["x"], values["y"], values["z"], values["yaw"])
        if keys != ["pitch", "roll", "t", "x", "y", "yaw", "z"]:
            raise InvalidInputError(
                "a trajectory sample has exactly t, x, y, z, roll, pitch, yaw (roll and pitch "
                f"may be left out together); got {keys}"
            )
        return cls(
            values["t"],
            values["x"],
            values["y"],
            values["z"],
            values["yaw"],
            roll=values["roll"],
            pitch=values["pitch"],
        )


class TemplatePose(Protocol):
    """What motion needs from a tracking result (`TrackResult` has it)."""

    @property
    def x(self) -> float: ...  # template centroid column [px]

    @property
    def y(self) -> float: ...  # template centroid row [px]

    @property
    def theta(self) -> float: ...  # template x axis from image +x toward +y [rad]

    @property
    def scale(self) -> float: ...  # template size relative to the first frame


def _check_track(track: TemplatePose, name: str) -> None:
    if not getattr(track, "converged", True):
        raise PipelineError(
            f"{name} is a lost track (converged=False); its pose cannot give the camera motion"
        )
    values = (track.x, track.y, track.theta, track.scale)
    if not all(math.isfinite(v) for v in values) or track.scale <= 0:
        raise InvalidInputError(f"{name} must have finite x, y, theta and scale > 0, got {values}")


def altitude_from_scale(track0: TemplatePose, trackt: TemplatePose, altitude0_m: float) -> float:
    """Camera-to-floor distance at t [m] from the template's change of scale: Zt = Z0 s0 / st."""
    _check_track(track0, "track0")
    _check_track(trackt, "trackt")
    return float(altitude0_m) * track0.scale / trackt.scale


def camera_motion(
    track0: TemplatePose,
    trackt: TemplatePose,
    camera_matrix: npt.ArrayLike,
    altitude0_m: float,
    altitude_t_m: float | None = None,
) -> npt.NDArray[np.float64]:
    """T_cam0_camt (the paper's 0Mt): the camera at time t in the scan-start camera frame.

    Args:
        track0: template pose in the scan's first frame (x, y [px], theta [rad], scale).
        trackt: template pose at time t, from the same tracker.
        camera_matrix: (3, 3) K, OpenCV convention, of undistorted images.
        altitude0_m: distance camera -> floor along the optical axis at the start [m].
        altitude_t_m: the same at time t [m] (DVL, laser); None takes it from the template
            scale, Zt = altitude0_m * scale0 / scale_t.

    Returns:
        (4, 4) float64 T_cam0_camt = [Rz(psi) T; 0 1] [m], so p_cam0 = T_cam0_camt @ p_camt.

    Raises:
        PipelineError: a track is lost (converged False).
        InvalidInputError: bad K, non-positive altitudes or non-finite poses.
    """
    K = checked_camera_matrix(camera_matrix, "camera_matrix")
    _check_track(track0, "track0")
    _check_track(trackt, "trackt")
    z0 = float(altitude0_m)
    zt = altitude_from_scale(track0, trackt, z0) if altitude_t_m is None else float(altitude_t_m)
    if not (math.isfinite(z0) and z0 > 0 and math.isfinite(zt) and zt > 0):
        raise InvalidInputError(
            f"altitudes must be finite and > 0 m, got altitude0_m={altitude0_m}, altitude_t_m={zt}"
        )

    K_inv = np.linalg.inv(K)
    m0 = K_inv @ (track0.x, track0.y, 1.0)
    mt = K_inv @ (trackt.x, trackt.y, 1.0)
    # Rotation in normalised coordinates, where it is the camera's (pixels may not be square).
    d0 = K_inv[:2, :2] @ (math.cos(track0.theta), math.sin(track0.theta))
    dt = K_inv[:2, :2] @ (math.cos(trackt.theta), math.sin(trackt.theta))
    psi = -math.atan2(d0[0] * dt[1] - d0[1] * dt[0], d0 @ dt)  # -(theta_t - theta_0)
    c, s = math.cos(psi), math.sin(psi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = z0 * m0 - zt * (R @ mt)  # z: Z0 - Zt, since m0_z = mt_z = 1
    return T


@dataclass(frozen=True)
class FloorMotion:
    """The camera's motion from the scan start to t over a floor plane, known but for its scale:
    the rotation exactly, the translation per metre of the template's starting depth d0.

    Attributes:
        rotation: (3, 3) R_cam0_camt.
        translation_per_depth: (3,) T / d0 [m per m of d0], cam0 frame.
        depth_ratio: zt / d0, the template's depth at t over its depth at the start.
        ray0, ray_t: (3,) the template's normalised rays m_0 (cam0) and m_t (camt), z = 1.
        normal0, normal_t: (3,) the floor's unit normal toward the floor in cam0 and in camt.
    """

    rotation: npt.NDArray[np.float64]
    translation_per_depth: npt.NDArray[np.float64]
    depth_ratio: float
    ray0: npt.NDArray[np.float64]
    ray_t: npt.NDArray[np.float64]
    normal0: npt.NDArray[np.float64]
    normal_t: npt.NDArray[np.float64]

    def transform(self, depth0_m: float) -> npt.NDArray[np.float64]:
        """(4, 4) T_cam0_camt (0Mt) [m] for the template's starting depth `depth0_m` [m]."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = float(depth0_m) * self.translation_per_depth
        return T

    def plane_offset_t(self, depth0_m: float) -> float:
        """The floor's distance from the camera at t along its normal, n_t . P [m]."""
        return float(depth0_m) * self.depth_ratio * float(self.normal_t @ self.ray_t)


# Newton on the turn about the vertical: the step of the numerical derivative [rad], the
# iterations, and the turn's residual that ends them early [rad].
_DPSI_STEP_RAD = 1e-6
_DPSI_ITERATIONS = 4
_DPSI_TOLERANCE_RAD = 1e-13


def _rot_z(angle: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class TiltedFloor:
    """The scan's start for `floor_motion`, frame after frame: the template's ray, the camera's
    tilt and the floor plane in cam0 (arguments as `floor_motion`'s)."""

    def __init__(
        self,
        track0: TemplatePose,
        camera_matrix: npt.ArrayLike,
        R_g_cam0: npt.ArrayLike,  # noqa: N803
        floor_normal_cam0: npt.ArrayLike,
    ) -> None:
        self.K = checked_camera_matrix(camera_matrix, "camera_matrix")
        _check_track(track0, "track0")
        Rg0 = np.asarray(R_g_cam0, dtype=np.float64)
        n0 = np.asarray(floor_normal_cam0, dtype=np.float64).reshape(-1)
        if Rg0.shape != (3, 3) or n0.shape != (3,):
            raise InvalidInputError("R_g_cam0 must be (3, 3) and the floor normal (3,)")
        if not (np.all(np.isfinite(Rg0)) and np.all(np.isfinite(n0))):
            raise InvalidInputError("the camera's tilt and the floor normal must be finite")
        norm = float(np.linalg.norm(n0))
        if norm < 1e-9:
            raise InvalidInputError("the floor normal must not be zero")
        self.track0 = track0
        self.n0 = n0 / norm
        self.Rg0_T = Rg0.T.copy()
        self.K_inv = np.linalg.inv(self.K)
        self.K2 = self.K[:2, :2].copy()
        self.K2_inv = self.K_inv[:2, :2].copy()
        self.m0 = self.K_inv @ (track0.x, track0.y, 1.0)
        self.n0_m0 = float(self.n0 @ self.m0)
        if self.n0_m0 <= 1e-6:
            raise InvalidInputError("the template's ray at the start does not meet the floor plane")
        # Start from the turn about the optical axis (`camera_motion`'s psi) seen from above:
        # the optical axis' vertical component is -1 looking straight down.
        self._axis_up = float(Rg0[2, 2])
        self._Rg0_T_rows = self.Rg0_T.tolist()
        self._K_inv_rows = self.K_inv.tolist()
        self._n0 = self.n0.tolist()
        self._m0 = self.m0.tolist()
        fx, skew, fy = float(self.K[0, 0]), float(self.K[0, 1]), float(self.K[1, 1])
        self._a, self._b, self._r = skew / fx, skew / fy, fx / fy

    def motion(self, trackt: TemplatePose, R_g_camt: npt.ArrayLike) -> FloorMotion:  # noqa: N803
        """0Mt up to d0 at a frame where the template is at `trackt` and the camera's tilt is
        `R_g_camt` (3, 3)."""
        _check_track(trackt, "trackt")
        Rgt = np.asarray(R_g_camt, dtype=np.float64)
        if Rgt.shape != (3, 3) or not np.all(np.isfinite(Rgt)):
            raise InvalidInputError("R_g_camt must be a finite (3, 3) rotation")
        # Scalar arithmetic on 3-vectors and 3x3s: a few dozen multiplications each, where
        # numpy's calls would cost more than the work (this runs three times per frame).
        P = self._Rg0_T_rows
        Q = Rgt.tolist()
        n0 = self._n0
        m0 = self._m0
        n0_m0 = self.n0_m0
        ki = self._K_inv_rows
        u, v = float(trackt.x), float(trackt.y)
        mt = (
            ki[0][0] * u + ki[0][1] * v + ki[0][2],
            ki[1][0] * u + ki[1][1] * v + ki[1][2],
            ki[2][0] * u + ki[2][1] * v + ki[2][2],
        )
        scale_ratio = self.track0.scale / trackt.scale
        # The tracked turn of the template, wrapped to (-pi, pi].
        turn = math.remainder(trackt.theta - self.track0.theta, 2.0 * math.pi)
        a, b, r = self._a, self._b, self._r

        def evaluate(dpsi: float) -> tuple[list[list[float]], list[float], float, float]:
            c, s = math.cos(dpsi), math.sin(dpsi)
            # R = Rg0^T Rz(dpsi) Rgt, row by row.
            rz = (
                [c * Q[0][j] - s * Q[1][j] for j in range(3)],
                [s * Q[0][j] + c * Q[1][j] for j in range(3)],
                Q[2],
            )
            R = [
                [P[i][0] * rz[0][j] + P[i][1] * rz[1][j] + P[i][2] * rz[2][j] for j in range(3)]
                for i in range(3)
            ]
            nt_mt = sum(
                (R[0][j] * n0[0] + R[1][j] * n0[1] + R[2][j] * n0[2]) * mt[j] for j in range(3)
            )
            if nt_mt <= 1e-6:
                raise InvalidInputError("the template's ray at t does not meet the floor plane")
            rho = scale_ratio * math.sqrt(nt_mt / n0_m0)
            t_unit = [
                m0[i] - rho * (R[i][0] * mt[0] + R[i][1] * mt[1] + R[i][2] * mt[2])
                for i in range(3)
            ]
            # The floor's homography cam0 -> camt, H = R^T (I - t_unit n0^T / (n0 . m0)); it
            # takes m0 to rho mt, so its Jacobian there is (H_2x2 - mt_2 H_row3) / rho.
            w = [
                (R[0][i] * t_unit[0] + R[1][i] * t_unit[1] + R[2][i] * t_unit[2]) / n0_m0
                for i in range(3)
            ]
            H = [[R[j][i] - w[i] * n0[j] for j in range(2)] for i in range(3)]
            J00 = H[0][0] - mt[0] * H[2][0]
            J01 = H[0][1] - mt[0] * H[2][1]
            J10 = H[1][0] - mt[1] * H[2][0]
            J11 = H[1][1] - mt[1] * H[2][1]
            # In pixels, K2 J K2^-1 with K2 = [[fx, skew], [0, fy]], where the tracker fits its
            # similarity (a = skew / fx, b = skew / fy, r = fx / fy); the common 1 / rho of J
            # does not turn it.
            a00 = J00 + a * J10
            a01 = r * J01 - b * J00 + b * J11 - a * b * J10
            a10 = J10 / r
            a11 = J11 - a * J10
            return R, t_unit, rho, math.atan2(a10 - a01, a00 + a11)

        axis_up = self._axis_up
        dpsi = -turn * axis_up if abs(axis_up) > 1e-3 else 0.0
        R, t_unit, rho, predicted = evaluate(dpsi)
        slope = (evaluate(dpsi + _DPSI_STEP_RAD)[3] - predicted) / _DPSI_STEP_RAD
        if abs(slope) < 1e-6:
            raise InvalidInputError("the camera's turn about the vertical is not observable")
        for _ in range(_DPSI_ITERATIONS):
            residual = math.remainder(predicted - turn, 2.0 * math.pi)
            if abs(residual) < _DPSI_TOLERANCE_RAD:
                break
            dpsi -= residual / slope
            R, t_unit, rho, predicted = evaluate(dpsi)
        R_a = np.array(R)
        return FloorMotion(
            R_a, np.array(t_unit), rho, self.m0, np.array(mt), self.n0, R_a.T @ self.n0
        )


def floor_motion(
    track0: TemplatePose,
    trackt: TemplatePose,
    camera_matrix: npt.ArrayLike,
    R_g_cam0: npt.ArrayLike,  # noqa: N803
    R_g_camt: npt.ArrayLike,  # noqa: N803
    floor_normal_cam0: npt.ArrayLike,
) -> FloorMotion:
    """0Mt of a camera whose tilt is known, over a floor plane (module docstring), up to d0.

    Args:
        track0, trackt: the template's pose in the scan's first frame and at t, same tracker,
            in pinhole pixels of `camera_matrix` (x, y [px], theta [rad], scale).
        camera_matrix: (3, 3) K of undistorted images.
        R_g_cam0, R_g_camt: (3, 3) the camera's orientation at 0 and at t in a heading-free
            gravity frame (z up): `tilt_rotation(roll, pitch) @ R_vehicle_camera`.
        floor_normal_cam0: (3,) the floor plane's normal in cam0, toward the floor (any length).

    Returns:
        FloorMotion: the rotation, the translation per metre of d0 and the depth ratio.

    Raises:
        PipelineError: a track is lost.
        InvalidInputError: bad K, rotations or normal, or a template ray that misses the floor.
    """
    return TiltedFloor(track0, camera_matrix, R_g_cam0, floor_normal_cam0).motion(trackt, R_g_camt)


def vehicle_trajectory_world(
    T_world_cam0: npt.ArrayLike,
    trajectory: Sequence[TrajectorySample],
    T_vehicle_camera: npt.ArrayLike,
    started_robot_s: float,
) -> list[TrajectorySample]:
    """The vehicle's estimated path in the world from a scan's camera motion:
    WMV(t) = WMC0 0Mt VMC^-1.

    Args:
        T_world_cam0: WMC0 (4, 4), the camera's optical frame at scan start in the world.
        trajectory: 0Mt per frame (t [s since the start], x, y, z [m], roll, pitch, yaw [rad]),
            the camera in its start frame.
        T_vehicle_camera: VMC (4, 4), the camera's mount on the vehicle.
        started_robot_s: robot time of the scan's first frame [s].

    Returns:
        A sample per entry: t robot time [s], the vehicle's position [m] and its roll, pitch
        and heading [rad] in the world.
    """
    if not trajectory:
        return []
    entries = list(trajectory)
    T_c0ct = np.tile(np.eye(4), (len(entries), 1, 1))  # (N, 4, 4)
    yaw = np.array([float(p.yaw) for p in entries])
    c, s = np.cos(yaw), np.sin(yaw)
    T_c0ct[:, 0, 0], T_c0ct[:, 0, 1], T_c0ct[:, 1, 0], T_c0ct[:, 1, 1] = c, -s, s, c
    for k, p in enumerate(entries):
        if p.roll != 0.0 or p.pitch != 0.0:  # a turn about z alone keeps the exact Rz above
            T_c0ct[k, :3, :3] = p.matrix()[:3, :3]
    T_c0ct[:, :3, 3] = [[float(p.x), float(p.y), float(p.z)] for p in entries]
    T_cv = np.linalg.inv(np.asarray(T_vehicle_camera, dtype=np.float64))
    T_wv = np.asarray(T_world_cam0, dtype=np.float64) @ T_c0ct @ T_cv  # (N, 4, 4)
    yaws = np.arctan2(T_wv[:, 1, 0], T_wv[:, 0, 0])
    pitches = np.arctan2(-T_wv[:, 2, 0], np.hypot(T_wv[:, 0, 0], T_wv[:, 1, 0])) + 0.0
    rolls = np.arctan2(T_wv[:, 2, 1], T_wv[:, 2, 2]) + 0.0
    return [
        TrajectorySample(
            started_robot_s + float(p.t_s),
            float(T[0, 3]),
            float(T[1, 3]),
            float(T[2, 3]),
            float(w),
            roll=float(r),
            pitch=float(q),
        )
        for p, T, w, r, q in zip(entries, T_wv, yaws, rolls, pitches, strict=True)
    ]

"""Vehicle-arm forward kinematics from the robot MJCF through pinocchio.

The same `config/robot.xml` the sim loads gives the chain: vehicle (x, y, z, yaw) then Slew,
Shoulder, Elbow, JawRotate and the jaw. Frames used here are the MJCF sites: `camera_optical`
(OpenCV optical frame), `laser` (x axis = light-plane normal), `hand` (grasp frame H).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from server.errors import InvalidInputError
from server.pipeline.reconstruction import LaserPlane, laser_plane_in_camera

VEHICLE_DOF = 4
ARM_JOINTS: tuple[str, ...] = ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening")
CAMERA_FRAME = "camera_optical"
LASER_FRAME = "laser"
HAND_FRAME = "hand"
# Frames along the forearm and jaw, for where the arm shows in the image.
LINK_FRAMES = ("part3", "laser", "part4_base", "jaw1", "jaw2", "hand")
# The robot description every part of the console loads (the sim, pinocchio, the viewer).
DEFAULT_MJCF_PATH = Path(__file__).resolve().parents[2] / "config" / "robot.xml"
# The bodies of the forearm, the wrist and the two fingers, and the finger geoms, in the MJCF.
FOREARM_BODY, WRIST_BODY = "part3", "part4_base"
FINGER_BODIES = ("jaw1", "jaw2")
FINGER_GEOMS = ("finger1", "finger2")
# What the camera may see of the arm is its links widened by this for the stripe's spread at
# their silhouettes [m] (the fingers' flat boxes by less).
_SILHOUETTE_MARGIN_M = 0.03
_FINGER_SILHOUETTE_MARGIN_M = 0.025
# Half-length of the laser housing's capsule along the forearm, about the emitter [m].
_LASER_HOUSING_HALF_M = 0.05


@dataclass(frozen=True)
class RobotGeometry:
    """Sizes of the arm's links as the MJCF gives them (MuJoCo's `size`: half sizes) [m].

    Attributes:
        joint_ranges_rad: (low, high) of every joint with a `range` [rad or m].
        link_radius_m: radius of each body's first capsule or cylinder geom [m].
        housing_half_size_m: largest half size of the box on the forearm (the laser housing) [m].
        finger_length_m: length of a finger from its hinge to its tip [m].
        finger_half_width_m: half of a finger's width across the closing plane [m].
        finger_parallel_gap_m: gap between the fingers' inner faces at JawOpening 0 [m].
    """

    joint_ranges_rad: dict[str, tuple[float, float]]
    link_radius_m: dict[str, float]
    housing_half_size_m: float
    finger_length_m: float
    finger_half_width_m: float
    finger_parallel_gap_m: float


def _floats(text: str | None) -> list[float]:
    return [float(v) for v in (text or "").split()]


@functools.cache
def robot_geometry(path: str | Path = DEFAULT_MJCF_PATH) -> RobotGeometry:
    """Parse the link sizes, finger geometry and joint ranges of an MJCF robot (read once per path).

    The fingers are the `finger1` / `finger2` boxes, each on a body hinged on the wrist: their
    length runs from the hinge (the body origin) to the box's far end along x, and the gap is
    between their inner faces (along the wrist's z) with the fingers parallel.
    """
    root = ET.parse(path).getroot()
    # Geom types set by default classes (`<default class="link"><geom type="capsule"/>`).
    class_type = {
        d.get("class", ""): g.get("type")
        for d in root.iter("default")
        for g in d.findall("geom")
        if g.get("type")
    }
    ranges: dict[str, tuple[float, float]] = {}
    for joint in root.iter("joint"):
        span = _floats(joint.get("range"))
        if joint.get("name") and len(span) == 2:
            ranges[joint.get("name", "")] = (span[0], span[1])
    radii: dict[str, float] = {}
    housing = 0.0
    fingers: dict[str, tuple[list[float], list[float], list[float]]] = {}
    for body in root.iter("body"):
        name = body.get("name", "")
        for geom in body.findall("geom"):
            size = _floats(geom.get("size"))
            kind = geom.get("type") or class_type.get(geom.get("class", ""), "sphere")
            if kind in ("capsule", "cylinder") and name not in radii:
                radii[name] = size[0]
            if kind == "box" and name == FOREARM_BODY:
                housing = max(size)
            if geom.get("name") in FINGER_GEOMS:
                fingers[name] = (_floats(body.get("pos")), _floats(geom.get("pos")), size)
    missing = [b for b in (FOREARM_BODY, WRIST_BODY) if b not in radii] + [
        b for b in FINGER_BODIES if b not in fingers
    ]
    if missing or not housing:
        raise InvalidInputError(
            f"robot description {path} lacks the link geoms of {missing or ['the laser housing']}"
        )
    (body_pos, geom_pos, size), *_ = (fingers[b] for b in FINGER_BODIES)
    inner_faces = [
        abs(fingers[b][0][2] + fingers[b][1][2]) - fingers[b][2][2] for b in FINGER_BODIES
    ]
    return RobotGeometry(
        joint_ranges_rad=ranges,
        link_radius_m=radii,
        housing_half_size_m=housing,
        finger_length_m=geom_pos[0] + size[0],
        finger_half_width_m=size[1],
        finger_parallel_gap_m=sum(inner_faces),
    )


def mjcf_joint_ranges(path: str | Path = DEFAULT_MJCF_PATH) -> dict[str, tuple[float, float]]:
    """(low, high) of every joint with a range in an MJCF [rad or m], without building a model."""
    return dict(robot_geometry(path).joint_ranges_rad)


class RobotKinematics:
    """A fixed pinocchio `model` and its scratch `data` for one robot description.

    Not thread-safe (the scratch data is shared): give each thread its own instance (`copy()`).
    `geometry` is the link sizes of the same MJCF (default: config/robot.xml's).
    """

    def __init__(self, model: pin.Model, geometry: RobotGeometry | None = None) -> None:
        self.model = model
        self.geometry = geometry if geometry is not None else robot_geometry()
        self.data = model.createData()
        self._joint_q: dict[str, int] = {}
        for name in ARM_JOINTS:
            if not model.existJointName(name):
                raise InvalidInputError(f"robot model has no joint '{name}'")
            self._joint_q[name] = model.idx_qs[model.getJointId(name)]
        self._mimic_q = (
            model.idx_qs[model.getJointId("JawMimic")] if model.existJointName("JawMimic") else None
        )
        self.frame_ids = {
            name: model.getFrameId(name) for name in (CAMERA_FRAME, LASER_FRAME, HAND_FRAME)
        }

    @classmethod
    def from_mjcf(cls, path: str | Path) -> RobotKinematics:
        return cls(pin.buildModelFromMJCF(str(path)), robot_geometry(path))

    def copy(self) -> RobotKinematics:
        """Another instance on the same model and geometry, with its own scratch data."""
        return RobotKinematics(self.model, self.geometry)

    def joint_limits_rad(self, name: str) -> tuple[float, float]:
        """(low, high) position limits of an arm joint [rad], from pinocchio's model of the MJCF."""
        if name not in self._joint_q:
            raise InvalidInputError(f"unknown joint '{name}': allowed {', '.join(ARM_JOINTS)}")
        idx = self._joint_q[name]
        return float(self.model.lowerPositionLimit[idx]), float(self.model.upperPositionLimit[idx])

    @property
    def jaw_open_max_rad(self) -> float:
        """JawOpening at the jaw's full opening [rad]."""
        return self.joint_limits_rad("JawOpening")[1]

    @property
    def jaw_closed_min_rad(self) -> float:
        """JawOpening at the jaw's tightest close [rad] (negative: past parallel)."""
        return self.joint_limits_rad("JawOpening")[0]

    @property
    def finger_length_m(self) -> float:
        """A finger's length from its hinge to its tip [m]."""
        return self.geometry.finger_length_m

    @property
    def finger_parallel_gap_m(self) -> float:
        """Gap between the fingers' inner faces with the fingers parallel (JawOpening 0) [m]."""
        return self.geometry.finger_parallel_gap_m

    def link_radius_m(self, body: str) -> float:
        """Radius of a body's capsule or cylinder in the MJCF [m] (e.g. "part3", the forearm)."""
        if body not in self.geometry.link_radius_m:
            raise InvalidInputError(
                f"robot model has no round link on body '{body}': allowed "
                f"{', '.join(sorted(self.geometry.link_radius_m))}"
            )
        return self.geometry.link_radius_m[body]

    def configuration(
        self, vehicle_xyz_yaw: npt.ArrayLike, joints_rad: Mapping[str, float]
    ) -> npt.NDArray[np.float64]:
        """Pinocchio q (nq,) from the vehicle pose (x, y, z [m], yaw [rad]) and arm joints [rad]."""
        q = pin.neutral(self.model)
        q[:VEHICLE_DOF] = np.asarray(vehicle_xyz_yaw, dtype=np.float64)
        for name, idx in self._joint_q.items():
            q[idx] = joints_rad.get(name, 0.0)
        if self._mimic_q is not None:
            q[self._mimic_q] = q[self._joint_q["JawOpening"]]
        return q

    def frame_poses(self, q: npt.NDArray[np.float64]) -> dict[str, npt.NDArray[np.float64]]:
        """4x4 world poses T_world_<frame> of the camera, laser and hand frames at q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {name: self.data.oMf[fid].homogeneous.copy() for name, fid in self.frame_ids.items()}

    def named_poses(
        self, q: npt.NDArray[np.float64], names: tuple[str, ...]
    ) -> dict[str, npt.NDArray[np.float64]]:
        """4x4 world poses of the named frames at q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {n: self.data.oMf[self.model.getFrameId(n)].homogeneous.copy() for n in names}

    def link_points(self, q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """World positions (K, 3) [m] of the forearm and jaw frames at q (`LINK_FRAMES`)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[self.model.getFrameId(n)].translation for n in LINK_FRAMES])

    def link_segments_camera(
        self, joints_rad: Mapping[str, float]
    ) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]]:
        """The forearm, wrist and fingers as capsules (a (3,), b (3,), radius [m]) in the camera's
        optical frame at these joints: what of the robot itself the camera and laser may see."""
        q = self.configuration(np.zeros(VEHICLE_DOF), joints_rad)
        names = (CAMERA_FRAME, FOREARM_BODY, WRIST_BODY, *FINGER_BODIES, HAND_FRAME, LASER_FRAME)
        poses = self.named_poses(q, names)
        T_cw = np.linalg.inv(poses[CAMERA_FRAME])

        def cam(p: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            return T_cw[:3, :3] @ p + T_cw[:3, 3]

        # Radii: the links' own (the MJCF's) plus a margin for the stripe's spread at their silhouettes.
        geo = self.geometry
        segs = [
            (
                cam(poses[FOREARM_BODY][:3, 3]),
                cam(poses[WRIST_BODY][:3, 3]),
                geo.link_radius_m[FOREARM_BODY] + _SILHOUETTE_MARGIN_M,
            ),
            (
                cam(poses[WRIST_BODY][:3, 3]),
                cam(poses[HAND_FRAME][:3, 3]),
                geo.link_radius_m[WRIST_BODY] + _SILHOUETTE_MARGIN_M,
            ),
        ]
        for jaw in FINGER_BODIES:
            T = poses[jaw]
            segs.append(
                (
                    cam(T[:3, 3]),
                    cam(T[:3, 3] + geo.finger_length_m * T[:3, 0]),
                    geo.finger_half_width_m + _FINGER_SILHOUETTE_MARGIN_M,
                )
            )
        # The emitter's housing, which the edge of its own light plane grazes.
        laser = poses[LASER_FRAME][:3, 3]
        along = poses[FOREARM_BODY][:3, 0]
        segs.append(
            (
                cam(laser - _LASER_HOUSING_HALF_M * along),
                cam(laser + _LASER_HOUSING_HALF_M * along),
                geo.housing_half_size_m + _SILHOUETTE_MARGIN_M,
            )
        )
        return segs

    def T_camera_laser(self, joints_rad: Mapping[str, float]) -> npt.NDArray[np.float64]:
        """CML = CMB * BMF(q) * FML: the laser frame in the camera's optical frame (eq. in sec. IV)."""
        poses = self.frame_poses(self.configuration(np.zeros(VEHICLE_DOF), joints_rad))
        # numpy's stubs widen solve's result to any float; both operands are float64.
        return cast(
            npt.NDArray[np.float64], np.linalg.solve(poses[CAMERA_FRAME], poses[LASER_FRAME])
        )

    def laser_plane(self, joints_rad: Mapping[str, float]) -> LaserPlane:
        """The laser plane in the camera frame at these joint angles (n = CRL (1 0 0)^T, P0 = CtL)."""
        return laser_plane_in_camera(self.T_camera_laser(joints_rad))

    def T_world_camera(
        self, vehicle_xyz_yaw: npt.ArrayLike, joints_rad: Mapping[str, float] | None = None
    ) -> npt.NDArray[np.float64]:
        """The camera's optical frame in the world for a vehicle pose (the camera is on the hull)."""
        q = self.configuration(vehicle_xyz_yaw, joints_rad or {})
        return self.frame_poses(q)[CAMERA_FRAME]

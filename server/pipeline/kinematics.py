"""Vehicle-arm forward kinematics from the robot package's description through pinocchio.

The same MJCF the sim loads gives the chain: the vehicle's joints (x, y, z, yaw), then the arm's
joints in chain order and the jaw (`robot.joint_names`), fingers that mirror the jaw following
it. Frames are the package's sites (`robot.sites`): the camera (OpenCV optical frame), the
laser (x axis = light-plane normal) and the hand (grasp frame H); `frame_poses` keys them by
role, `CAMERA_FRAME`, `LASER_FRAME` and `HAND_FRAME`, whatever the package calls them. The
links the camera may see are the geoms of the bodies the sweep joint moves (the forearm on),
bounded by capsules read from the MJCF.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from server.errors import InvalidInputError
from server.pipeline.pose import Pose
from server.pipeline.reconstruction import LaserPlane, laser_plane_in_camera
from server.robot.model import Description, read_description

if TYPE_CHECKING:
    from server.robot.package import RobotConfig

VEHICLE_DOF = 4
# The keys of `frame_poses`: the roles of the package's sites.
CAMERA_FRAME = "camera_optical"
LASER_FRAME = "laser"
HAND_FRAME = "hand"
DVL_FRAME = "dvl"
# What the camera may see of the arm is its links widened by this for the stripe's spread at
# their silhouettes [m] (the fingers by less: they are flat).
_SILHOUETTE_MARGIN_M = 0.03
_FINGER_SILHOUETTE_MARGIN_M = 0.025


@dataclass(frozen=True)
class LinkCapsule:
    """A geom of the arm as a capsule in its body's frame (see `server.robot.model`).

    `label` names it in messages: "forearm" (the sweep joint's body), "finger" (a body the
    jaw moves), "wrist" (the others after the forearm), "upper arm" (those before it).
    """

    body: str
    label: str
    a_body_m: npt.NDArray[np.float64]  # (3,)
    b_body_m: npt.NDArray[np.float64]  # (3,)
    radius_m: float
    round: bool  # a capsule or cylinder (not a box or sphere)


@dataclass(frozen=True)
class JawGeometry:
    """A hinged jaw's fingers as the MJCF gives them [m]: each finger's length from its hinge
    to its tip, and the gap between their inner faces with the fingers parallel (jaw at 0)."""

    finger_length_m: float
    parallel_gap_m: float


def _jaw_geometry(desc: Description, finger_bodies: tuple[str, ...]) -> JawGeometry | None:
    """The fingers' box geoms: their length along the finger body's x from the hinge (the body
    origin), the gap between their inner faces across the body's z (the closing direction)."""
    boxes = {g.body: g for g in desc.geoms if g.kind == "box" and g.body in finger_bodies}
    if len(boxes) < 2:
        return None
    length = min(max(g.a_body_m[0], g.b_body_m[0]) for g in boxes.values())
    # Inner face: the box centre's offset from the wrist axis less its half thickness.
    gap = 0.0
    for body, g in boxes.items():
        centre_z = desc.body_pos_m[body][2] + 0.5 * (g.a_body_m[2] + g.b_body_m[2])
        gap += abs(centre_z) - g.size_m[2]
    return JawGeometry(finger_length_m=length, parallel_gap_m=gap)


def vehicle_q_indices(model: pin.Model, joints: tuple[str, ...]) -> list[int]:
    """Indices in pinocchio's q of the vehicle's joints. Pinocchio's MJCF import makes one
    composite joint, `Composite_<first>`, of several joints on one body, as the vehicle's are."""
    if all(model.existJointName(n) for n in joints):
        return [int(model.idx_qs[model.getJointId(n)]) for n in joints]
    composite = f"Composite_{joints[0]}"
    if model.existJointName(composite):
        jid = model.getJointId(composite)
        if model.nqs[jid] == len(joints):
            return list(range(model.idx_qs[jid], model.idx_qs[jid] + len(joints)))
    raise InvalidInputError(f"robot model has no vehicle joints {list(joints)}")


class RobotKinematics:
    """A fixed pinocchio `model` and its scratch `data` for one robot package.

    Not thread-safe (the scratch data is shared): give each thread its own instance (`copy()`).
    """

    def __init__(self, model: pin.Model, robot: RobotConfig) -> None:
        self.model = model
        self.robot = robot
        self.description = desc = read_description(robot.description_path)
        self.data = model.createData()
        # The calibrated laser frame in the modelled one (4x4; identity: the kinematic model
        # alone), from the laser self-calibration in use (`server.pipeline.laser_calibration`).
        self.laser_correction: npt.NDArray[np.float64] = np.eye(4)
        self._joint_q: dict[str, int] = {}
        for name in robot.joint_names:
            if not model.existJointName(name):
                raise InvalidInputError(f"robot model has no joint '{name}'")
            self._joint_q[name] = model.idx_qs[model.getJointId(name)]
        self._vehicle_q = vehicle_q_indices(model, robot.vehicle.joints)
        # Mimic joints: q1 = offset + multiplier q2, for those whose source is a robot joint.
        self._mimic_q = [
            (model.idx_qs[model.getJointId(j)], self._joint_q[src], *desc.mimic_coef[j])
            for j, src in desc.mimics.items()
            if src in self._joint_q and model.existJointName(j)
        ]
        self._sites = {
            CAMERA_FRAME: robot.sites.camera,
            LASER_FRAME: robot.sites.laser,
            HAND_FRAME: robot.sites.hand,
        }
        self.frame_ids = {role: model.getFrameId(site) for role, site in self._sites.items()}
        # Camera and DVL are both on the hull, so their offset in the vehicle frame is fixed:
        # read it at the neutral configuration, where the vehicle frame is the world's.
        hull = self.named_poses(pin.neutral(model), (CAMERA_FRAME, robot.sites.dvl))
        self._dvl_to_camera_body_m = hull[CAMERA_FRAME][:3, 3] - hull[robot.sites.dvl][:3, 3]
        self._camera_axis_body = hull[CAMERA_FRAME][:3, 2].copy()
        jaw_bodies = {desc.joints[robot.jaw_joint].body} | {
            desc.joints[j].body for j, src in desc.mimics.items() if src == robot.jaw_joint
        }
        self.finger_bodies = tuple(b for b in desc.parents if b in jaw_bodies)
        forearm = desc.joints[robot.sweep_joint].body
        self.link_bodies = desc.subtree(forearm)
        arm_bodies = desc.subtree(desc.joints[robot.arm_joints[0]].body)
        # Every geom of the arm, from its first joint's body on: what of the robot the camera
        # may see. `capsules` are those from the sweep joint's body on, which the laser and the
        # grasp can reach.
        self.arm_capsules = tuple(
            LinkCapsule(
                body=g.body,
                label="forearm"
                if g.body == forearm
                else "finger"
                if g.body in jaw_bodies
                else "wrist"
                if g.body in self.link_bodies
                else "upper arm",
                a_body_m=np.array(g.a_body_m),
                b_body_m=np.array(g.b_body_m),
                radius_m=g.radius_m,
                round=g.kind in ("capsule", "cylinder"),
            )
            for g in desc.geoms
            if g.body in arm_bodies
        )
        self.capsules = tuple(c for c in self.arm_capsules if c.body in self.link_bodies)
        # The palm: from the hand site's body (the wrist) to the hand, as thick as that body's
        # round links. The fingers' boxes alone leave the jaw's base between them uncovered,
        # where the stripe lights the robot itself during a sweep.
        wrist = desc.site_body.get(robot.sites.hand, "")
        radii = [c.radius_m for c in self.capsules if c.body == wrist and c.round]
        self._palm_radius_m = max(radii, default=0.0)
        self._wrist_body = wrist
        self._body_frames = {b: model.getFrameId(b) for b in arm_bodies if model.existFrame(b)}
        self.jaw = _jaw_geometry(desc, self.finger_bodies)
        if robot.jaw.opening == "hinged" and self.jaw is None:
            raise InvalidInputError(
                f"robot '{robot.name}': a hinged jaw needs a box geom on each finger body "
                f"({', '.join(self.finger_bodies)})"
            )

    @classmethod
    def from_robot(cls, robot: RobotConfig) -> RobotKinematics:
        """The kinematics of a loaded robot package (`config.robot`)."""
        return cls(pin.buildModelFromMJCF(str(robot.description_path)), robot)

    def copy(self) -> RobotKinematics:
        """Another instance on the same model and robot, with its own scratch data (and the
        same laser correction)."""
        other = RobotKinematics(self.model, self.robot)
        other.laser_correction = self.laser_correction.copy()
        return other

    def joint_limits(self, name: str) -> tuple[float, float]:
        """(low, high) position limits of one of the robot's joints [rad or m], from
        pinocchio's model of the description."""
        if name not in self._joint_q:
            raise InvalidInputError(
                f"unknown joint '{name}': allowed {', '.join(self.robot.joint_names)}"
            )
        idx = self._joint_q[name]
        return float(self.model.lowerPositionLimit[idx]), float(self.model.upperPositionLimit[idx])

    def jaw_opening_m(self, value: float) -> float:
        """The fingertips' opening [m] at a jaw joint value [rad or m]."""
        jaw = self.robot.jaw
        if jaw.opening == "linear":
            return jaw.opening_at_zero_m + jaw.opening_per_unit * value
        assert self.jaw is not None
        return self.jaw.parallel_gap_m + 2.0 * self.jaw.finger_length_m * math.sin(value)

    def jaw_value_for_opening(self, opening_m: float) -> float:
        """The jaw joint value [rad or m] that opens the fingertips to `opening_m` [m], within
        the closed-parallel (hinged) or lower-limit (linear) value and the package's `open`."""
        jaw = self.robot.jaw
        if jaw.opening == "linear":
            lo = self.joint_limits(self.robot.jaw_joint)[0]
            value = (opening_m - jaw.opening_at_zero_m) / max(jaw.opening_per_unit, 1e-12)
            return float(np.clip(value, lo, jaw.open))
        assert self.jaw is not None
        s = (opening_m - self.jaw.parallel_gap_m) / (2.0 * self.jaw.finger_length_m)
        return float(np.clip(math.asin(float(np.clip(s, -1.0, 1.0))), 0.0, jaw.open))

    def configuration(
        self, vehicle_xyz_yaw: npt.ArrayLike, joints: Mapping[str, float]
    ) -> npt.NDArray[np.float64]:
        """Pinocchio q (nq,) from the vehicle pose (x, y, z [m], yaw [rad]) and the robot's
        joints [rad or m] (missing ones at 0); mimic fingers follow their joint."""
        q = pin.neutral(self.model)
        q[self._vehicle_q] = np.asarray(vehicle_xyz_yaw, dtype=np.float64)
        for name, idx in self._joint_q.items():
            q[idx] = joints.get(name, 0.0)
        for idx, src, offset, gain in self._mimic_q:
            q[idx] = offset + gain * q[src]
        return q

    def frame_poses(self, q: npt.NDArray[np.float64]) -> dict[str, npt.NDArray[np.float64]]:
        """4x4 world poses T_world_<frame> of the camera, laser and hand at q, keyed by role
        (`CAMERA_FRAME`, `LASER_FRAME`, `HAND_FRAME`)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {name: self.data.oMf[fid].homogeneous.copy() for name, fid in self.frame_ids.items()}

    def named_poses(
        self, q: npt.NDArray[np.float64], names: tuple[str, ...]
    ) -> dict[str, npt.NDArray[np.float64]]:
        """4x4 world poses of the named frames at q (a role key stands for its site)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {
            n: self.data.oMf[self.model.getFrameId(self._sites.get(n, n))].homogeneous.copy()
            for n in names
        }

    def link_capsules_world(
        self, q: npt.NDArray[np.float64], *, whole_arm: bool = False
    ) -> list[tuple[LinkCapsule, npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
        """Each of the arm's capsules (`capsules`, or with `whole_arm` `arm_capsules`) with its
        end points a, b in the world [m] at q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        out = []
        for c in self.arm_capsules if whole_arm else self.capsules:
            T = self.data.oMf[self._body_frames[c.body]]
            R, t = T.rotation, T.translation
            out.append((c, R @ c.a_body_m + t, R @ c.b_body_m + t))
        return out

    def link_points(self, q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """World positions (K, 3) [m] of the ends of the arm's capsules, the laser and the hand
        at q: where the arm may show in the image."""
        ends = [p for _, a, b in self.link_capsules_world(q) for p in (a, b)]
        poses = self.frame_poses(q)
        return np.array([*ends, poses[LASER_FRAME][:3, 3], poses[HAND_FRAME][:3, 3]])

    def link_segments_camera(
        self, joints: Mapping[str, float]
    ) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]]:
        """The arm's links from the sweep joint's body on (forearm, laser housing, wrist,
        fingers) as capsules (a (3,), b (3,), radius [m]) in the camera's optical frame at these
        joints: what of the robot itself the camera and laser may see. Radii are the MJCF
        geoms' plus a margin for the stripe's spread at their silhouettes."""
        q = self.configuration(np.zeros(VEHICLE_DOF), joints)
        capsules = self.link_capsules_world(q)  # runs the forward kinematics at q once
        oMf = self.data.oMf
        T_cw = np.linalg.inv(oMf[self.frame_ids[CAMERA_FRAME]].homogeneous)
        R, t = T_cw[:3, :3], T_cw[:3, 3]
        segments = [
            (
                R @ a + t,
                R @ b + t,
                c.radius_m
                + (_FINGER_SILHOUETTE_MARGIN_M if c.label == "finger" else _SILHOUETTE_MARGIN_M),
            )
            for c, a, b in capsules
        ]
        if self._palm_radius_m > 0.0 and self._wrist_body in self._body_frames:
            wrist = oMf[self._body_frames[self._wrist_body]].translation
            hand = oMf[self.frame_ids[HAND_FRAME]].translation
            segments.append(
                (
                    R @ wrist + t,
                    R @ hand + t,
                    self._palm_radius_m + _SILHOUETTE_MARGIN_M,
                )
            )
        return segments

    def camera_range_m(self, altitude_m: float | None, roll: float, pitch: float) -> float | None:
        """The range from the camera along its optical axis to the floor [m], from the DVL's
        altitude (the vertical distance from the robot's `dvl` site to the floor [m]) and the
        vehicle's roll and pitch [rad], taking the floor as level; None without an altitude or
        when the camera does not look down."""
        if altitude_m is None or not math.isfinite(altitude_m):
            return None
        R = Pose(0.0, 0.0, 0.0, 0.0, roll=roll, pitch=pitch).rotation()
        height_m = altitude_m + float(R[2] @ self._dvl_to_camera_body_m)
        down = -float(R[2] @ self._camera_axis_body)
        return height_m / down if down > 1e-6 and height_m > 0.0 else None

    def T_camera_laser_model(self, joints_rad: Mapping[str, float]) -> npt.NDArray[np.float64]:
        """CML = CMB * BMF(q) * FML of the kinematic model alone: the modelled laser frame in
        the camera's optical frame (eq. in sec. IV), without `laser_correction`."""
        poses = self.frame_poses(self.configuration(np.zeros(VEHICLE_DOF), joints_rad))
        # numpy's stubs widen solve's result to any float; both operands are float64.
        return cast(
            npt.NDArray[np.float64], np.linalg.solve(poses[CAMERA_FRAME], poses[LASER_FRAME])
        )

    def T_camera_laser(self, joints_rad: Mapping[str, float]) -> npt.NDArray[np.float64]:
        """The laser frame in the camera's optical frame: the model's CML composed with the
        calibration's `laser_correction` (the identity leaves the model's, bit for bit)."""
        T = self.T_camera_laser_model(joints_rad)
        if np.array_equal(self.laser_correction, np.eye(4)):
            return T
        return T @ self.laser_correction

    def laser_plane(self, joints_rad: Mapping[str, float]) -> LaserPlane:
        """The laser plane in the camera frame at these joint angles (n = CRL (1 0 0)^T, P0 = CtL)."""
        return laser_plane_in_camera(self.T_camera_laser(joints_rad))

    def T_world_camera(
        self, vehicle_xyz_yaw: npt.ArrayLike, joints_rad: Mapping[str, float] | None = None
    ) -> npt.NDArray[np.float64]:
        """The camera's optical frame in the world for a vehicle pose (the camera is on the hull)."""
        q = self.configuration(vehicle_xyz_yaw, joints_rad or {})
        return self.frame_poses(q)[CAMERA_FRAME]

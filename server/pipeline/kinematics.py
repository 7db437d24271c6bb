"""Vehicle-arm forward kinematics from the robot MJCF through pinocchio.

The same `config/robot.xml` the sim loads gives the chain: vehicle (x, y, z, yaw) then Slew,
Shoulder, Elbow, JawRotate and the jaw. Frames used here are the MJCF sites: `camera_optical`
(OpenCV optical frame), `laser` (x axis = light-plane normal), `hand` (grasp frame H).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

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


class RobotKinematics:
    """A fixed pinocchio `model` and its scratch `data` for one robot description.

    Not thread-safe (the scratch data is shared): give each thread its own instance.
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.data = model.createData()
        self._joint_q: dict[str, int] = {}
        for name in ARM_JOINTS:
            if not model.existJointName(name):
                raise InvalidInputError(f"robot model has no joint '{name}'")
            self._joint_q[name] = model.idx_qs[model.getJointId(name)]
        self._mimic_q = (model.idx_qs[model.getJointId("JawMimic")]
                         if model.existJointName("JawMimic") else None)
        self.frame_ids = {name: model.getFrameId(name) for name in (CAMERA_FRAME, LASER_FRAME, HAND_FRAME)}

    @classmethod
    def from_mjcf(cls, path: str | Path) -> RobotKinematics:
        return cls(pin.buildModelFromMJCF(str(path)))

    def configuration(self, vehicle_xyz_yaw: npt.ArrayLike,
                      joints_rad: Mapping[str, float]) -> npt.NDArray[np.float64]:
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

    def named_poses(self, q: npt.NDArray[np.float64], names: tuple[str, ...]) -> dict[str, npt.NDArray[np.float64]]:
        """4x4 world poses of the named frames at q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {n: self.data.oMf[self.model.getFrameId(n)].homogeneous.copy() for n in names}

    def link_points(self, q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """World positions (K, 3) [m] of the forearm and jaw frames at q (`LINK_FRAMES`)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[self.model.getFrameId(n)].translation for n in LINK_FRAMES])

    def link_segments_camera(self, joints_rad: Mapping[str, float]) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]]:
        """The forearm, wrist and fingers as capsules (a (3,), b (3,), radius [m]) in the camera's
        optical frame at these joints: what of the robot itself the camera and laser may see."""
        q = self.configuration(np.zeros(VEHICLE_DOF), joints_rad)
        names = (CAMERA_FRAME, "part3", "part4_base", "jaw1", "jaw2", HAND_FRAME, LASER_FRAME)
        poses = self.named_poses(q, names)
        T_cw = np.linalg.inv(poses[CAMERA_FRAME])

        def cam(p: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            return T_cw[:3, :3] @ p + T_cw[:3, 3]

        # Radii: the links' own plus a margin for the stripe's spread at their silhouettes.
        segs = [(cam(poses["part3"][:3, 3]), cam(poses["part4_base"][:3, 3]), 0.06),
                (cam(poses["part4_base"][:3, 3]), cam(poses[HAND_FRAME][:3, 3]), 0.07)]
        for jaw in ("jaw1", "jaw2"):
            T = poses[jaw]
            segs.append((cam(T[:3, 3]), cam(T[:3, 3] + 0.11 * T[:3, 0]), 0.045))
        # The emitter's housing, which the edge of its own light plane grazes.
        laser = poses[LASER_FRAME][:3, 3]
        along = poses["part3"][:3, 0]
        segs.append((cam(laser - 0.05 * along), cam(laser + 0.05 * along), 0.07))
        return segs

    def T_camera_laser(self, joints_rad: Mapping[str, float]) -> npt.NDArray[np.float64]:
        """CML = CMB * BMF(q) * FML: the laser frame in the camera's optical frame (eq. in sec. IV)."""
        poses = self.frame_poses(self.configuration(np.zeros(VEHICLE_DOF), joints_rad))
        return np.linalg.solve(poses[CAMERA_FRAME], poses[LASER_FRAME])

    def laser_plane(self, joints_rad: Mapping[str, float]) -> LaserPlane:
        """The laser plane in the camera frame at these joint angles (n = CRL (1 0 0)^T, P0 = CtL)."""
        return laser_plane_in_camera(self.T_camera_laser(joints_rad))

    def T_world_camera(self, vehicle_xyz_yaw: npt.ArrayLike,
                       joints_rad: Mapping[str, float] | None = None) -> npt.NDArray[np.float64]:
        """The camera's optical frame in the world for a vehicle pose (the camera is on the hull)."""
        q = self.configuration(vehicle_xyz_yaw, joints_rad or {})
        return self.frame_poses(q)[CAMERA_FRAME]

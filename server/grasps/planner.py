"""A grasp plan for two clicks on a scan's 2D view: grasp frame (section V-B), the vehicle-arm
IK at G and at the pre-grasp above it (section V-C), and the check of the approach path.

Nothing here moves the robot: a plan is shown, and only an approved plan is executed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.config import Config
from server.errors import PipelineError
from server.pipeline.grasp import GraspPlan, crop_slab, plan_grasp, remove_outliers
from server.pipeline.ik import IKResult, VehicleArmIK
from server.pipeline.kinematics import RobotKinematics

# Geometry of the two-finger jaw (config/robot.xml): fingers 0.11 m long, hinged 0.035 m
# either side of the wrist axis, their inner faces 0.074 m apart when parallel.
FINGER_LENGTH_M = 0.11
PARALLEL_GAP_M = 0.074
JAW_OPEN_MAX_RAD = 0.75
# Points along the forearm and jaw checked on the approach, per metre of link.
_LINK_SAMPLES_PER_M = 100


def jaw_opening_for(width_m: float, margin_m: float) -> float:
    """JawOpening [rad] that opens the fingertips to `width_m + margin_m` (clipped to range)."""
    s = (width_m + margin_m - PARALLEL_GAP_M) / (2.0 * FINGER_LENGTH_M)
    return float(np.clip(math.asin(float(np.clip(s, -1.0, 1.0))), 0.0, JAW_OPEN_MAX_RAD))


def approach_vehicle_poses(T_G: npt.NDArray[np.float64], q_vehicle: tuple[float, ...], offset_m: float,
                           steps: int) -> list[tuple[float, float, float, float]]:
    """Vehicle poses from the pre-grasp to the grasp, the arm held in its grasp posture.

    With the jaw pointing down, Shoulder and Elbow move the hand on an arc, not a line, so the
    straight approach along G's Z is the vehicle's: it translates by `offset_m` along G's Z
    (heading unchanged), which moves H exactly along that line.
    """
    x, y, z, yaw = (float(v) for v in q_vehicle)
    back = -offset_m * T_G[:3, 2]
    return [(x + (1 - s) * back[0], y + (1 - s) * back[1], z + (1 - s) * back[2], yaw)
            for s in np.linspace(0.0, 1.0, steps + 1)]


@dataclass(frozen=True)
class PlannedGrasp:
    """A plan and everything its execution needs."""

    plan: GraspPlan
    ik: IKResult  # vehicle pose and arm at G
    T_world_grasp: npt.NDArray[np.float64]  # G as reached (turned by pi if the IK flipped it)
    pregrasp_vehicle: tuple[float, float, float, float]  # vehicle with H at the pre-grasp
    jaw_open_rad: float


def ik_summary(result: IKResult) -> dict[str, object]:
    return {"converged": result.converged, "position_error_m": result.position_error_m,
            "orientation_error_rad": result.orientation_error_rad, "iterations": result.iterations}


class GraspPlanner:
    """Plans grasps on scan clouds for one robot model (not thread-safe: one per thread)."""

    def __init__(self, kinematics: RobotKinematics, config: Config) -> None:
        self.kinematics = kinematics
        self.config = config
        self.ik = VehicleArmIK(kinematics.model, config.ik)

    def plan(self, points_world: npt.NDArray[np.float64], T_world_camera: npt.NDArray[np.float64],
             K: npt.NDArray[np.float64], image_size: tuple[int, int], p1_uv: npt.ArrayLike,
             p2_uv: npt.ArrayLike, width_m: float | None, vehicle_seed: npt.ArrayLike) -> PlannedGrasp:
        """Raises InvalidInputError for bad clicks, PipelineError with the reason when no valid
        grasp exists (too few points, too wide, floor, IK, approach path)."""
        exe = self.config.execution
        plan = plan_grasp(points_world, T_world_camera, K, image_size, p1_uv, p2_uv, self.config.grasp,
                          width_m=width_m)
        floor_z = plan.floor_z_m
        ik = self.ik.solve(plan.T_world_grasp, floor_z, q_vehicle_seed=vehicle_seed)
        if not ik.converged:
            raise PipelineError(f"no vehicle-arm pose reaches the grasp (IK residual "
                                f"{1e3 * ik.position_error_m:.1f} mm, {math.degrees(ik.orientation_error_rad):.1f} deg)")
        T_G = plan.T_world_grasp
        if ik.flipped:
            # The jaw is symmetric: the IK reached G turned by pi about its Z; keep that G.
            T_G = T_G @ np.diag([-1.0, -1.0, 1.0, 1.0])
        jaw_open = jaw_opening_for(plan.width_m, exe.jaw_margin_m)
        path = approach_vehicle_poses(T_G, ik.q_vehicle, exe.pregrasp_offset_m, exe.approach_steps)
        self._check_approach(points_world, plan, path, ik.arm_joints, jaw_open, T_world_camera, K,
                             image_size, p1_uv, p2_uv, width_m)
        return PlannedGrasp(plan=plan, ik=ik, T_world_grasp=T_G, pregrasp_vehicle=path[0], jaw_open_rad=jaw_open)

    def _link_points(self, q_vehicle: tuple[float, ...], arm: dict[str, float],
                     jaw_rad: float) -> tuple[npt.NDArray[np.float64], list[str]]:
        """Sample points (K, 3) on the forearm, wrist and fingers, world [m], and their links."""
        joints = dict(arm, JawOpening=jaw_rad)
        q = self.kinematics.configuration(q_vehicle, joints)
        poses = self.kinematics.named_poses(q, ("part3", "part4_base", "jaw1", "jaw2"))
        segments = [("forearm", poses["part3"][:3, 3], poses["part4_base"][:3, 3])]
        for jaw, name in (("jaw1", "first finger"), ("jaw2", "second finger")):
            T = poses[jaw]
            segments.append((name, T[:3, 3], T[:3, 3] + T[:3, 0] * FINGER_LENGTH_M))
        pts, names = [], []
        for name, a, b in segments:
            n = max(2, int(np.linalg.norm(b - a) * _LINK_SAMPLES_PER_M))
            pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
            names += [name] * n
        return np.concatenate(pts), names

    def _check_approach(self, points_world, plan: GraspPlan, path: list[tuple[float, float, float, float]],
                        arm: dict[str, float], jaw_open: float, T_world_camera, K, image_size, p1_uv, p2_uv,
                        width_m) -> None:
        exe = self.config.execution
        slab = crop_slab(points_world, T_world_camera, K, image_size, p1_uv, p2_uv,
                         width_m if width_m is not None else self.config.grasp.slab_width_m)
        others = np.ones(len(points_world), dtype=bool)
        others[slab] = False
        # The floor is checked by height; the cloud check covers everything standing on it.
        others &= points_world[:, 2] > plan.floor_z_m + self.config.grasp.floor_clearance_m
        obstacles = points_world[others]
        if len(obstacles):
            # An obstacle is a surface: lone points (noise, a glint) and thin sparse ones (an
            # urchin's spines, weed), which the fingers push aside, are not.
            obstacles = obstacles[remove_outliers(obstacles, exe.obstacle_radius_m, exe.obstacle_min_neighbours)]
        tree = cKDTree(obstacles) if len(obstacles) else None
        for k, q_vehicle in enumerate(path):
            pts, names = self._link_points(q_vehicle, arm, jaw_open)
            low = pts[:, 2].min() - plan.floor_z_m
            if low < 0.5 * self.config.grasp.floor_clearance_m:
                raise PipelineError(f"the approach puts the jaw {1e3 * -low:.0f} mm below the floor" if low < 0
                                    else "the approach brings the jaw within a few millimetres of the floor")
            if tree is not None:
                hits = tree.query_ball_point(pts, exe.link_clearance_m, return_length=True)
                if np.any(hits > 0):
                    first = int(np.flatnonzero(hits > 0)[0])
                    height = 1e3 * (pts[first, 2] - plan.floor_z_m)
                    raise PipelineError(
                        f"the approach path runs the {names[first]} through {int(hits.sum())} scanned points "
                        f"outside the grasp slab, {height:.0f} mm over the floor, "
                        f"{100 * k // max(len(path) - 1, 1)} % of the way down (another part of the object "
                        "or a rock): choose another part or widen the slab")


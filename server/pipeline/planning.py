"""A grasp plan for two clicks on a scan's 2D view, as one pure function: the slab and grasp
frame G (section V-B), the jaw's opening, the vehicle-arm IK at G and at the pre-grasp above it
(section V-C), and the check of the approach path against the floor and the rest of the cloud.

Nothing here moves the robot: a plan is shown, and only an approved plan is executed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.errors import PipelineError
from server.pipeline.grasp import GraspConfig, GraspPlan, crop_slab, plan_grasp, remove_outliers
from server.pipeline.ik import IKResult, VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.pose import Pose

# Points along the forearm and jaw checked on the approach, per metre of link.
_LINK_SAMPLES_PER_M = 100

VehiclePose4 = tuple[float, float, float, float]  # x, y, z [m], yaw [rad], world


class ApproachSettings(Protocol):
    """What the plan takes from `[execution]` (`server.config.ExecutionConfig` has it)."""

    # Read-only (a frozen config dataclass satisfies it).
    @property
    def jaw_margin_m(self) -> float: ...
    @property
    def pregrasp_offset_m(self) -> float: ...
    @property
    def approach_steps(self) -> int: ...
    @property
    def obstacle_radius_m(self) -> float: ...
    @property
    def obstacle_min_neighbours(self) -> int: ...
    @property
    def link_clearance_m(self) -> float: ...


@dataclass(frozen=True)
class PlannedGrasp:
    """A plan and everything its execution needs."""

    plan: GraspPlan
    ik: IKResult  # vehicle pose and arm at G
    # (4, 4) G as reached (turned by pi if the IK flipped it).
    T_world_grasp: npt.NDArray[np.float64]
    pregrasp_vehicle: Pose  # vehicle with H at the pre-grasp, world frame
    jaw_open_rad: float


def jaw_opening_for(width_m: float, margin_m: float, kinematics: RobotKinematics) -> float:
    """JawOpening [rad] that opens the fingertips to `width_m + margin_m` (clipped to range)."""
    # The jaw's geometry is the MJCF's: the fingers' length and their inner faces' gap when
    # parallel, and the joint's upper limit.
    s = (width_m + margin_m - kinematics.finger_parallel_gap_m) / (2.0 * kinematics.finger_length_m)
    return float(np.clip(math.asin(float(np.clip(s, -1.0, 1.0))), 0.0, kinematics.jaw_open_max_rad))


def approach_vehicle_poses(
    T_G: npt.NDArray[np.float64], q_vehicle: tuple[float, ...], offset_m: float, steps: int
) -> list[VehiclePose4]:
    """Vehicle poses from the pre-grasp to the grasp, the arm held in its grasp posture.

    With the jaw pointing down, Shoulder and Elbow move the hand on an arc, not a line, so the
    straight approach along G's Z is the vehicle's: it translates by `offset_m` along G's Z
    (heading unchanged), which moves H exactly along that line.
    """
    x, y, z, yaw = (float(v) for v in q_vehicle)
    back = -offset_m * T_G[:3, 2]
    return [
        (x + (1 - s) * back[0], y + (1 - s) * back[1], z + (1 - s) * back[2], yaw)
        for s in np.linspace(0.0, 1.0, steps + 1)
    ]


def ik_summary(result: IKResult) -> dict[str, object]:
    """The IK's outcome as the API and the record show it (m, rad)."""
    return {
        "converged": result.converged,
        "position_error_m": result.position_error_m,
        "orientation_error_rad": result.orientation_error_rad,
        "iterations": result.iterations,
    }


def plan_grasp_motion(
    points_world: npt.NDArray[np.float64],
    T_world_camera: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    image_size: tuple[int, int],
    p1_uv: npt.ArrayLike,
    p2_uv: npt.ArrayLike,
    width_m: float | None,
    vehicle_seed: npt.ArrayLike,
    *,
    ik: VehicleArmIK,
    kinematics: RobotKinematics,
    grasp: GraspConfig,
    approach: ApproachSettings,
) -> PlannedGrasp:
    """The whole plan for two clicks: G, the jaw's opening, the IK, the approach checked.

    Args:
        points_world: the scan's cloud (N, 3), world [m].
        T_world_camera: WMC0 (4, 4), the scan camera at scan start; K (3, 3), image_size (w, h) [px].
        p1_uv, p2_uv: the clicks [u, v] [px]; width_m: the slab [m] (None: `grasp.slab_width_m`).
        vehicle_seed: the vehicle's pose now (x, y, z [m], yaw [rad]), the IK's seed.
        ik, kinematics: the robot's solver and kinematics (scratch data: one per thread).

    Raises:
        InvalidInputError: bad clicks. PipelineError: no valid grasp, with the reason (too few
        points, too wide, floor, IK, approach path).
    """
    plan = plan_grasp(
        points_world, T_world_camera, K, image_size, p1_uv, p2_uv, grasp, width_m=width_m
    )
    result = ik.solve(plan.T_world_grasp, plan.floor_z_m, q_vehicle_seed=vehicle_seed)
    if not result.converged:
        raise PipelineError(
            f"no vehicle-arm pose reaches the grasp (IK residual "
            f"{1e3 * result.position_error_m:.1f} mm, "
            f"{math.degrees(result.orientation_error_rad):.1f} deg)"
        )
    T_G = plan.T_world_grasp
    if result.flipped:
        # The jaw is symmetric: the IK reached G turned by pi about its Z; keep that G.
        T_G = T_G @ np.diag([-1.0, -1.0, 1.0, 1.0])
    jaw_open = jaw_opening_for(plan.width_m, approach.jaw_margin_m, kinematics)
    path = approach_vehicle_poses(
        T_G, result.q_vehicle, approach.pregrasp_offset_m, approach.approach_steps
    )
    slab_m = width_m if width_m is not None else grasp.slab_width_m
    slab = crop_slab(points_world, T_world_camera, K, image_size, p1_uv, p2_uv, slab_m)
    check_approach(
        points_world,
        slab,
        plan.floor_z_m,
        path,
        result.arm_joints,
        jaw_open,
        kinematics=kinematics,
        floor_clearance_m=grasp.floor_clearance_m,
        approach=approach,
    )
    return PlannedGrasp(
        plan=plan,
        ik=result,
        T_world_grasp=T_G,
        pregrasp_vehicle=Pose(*path[0]),
        jaw_open_rad=jaw_open,
    )


def link_points(
    kinematics: RobotKinematics, q_vehicle: tuple[float, ...], arm: dict[str, float], jaw_rad: float
) -> tuple[npt.NDArray[np.float64], list[str]]:
    """Sample points (K, 3) on the forearm, wrist and fingers, world [m], and their links."""
    joints = dict(arm, JawOpening=jaw_rad)
    q = kinematics.configuration(q_vehicle, joints)
    poses = kinematics.named_poses(q, ("part3", "part4_base", "jaw1", "jaw2"))
    segments = [("forearm", poses["part3"][:3, 3], poses["part4_base"][:3, 3])]
    for jaw, name in (("jaw1", "first finger"), ("jaw2", "second finger")):
        T = poses[jaw]
        segments.append((name, T[:3, 3], T[:3, 3] + T[:3, 0] * kinematics.finger_length_m))
    pts, names = [], []
    for name, a, b in segments:
        n = max(2, int(np.linalg.norm(b - a) * _LINK_SAMPLES_PER_M))
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        names += [name] * n
    return np.concatenate(pts), names


def check_approach(
    points_world: npt.NDArray[np.float64],
    slab: npt.NDArray[np.intp],
    floor_z_m: float,
    path: list[VehiclePose4],
    arm: dict[str, float],
    jaw_open_rad: float,
    *,
    kinematics: RobotKinematics,
    floor_clearance_m: float,
    approach: ApproachSettings,
) -> None:
    """Raise PipelineError if the forearm or the fingers, along the vehicle's `path`, come near
    the floor or run through scanned surfaces outside the grasp slab (`slab`: its indices)."""
    others = np.ones(len(points_world), dtype=bool)
    others[slab] = False
    # The floor is checked by height; the cloud check covers everything standing on it.
    others &= points_world[:, 2] > floor_z_m + floor_clearance_m
    obstacles = points_world[others]
    if len(obstacles):
        # An obstacle is a surface: lone points (noise, a glint) and thin sparse ones (an
        # urchin's spines, weed), which the fingers push aside, are not.
        obstacles = obstacles[
            remove_outliers(obstacles, approach.obstacle_radius_m, approach.obstacle_min_neighbours)
        ]
    tree = cKDTree(obstacles) if len(obstacles) else None
    for k, q_vehicle in enumerate(path):
        pts, names = link_points(kinematics, q_vehicle, arm, jaw_open_rad)
        low = pts[:, 2].min() - floor_z_m
        if low < 0.5 * floor_clearance_m:
            raise PipelineError(
                f"the approach puts the jaw {1e3 * -low:.0f} mm below the floor"
                if low < 0
                else "the approach brings the jaw within a few millimetres of the floor"
            )
        if tree is not None:
            hits = tree.query_ball_point(pts, approach.link_clearance_m, return_length=True)
            if np.any(hits > 0):
                first = int(np.flatnonzero(hits > 0)[0])
                height = 1e3 * (pts[first, 2] - floor_z_m)
                raise PipelineError(
                    f"the approach path runs the {names[first]} through {int(hits.sum())} scanned points "
                    f"outside the grasp slab, {height:.0f} mm over the floor, "
                    f"{100 * k // max(len(path) - 1, 1)} % of the way down (another part of the object "
                    "or a rock): choose another part or widen the slab"
                )

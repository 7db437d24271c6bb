"""A grasp plan for two clicks on a scan's 2D view, as one pure function: the slab and grasp
frame G (section V-B), the jaw's opening, the vehicle-arm IK at G and at the pre-grasp above it
(section V-C), and the check of the approach path against the floor and the rest of the cloud.

Nothing here moves the robot: a plan is shown, and only an approved plan is executed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.errors import InvalidInputError, PipelineError
from server.pipeline.floor_model import FloorModel
from server.pipeline.grasp import GraspConfig, GraspPlan, PreparedCloud, crop_slab, plan_grasp
from server.pipeline.ik import IKResult, VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.pose import Pose
from server.pipeline.transforms import matrix_to_quat_wxyz, quat_wxyz_to_matrix

# Points along the forearm and jaw checked on the approach, per metre of link.
_LINK_SAMPLES_PER_M = 100
# The arm's swing to its grasp posture is checked every this much of its longest joint
# travel [rad] (about 1 cm at the hand).
_SWING_STEP_RAD = 0.02
# The heights over the pre-grasp tried for the swing: steps of, up to [m].
SWING_RAISE_STEP_M = 0.02
SWING_RAISE_MAX_M = 0.30
# The descent from the swing's height to the pre-grasp is checked every [m].
_DESCENT_STEP_M = 0.015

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
    @property
    def arm_speed_fraction(self) -> float: ...


@dataclass(frozen=True)
class GraspPose:
    """The grasp frame G in the world: its origin `position_m` [m] and its orientation
    `quaternion_wxyz` (w, x, y, z). JSON `{position, quaternion_wxyz}` (the API's and the files')."""

    position_m: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]

    @classmethod
    def from_matrix(cls, T_world_grasp: npt.ArrayLike) -> GraspPose:  # noqa: N803
        """G of a (4, 4) transform T_world_grasp."""
        T = np.asarray(T_world_grasp, dtype=np.float64)
        x, y, z = T[:3, 3].tolist()
        w, qx, qy, qz = matrix_to_quat_wxyz(T[:3, :3]).tolist()
        return cls((x, y, z), (w, qx, qy, qz))

    def as_matrix(self) -> npt.NDArray[np.float64]:
        """(4, 4) T_world_grasp."""
        T = np.eye(4)
        T[:3, :3] = quat_wxyz_to_matrix(self.quaternion_wxyz)
        T[:3, 3] = self.position_m
        return T

    def as_dict(self) -> dict[str, list[float]]:
        return {"position": list(self.position_m), "quaternion_wxyz": list(self.quaternion_wxyz)}

    @classmethod
    def from_dict(cls, values: Mapping[str, Sequence[float]]) -> GraspPose:
        """From `as_dict`'s JSON (InvalidInputError for any other shape)."""
        p, q = values.get("position"), values.get("quaternion_wxyz")
        if set(values) != {"position", "quaternion_wxyz"} or p is None or q is None:
            raise InvalidInputError(
                f"a grasp has position and quaternion_wxyz; got {sorted(values)}"
            )
        if len(p) != 3 or len(q) != 4:
            raise InvalidInputError(
                f"a grasp's position has 3 values and its quaternion_wxyz 4; got {len(p)} and {len(q)}"
            )
        return cls((p[0], p[1], p[2]), (q[0], q[1], q[2], q[3]))


@dataclass(frozen=True)
class IKSummary:
    """The IK's outcome as the record and the API show it: whether it converged, the pose
    errors at its answer [m, rad] and its iterations over all warm starts."""

    converged: bool
    position_error_m: float
    orientation_error_rad: float
    iterations: int

    @classmethod
    def of(cls, result: IKResult) -> IKSummary:
        return cls(
            bool(result.converged),
            float(result.position_error_m),
            float(result.orientation_error_rad),
            int(result.iterations),
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "converged": self.converged,
            "position_error_m": self.position_error_m,
            "orientation_error_rad": self.orientation_error_rad,
            "iterations": self.iterations,
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> IKSummary:
        """From `as_dict`'s JSON (InvalidInputError for other keys)."""
        keys = ("converged", "position_error_m", "orientation_error_rad", "iterations")
        if set(values) != set(keys):
            raise InvalidInputError(f"an IK summary has {', '.join(keys)}; got {sorted(values)}")
        return cls(*(values[k] for k in keys))


@dataclass(frozen=True)
class PlannedGrasp:
    """A plan and everything its execution needs."""

    plan: GraspPlan
    ik: IKResult  # vehicle pose and arm at G
    # (4, 4) G as reached (turned by pi if the IK flipped it).
    T_world_grasp: npt.NDArray[np.float64]
    pregrasp_vehicle: Pose  # vehicle with H at the pre-grasp, world frame
    jaw_open_rad: float
    # The vehicle pose the arm swings to its grasp posture from (the pre-grasp's, raised
    # until the swing clears the cloud: `staging_vehicle_pose`); the pre-grasp's without
    # the arm's start joints.
    staging_vehicle: Pose | None = None


def jaw_opening_for(width_m: float, margin_m: float, kinematics: RobotKinematics) -> float:
    """The jaw joint's value [rad or m] that opens the fingertips to `width_m + margin_m`
    (within its range), from the package's jaw model and the MJCF's fingers."""
    return kinematics.jaw_value_for_opening(width_m + margin_m)


def approach_vehicle_poses(
    T_G: npt.NDArray[np.float64], q_vehicle: tuple[float, ...], offset_m: float, steps: int
) -> list[VehiclePose4]:
    """Vehicle poses from the pre-grasp to the grasp, the arm held in its grasp posture.

    With the jaw pointing down, the shoulder and elbow move the hand on an arc, not a line, so the
    straight approach along G's Z is the vehicle's: it translates by `offset_m` along G's Z
    (heading unchanged), which moves H exactly along that line.
    """
    x, y, z, yaw = (float(v) for v in q_vehicle)
    back = -offset_m * T_G[:3, 2]
    return [
        (x + (1 - s) * back[0], y + (1 - s) * back[1], z + (1 - s) * back[2], yaw)
        for s in np.linspace(0.0, 1.0, steps + 1)
    ]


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
    prepared: PreparedCloud | None = None,
    arm_start: Mapping[str, float] | None = None,
) -> PlannedGrasp:
    """The whole plan for two clicks: G, the jaw's opening, the IK, the approach checked.

    Args:
        points_world: the scan's cloud (N, 3), world [m].
        T_world_camera: WMC0 (4, 4), the scan camera at scan start; K (3, 3), image_size (w, h) [px].
        p1_uv, p2_uv: the clicks [u, v] [px]; width_m: the slab [m] (None: `grasp.slab_width_m`).
        vehicle_seed: the vehicle's pose now (x, y, z [m], yaw [rad]), the IK's seed.
        ik, kinematics: the robot's solver and kinematics (scratch data: one per thread).
        prepared: the cloud and WMC0 prepared for many plans on one scan (the same plan, faster).
        arm_start: the arm's and the jaw's joints now [rad or m]; given, the plan holds the
            height its swing to the grasp posture clears the cloud from (`staging_vehicle_pose`).

    Raises:
        InvalidInputError: bad clicks. PipelineError: no valid grasp, with the reason (too few
        points, too wide, floor, IK, approach path, no height the arm's swing clears).
    """
    plan = plan_grasp(
        points_world,
        T_world_camera,
        K,
        image_size,
        p1_uv,
        p2_uv,
        grasp,
        width_m=width_m,
        prepared=prepared,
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
    slab = crop_slab(
        points_world,
        T_world_camera,
        K,
        image_size,
        p1_uv,
        p2_uv,
        slab_m,
        points_camera=prepared.points_camera if prepared is not None else None,
    )
    staging = None
    if arm_start is not None:
        speeds = {n: approach.arm_speed_fraction * kinematics.robot.max_speed[n] for n in arm_start}
        goal = {**result.arm_joints, kinematics.robot.jaw_joint: jaw_open}
        staging = staging_vehicle_pose(
            points_world,
            plan.floor,
            path[0],
            arm_start,
            goal,
            speeds,
            kinematics=kinematics,
            floor_clearance_m=grasp.floor_clearance_m,
            approach=approach,
        )
    check_approach(
        points_world,
        slab,
        plan.floor,
        descent_vehicle_poses(staging, path[0]) + path if staging is not None else path,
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
        staging_vehicle=Pose(*staging) if staging is not None else None,
    )


def swing_configurations(
    start: Mapping[str, float], goal: Mapping[str, float], speeds: Mapping[str, float]
) -> list[dict[str, float]]:
    """The joints along a move from `start` to `goal` [rad or m], each joint at its own
    constant `speeds` (the drivers' ramps): they arrive at different times, so the path is
    not the straight line in joint space (a shoulder that arrives first leaves the forearm
    pointing down while the elbow still turns). Sampled every `_SWING_STEP_RAD` of the
    longest travel, both ends included; the joints of `goal` only."""
    delta = {n: float(goal[n]) - float(start[n]) for n in goal}
    longest = max((abs(d) for d in delta.values()), default=0.0)
    if longest == 0.0:
        return [dict(goal)]
    duration = max(abs(d) / max(float(speeds[n]), 1e-9) for n, d in delta.items())
    out = []
    for t in np.linspace(0.0, duration, max(2, math.ceil(longest / _SWING_STEP_RAD) + 1)):
        out.append(
            {
                n: float(goal[n])
                if abs(d) <= speeds[n] * t
                else float(start[n]) + math.copysign(speeds[n] * t, d)
                for n, d in delta.items()
            }
        )
    return out


def staging_vehicle_pose(
    points_world: npt.NDArray[np.float64],
    floor: FloorModel | float,
    pregrasp: VehiclePose4,
    arm_from: Mapping[str, float],
    arm_to: Mapping[str, float],
    speeds: Mapping[str, float],
    *,
    kinematics: RobotKinematics,
    floor_clearance_m: float,
    approach: ApproachSettings,
) -> VehiclePose4:
    """Where the vehicle waits while the arm swings from `arm_from` to `arm_to` (the arm's
    joints and the jaw's, at `speeds`, `swing_configurations`): the pre-grasp pose raised by
    the least multiple of `SWING_RAISE_STEP_M` at which the forearm and the fingers keep
    `link_clearance_m` from every scanned surface (the grasped part's too: the swing must not
    brush the object it is about to take) and clear the floor. An arm that swung at the
    pre-grasp height would sweep the fingers through an object taller than its grasped
    part (an amphora's belly beside its lip), and push it away before the approach.

    Raises:
        PipelineError: no height up to `SWING_RAISE_MAX_M` over the pre-grasp clears it.
    """
    model = floor if isinstance(floor, FloorModel) else FloorModel.level(floor)
    obstacles = _Obstacles(points_world, np.arange(0), model, floor_clearance_m, approach)
    jaw = kinematics.robot.jaw_joint
    pts = np.concatenate(
        [
            link_points(
                kinematics,
                pregrasp,
                {n: v for n, v in q.items() if n != jaw},
                q.get(jaw, float(arm_to.get(jaw, 0.0))),
            )[0]
            for q in swing_configurations(arm_from, arm_to, speeds)
        ]
    )
    over = model.over(pts)
    for k in range(round(SWING_RAISE_MAX_M / SWING_RAISE_STEP_M) + 1):
        dz = k * SWING_RAISE_STEP_M
        if float(over.min()) + dz < 0.5 * floor_clearance_m:
            continue
        if not obstacles.hits(pts + np.array([0.0, 0.0, dz])).any():
            x, y, z, yaw = pregrasp
            return (x, y, z + dz, yaw)
    raise PipelineError(
        "the arm cannot swing to its grasp posture clear of the scanned surfaces from up to "
        f"{100 * SWING_RAISE_MAX_M:.0f} cm over the pre-grasp: choose another part, or move the "
        "arm nearer its grasp posture first"
    )


def descent_vehicle_poses(staging: VehiclePose4, pregrasp: VehiclePose4) -> list[VehiclePose4]:
    """Vehicle poses from `staging` down to (not including) `pregrasp`, every `_DESCENT_STEP_M`,
    the arm held in its grasp posture (checked as the approach is)."""
    gap = float(np.linalg.norm(np.subtract(staging[:3], pregrasp[:3])))
    n = math.ceil(gap / _DESCENT_STEP_M - 1e-9)  # a raise of whole steps, less rounding
    a, b = np.asarray(staging, dtype=np.float64), np.asarray(pregrasp, dtype=np.float64)
    out: list[VehiclePose4] = []
    for i in range(n):
        x, y, z, yaw = (float(v) for v in a + (b - a) * (i / n))
        out.append((x, y, z, yaw))
    return out


_FINGER_NAMES = ("first finger", "second finger", "third finger", "finger")


def link_points(
    kinematics: RobotKinematics, q_vehicle: tuple[float, ...], arm: dict[str, float], jaw_rad: float
) -> tuple[npt.NDArray[np.float64], list[str]]:
    """Sample points (K, 3) on the forearm and the fingers, world [m], and their links' names.

    The forearm is the round geoms of the sweep joint's body, the fingers the geoms of the
    bodies the jaw moves (the MJCF's); the laser housing and the wrist sit above the fingers
    and are left out, as they cannot reach the object before the fingertips do.
    """
    joints = {**arm, kinematics.robot.jaw_joint: jaw_rad}
    q = kinematics.configuration(q_vehicle, joints)
    segments = []
    fingers = 0
    for c, a, b in kinematics.link_capsules_world(q):
        if c.label == "finger":
            fingers += 1
            segments.append((_FINGER_NAMES[min(fingers, len(_FINGER_NAMES)) - 1], a, b))
        elif c.label == "forearm" and c.round:
            segments.append(("forearm", a, b))
    pts, names = [], []
    for name, a, b in segments:
        n = max(2, int(np.linalg.norm(b - a) * _LINK_SAMPLES_PER_M))
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        names += [name] * n
    return np.concatenate(pts), names


def check_approach(
    points_world: npt.NDArray[np.float64],
    slab: npt.NDArray[np.intp],
    floor: FloorModel | float,
    path: list[VehiclePose4],
    arm: dict[str, float],
    jaw_open_rad: float,
    *,
    kinematics: RobotKinematics,
    floor_clearance_m: float,
    approach: ApproachSettings,
) -> None:
    """Raise PipelineError if the forearm or the fingers, along the vehicle's `path`, come near
    the floor or run through scanned surfaces outside the grasp slab (`slab`: its indices).

    `floor`: the floor model (`PreparedCloud.floor`), or a level floor's z [m]. An obstacle is
    what stands more than `floor_clearance_m` over the floor under it, not over one height:
    on a sloping, rippled seabed the floor's own bumps are floor."""
    model = floor if isinstance(floor, FloorModel) else FloorModel.level(floor)
    obstacles = _Obstacles(points_world, slab, model, floor_clearance_m, approach)
    posed: tuple[npt.NDArray[np.float64], list[str], VehiclePose4] | None = None
    for k, q_vehicle in enumerate(path):
        if posed is not None and q_vehicle[3] == posed[2][3]:
            # The vehicle only translates (its heading held, as along the approach): the links
            # go with it rigidly, so they are posed once and shifted.
            pts = posed[0] + np.subtract(q_vehicle[:3], posed[2][:3])
            names = posed[1]
        else:
            pts, names = link_points(kinematics, q_vehicle, arm, jaw_open_rad)
            posed = (pts, names, q_vehicle)
        low = float(model.over(pts).min())
        if low < 0.5 * floor_clearance_m:
            raise PipelineError(
                f"the approach puts the jaw {1e3 * -low:.0f} mm below the floor"
                if low < 0
                else "the approach brings the jaw within a few millimetres of the floor"
            )
        hits = obstacles.hits(pts)
        if np.any(hits > 0):
            first = int(np.flatnonzero(hits > 0)[0])
            height = 1e3 * float(model.over(pts[first : first + 1])[0])
            raise PipelineError(
                f"the approach path runs the {names[first]} through {int(hits.sum())} scanned points "
                f"outside the grasp slab, {height:.0f} mm over the floor, "
                f"{100 * k // max(len(path) - 1, 1)} % of the way down (another part of the object "
                "or a rock): choose another part or widen the slab"
            )


class _Obstacles:
    """The scanned surfaces standing on the floor that the links keep clear of: the cloud's
    points (but `exclude`, indices) more than `floor_clearance_m` over the floor model under
    them (on a sloping, rippled seabed the floor's own bumps are floor), and of those only
    the surfaces: lone points (noise, a glint) and thin sparse ones (an urchin's spines, weed),
    which the fingers push aside, are not (at least `obstacle_min_neighbours` other points
    within `obstacle_radius_m`, as `remove_outliers`). Which points are surface is decided only
    for those the links come near, once, from the same tree."""

    def __init__(
        self,
        points_world: npt.NDArray[np.float64],
        exclude: npt.NDArray[np.intp],
        model: FloorModel,
        floor_clearance_m: float,
        approach: ApproachSettings,
    ) -> None:
        others = np.ones(len(points_world), dtype=bool)
        others[exclude] = False
        finite = np.isfinite(points_world).all(axis=1)
        others &= finite
        others[finite] &= model.over(points_world[finite]) > floor_clearance_m
        self.points = points_world[others]
        self._tree = cKDTree(self.points) if len(self.points) else None
        self._approach = approach
        # 1: a surface point, 0: not, -1: not asked yet.
        self._surface = np.full(
            len(self.points), -1 if approach.obstacle_min_neighbours > 0 else 1, np.int8
        )

    def hits(self, pts: npt.NDArray[np.float64]) -> npt.NDArray[np.intp]:
        """(K,) how many surface points are within `link_clearance_m` of each of the (K, 3)
        link points, world [m]."""
        out = np.zeros(len(pts), np.intp)
        if self._tree is None:
            return out
        near = self._tree.query_ball_point(pts, self._approach.link_clearance_m)
        sizes = np.fromiter((len(n) for n in near), np.intp, len(near))
        if not sizes.any():
            return out
        flat = np.concatenate([n for n in near if n]).astype(np.intp)
        ask = np.unique(flat[self._surface[flat] < 0])
        if len(ask):
            counts = self._tree.query_ball_point(
                self.points[ask], self._approach.obstacle_radius_m, return_length=True
            )
            self._surface[ask] = counts - 1 >= self._approach.obstacle_min_neighbours
        np.add.at(out, np.repeat(np.arange(len(pts)), sizes), self._surface[flat])
        return out

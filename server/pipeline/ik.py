"""Vehicle-arm inverse kinematics (paper section V-C, eqs. 3-6): put the hand frame H on a grasp frame G.

The chain is the vehicle (x, y, z, yaw) and the robot package's arm joints (the ARM 5E's
four: 8 DOF) of its description, loaded by pinocchio; the jaw and its mimic fingers do not move
H and stay out of the task. The solver is the paper's iterative inverse Jacobian on the hand frame
(eq. 6), with the damped least-squares inverse in place of the plain pseudo-inverse:

    dq = e_j + J_r# (lambda_x e_r - J_r e_j),    J_r# = J_r^T (J_r J_r^T + mu^2 I)^-1

which equals J_r# lambda_x e_r + (I - J_r# J_r) e_j, the null-space projection of eq. 6, in
one 6x6 Cholesky solve. J_H is pinocchio's LOCAL frame Jacobian of H, which is the paper's
EW_H^-1 J_E (eq. 5); J_r = Sc J_H keeps the rows of the constrained task DOF; the task
error e = log6(HMG) is the twist that takes H onto G, in H's axes. The secondary task
e_j = lambda_j (q_e - q) pulls the arm towards the package's equilibrium posture and, as the
ARM 5E controller did, pushes joints out of the outer 10 % of their range; it fades out near the
solution so the last steps stay Newton steps. Joint limits hold in every iterate (a joint
that would pass one stops on it and the others re-solve the task), the vehicle origin stays
`min_altitude_m` over the floor, and the iteration starts from the best of a few warm starts
(the vehicle yawed and placed so that H sits on G with the arm in a seed posture, the
equilibrium first), moving to the next when it stalls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg import lapack

from server.errors import InvalidInputError
from server.pipeline.transforms import wrap_angle
from server.settings import Settings, setting

if TYPE_CHECKING:
    from server.robot.package import RobotConfig

__all__ = [
    "TASK_DOF",
    "VEHICLE_DOF_NAMES",
    "IKConfig",
    "IKResult",
    "VehicleArmIK",
]

# Task components in the hand frame H, in the order of the rows of J_H and log6: translation
# along x, y, z, then rotation about x, y, z. `IKConfig.free_dof` names the rows Sc removes.
TASK_DOF: tuple[str, ...] = ("x", "y", "z", "rx", "ry", "rz")
VEHICLE_DOF_NAMES: tuple[str, ...] = ("x", "y", "z", "yaw")
_NV = len(VEHICLE_DOF_NAMES)  # the vehicle's joints come first in pinocchio's q and v

# Candidate arm postures for the warm start besides the equilibrium, on a grid over each
# joint's range: the base joint stays at its equilibrium (on a vehicle-arm its axis is
# parallel to the vehicle's yaw axis, so the yaw does its work in the start), the others
# take `_SEED_STEPS` values from 10 % to 90 % of their range (the wrist rotation 7 values
# over 94 % of it), covering the pitch of the links and the roll of the wrist.
_SEED_STEPS = (3, 4, 4)
_SEED_WRIST_STEPS = 7


class _SeedRanking(NamedTuple):
    order: list[int]  # seed indices, best warm start first
    cost: list[float]  # their start errors [m + rad]
    yaw: list[float]  # their aligned vehicle yaws [rad]


@dataclass(frozen=True)
class IKConfig(Settings):
    """Settings of the vehicle-arm IK (the `[ik]` TOML table).

    Sc (`free_dof`): all six DOF of H relative to G are constrained by default. The grasp
    frame comes from the operator's two clicks, and none of its DOF is free for this jaw:
    rotation about Z turns the closing direction away from the clicked antipodal points;
    rotation about Y (the closing axis) tilts the approach in the fingers' plane and rotation
    about X tilts it sideways, either way the fingertips no longer straddle the object where
    the operator chose and may dig into the floor; translation along Y puts one finger on the
    object before the other and pushes it, along X moves the grasp off the clicked slab (an
    amphora handle or neck is chosen on purpose), and along Z changes the grasp depth that
    `plan_grasp` checked against the floor. The robot needs no grasp redundancy to reach
    either: the vehicle's x, y, z reach any position and the 8-DOF chain already has two
    redundant DOF for the secondary task. Freeing a DOF (e.g. ("ry",) for a cylinder lying
    along X, or ("y",) for a compliant jaw) is unbounded in the solve; callers check the
    answer's errors against their own bounds.

    Attributes:
        free_dof: task DOF removed by Sc, names from TASK_DOF, in the hand frame.
        posture_gain: lambda_j of e_j = lambda_j (q_e - q) [1/iteration].
        limit_zone_fraction: joints within this fraction of their range from a limit are
            pushed back out (ARM 5E: 0.1).
        limit_gain: gain of that push [1/iteration].
        task_gain: lambda_x of the task error [1/iteration]; 1 is a full Newton step.
        damping: mu_0^2, the damping always added to J J^T [m^2 or rad^2].
        error_damping: weight w of the error-dependent damping mu^2 = mu_0^2 + w |e|^2
            (large far from the target, vanishing near it, so convergence stays quadratic).
        secondary_fade_error: below this task error |e| the secondary task is scaled by
            |e| / secondary_fade_error. A null-space step of size |dq| moves the task by
            O(|dq|^2), which would otherwise hold the error near 1e-5 while e_j cannot be
            met; fading it keeps the final iterations quadratic [m or rad].
        max_step: largest change of any joint in one iteration [m or rad].
        min_altitude_m: lowest height of the vehicle origin over the floor [m].
        max_iterations: iteration budget of one solve, over all warm starts.
        restart_iterations: iterations from one warm start before trying the next.
        stall_iterations: ... or after this many iterations in a row that did not halve the
            squared task error.
        position_tolerance_m: converged when the constrained position error is below [m].
        orientation_tolerance_rad: ... and the constrained orientation error below [rad].
        symmetric_jaw: the two-finger jaw grasps the same way turned by pi about its Z;
            when a preferred vehicle heading is given, the solver may reach G turned by pi
            if that keeps the vehicle's heading closer (reported as `IKResult.flipped`).
    """

    SECTION = "ik"
    # Built by the pipeline's callers too: errors name the class's field and are invalid
    # input (the config loader prefixes them with the table).
    KEY_FORMAT = "IKConfig.{name}"
    ERROR = InvalidInputError

    free_dof: tuple[str, ...] = setting((), choices=TASK_DOF)
    posture_gain: float = setting(0.1, unit="1/iteration", ge=0.0, le=1.0)
    limit_zone_fraction: float = setting(0.1, ge=0.0, lt=0.5)
    limit_gain: float = setting(0.5, unit="1/iteration", ge=0.0, le=1.0)
    task_gain: float = setting(1.0, unit="1/iteration", gt=0.0, le=1.0)
    damping: float = setting(1e-9, unit="m^2 or rad^2", gt=0.0, le=1.0)
    error_damping: float = setting(1e-2, ge=0.0, le=10.0)
    max_step: float = setting(0.5, unit="m or rad", gt=0.0, le=10.0)
    secondary_fade_error: float = setting(0.01, unit="m or rad", gt=0.0, le=1.0)
    min_altitude_m: float = setting(0.6, unit="m", ge=0.0)
    max_iterations: int = setting(60, ge=1, le=100_000, integer=True)
    # At most max_iterations, and stall_iterations at most this (check()).
    restart_iterations: int = setting(20, ge=1, integer=True)
    stall_iterations: int = setting(4, ge=1, integer=True)
    position_tolerance_m: float = setting(1e-5, unit="m", gt=0.0, le=0.1)
    orientation_tolerance_rad: float = setting(1e-4, unit="rad", gt=0.0, le=0.5)
    symmetric_jaw: bool = True

    def check(self) -> None:
        # Sc must leave at least one DOF constrained, and names each freed one once.
        if len(set(self.free_dof)) != len(self.free_dof) or len(self.free_dof) >= len(TASK_DOF):
            self.invalid(
                "free_dof",
                f"must be distinct names from {', '.join(TASK_DOF)}, at most {len(TASK_DOF) - 1}",
            )
        if self.restart_iterations > self.max_iterations:
            self.invalid(
                "restart_iterations", f"must be at most max_iterations ({self.max_iterations})"
            )
        if self.stall_iterations > self.restart_iterations:
            self.invalid(
                "stall_iterations",
                f"must be at most restart_iterations ({self.restart_iterations})",
            )


@dataclass(frozen=True)
class IKResult:
    """One IK answer. Errors are of the whole pose, freed DOF included, at the answer.

    `converged` says the constrained DOF met the tolerances; when False the answer is the
    closest the solver got (finite, within limits) and must not be executed.
    """

    q_vehicle: tuple[float, float, float, float]  # x, y, z [m], yaw [rad, (-pi, pi]], world
    arm_joints: dict[str, float]  # the robot's arm joints [rad or m]
    converged: bool
    position_error_m: float  # |p_G - p_H| [m]
    orientation_error_rad: float  # angle of R_H^T R_G [rad]
    iterations: int  # iterations over all warm starts
    T_world_hand: npt.NDArray[np.float64] = field(repr=False)  # (4, 4) H at the answer
    flipped: bool = False  # H reached G turned by pi about G's Z (symmetric jaw)


class VehicleArmIK:
    """The IK solver: a fixed pinocchio `model`, its scratch `data` and preallocated arrays.

    Not thread-safe (the scratch data is shared): give each thread its own instance.
    """

    def __init__(
        self,
        model: pin.Model,
        config: IKConfig | None = None,
        *,
        arm_joints: tuple[str, ...],
        equilibrium: Mapping[str, float],
        hand_frame: str = "hand",
        wrist_rotate_joint: str = "",
    ) -> None:
        """Args:
        model: pinocchio's model of the robot's description.
        config: the solver's settings.
        arm_joints: the arm's joints in chain order (the robot package's `arm_joints`).
        equilibrium: q_e, the preferred value of each arm joint [rad or m].
        hand_frame: the frame put on G (the package's hand site).
        wrist_rotate_joint: the joint turning the jaw about its approach ("" if none).
        """
        self.model = model
        self.data = model.createData()
        self.config = config if config is not None else IKConfig()
        self.arm_joints = tuple(arm_joints)
        cfg = self.config
        if not model.existFrame(hand_frame):
            raise InvalidInputError(f"robot model has no frame '{hand_frame}'")
        self.hand_frame = hand_frame
        self._fid = model.getFrameId(hand_frame)
        n = self._n = _NV + len(self.arm_joints)
        self._all, self._arm = slice(0, n), slice(_NV, n)  # what moves in `solve`, `solve_arm`
        # The task joints must be the first n of q and v (vehicle joints, then the arm).
        arm_idx = []
        for name in self.arm_joints:
            if not model.existJointName(name):
                raise InvalidInputError(f"robot model has no joint '{name}'")
            jid = model.getJointId(name)
            arm_idx.append((model.idx_qs[jid], model.idx_vs[jid]))
        if arm_idx != [(_NV + i, _NV + i) for i in range(len(self.arm_joints))]:
            raise InvalidInputError(
                f"robot model must order q as x, y, z, yaw, {', '.join(self.arm_joints)}; "
                f"got (q, v) indices {arm_idx}"
            )
        self._q0 = pin.neutral(model)  # jaw joints stay at 0: they do not move H
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        lo[_NV:] = model.lowerPositionLimit[_NV:n]
        hi[_NV:] = model.upperPositionLimit[_NV:n]
        self._lower, self._upper = lo.copy(), hi.copy()
        missing = [j for j in self.arm_joints if j not in equilibrium]
        if missing:
            raise InvalidInputError(f"the IK's equilibrium posture lacks {missing}")
        qe = np.zeros(n)
        qe[_NV:] = [float(equilibrium[j]) for j in self.arm_joints]
        if np.any(qe[_NV:] < lo[_NV:]) or np.any(qe[_NV:] > hi[_NV:]):
            raise InvalidInputError(
                f"the IK's equilibrium posture {dict(equilibrium)} is outside the joint limits "
                f"{list(zip(lo[_NV:].tolist(), hi[_NV:].tolist(), strict=True))}"
            )
        self._wrist = (
            self.arm_joints.index(wrist_rotate_joint)
            if wrist_rotate_joint in self.arm_joints
            else None
        )
        self._qe = qe
        # e_j = w (q_e - q) + limit_gain (clip(q, zone) - q), regrouped to save array operations
        # as posture_target + limit_weight clip(q, zone) - ej_gain q. It acts on the arm only:
        # the vehicle has neither a preferred pose nor limit zones, its weights are 0.
        w_posture = np.zeros(n)
        w_posture[_NV:] = cfg.posture_gain
        self._limit_weight = np.zeros(n)
        self._limit_weight[_NV:] = cfg.limit_gain
        self._posture_target = w_posture * qe
        self._ej_gain = w_posture + self._limit_weight
        zone = cfg.limit_zone_fraction * (hi[_NV:] - lo[_NV:])
        self._zone_lo = np.full(n, -np.inf)
        self._zone_hi = np.full(n, np.inf)
        self._zone_lo[_NV:] = lo[_NV:] + zone
        self._zone_hi[_NV:] = hi[_NV:] - zone
        self._rows = np.array([i for i, d in enumerate(TASK_DOF) if d not in cfg.free_dof])
        self._all_rows = len(self._rows) == 6
        self._eye = np.eye(len(self._rows))
        # (6, 2): squared task errors -> constrained position and rotation parts.
        self._split = np.zeros((6, 2))
        self._split[self._rows[self._rows < 3], 0] = 1.0
        self._split[self._rows[self._rows >= 3], 1] = 1.0
        self._tol_p2 = cfg.position_tolerance_m**2
        self._tol_r2 = cfg.orientation_tolerance_rad**2
        self._seeds, T_vehicle_hand = self._seed_postures()
        self._R_vehicle_hand = np.ascontiguousarray(T_vehicle_hand[:, :3, :3])  # (S, 3, 3)
        self._t_vehicle_hand = T_vehicle_hand[:, :3, 3].tolist()  # S x (x, y, z) [m]
        self._z_vehicle_hand = T_vehicle_hand[:, 2, 3].copy()  # (S,)
        self._seed_penalty = 0.05 * np.linalg.norm(self._seeds - self._seeds[0], axis=1)  # (S,)

    @classmethod
    def from_robot(cls, robot: RobotConfig, config: IKConfig | None = None) -> VehicleArmIK:
        """The solver for a robot package (its description, arm joints and equilibrium)."""
        return cls(
            pin.buildModelFromMJCF(str(robot.description_path)),
            config,
            arm_joints=robot.arm_joints,
            equilibrium=robot.postures.equilibrium,
            hand_frame=robot.sites.hand,
            wrist_rotate_joint=robot.wrist_rotate_joint,
        )

    def _seed_postures(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Arm postures for warm starts (equilibrium first) and H in the vehicle frame at each."""
        qe = self._qe[_NV:]
        lo, hi = self._lower[_NV:], self._upper[_NV:]
        span = np.where(np.isfinite(hi - lo), hi - lo, 2.0 * math.pi)
        mid = np.where(np.isfinite(hi - lo), 0.5 * (lo + hi), 0.0)
        axes: list[npt.NDArray[np.float64]] = []
        for i in range(len(qe)):
            if i == 0 and len(qe) > 2:
                axes.append(qe[:1])
            elif i == self._wrist:
                axes.append(mid[i] + span[i] * np.linspace(-0.47, 0.47, _SEED_WRIST_STEPS))
            else:
                steps = _SEED_STEPS[min(len(axes) - 1, len(_SEED_STEPS) - 1)] if axes else 3
                axes.append(lo[i] + span[i] * np.linspace(0.1, 0.9, steps))
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(qe))
        arm = np.clip(np.vstack([qe, grid]), lo, hi)  # (S, n_arm)
        T = np.empty((len(arm), 4, 4))
        q = self._q0.copy()
        for i, a in enumerate(arm):
            q[_NV : self._n] = a
            pin.framesForwardKinematics(self.model, self.data, q)
            T[i] = self.data.oMf[self._fid].homogeneous
        return arm, T

    def _rank_seeds(
        self, R_wg: npt.NDArray[np.float64], p_wg: npt.NDArray[np.float64], z_min: float
    ) -> _SeedRanking:
        """The seed postures ranked by how close their warm start puts H to G, best first.

        For a seed posture the vehicle yaw that best aligns H with G is atan2(b, a), with
        a = M00 + M11, b = M01 - M10 and M = R_vh R_wg^T, since trace(Rz(yaw) M) =
        a cos(yaw) + b sin(yaw) + M22; the angle left is arccos((hypot(a, b) + M22 - 1) / 2).
        """
        M = self._R_vehicle_hand @ R_wg.T  # (S, 3, 3)
        a = M[:, 0, 0] + M[:, 1, 1]
        b = M[:, 0, 1] - M[:, 1, 0]
        angle = np.arccos(np.clip((np.hypot(a, b) + M[:, 2, 2] - 1.0) * 0.5, -1.0, 1.0))
        # Start error [m + rad]: the orientation left and the height lost to the floor limit;
        # the equilibrium goes first when it is about as good (the secondary task prefers it).
        cost = angle + np.maximum(z_min - (p_wg[2] - self._z_vehicle_hand), 0.0)
        order = np.argsort(cost + self._seed_penalty, kind="stable")
        return _SeedRanking(order.tolist(), cost[order].tolist(), np.arctan2(b, a)[order].tolist())

    def _warm_start(
        self, ranking: _SeedRanking, k: int, p_wg: npt.NDArray[np.float64], z_min: float
    ) -> npt.NDArray[np.float64]:
        """(n,) start configuration of the k-th ranked seed: its yaw, H's origin on G's."""
        i, yaw = ranking.order[k], ranking.yaw[k]
        c, s = math.cos(yaw), math.sin(yaw)
        tx, ty, tz = self._t_vehicle_hand[i]
        q = np.empty(self._n)
        q[0] = p_wg[0] - (c * tx - s * ty)
        q[1] = p_wg[1] - (s * tx + c * ty)
        q[2] = max(p_wg[2] - tz, z_min)
        q[3] = yaw
        q[_NV:] = self._seeds[i]
        return q

    def solve(
        self,
        T_world_target: npt.ArrayLike,
        floor_z_m: float,
        *,
        q_vehicle_seed: npt.ArrayLike | None = None,
        arm_seed_rad: Mapping[str, float] | None = None,
    ) -> IKResult:
        """Vehicle pose and arm joints that put the hand frame H on the target (eq. 6).

        Args:
            T_world_target: (4, 4) pose of the grasp frame G in the world [m].
            floor_z_m: floor height under the target [m], world z; the vehicle origin is kept
                at least `config.min_altitude_m` above it.
            q_vehicle_seed: (x, y, z [m], yaw [rad]) to start from, e.g. the current vehicle
                pose when re-solving during an execution; its yaw is also the preferred
                heading for `config.symmetric_jaw`.
            arm_seed_rad: arm joints [rad] to start from with `q_vehicle_seed` (default: the
                equilibrium posture).

        Returns:
            IKResult; `converged` False (never an exception) when the target is not reached.
        """
        T = self._target(T_world_target)
        R_wg = T[:3, :3]
        if not math.isfinite(floor_z_m):
            raise InvalidInputError(f"floor_z_m must be finite, got {floor_z_m}")
        cfg = self.config
        lo = self._lower.copy()
        lo[2] = floor_z_m + cfg.min_altitude_m
        hi = self._upper

        explicit = None
        if q_vehicle_seed is not None:
            qv = np.asarray(q_vehicle_seed, dtype=np.float64).reshape(-1)
            if qv.shape != (4,) or not np.all(np.isfinite(qv)):
                raise InvalidInputError(
                    f"q_vehicle_seed must be 4 finite numbers (x, y, z, yaw), got {qv.tolist()}"
                )
            explicit = np.empty(self._n)
            explicit[:_NV] = qv
            explicit[_NV:] = self._qe[_NV:]
            for i, name in enumerate(self.arm_joints):
                if arm_seed_rad is not None and name in arm_seed_rad:
                    explicit[_NV + i] = float(arm_seed_rad[name])
            explicit = np.clip(explicit, lo, hi)

        p_wg = T[:3, 3].copy()
        z_min = float(lo[2])
        flipped = False
        ranking = self._rank_seeds(R_wg, p_wg, z_min)
        if cfg.symmetric_jaw and explicit is not None:
            R_flip = R_wg * np.array([-1.0, -1.0, 1.0])  # G turned by pi about its own Z
            ranking_f = self._rank_seeds(R_flip, p_wg, z_min)
            heading = float(explicit[3])
            if _angle_diff(ranking_f.yaw[0], heading) < _angle_diff(ranking.yaw[0], heading):
                flipped, R_wg, ranking = True, R_flip, ranking_f
        oMG = pin.SE3(R_wg.copy(), p_wg)
        explicit_first = False
        if explicit is not None:
            # The given seed goes first when it is closer than the computed one (re-solving
            # for the same G from the current pose), else second.
            q = self._q0.copy()
            q[: self._n] = explicit
            pin.framesForwardKinematics(self.model, self.data, q)
            e = pin.log6(self.data.oMf[self._fid].actInv(oMG)).vector
            explicit_first = float(np.linalg.norm(e[:3]) + np.linalg.norm(e[3:])) < ranking.cost[0]

        def starts() -> Iterator[npt.NDArray[np.float64]]:
            if explicit is not None and explicit_first:
                yield explicit
            for k in range(len(ranking.order)):
                yield self._warm_start(ranking, k, p_wg, z_min)
                if k == 0 and explicit is not None and not explicit_first:
                    yield explicit

        return self._iterate(oMG, starts(), lo, hi, flipped)

    def solve_arm(
        self,
        T_world_target: npt.ArrayLike,
        q_vehicle: npt.ArrayLike,
        *,
        arm_seed_rad: Mapping[str, float] | None = None,
        rotation_weight: float = 1.0,
    ) -> IKResult:
        """Arm joints that put H on the target with the vehicle held at `q_vehicle`.

        The same iteration as `solve` on the four arm joints only (e.g. for waypoints while
        the vehicle keeps station). Four joints do not cover six task DOF: with the jaw's
        pitch fixed, the shoulder and elbow move the hand on an arc, so most poses, a straight
        vertical line among them, are out of reach for a fixed vehicle; those come back
        with `converged` False and the least-squares best the arm can do.

        Args:
            T_world_target: (4, 4) pose of G in the world [m].
            q_vehicle: (x, y, z [m], yaw [rad]) of the vehicle, held.
            arm_seed_rad: arm joints [rad] to start from (default: the equilibrium).
            rotation_weight: the orientation error's weight against the position's [m/rad]
                where the arm cannot zero both (1: a milliradian counts as a millimetre);
                below 1 the best the arm can do puts H nearer G's origin at the cost of
                its orientation (a drift correction, which the jaw's tolerance of a few
                degrees absorbs).

        Returns:
            IKResult with `q_vehicle` as given (yaw wrapped).
        """
        if not rotation_weight > 0.0:
            raise InvalidInputError(f"rotation_weight must be > 0, got {rotation_weight}")
        T = self._target(T_world_target)
        qv = np.asarray(q_vehicle, dtype=np.float64).reshape(-1)
        if qv.shape != (4,) or not np.all(np.isfinite(qv)):
            raise InvalidInputError(
                f"q_vehicle must be 4 finite numbers (x, y, z, yaw), got {qv.tolist()}"
            )
        lo, hi = self._lower, self._upper
        oMG = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        seed = self._qe.copy()
        seed[:_NV] = qv
        first = seed.copy()
        if arm_seed_rad is not None:
            for i, name in enumerate(self.arm_joints):
                if name in arm_seed_rad:
                    first[_NV + i] = float(arm_seed_rad[name])
            first[_NV:] = np.clip(first[_NV:], lo[_NV:], hi[_NV:])
        # Then the seed postures, nearest first by the pose they give H with this vehicle pose.
        c, s = math.cos(qv[3]), math.sin(qv[3])
        R_wv = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        M = (R_wv @ self._R_vehicle_hand) @ T[:3, :3].T  # (S, 3, 3)
        angle = np.arccos(np.clip((np.trace(M, axis1=1, axis2=2) - 1.0) * 0.5, -1.0, 1.0))
        p_h = np.asarray(self._t_vehicle_hand) @ R_wv.T + qv[:3]
        order = np.argsort(angle + np.linalg.norm(p_h - T[:3, 3], axis=1), kind="stable")

        def starts() -> Iterator[npt.NDArray[np.float64]]:
            yield first
            for i in order.tolist():
                start = seed.copy()
                start[_NV:] = self._seeds[i]
                yield start

        return self._iterate(oMG, starts(), lo, hi, False, self._arm, rotation_weight)

    def _target(self, T_world_target: npt.ArrayLike) -> npt.NDArray[np.float64]:
        T = np.asarray(T_world_target, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidInputError(
                f"T_world_target must be a finite (4, 4) transform, got shape {T.shape}"
            )
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0.0:
            raise InvalidInputError("T_world_target's rotation part must be a rotation matrix")
        return T

    def _iterate(
        self,
        oMG: pin.SE3,
        starts: Iterator[npt.NDArray[np.float64]],
        lo: npt.NDArray[np.float64],
        hi: npt.NDArray[np.float64],
        flipped: bool,
        cols: slice | None = None,
        rotation_weight: float = 1.0,
    ) -> IKResult:
        """Eq. 6 from each start in turn until converged; `cols` are the joints that move
        (default: the vehicle and the arm); the task's rotation rows (and their share of the
        cost the best unconverged iterate is kept by) weighted by `rotation_weight`."""
        if cols is None:
            cols = self._all
        cfg = self.config
        model, data, fid = self.model, self.data, self._fid
        rows, all_rows, eye = self._rows, self._all_rows, self._eye
        split = self._split
        tol_p2, tol_r2 = self._tol_p2, self._tol_r2
        fade2 = cfg.secondary_fade_error**2
        stall_iterations = cfg.stall_iterations
        zone_lo, zone_hi = self._zone_lo[cols], self._zone_hi[cols]
        gain, mu0, w_err, max_step = cfg.task_gain, cfg.damping, cfg.error_damping, cfg.max_step
        posture_target, limit_weight, ej_gain = (
            self._posture_target[cols],
            self._limit_weight[cols],
            self._ej_gain[cols],
        )
        lo, hi = lo[cols], hi[cols]
        log6, dposv, LOCAL = pin.log6, lapack.dposv, pin.LOCAL
        joint_jacobians, frame_placements, frame_jacobian = (
            pin.computeJointJacobians,
            pin.updateFramePlacements,
            pin.getFrameJacobian,
        )
        oMf = data.oMf
        weighted = rotation_weight != 1.0
        wr2 = rotation_weight**2
        row_weight = np.array([1.0, 1.0, 1.0] + [rotation_weight] * 3)

        q = self._q0.copy()
        q8 = q[: self._n]  # view: the task joints
        qc = q8[cols]  # view: those that move
        best_q, best_cost = None, math.inf
        iterations = 0
        converged = False
        for start in starts:
            q8[:] = start
            start_best, stalled = math.inf, 0
            for _ in range(cfg.restart_iterations):
                joint_jacobians(model, data, q)  # forward kinematics and all joint Jacobians
                frame_placements(model, data)
                J = frame_jacobian(model, data, fid, LOCAL)[:, cols]  # (6, n) J_H, H frame (eq. 5)
                e = log6(oMf[fid].actInv(oMG)).vector  # (6,) twist H -> G, H frame
                ep2, er2 = ((e * e) @ split).tolist()  # constrained |position|^2, |rotation|^2
                if ep2 < tol_p2 and er2 < tol_r2:
                    converged = True
                    break
                cost = ep2 + wr2 * er2
                if cost < best_cost:
                    best_cost, best_q = cost, q8.copy()
                # Newton steps at least halve |e|^2 once they work; a start that has not for a
                # few iterations is stuck (at limits, in a local minimum): try the next one.
                if cost < 0.5 * start_best:
                    start_best, stalled = cost, 0
                else:
                    stalled += 1
                    if stalled > stall_iterations:
                        break
                if weighted:
                    J, e = J * row_weight[:, None], e * row_weight
                if not all_rows:
                    J, e = J[rows], e[rows]
                # e_j: posture towards q_e, plus the push out of the limit zones; it fades out
                # with the task error (see IKConfig.secondary_fade_error).
                ej = posture_target + limit_weight * qc.clip(zone_lo, zone_hi) - ej_gain * qc
                if cost < fade2:
                    ej *= math.sqrt(cost / fade2)
                mu2 = mu0 + w_err * cost
                dq = _dls_step(J, gain * e, ej, eye, mu2, dposv)
                q_new = qc + dq
                out = (q_new < lo) | (q_new > hi)
                if out.any():
                    # Active set: joints that would pass a limit stop on it, and the others
                    # re-solve the task without them (at most a few passes).
                    for _pass in range(3):
                        q_clamped = np.minimum(np.maximum(q_new, lo), hi)
                        free = ~out
                        if not free.any():
                            q_new = q_clamped
                            break
                        fixed_dq = q_clamped - qc
                        fixed_dq[free] = 0.0
                        Jf = J[:, free]
                        dq_f = _dls_step(Jf, gain * e - J @ fixed_dq, ej[free], eye, mu2, dposv)
                        q_new = qc + fixed_dq
                        q_new[free] += dq_f
                        more = ((q_new < lo) | (q_new > hi)) & free
                        if not more.any():
                            break
                        out |= more
                    q_new = np.minimum(np.maximum(q_new, lo), hi)
                    dq = q_new - qc
                step = float(np.abs(dq).max())
                if step > max_step:
                    dq *= max_step / step
                qc += dq
                iterations += 1
                if iterations >= cfg.max_iterations:
                    break
            if converged or iterations >= cfg.max_iterations:
                break
        if not converged and best_q is not None:
            q8[:] = best_q
        return self._result(q, oMG, converged, iterations, flipped)

    def _result(
        self,
        q: npt.NDArray[np.float64],
        oMG: pin.SE3,
        converged: bool,
        iterations: int,
        flipped: bool,
    ) -> IKResult:
        pin.framesForwardKinematics(self.model, self.data, q)
        oMH = self.data.oMf[self._fid]
        HMG = oMH.actInv(oMG)
        return IKResult(
            q_vehicle=(float(q[0]), float(q[1]), float(q[2]), wrap_angle(float(q[3]))),
            arm_joints={name: float(q[_NV + i]) for i, name in enumerate(self.arm_joints)},
            converged=converged,
            position_error_m=float(np.linalg.norm(HMG.translation)),
            orientation_error_rad=float(np.linalg.norm(pin.log3(HMG.rotation))),
            iterations=iterations,
            T_world_hand=oMH.homogeneous.copy(),
            flipped=flipped,
        )


def _dls_step(
    J: npt.NDArray[np.float64],
    e: npt.NDArray[np.float64],
    ej: npt.NDArray[np.float64],
    eye: npt.NDArray[np.float64],
    mu2: float,
    dposv: Callable[..., tuple[Any, Any, int]],
) -> npt.NDArray[np.float64]:
    """dq = e_j + J^T (J J^T + mu^2 I)^-1 (e - J e_j): eq. 6 with a damped inverse, one solve.

    With fewer joints n than task rows k (the arm alone) the same step is solved as the
    n x n system (J^T J + mu^2 I) dq = J^T e + mu^2 e_j, which is better conditioned there.
    """
    k, n = J.shape
    if n < k:
        A = J.T @ J  # (n, n)
        A.flat[:: n + 1] += mu2
        _, dq, info = dposv(A, J.T @ e + mu2 * ej, overwrite_a=1)
        if info != 0:
            dq = np.linalg.lstsq(J, e, rcond=None)[0]
        return dq
    A = J @ J.T + mu2 * eye  # (k, k), symmetric positive definite for mu2 > 0
    b = e - J @ ej
    _, x, info = dposv(A, b, overwrite_a=1, overwrite_b=0)
    if info != 0:  # not positive definite in floating point: fall back to least squares
        x = np.linalg.lstsq(J @ J.T + mu2 * eye, b, rcond=None)[0]
    return ej + J.T @ x


def _angle_diff(a: float, b: float) -> float:
    """|a - b| wrapped to [0, pi] [rad]."""
    return abs(wrap_angle(a - b))

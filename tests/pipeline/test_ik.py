"""Tests of the vehicle-arm IK: answers are checked by MuJoCo's own forward kinematics of the MJCF."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation

from server.cameras.config import CameraConfig
from server.config import load_config
from server.errors import InvalidInputError
from server.pipeline.ik import IKConfig, IKResult, VehicleArmIK
from server.pipeline.transforms import make_transform, rot_z

ROBOT = load_config().robot
ROBOT_XML = ROBOT.description_path
IK_ARM_JOINTS = ROBOT.arm_joints
VEHICLE_JOINTS = ("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")
FLOOR_Z_M = 0.0
# The hand pointing straight down, closing along world -y: what plan_grasp gives for a
# camera looking down with p1 -> p2 along the image rows.
R_DOWN = np.diag([1.0, -1.0, -1.0])


class MujocoFK:
    """Hand and camera poses from MuJoCo's forward kinematics of the robot MJCF."""

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.adr = {
            name: m.joint(name).qposadr[0]
            for name in (*VEHICLE_JOINTS, *IK_ARM_JOINTS, "JawOpening", "JawMimic")
        }
        self.range = {name: m.joint(name).range.copy() for name in IK_ARM_JOINTS}

    def set(
        self, q_vehicle: npt.ArrayLike, arm: dict[str, float], jaw_opening: float = 0.0
    ) -> None:
        self.data.qpos[:] = 0.0
        for name, value in zip(VEHICLE_JOINTS, q_vehicle, strict=True):
            self.data.qpos[self.adr[name]] = value
        for name, value in arm.items():
            self.data.qpos[self.adr[name]] = value
        self.data.qpos[self.adr["JawOpening"]] = jaw_opening
        self.data.qpos[self.adr["JawMimic"]] = jaw_opening  # the equality's mirror
        mujoco.mj_kinematics(self.model, self.data)

    def site(self, name: str) -> npt.NDArray[np.float64]:
        site = self.data.site(name)
        return make_transform(site.xmat.reshape(3, 3), site.xpos)

    def hand_of(self, result: IKResult, jaw_opening: float = 0.0) -> npt.NDArray[np.float64]:
        self.set(result.q_vehicle, result.arm_joints, jaw_opening)
        return self.site("hand")


@pytest.fixture(scope="module")
def fk() -> MujocoFK:
    return MujocoFK()


@pytest.fixture(scope="module")
def ik() -> VehicleArmIK:
    return VehicleArmIK.from_robot(load_config().robot)


def _pose_error(T_a: npt.NDArray[np.float64], T_b: npt.NDArray[np.float64]) -> tuple[float, float]:
    """Position [m] and rotation angle [rad] between two poses."""
    angle = Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).magnitude()
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(angle)


def _random_targets(fk: MujocoFK, n: int, seed: int) -> list[npt.NDArray[np.float64]]:
    """Hand poses of random in-limits configurations (vehicle at least 0.6 m over the floor)."""
    rng = np.random.default_rng(seed)
    targets = []
    for _ in range(n):
        q_vehicle = [
            rng.uniform(-1, 1),
            rng.uniform(-1, 1),
            rng.uniform(0.6, 1.6),
            rng.uniform(-math.pi, math.pi),
        ]
        arm = {name: rng.uniform(*fk.range[name]) for name in IK_ARM_JOINTS}
        fk.set(q_vehicle, arm, jaw_opening=rng.uniform(-0.35, 0.75))
        targets.append(fk.site("hand"))
    return targets


def _assert_within_limits(fk: MujocoFK, result: IKResult, config: IKConfig) -> None:
    for name, value in result.arm_joints.items():
        lo, hi = fk.range[name]
        assert lo <= value <= hi, (name, value)
    assert result.q_vehicle[2] >= FLOOR_Z_M + config.min_altitude_m
    assert -math.pi < result.q_vehicle[3] <= math.pi


def test_random_reachable_targets_are_reached_within_limits(fk: MujocoFK, ik: VehicleArmIK) -> None:
    targets = _random_targets(fk, 300, seed=11)
    for T in targets:
        result = ik.solve(T, FLOOR_Z_M)
        assert result.converged
        dp, dr = _pose_error(fk.hand_of(result), T)
        assert dp < 1e-4 and dr < 1e-3, (dp, dr)
        # The reported errors are the true ones (same model, so MuJoCo agrees to rounding).
        assert result.position_error_m == pytest.approx(dp, abs=1e-9)
        assert result.orientation_error_rad == pytest.approx(dr, abs=1e-8)
        np.testing.assert_allclose(result.T_world_hand, fk.site("hand"), atol=1e-9)
        _assert_within_limits(fk, result, ik.config)
        assert 0 <= result.iterations <= ik.config.max_iterations


def test_a_grasp_from_above_lands_on_the_equilibrium_with_the_hand_in_view(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    camera = CameraConfig()
    rng = np.random.default_rng(5)
    zone = ik.config.limit_zone_fraction
    for _ in range(20):
        T = make_transform(
            rot_z(rng.uniform(-math.pi, math.pi)) @ R_DOWN,
            [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.03, 0.3)],
        )
        result = ik.solve(T, FLOOR_Z_M)
        assert result.converged and result.iterations <= 3
        dp, dr = _pose_error(fk.hand_of(result), T)
        assert dp < 1e-4 and dr < 1e-3
        np.testing.assert_allclose(
            [result.arm_joints[n] for n in IK_ARM_JOINTS],
            [ROBOT.postures.equilibrium[n] for n in IK_ARM_JOINTS],
            atol=1e-3,
        )
        for name, value in result.arm_joints.items():  # clear of the 10 % limit zones
            lo, hi = fk.range[name]
            assert lo + zone * (hi - lo) < value < hi - zone * (hi - lo), name
        # The hand projects inside the downward camera's image.
        T_wc = fk.site("camera_optical")
        p_cam = T_wc[:3, :3].T @ (result.T_world_hand[:3, 3] - T_wc[:3, 3])
        u = camera.fx * p_cam[0] / p_cam[2] + camera.cx
        v = camera.fy * p_cam[1] / p_cam[2] + camera.cy
        assert p_cam[2] > 0.3 and 0 <= u < camera.width and 0 <= v < camera.height, (u, v)


def test_resolving_from_the_answer_takes_no_iteration(ik: VehicleArmIK) -> None:
    T = make_transform(rot_z(0.4) @ R_DOWN, [0.8, 0.1, 0.12])
    first = ik.solve(T, FLOOR_Z_M)
    again = ik.solve(T, FLOOR_Z_M, q_vehicle_seed=first.q_vehicle, arm_seed_rad=first.arm_joints)
    assert again.converged and again.iterations == 0
    assert again.q_vehicle == first.q_vehicle and again.arm_joints == first.arm_joints


def test_a_drifted_vehicle_re_solves_for_the_same_grasp_near_its_pose(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    T = make_transform(rot_z(0.4) @ R_DOWN, [0.8, 0.1, 0.12])
    first = ik.solve(T, FLOOR_Z_M)
    drifted = np.add(first.q_vehicle, [0.03, -0.02, 0.01, 0.02])
    again = ik.solve(T, FLOOR_Z_M, q_vehicle_seed=drifted, arm_seed_rad=first.arm_joints)
    assert again.converged and not again.flipped
    dp, dr = _pose_error(fk.hand_of(again), T)
    assert dp < 1e-4 and dr < 1e-3
    assert np.abs(np.subtract(again.q_vehicle, first.q_vehicle)).max() < 0.1


def test_symmetric_jaw_keeps_the_heading_and_reaches_g_turned_by_pi(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    T = make_transform(R_DOWN, [0.8, 0.1, 0.12])
    plain = ik.solve(T, FLOOR_Z_M)
    assert not plain.flipped
    # A vehicle heading opposite to the plain answer's: the turned grasp is the nearer one.
    heading = plain.q_vehicle[3] + math.pi
    seed = (0.0, 0.0, 1.35, heading)
    turned = ik.solve(T, FLOOR_Z_M, q_vehicle_seed=seed)
    assert turned.converged and turned.flipped
    T_turned = T @ make_transform(rot_z(math.pi))
    dp, dr = _pose_error(fk.hand_of(turned), T_turned)
    assert dp < 1e-4 and dr < 1e-3
    assert abs(math.remainder(turned.q_vehicle[3] - heading, 2 * math.pi)) < 0.1
    strict = VehicleArmIK.from_robot(ROBOT, dataclasses.replace(ik.config, symmetric_jaw=False))
    kept = strict.solve(T, FLOOR_Z_M, q_vehicle_seed=seed)
    assert kept.converged and not kept.flipped
    dp, dr = _pose_error(fk.hand_of(kept), T)
    assert dp < 1e-4 and dr < 1e-3


def test_freeing_translation_along_y_reaches_a_target_too_low_for_the_full_task(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    # Approach horizontal (Z along world -x), closing axis Y vertical, 1.2 m under the floor:
    # the vehicle's minimum altitude keeps the hand far above it.
    R = np.column_stack(([0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]))  # X = Y x Z
    T = make_transform(R, [0.5, 0.2, -1.2])
    full = ik.solve(T, FLOOR_Z_M)
    assert not full.converged
    free_y = VehicleArmIK.from_robot(ROBOT, dataclasses.replace(ik.config, free_dof=("y",)))
    result = free_y.solve(T, FLOOR_Z_M)
    assert result.converged
    T_hand = fk.hand_of(result)
    p_hand = T_hand[:3, :3].T @ (T[:3, 3] - T_hand[:3, 3])  # the target in H's axes
    assert abs(p_hand[0]) < 1e-4 and abs(p_hand[2]) < 1e-4
    assert p_hand[1] < -0.3  # the freed error: the hand stays well above, along its Y
    assert result.position_error_m == pytest.approx(abs(p_hand[1]), abs=1e-6)
    assert _pose_error(T_hand, T)[1] < 1e-3
    _assert_within_limits(fk, result, free_y.config)


def test_freeing_the_tilts_reaches_an_upward_approach_about_z_only(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    # The jaw cannot point straight up (Shoulder + Elbow stop 29 deg short of it).
    T = make_transform(rot_z(0.7), [0.6, -0.3, 0.4])
    full = ik.solve(T, FLOOR_Z_M)
    assert not full.converged
    assert full.orientation_error_rad > 0.4
    tilts = VehicleArmIK.from_robot(ROBOT, dataclasses.replace(ik.config, free_dof=("rx", "ry")))
    result = tilts.solve(T, FLOOR_Z_M)
    assert result.converged
    T_hand = fk.hand_of(result)
    rotvec = Rotation.from_matrix(T_hand[:3, :3].T @ T[:3, :3]).as_rotvec()
    assert abs(rotvec[2]) < 1e-3 and np.linalg.norm(rotvec) > 0.4
    assert np.linalg.norm(T_hand[:3, 3] - T[:3, 3]) < 1e-4


@pytest.mark.parametrize(
    "name, T",
    [
        ("jaw straight up", make_transform(np.eye(3), [0.0, 0.0, 0.5])),
        ("far under the floor", make_transform(R_DOWN, [0.3, 0.2, -1.5])),
    ],
)
def test_unreachable_targets_give_a_finite_unconverged_answer(
    name: str, T: npt.NDArray[np.float64], fk: MujocoFK, ik: VehicleArmIK
) -> None:
    result = ik.solve(T, FLOOR_Z_M)
    assert not result.converged, name
    values = [
        *result.q_vehicle,
        *result.arm_joints.values(),
        result.position_error_m,
        result.orientation_error_rad,
    ]
    assert all(math.isfinite(v) for v in values)
    assert result.iterations == ik.config.max_iterations
    _assert_within_limits(fk, result, ik.config)
    dp, dr = _pose_error(fk.hand_of(result), T)
    assert dp == pytest.approx(result.position_error_m, abs=1e-9)
    assert dp > 1e-3 or dr > 1e-2


def test_singular_seeds_and_targets_stay_finite(fk: MujocoFK, ik: VehicleArmIK) -> None:
    # JawRotate's axis on the yaw axis (jaw vertical) and the arm stretched at its limits.
    stretched = {"Slew": -0.549, "Shoulder": 0.0, "Elbow": 0.0, "JawRotate": 3.14}
    fk.set((0.0, 0.0, 1.35, 0.0), stretched)
    for T in (
        make_transform(R_DOWN, [0.9, 0.0, 0.1]),
        fk.site("hand"),
        make_transform(np.eye(3), [0.9, 0.0, 1.0]),
    ):
        result = ik.solve(
            T, FLOOR_Z_M, q_vehicle_seed=(0.0, 0.0, 1.35, 0.0), arm_seed_rad=stretched
        )
        assert all(math.isfinite(v) for v in (*result.q_vehicle, *result.arm_joints.values()))
        _assert_within_limits(fk, result, ik.config)
    assert ik.solve(
        make_transform(R_DOWN, [0.9, 0.0, 0.1]),
        FLOOR_Z_M,
        q_vehicle_seed=(0.0, 0.0, 1.35, 0.0),
        arm_seed_rad=stretched,
    ).converged


def test_far_targets_are_reached_by_the_vehicle(fk: MujocoFK, ik: VehicleArmIK) -> None:
    T = make_transform(rot_z(2.0) @ R_DOWN, [40.0, -30.0, 9.0])
    result = ik.solve(T, FLOOR_Z_M)
    assert result.converged
    dp, dr = _pose_error(fk.hand_of(result), T)
    assert dp < 1e-4 and dr < 1e-3


def test_vehicle_stays_over_the_floor_it_is_given(fk: MujocoFK, ik: VehicleArmIK) -> None:
    T = make_transform(R_DOWN, [0.5, 0.0, 0.5])
    low = ik.solve(T, floor_z_m=-0.2)
    assert low.converged
    high_floor = 0.2
    result = ik.solve(T, floor_z_m=high_floor)
    assert result.q_vehicle[2] >= high_floor + ik.config.min_altitude_m - 1e-12
    assert result.converged
    # A target the hand can only reach with the vehicle too low for that floor.
    deep = make_transform(R_DOWN, [0.5, 0.0, -0.9])  # the hand reaches 1.34 m under the vehicle
    assert ik.solve(deep, floor_z_m=0.0).converged is False
    assert ik.solve(deep, floor_z_m=-1.0).converged


def test_solve_arm_reaches_poses_of_the_held_vehicle(fk: MujocoFK, ik: VehicleArmIK) -> None:
    rng = np.random.default_rng(21)
    reached = 0
    for _ in range(100):
        q_vehicle = (
            rng.uniform(-1, 1),
            rng.uniform(-1, 1),
            rng.uniform(0.6, 1.6),
            rng.uniform(-3.1, 3.1),
        )
        arm = {name: rng.uniform(*fk.range[name]) for name in IK_ARM_JOINTS}
        fk.set(q_vehicle, arm)
        T = fk.site("hand")
        result = ik.solve_arm(T, q_vehicle)
        np.testing.assert_allclose(result.q_vehicle, q_vehicle, atol=1e-12)
        _assert_within_limits(fk, result, dataclasses.replace(ik.config, min_altitude_m=0.0))
        if result.converged:
            reached += 1
            dp, dr = _pose_error(fk.hand_of(result), T)
            assert dp < 1e-4 and dr < 1e-3
    # Four joints for six DOF: a few starts end on the wrong side of JawRotate's +/-3.14.
    assert reached >= 97


def test_a_low_rotation_weight_trades_the_hand_s_orientation_for_its_position(
    fk: MujocoFK, ik: VehicleArmIK
) -> None:
    G = make_transform(rot_z(0.3) @ R_DOWN, [0.8, 0.1, 0.1])
    grasp = ik.solve(G, FLOOR_Z_M)
    # The vehicle drifted 8 mm sideways and 5 mm up: four joints cannot hold G's full pose.
    x, y, z, yaw = grasp.q_vehicle
    drifted = (x + 0.006, y - 0.005, z + 0.005, yaw + 0.004)
    even = ik.solve_arm(G, drifted, arm_seed_rad=grasp.arm_joints)
    position_first = ik.solve_arm(G, drifted, arm_seed_rad=grasp.arm_joints, rotation_weight=0.1)
    assert not even.converged and not position_first.converged
    # A milliradian weighing a tenth of a millimetre: H nearer G's origin, turned further.
    assert position_first.position_error_m < 0.5 * even.position_error_m
    assert position_first.orientation_error_rad > even.orientation_error_rad
    assert position_first.orientation_error_rad < 0.05  # what the jaw tolerates
    for result in (even, position_first):
        dp, dr = _pose_error(fk.hand_of(result), G)
        assert dp == pytest.approx(result.position_error_m, abs=1e-6)
    with pytest.raises(InvalidInputError, match="rotation_weight"):
        ik.solve_arm(G, drifted, rotation_weight=0.0)


def test_a_straight_approach_moves_the_vehicle_not_the_arm(fk: MujocoFK, ik: VehicleArmIK) -> None:
    G = make_transform(rot_z(0.3) @ R_DOWN, [0.8, 0.1, 0.1])
    grasp = ik.solve(G, FLOOR_Z_M)
    pre = G @ make_transform(translation=[0.0, 0.0, -0.1])  # 0.1 m back along G's Z
    # With the vehicle held, Shoulder and Elbow move the downward jaw on an arc, not a line.
    held = ik.solve_arm(pre, grasp.q_vehicle, arm_seed_rad=grasp.arm_joints)
    assert not held.converged and held.position_error_m > 0.01
    assert all(math.isfinite(v) for v in held.arm_joints.values())
    # Re-solved from the grasp, the vehicle rises by 0.1 m and the arm keeps its posture.
    moved = ik.solve(pre, FLOOR_Z_M, q_vehicle_seed=grasp.q_vehicle, arm_seed_rad=grasp.arm_joints)
    assert moved.converged and moved.iterations <= 1
    np.testing.assert_allclose(
        np.subtract(moved.q_vehicle, grasp.q_vehicle), [0, 0, 0.1, 0], atol=1e-6
    )
    for name in IK_ARM_JOINTS:
        assert moved.arm_joints[name] == pytest.approx(grasp.arm_joints[name], abs=1e-6)
    assert _pose_error(fk.hand_of(moved), pre)[0] < 1e-4


@pytest.mark.parametrize(
    "field, value",
    [
        ("free_dof", ("yaw",)),
        ("free_dof", ("x", "x")),
        ("free_dof", ("x", "y", "z", "rx", "ry", "rz")),
        ("posture_gain", -0.1),
        ("limit_zone_fraction", 0.5),
        ("damping", 0.0),
        ("min_altitude_m", -1.0),
        ("max_iterations", 0),
        ("restart_iterations", 1000),
        ("position_tolerance_m", 0.0),
    ],
)
def test_config_names_the_bad_field(field: str, value: object) -> None:
    with pytest.raises(InvalidInputError, match=f"IKConfig.{field}"):
        IKConfig(**{field: value})


@pytest.mark.parametrize(
    "changes, field, problem",
    [
        ({"free_dof": ("yaw",)}, "free_dof", "allowed x | y | z | rx | ry | rz"),
        (
            {"free_dof": ("x", "x")},
            "free_dof",
            "must be distinct names from x, y, z, rx, ry, rz, at most 5",
        ),
        ({"limit_zone_fraction": 0.5}, "limit_zone_fraction", "must be >= 0 and < 0.5"),
        ({"min_altitude_m": math.inf}, "min_altitude_m", "must be >= 0 m"),
        ({"max_iterations": 60.5}, "max_iterations", "must be an integer in 1..100000"),
        ({"restart_iterations": 0}, "restart_iterations", "must be >= 1"),
        ({"stall_iterations": 2.0}, "stall_iterations", "must be an integer >= 1"),
        ({"restart_iterations": 61}, "restart_iterations", "must be at most max_iterations (60)"),
        (
            {"max_iterations": 10, "restart_iterations": 10, "stall_iterations": 11},
            "stall_iterations",
            "must be at most restart_iterations (10)",
        ),
    ],
)
def test_config_refuses_a_bad_value_in_one_line(
    changes: dict[str, object], field: str, problem: str
) -> None:
    with pytest.raises(InvalidInputError) as info:
        IKConfig(**changes)
    assert info.value.message == f"IKConfig.{field} = {changes[field]!r} is invalid: {problem}"


def test_equilibrium_outside_the_limits_and_bad_targets_are_refused(ik: VehicleArmIK) -> None:
    bent = {**ROBOT.postures.equilibrium, "Shoulder": -0.5}
    with pytest.raises(InvalidInputError, match="equilibrium posture .* is outside the joint"):
        VehicleArmIK(ik.model, arm_joints=ROBOT.arm_joints, equilibrium=bent)
    with pytest.raises(InvalidInputError, match="equilibrium posture lacks \\['JawRotate'\\]"):
        VehicleArmIK(
            ik.model,
            arm_joints=ROBOT.arm_joints,
            equilibrium={k: v for k, v in bent.items() if k != "JawRotate"},
        )
    with pytest.raises(InvalidInputError, match="T_world_target"):
        ik.solve(np.eye(3), FLOOR_Z_M)
    with pytest.raises(InvalidInputError, match="T_world_target"):
        ik.solve(np.full((4, 4), np.nan), FLOOR_Z_M)
    with pytest.raises(InvalidInputError, match="rotation"):
        ik.solve(np.diag([2.0, 1.0, 1.0, 1.0]), FLOOR_Z_M)
    with pytest.raises(InvalidInputError, match="floor_z_m"):
        ik.solve(np.eye(4), math.nan)
    with pytest.raises(InvalidInputError, match="q_vehicle_seed"):
        ik.solve(np.eye(4), FLOOR_Z_M, q_vehicle_seed=(0.0, 0.0, 1.0))
    with pytest.raises(InvalidInputError, match="q_vehicle"):
        ik.solve_arm(np.eye(4), (0.0, 0.0, math.inf, 0.0))
    with pytest.raises(InvalidInputError, match="T_world_target"):
        ik.solve_arm(np.zeros((4, 4)), (0.0, 0.0, 1.0, 0.0))

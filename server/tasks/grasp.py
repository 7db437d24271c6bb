"""Executing an approved grasp plan, in its own thread.

Steps: the vehicle goes to the pre-grasp pose (station keeping), which puts the hand above G,
while the arm takes its planned grasp posture with the jaw open; the vehicle heaves down G's
Z to the planned pose (the arm alone would move the hand on an arc), and the arm re-solves the
IK for the same G from where the vehicle really is (drift correction); the jaw closes under
the grip-force limit; the vehicle rises with the object (recovery). The outcome comes from
the console's own sensing (the jaw joint's value and effort, joint states, the hand's rise through the
forward kinematics), never from sim truth: a lift that a heavy load slows is held, not failed.
A drift beyond tolerance, a lost driver, an abort or an e-stop end the execution; whatever
ends it, the arm is commanded to hold where it is and the jaw keeps its grip.

`PutDownTask` runs the put-down of what a grasp holds the same way, in the same record.
Both are `RobotTask`s of kind "grasp".
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Literal, cast

import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.base import RobotDriver, RobotState
from server.errors import SeagraspError
from server.grasps.store import ExecutionStep, GraspRecord, GraspStore, Point3
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import HAND_FRAME, RobotKinematics
from server.pipeline.pose import Pose
from server.pipeline.relocalisation import FixMean, Relocalisation
from server.pipeline.transforms import wrap_angle
from server.robot.model import JointType, read_description
from server.robot.package import RobotConfig
from server.tasks.base import EndCallback, RobotTask, TaskStopped
from server.tasks.config import ExecutionConfig
from server.tasks.station_keeping import NAV_MEAN_S, RESEND_M, send_if_moved

if TYPE_CHECKING:
    from server.recording import ExecutionRecorder

log = logging.getLogger(__name__)

# Joints within this of their targets count as arrived [rad; m for a prismatic joint].
ARRIVED_RAD = 0.01
# The arm's drift correction (`GraspTask._correct_arm`) keeps H on G frame by frame until the
# jaw has closed: a floating vehicle's station keeping on a noisy navigation wanders by a
# centimetre over seconds, which the arm, not the vehicle, is quick enough to follow. The arm
# is re-solved when the joints it holds leave H farther than `CORRECTION_RESOLVE_M` from G
# (the camera's estimate); the jaw closes once H has been within `CORRECTION_SETTLED_M` with
# the arm arrived for `CORRECTION_SETTLE_S`, or after `CORRECTION_WITHIN_S` as near as it got
# [m, s of robot time].
CORRECTION_RESOLVE_M = 0.002
CORRECTION_SETTLED_M = 0.003
CORRECTION_SETTLE_S = 0.3
CORRECTION_WITHIN_S = 5.0
# Where four joints cannot hold both, the correction puts H on G's origin before its orientation
# (the jaw takes a few degrees): a milliradian weighs a tenth of a millimetre [m/rad].
CORRECTION_ROTATION_WEIGHT = 0.1
ARRIVED_M = 0.002
ARRIVED: Mapping[JointType, float] = {"revolute": ARRIVED_RAD, "prismatic": ARRIVED_M}
# A placed object is let go this far above where it was grasped [m]: one that settled a little
# higher meanwhile is set down, not pressed into the floor by the vehicle.
PLACE_CLEARANCE_M = 0.005
# Placing back goes at most this far sideways [m]: farther, it would be a transit with the
# object hanging, not a put-down (release it, or move back by hand first).
PLACE_MAX_OFFSET_M = 0.2
# The jaw counts as open within this of its opening target [rad; m for a linear jaw].
JAW_OPEN_TOLERANCE_RAD = 0.05
JAW_OPEN_TOLERANCE_M = 0.005
JAW_OPEN_TOLERANCE: Mapping[JointType, float] = {
    "revolute": JAW_OPEN_TOLERANCE_RAD,
    "prismatic": JAW_OPEN_TOLERANCE_M,
}
# The jaw has stopped below this speed [rad/s; m/s for a linear jaw].
JAW_STILL: Mapping[JointType, float] = {"revolute": 0.01, "prismatic": 0.002}
# The unit of a joint's value and of its actuator's effort, by the joint's type.
VALUE_UNIT: Mapping[JointType, str] = {"revolute": "rad", "prismatic": "m"}
EFFORT_UNIT: Mapping[JointType, str] = {"revolute": "N m", "prismatic": "N"}

# The execution's step while the visual estimate is lost (the robot holds where it is).
HOLDING_STEP = "holding: visual estimate lost"
# The visual estimate counts as lost once the frames it has seen have had no good fix for
# this long [s, robot time]: a few frames without one (the arm swinging over the floor patch)
# are no reason to stop, the offset drifting by the navigation's millimetres per second
# meanwhile. An estimate that has seen no frame for `VISUAL_STALL_S` is lost too (a worker
# merely behind the camera is not).
VISUAL_FIX_MAX_AGE_S = 0.5
VISUAL_STALL_S = 2.0
# A heave of the hand with a load (the lift) has stalled when the hand moved less than
# HAND_STALL_M [m] along it over the last HAND_STALL_S [s, robot time]; then the vehicle's
# setpoint moves on by the integral of what the hand lacks, at HAND_STEER_GAIN_PER_S [1/s].
HAND_STALL_S = 1.0
HAND_STALL_M = 0.01
HAND_STEER_GAIN_PER_S = 0.5
# A setpoint moving down a line (the approach) moves on by at most this much robot time per
# frame [s]: after a hold, or a frame the console lagged on, it does not jump ahead.
MAX_RAMP_STEP_S = 0.2
# The approach has stalled when the vehicle stands more than APPROACH_STALL_LAG tolerances
# (`vehicle_tolerance_m`) behind its setpoint on the line and moved less than APPROACH_STALL_M [m]
# along the line over the last APPROACH_STALL_S [s, robot time]: something the scan did not
# see holds the hand back. A free approach at `approach_speed_mps` lags by at most about
# 1.2 tolerances while it moves on by centimetres per second.
APPROACH_STALL_LAG = 1.5
APPROACH_STALL_M = 0.003
APPROACH_STALL_S = 3.0

PutDownMode = Literal["place", "release"]
PUT_DOWN_MODES: tuple[str, ...] = ("place", "release")


def grip_effort(robot: RobotConfig, cfg: ExecutionConfig) -> float:
    """The jaw actuator's effort limit for the grip-force limit `grip_force_N` at each
    fingertip [N m for a revolute jaw joint, N for a prismatic one].

    A hinged jaw: one actuator drives both fingers (the second mirrors the first), each
    pressing `grip_force_N` at its lever from the hinge, `robot.jaw.effort_per_newton` [m]:
    2 F L. A linear jaw: `effort_per_newton` is the whole ratio of the jaw joint's force to
    one finger's grip, every finger it drives included (by virtual work, the fingertips'
    travel per unit of the joint: 2 for two fingers that each slide by the joint's value, as
    a mirrored pair does; 1 for a slide pushing one finger against a fixed one), so F times it.
    """
    if robot.jaw.opening == "hinged":
        return 2.0 * cfg.grip_force_N * robot.jaw.effort_per_newton
    return cfg.grip_force_N * robot.jaw.effort_per_newton


def jaw_holds(state: RobotState, robot: RobotConfig, cfg: ExecutionConfig) -> bool:
    """The jaw holds an object: it stands off fully closed (`robot.jaw.closed`) by
    `holding_margin` and presses with at least a fifth of the grip effort (the console's own
    sensing)."""
    jaw = robot.jaw_joint
    q = state.joints[jaw]
    effort = abs(state.joint_efforts.get(jaw, 0.0))
    return q >= robot.jaw.closed + cfg.holding_margin and effort >= 0.2 * grip_effort(robot, cfg)


def hand_in_world(kinematics: RobotKinematics, state: RobotState) -> npt.NDArray[np.float64]:
    """Where the hand frame H is, world [m] (3,): the navigation estimate (its attitude
    included) and the joint states through the forward kinematics (the console's own
    sensing)."""
    v = state.vehicle
    if v.roll == 0.0 and v.pitch == 0.0:
        q = kinematics.configuration((v.x, v.y, v.z, v.yaw), state.joints)
        return kinematics.frame_poses(q)[HAND_FRAME][:3, 3]
    q = kinematics.configuration((0.0, 0.0, 0.0, 0.0), state.joints)
    return (v.as_matrix() @ kinematics.frame_poses(q)[HAND_FRAME])[:3, 3]


def _shifted(pose: Pose, by_m: npt.NDArray[np.float64]) -> Pose:
    """`pose` moved by `by_m` (3,) [m, world], its heading kept."""
    return replace(
        pose, x=pose.x + float(by_m[0]), y=pose.y + float(by_m[1]), z=pose.z + float(by_m[2])
    )


def level_equivalent_target(
    T_world_target: npt.NDArray[np.float64], vehicle: Pose
) -> npt.NDArray[np.float64]:
    """The target (4, 4, world) that a level vehicle at `vehicle`'s x, y, z and yaw must bring
    H to so that the same arm joints put H on `T_world_target` with the vehicle at its real
    roll and pitch: T_level @ T_tilted^-1 @ T_target (the arm sees G in the vehicle's body
    frame). The identity map for a level vehicle."""
    if vehicle.roll == 0.0 and vehicle.pitch == 0.0:
        return T_world_target
    level = Pose(vehicle.x, vehicle.y, vehicle.z, vehicle.yaw).as_matrix()
    return cast(
        npt.NDArray[np.float64], level @ np.linalg.solve(vehicle.as_matrix(), T_world_target)
    )


class GraspTask(RobotTask):
    """Runs one approved plan; `record.step` and `record.status` follow it. `recorder`
    (optional) gets the plan, each step and the outcome. Subclasses run other robot tasks on
    a grasp's record by overriding `_task` (and `start_step`, `outcome_phase`).

    `ik`: the solver for the drift correction (not thread-safe: the console plans only while
    no task runs); `kinematics`: the robot's model, of which the task keeps its own scratch data.

    `relocalisation` (optional): the plan's scan's relocalisation now (visual minus navigation,
    `server.pipeline.relocalisation`), or None before any. Given, the vehicle's targets of the
    pre-grasp, the approach and the arm's drift correction are the plan's (in the scan's
    frame) corrected by it, so that the hand reaches G where the scan saw it however the
    navigation drifted; while it is lost those steps hold the robot where it is (step
    `HOLDING_STEP`) and fail after `visual_lost_timeout_s` of robot time. Without it the
    execution trusts the navigation.
    """

    kind = "grasp"
    # The first step of the record's `steps` for this task.
    start_step = "start"

    def __init__(
        self,
        driver: RobotDriver,
        ik: VehicleArmIK,
        kinematics: RobotKinematics,
        config: Config,
        store: GraspStore,
        record: GraspRecord,
        T_world_grasp: np.ndarray,
        on_update: Callable[[GraspRecord], None] | None = None,
        recorder: ExecutionRecorder | None = None,
        on_end: EndCallback | None = None,
        relocalisation: Callable[[], Relocalisation | None] | None = None,
    ) -> None:
        super().__init__(driver, on_end=on_end)
        self.recorder = recorder
        self._relocalisation = relocalisation
        # The steps that need the visual estimate are running, the vehicle's target there (the
        # scan's frame) and the setpoint last sent for it (the navigation's), the arm's last
        # targets and speeds: what a hold stops and a recovery sends again.
        self._visual = False
        self._goal: Pose | None = None
        self._sent: Pose | None = None
        self._arm_sent: tuple[dict[str, float], dict[str, float]] | None = None
        # The arm joints the drift correction holds (None before it), and H's distance from G
        # with them at its last frame [m].
        self._arm_held: dict[str, float] | None = None
        self._arm_error_m = math.inf
        # The visual fixes of the last `NAV_MEAN_S`, whose mean offset the targets take.
        self._fixes = FixMean(NAV_MEAN_S)
        # The approach's (pre-grasp, planned) vehicle poses, shifted for the vehicle's tilt.
        self._approach_line: tuple[Pose, Pose] | None = None
        self.ik = ik
        self.cfg = config.execution
        self.robot = config.robot
        # The jaw joint and each joint's type (its unit: rad or m).
        self.jaw = config.robot.jaw_joint
        joints = read_description(config.robot.description_path).joints
        self._types: dict[str, JointType] = {n: joints[n].type for n in config.robot.joint_names}
        self.store = store
        self.record = record
        self.T_G = T_world_grasp
        self._on_update = on_update
        # Its own scratch data: kinematics is not thread-safe.
        self._kinematics = kinematics.copy()
        # The put-down mode its first step names (None: an execution's).
        self._start_mode: PutDownMode | None = None
        self._final_step = "end"

    @property
    def id(self) -> str:
        return self.record.id

    def outcome_phase(self, status: str) -> str:
        """The console's phase once this task has ended with `status`: the grasp's outcome."""
        return status

    # -- the task's life -------------------------------------------------------------------

    def _prepare(self) -> None:
        self.record.status, self.record.error = "executing", None
        if self.recorder is not None:
            self.recorder.begin(self.record.as_dict())
        self._step(self.start_step, mode=self._start_mode)

    def _body(self) -> str:
        self._final_step = self._task()
        return "succeeded"

    def _task(self) -> str:
        """The steps; returns the record's final `step` on success."""
        self._to_pregrasp()
        self._approach()
        self._close()
        return self._lift()

    def _settle(self, status: str, error: str | None) -> None:
        rec = self.record
        if status == "succeeded":
            rec.status, rec.step = "succeeded", self._final_step
        else:
            rec.status, rec.error = status, error  # type: ignore[assignment]

    def _wrap_up(self) -> None:
        self._finish_recording()
        self._step(self.record.step or "end", final=True)

    # -- the steps -------------------------------------------------------------------------

    def _step(
        self,
        name: str,
        final: bool = False,
        *,
        mode: PutDownMode | None = None,
        hand_world_m: Point3 | None = None,
    ) -> None:
        """Begin step `name` (in `step` and `steps`; `final`: only save and tell), with the
        details it has (see `ExecutionStep`)."""
        rec = self.record
        if not final:
            rec.step = name
            self._note(
                ExecutionStep(name, self._robot_time(), mode=mode, hand_world_m=hand_world_m)
            )
        self.store.save(rec)
        if self._on_update is not None:
            self._on_update(rec)

    def _note(self, step: ExecutionStep) -> None:
        """A fact within the current step (in `steps`, not `step`)."""
        self.record.steps.append(step)
        if self.recorder is not None:
            self.recorder.step(step.as_dict())

    def _finish_recording(self) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.finish(self.record.as_dict())
        except Exception:  # a recording must never keep an execution from ending
            log.exception("grasp %s: could not finish its recording", self.record.id)
        if self.recorder.error is not None and self.record.error is None:
            self.record.error = self.recorder.error

    def _robot_time(self) -> float | None:
        try:
            return self.driver.read_state().stamp_s
        except SeagraspError:
            return None

    def _wait(
        self,
        done: Callable[[], bool],
        what: str,
        settle_s: float | None = None,
        within_s: float | None = None,
        each_frame: Callable[[], None] | None = None,
    ) -> bool:
        """Wait, frame by frame, until `done()` holds for `settle_s` of robot time (True).
        Past `move_timeout_s` [s, wall] the task fails; with `within_s` [s, robot time], a
        wait that runs out of either returns False instead (a slow move that is no failure).
        `each_frame`, when given, runs on every frame before `done()` (e.g. to steer)."""
        settle = self.cfg.settle_s if settle_s is None else settle_s
        deadline = time.monotonic() + self.cfg.move_timeout_s
        since: float | None = None
        frame = self.driver.latest_frame()
        seq = frame.seq if frame else 0
        t0 = self.driver.read_state().stamp_s
        while True:
            self._check_stop()
            frame = self.driver.wait_frame(seq, 2.0)
            if frame is None:
                raise TaskStopped("failed", "no camera frame for 2 s: lost the robot")
            seq = frame.seq
            held_s = self._keep_on_target()
            if held_s is not None:
                # It held meanwhile: the wait starts over, and its wall time does not count.
                deadline += held_s
                since = None
                frame = self.driver.latest_frame()
                seq = frame.seq if frame else seq
                continue
            if each_frame is not None:
                each_frame()
            now = self.driver.read_state().stamp_s
            if done():
                since = now if since is None else since
                if now - since >= settle:
                    return True
            else:
                since = None
            if within_s is not None and (now - t0 >= within_s or time.monotonic() > deadline):
                return False
            if time.monotonic() > deadline:
                raise TaskStopped("failed", f"timed out waiting for {what}")

    def _pose(self, key: str) -> Pose:
        """One of the plan's vehicle poses (`vehicle_pose`, `pregrasp_vehicle_pose`)."""
        pose = getattr(self.record, key)
        if pose is None:
            raise TaskStopped("failed", f"the plan has no {key.replace('_', ' ')}: plan again")
        return pose

    def _vehicle_error(self, goal: Pose) -> tuple[float, float]:
        """(distance [m], yaw difference [rad]) from `goal` of the navigation's mean over the
        last `NAV_MEAN_S` of robot time: a real INS's white noise (a dive's is 5 mm per sample)
        would keep its single samples from ever settling within the tolerance."""
        return self._navigation_mean().distance_to(goal)

    def _navigation_mean(self) -> Pose:
        """The navigation's mean pose over the last `NAV_MEAN_S` of robot time (x, y, z, yaw,
        and the attitude's roll and pitch)."""
        now = self.driver.read_state().stamp_s
        states = [
            s for s in self.driver.states_between(now - NAV_MEAN_S, now) if s.stamp_s <= now
        ] or [self.driver.read_state()]
        poses = [s.vehicle for s in states]
        return Pose(
            float(np.mean([p.x for p in poses])),
            float(np.mean([p.y for p in poses])),
            float(np.mean([p.z for p in poses])),
            math.atan2(
                float(np.mean([math.sin(p.yaw) for p in poses])),
                float(np.mean([math.cos(p.yaw) for p in poses])),
            ),
            roll=float(np.mean([p.roll for p in poses])),
            pitch=float(np.mean([p.pitch for p in poses])),
        )

    def _vehicle_to(
        self, goal: Pose, what: str, settle: bool = True, within_s: float | None = None
    ) -> bool:
        """Station keeping to `goal`; see `_wait` for `within_s` and the result. In the
        steps that need the visual estimate `goal` is in the scan's frame and the setpoint is
        it corrected by the relocalisation (followed as that changes)."""
        if self._visual and self._relocalisation is not None:
            self._goal = goal
            self._sent = None
            self._keep_on_target()
        else:
            self.driver.send_vehicle_setpoint(goal)
        tol = self.cfg.vehicle_tolerance_m if settle else 3 * self.cfg.vehicle_tolerance_m

        def there() -> bool:
            d, dyaw = self._vehicle_error(self._sent if self._visual and self._sent else goal)
            return d < tol and dyaw < self.cfg.vehicle_yaw_tolerance_rad

        return self._wait(
            there, what, settle_s=self.cfg.settle_s if settle else 0.0, within_s=within_s
        )

    def _keep_on_target(self) -> float | None:
        """In the steps that need the visual estimate: the vehicle's setpoint follows the
        relocalisation; while it is lost the robot holds where it is (step `HOLDING_STEP`)
        until it is back (the step resumes, its commands sent again) or, after
        `visual_lost_timeout_s` of robot time, the execution fails. Returns the wall time
        it held [s], None when it did not."""
        if not self._visual or self._relocalisation is None:
            return None
        if self._relocalisation() is None:
            self._first_fix()
        estimate = self._fresh_fix()
        if estimate is not None:
            self._follow(estimate)
            return None
        resumed = self.record.step
        state = self.driver.read_state()
        lost_at_s = state.stamp_s
        wall0 = time.monotonic()
        self._step(HOLDING_STEP)
        self.driver.send_joint_targets({n: state.joints[n] for n in self.robot.arm_joints})
        self.driver.send_vehicle_setpoint(replace(state.vehicle, roll=0.0, pitch=0.0))
        frame = self.driver.latest_frame()
        seq = frame.seq if frame else 0
        while True:
            self._check_stop()
            frame = self.driver.wait_frame(seq, 2.0)
            if frame is None:
                raise TaskStopped("failed", "no camera frame for 2 s: lost the robot")
            seq = frame.seq
            estimate = self._fresh_fix()
            if estimate is not None:
                break
            lost_s = self.driver.read_state().stamp_s - lost_at_s
            if lost_s >= self.cfg.visual_lost_timeout_s:
                raise TaskStopped(
                    "failed",
                    f"the visual estimate of the vehicle's pose was lost for {lost_s:.1f} s "
                    "(the floor the scan saw is out of view or hidden, or what the camera "
                    "followed moved with it, away from the navigation): the navigation alone "
                    "drifts too far to finish the grasp; scan again",
                )
        self._step(resumed or "approach")
        if self._arm_sent is not None:
            self.driver.send_joint_targets(*self._arm_sent)
        self._sent = None
        self._follow(estimate)
        return time.monotonic() - wall0

    def _first_fix(self) -> None:
        """Wait, frame by frame, up to `VISUAL_STALL_S` of robot time for the relocalisation's
        first frame (the console may have begun following the floor a moment ago)."""
        assert self._relocalisation is not None
        t0 = self.driver.read_state().stamp_s
        frame = self.driver.latest_frame()
        seq = frame.seq if frame else 0
        while self._relocalisation() is None:
            self._check_stop()
            frame = self.driver.wait_frame(seq, 2.0)
            if frame is None:
                raise TaskStopped("failed", "no camera frame for 2 s: lost the robot")
            seq = frame.seq
            if self.driver.read_state().stamp_s - t0 > VISUAL_STALL_S:
                return

    def _fresh_fix(self) -> Relocalisation | None:
        """The relocalisation, its offsets those of its last good fix, or None when it is
        lost (`VISUAL_FIX_MAX_AGE_S`, `VISUAL_STALL_S`)."""
        assert self._relocalisation is not None
        estimate = self._relocalisation()
        if estimate is None or estimate.stamp_s - estimate.fix_stamp_s > VISUAL_FIX_MAX_AGE_S:
            return None
        if self.driver.read_state().stamp_s - estimate.stamp_s > VISUAL_STALL_S:
            return None
        return self._fixes.add(estimate)

    def _follow(self, estimate: Relocalisation) -> None:
        """Send the vehicle's target corrected by `estimate` when it moved the setpoint."""
        if self._goal is None:
            return
        sent = send_if_moved(self.driver, estimate.to_navigation(self._goal), self._sent)
        if sent is not None:
            self._sent = sent

    def _hand_world(self) -> npt.NDArray[np.float64]:
        return hand_in_world(self._kinematics, self.driver.read_state())

    def _hand_mean_world(self) -> npt.NDArray[np.float64]:
        """H in the world [m] at the navigation's mean pose (`_navigation_mean`): a single
        sample's white noise would take it in and out of a tolerance."""
        state = self.driver.read_state()
        return hand_in_world(self._kinematics, replace(state, vehicle=self._navigation_mean()))

    def _heave_hand(self, move_m: npt.NDArray[np.float64], what: str, within_s: float) -> bool:
        """Move the hand by `move_m` (world [m], (3,)) with the vehicle, the arm held: done
        when H has moved `move_m`'s length along it, within `vehicle_tolerance_m`, for
        `settle_s`; see `_wait` for `within_s` and the result.

        A load hanging from the jaw makes the vehicle's station keeping sag under it by
        centimetres, which its own integral may take tens of seconds to wind out (its
        controller knows nothing of the load). So while H stalls short of its goal (it moved
        less than `HAND_STALL_M` along `move_m` over the last `HAND_STALL_S`), the setpoint is
        moved on along `move_m` by the integral of what H lacks (`HAND_STEER_GAIN_PER_S`, at
        most `move_m`'s length): not while the vehicle is still on its way, which would
        overshoot. Sideways the vehicle keeps station as it would."""
        v = self.driver.read_state().vehicle
        length = float(np.linalg.norm(move_m))
        direction = move_m / max(length, 1e-9)
        start = self._hand_mean_world()
        base = np.array([v.x, v.y, v.z]) + move_m
        correction = 0.0
        history: deque[tuple[float, float]] = deque()  # (robot time [s], H's travel [m])

        def at(extra_m: float) -> Pose:
            p = base + extra_m * direction
            return Pose(float(p[0]), float(p[1]), float(p[2]), v.yaw)

        sent = self.driver.send_vehicle_setpoint(at(0.0))

        def steer() -> None:
            nonlocal correction, sent
            now = self.driver.read_state().stamp_s
            moved = float((self._hand_mean_world() - start) @ direction)
            history.append((now, moved))
            while len(history) > 1 and history[1][0] <= now - HAND_STALL_S:
                history.popleft()
            then_s, then_m = history[0]
            if now - then_s < HAND_STALL_S or moved - then_m >= HAND_STALL_M:
                return  # on its way, or too soon to tell
            dt = now - history[-2][0]  # a second ago is older than the last frame
            correction = float(
                np.clip(correction + HAND_STEER_GAIN_PER_S * dt * (length - moved), 0.0, length)
            )
            goal = at(correction)
            if goal.distance_to(sent)[0] > RESEND_M:
                sent = self.driver.send_vehicle_setpoint(goal)

        # `steer` runs before `done` on every frame: its latest travel is the hand's now.
        return self._wait(
            lambda: abs(length - history[-1][1]) < self.cfg.vehicle_tolerance_m,
            what,
            within_s=within_s,
            each_frame=steer,
        )

    def _arm_targets(
        self, joints: Mapping[str, float], jaw: float | None = None
    ) -> dict[str, float]:
        """The arm's joints (and the jaw, if given) to `joints`, each at `arm_speed_fraction`
        of its speed limit."""
        targets = {n: float(joints[n]) for n in self.robot.arm_joints}
        if jaw is not None:
            targets[self.jaw] = jaw
        fraction = self.cfg.arm_speed_fraction
        speeds = {n: fraction * self.robot.max_speed[n] for n in targets}
        self._arm_sent = (dict(targets), speeds)
        return self.driver.send_joint_targets(targets, speeds)

    def _arm_arrived(self, sent: Mapping[str, float]) -> bool:
        q = self.driver.read_state().joints
        return all(abs(q[n] - sent[n]) < ARRIVED[self._types[n]] for n in self.robot.arm_joints)

    def _to_pregrasp(self) -> None:
        """Vehicle to the pre-grasp pose (H above G), the arm to its grasp posture: the
        vehicle first to the plan's staging pose over the pre-grasp with the arm held, the arm
        swings there (high enough to clear what the scan saw), then the vehicle down. A plan
        without a staging pose (an older one) moves both at once."""
        self._step("pre_grasp")
        self._visual = self._relocalisation is not None
        pre = self._pose("pregrasp_vehicle_pose")
        staging = self.record.staging_vehicle_pose
        if staging is not None:
            self._vehicle_to(staging, "the vehicle to reach the height the arm swings from")
        sent = self._arm_targets(self.record.arm_joints, jaw=self.record.jaw_open_rad)
        if staging is not None:
            self._wait(lambda: self._arm_arrived(sent), "the arm to reach its grasp posture")
        self._vehicle_to(pre, "the vehicle to reach the pre-grasp")
        self._wait(lambda: self._arm_arrived(sent), "the arm to reach its grasp posture")

    def _approach(self) -> None:
        """Down G's Z: the vehicle heaves along it with the arm held (the arm alone moves the
        hand on an arc), then the arm corrects for the vehicle's remaining drift."""
        self._step("approach")
        # The plan's vehicle is level; a floating one trims under the arm (a degree or two
        # swings H by centimetres at the arm's reach). The vehicle, not the four-joint arm,
        # makes up that shift: the approach line moves by it, from the attitude now, with the
        # arm in its grasp posture.
        shift = self._tilt_shift(self.record.arm_joints)
        planned = _shifted(self._pose("vehicle_pose"), -shift)
        pre = _shifted(self._pose("pregrasp_vehicle_pose"), -shift)
        self._approach_line = (pre, planned)
        self._check_drift(planned)
        self._vehicle_along(pre, planned, "the vehicle on the approach")
        self._correct_arm(planned)

    def _vehicle_along(self, start: Pose, goal: Pose, what: str) -> None:
        """Station keeping along the line `start` -> `goal` (at `goal`'s heading), the
        setpoint moving down it at `approach_speed_mps` of robot time, then settled at `goal`
        (`_vehicle_to`'s tolerance and frames). The drift from the approach is checked at
        each of `approach_steps` points on the way. Time the robot held for a lost visual
        estimate does not move the setpoint on (a frame's step is at most `MAX_RAMP_STEP_S`).
        The setpoint keeps at most three `vehicle_tolerance_m` ahead of the vehicle along the
        line (the lead a waypoint-by-waypoint approach allowed): a vehicle that something
        holds back (the hand on an object the scan did not see) is not pulled on harder."""
        a = np.array([start.x, start.y, start.z])
        b = np.array([goal.x, goal.y, goal.z])
        length = float(np.linalg.norm(b - a))
        along = (b - a) / max(length, 1e-12)
        lead_m = 3.0 * self.cfg.vehicle_tolerance_m
        steps = self.cfg.approach_steps
        visual = self._visual and self._relocalisation is not None
        travelled = 0.0
        checked = 0
        last_s = self.driver.read_state().stamp_s
        sent: Pose | None = None
        # (robot time [s], the vehicle's progress along the line [m]) over the last
        # APPROACH_STALL_S: the stall check's window.
        progress: deque[tuple[float, float]] = deque()

        def at(fraction: float) -> Pose:
            p = a + fraction * (b - a)
            return Pose(float(p[0]), float(p[1]), float(p[2]), goal.yaw)

        def fraction() -> float:
            return 1.0 if length <= 0.0 else min(1.0, travelled / length)

        def aim(pose: Pose) -> None:
            nonlocal sent
            if visual:
                self._goal = pose  # `_keep_on_target` sends it, corrected, on the next frame
            elif sent is None or pose.distance_to(sent)[0] > RESEND_M:
                sent = self.driver.send_vehicle_setpoint(pose)

        def advance() -> None:
            nonlocal travelled, checked, last_s
            now = self.driver.read_state().stamp_s
            if now - last_s > MAX_RAMP_STEP_S:
                progress.clear()  # a hold or a gap in the frames: no stall measured across it
            dt = min(max(0.0, now - last_s), MAX_RAMP_STEP_S)
            last_s = now
            v = self._vehicle_now()
            progress_m = float((np.array([v.x, v.y, v.z]) - a) @ along)
            self._check_stall(progress, now, progress_m, travelled, length)
            ahead = min(travelled + self.cfg.approach_speed_mps * dt, progress_m + lead_m)
            travelled = min(length, max(travelled, ahead))
            reached = int(fraction() * steps)
            if reached > checked:
                checked = reached
                self._check_drift(goal)
            aim(at(fraction()))

        def there() -> bool:
            if fraction() < 1.0:
                return False
            d, dyaw = self._vehicle_error(self._sent if visual and self._sent else goal)
            return d < self.cfg.vehicle_tolerance_m and dyaw < self.cfg.vehicle_yaw_tolerance_rad

        aim(at(0.0))
        if visual:
            self._sent = None
            self._keep_on_target()
        self._wait(there, what, settle_s=self.cfg.settle_s, each_frame=advance)

    def _check_stall(
        self,
        window: deque[tuple[float, float]],
        now_s: float,
        progress_m: float,
        setpoint_m: float,
        length_m: float,
    ) -> None:
        """Fail when the approach has stalled (`APPROACH_STALL_LAG`): the vehicle at
        `progress_m` along the line of `length_m` [m], its setpoint at `setpoint_m`, at robot
        time `now_s`; `window` holds the last `APPROACH_STALL_S` of (time, progress). Pressing
        on would push the object away or wedge it between the fingers; the task's hold then
        keeps the vehicle where it stopped."""
        window.append((now_s, progress_m))
        while window and window[0][0] < now_s - APPROACH_STALL_S:
            window.popleft()
        lag_m = setpoint_m - progress_m
        if lag_m <= APPROACH_STALL_LAG * self.cfg.vehicle_tolerance_m:
            return
        t0, p0 = window[0]
        if now_s - t0 < APPROACH_STALL_S - MAX_RAMP_STEP_S or progress_m - p0 >= APPROACH_STALL_M:
            return
        raise TaskStopped(
            "failed",
            f"the approach stalled {1e3 * (length_m - progress_m):.0f} mm short of the grasp "
            f"pose: the vehicle stands {1e3 * lag_m:.0f} mm behind its setpoint and moved "
            f"{1e3 * (progress_m - p0):.1f} mm in {now_s - t0:.1f} s; something the scan did "
            "not see holds the hand back (it holds here rather than pushing on): scan again",
        )

    def _vehicle_now(self) -> Pose:
        """The vehicle's pose now: in the steps that need the visual estimate the scan's
        frame's (the navigation corrected by it), else the navigation's."""
        v = self.driver.read_state().vehicle
        estimate = self._relocalisation() if self._relocalisation is not None else None
        if self._visual and estimate is not None:
            # The navigation's mean and the fixes' (`FixMean`): single samples are noisy.
            return self._fixes.add(estimate).to_scan(self._navigation_mean())
        return v

    def _tilt_shift(self, arm_joints: Mapping[str, float]) -> npt.NDArray[np.float64]:
        """How far the vehicle's roll and pitch (the navigation's mean attitude) move H from
        where the same arm joints put it on a level vehicle, world [m] (3,)."""
        attitude = self._navigation_mean()
        if attitude.roll == 0.0 and attitude.pitch == 0.0:
            return np.zeros(3)
        q = self._kinematics.configuration((0.0, 0.0, 0.0, 0.0), arm_joints)
        hand_body = self._kinematics.frame_poses(q)[HAND_FRAME][:3, 3]
        level = Pose(0.0, 0.0, 0.0, attitude.yaw)
        tilted = Pose(0.0, 0.0, 0.0, attitude.yaw, roll=attitude.roll, pitch=attitude.pitch)
        return cast(npt.NDArray[np.float64], (tilted.rotation() - level.rotation()) @ hand_body)

    def _check_drift(self, planned: Pose) -> None:
        v = self._vehicle_now()
        pre = self._approach_line[0] if self._approach_line else self._pose("pregrasp_vehicle_pose")
        # Distance from the approach line (pre-grasp -> planned), and heading error.
        a = np.array([pre.x, pre.y, pre.z])
        b = np.array([planned.x, planned.y, planned.z])
        p = np.array([v.x, v.y, v.z])
        t = float(np.clip((p - a) @ (b - a) / max((b - a) @ (b - a), 1e-12), 0.0, 1.0))
        off = float(np.linalg.norm(p - (a + t * (b - a))))
        dyaw = abs(wrap_angle(v.yaw - planned.yaw))
        if off > self.cfg.correction_tolerance_m or dyaw > self.cfg.correction_tolerance_rad:
            raise TaskStopped(
                "failed",
                f"the vehicle drifted {1e3 * off:.0f} mm / {math.degrees(dyaw):.1f} deg off the "
                "approach, beyond what may be corrected",
            )

    def _correct_arm(self, planned: Pose) -> None:
        """Re-solve the arm for the same G from where the vehicle really is, tilt included,
        and keep it there (`_follow_with_arm`) until H has settled on G. The plan's vehicle
        is level, but a floating one trims under the arm's weight (a degree or two of pitch
        swings H by centimetres at the arm's reach), the correction's own move shifts that
        trim, and station keeping wanders by a centimetre meanwhile: one re-solve from the
        pose before it leaves H off by as much again."""
        self._check_drift(planned)
        self._arm_held = {n: float(self.record.arm_joints[n]) for n in self.robot.arm_joints}
        self._follow_with_arm()

        def settled() -> bool:
            held = self._arm_held
            return (
                held is not None
                and self._arm_error_m < CORRECTION_SETTLED_M
                and (self._arm_arrived(held))
            )

        self._wait(
            settled,
            "the arm's drift correction",
            settle_s=CORRECTION_SETTLE_S,
            within_s=CORRECTION_WITHIN_S,
            each_frame=self._follow_with_arm,
        )
        self._check_drift(planned)
        self.record.steps.append(
            ExecutionStep("correction", self._robot_time(), residual_m=self._arm_error_m)
        )

    def _follow_with_arm(self) -> None:
        """One frame of the arm's drift correction: H's distance from G with the joints the
        arm holds, from the vehicle's pose now (`_arm_error_m` [m]), and when it is over
        `CORRECTION_RESOLVE_M` the arm re-solved and sent there. Four joints cannot always
        hold G's full pose from a drifted vehicle: the arm's best is taken when it puts H
        nearer G than the joints it holds do (within the orientation the jaw tolerates),
        rather than closing where the drift left the hand."""
        held = self._arm_held
        if held is None:
            return
        v = self._vehicle_now()
        target = level_equivalent_target(self.T_G, v)
        base = (v.x, v.y, v.z, v.yaw)
        q = self._kinematics.configuration(base, held)
        held_m = float(
            np.linalg.norm(self._kinematics.frame_poses(q)[HAND_FRAME][:3, 3] - target[:3, 3])
        )
        self._arm_error_m = held_m
        if held_m < CORRECTION_RESOLVE_M:
            return
        r = self.ik.solve_arm(
            target, base, arm_seed_rad=held, rotation_weight=CORRECTION_ROTATION_WEIGHT
        )
        if r.converged or (
            r.position_error_m < max(0.005, held_m) and r.orientation_error_rad < 0.05
        ):
            sent = self._arm_targets(r.arm_joints)
            self._arm_held = {n: float(sent[n]) for n in self.robot.arm_joints}
            self._arm_error_m = r.position_error_m

    def _close(self) -> None:
        self._step("close")
        jaw, effort = self.jaw, grip_effort(self.robot, self.cfg)
        self.driver.send_joint_targets(
            {jaw: self.robot.jaw.closed}, {jaw: self.robot.max_speed[jaw]}, {jaw: effort}
        )
        still_below = JAW_STILL[self._types[jaw]]

        def still() -> bool:
            return abs(self.driver.read_state().joint_velocities.get(jaw, 0.0)) < still_below

        # The arm keeps H on G by the camera while the fingers close (`_follow_with_arm`),
        # when it corrected; from then on every move is relative to where the jaw closed: the
        # navigation's.
        following = self._visual and self._arm_held is not None
        self._visual = following
        self._wait(
            still, "the jaw to close", each_frame=self._follow_with_arm if following else None
        )
        self._visual = False
        self._check_holding("the jaw closed on nothing")

    def _lift(self) -> str:
        """Recovery: the vehicle rises along -G's Z with the arm and jaw held, until the hand
        is `lift_m` up (`_heave_hand`, which steers it past the sag of a load). A load that
        keeps the lift short of `lift_m` for `lift_timeout_s` of robot time ends it where it
        got: held, if the hand rose `min_lift_m`. Returns the final step ("done", or how far
        a slow lift got)."""
        lift_dir = -self.T_G[:3, 2]
        # H where the jaw closed: a put-down brings the object back to it.
        hand_0 = self._hand_world()
        x, y, z = (float(c) for c in hand_0)
        self._step("lift", hand_world_m=(x, y, z))
        arrived = self._heave_hand(
            self.cfg.lift_m * lift_dir, "the lift", within_s=self.cfg.lift_timeout_s
        )
        self._check_holding("the object slipped out of the jaw during the lift")
        rise = float((self._hand_world() - hand_0) @ lift_dir)
        if rise < self.cfg.min_lift_m:
            raise TaskStopped(
                "failed",
                f"the lift raised the hand {rise:.2f} m of {self.cfg.lift_m:.2f} m in "
                f"{self.cfg.lift_timeout_s:.0f} s: the jaw holds the object but it does not come "
                "up (caught, or too heavy)",
            )
        # Hold it up a moment: a grip that only just holds lets go now rather than later.
        self._wait(lambda: True, "the lifted object to settle", settle_s=2.0)
        self._check_holding("the object slipped out of the jaw after the lift")
        rise = float((self._hand_world() - hand_0) @ lift_dir)
        # Out of time but up by now (still settling, or past it) is no slow lift.
        slow = not arrived and rise < self.cfg.lift_m - self.cfg.vehicle_tolerance_m
        self._note(ExecutionStep("lifted", self._robot_time(), rise_m=rise, slow=slow))
        return (
            f"lifted {rise:.2f} m of {self.cfg.lift_m:.2f} m (slow: heavy load)" if slow else "done"
        )

    def _check_holding(self, reason: str) -> None:
        """Held when the fingers stand off fully closed, pressing (the console's own sensing)."""
        state = self.driver.read_state()
        if not jaw_holds(state, self.robot, self.cfg):
            kind = self._types[self.jaw]
            q = state.joints[self.jaw]
            effort = abs(state.joint_efforts.get(self.jaw, 0.0))
            raise TaskStopped(
                "failed",
                f"{reason} (jaw at {q:.2f} {VALUE_UNIT[kind]}, effort {effort:.2f} "
                f"{EFFORT_UNIT[kind]})",
            )

    def _hold(self, status: str) -> None:
        """Stop motion: the arm holds where it is (the jaw keeps its command), station keeping
        holds the vehicle where it is (after a success, where the task left it)."""
        try:
            state = self.driver.read_state()
            self.driver.send_joint_targets({n: state.joints[n] for n in self.robot.arm_joints})
            if status != "succeeded":
                self.driver.send_vehicle_setpoint(state.vehicle)
        except SeagraspError as exc:
            log.warning("grasp %s: could not command the robot to hold: %s", self.record.id, exc)


class PutDownTask(GraspTask):
    """Puts down what a grasp holds, as a task on that grasp's record (its `step`, `steps`,
    recording and stop rules are the execution's).

    `place` lowers the object back to where it was grasped (the vehicle heaves down by the
    lift the hand made since the jaw closed, `hand_at_grasp_world` [m]), opens the jaw, rises
    back and stows the arm; `release` opens the jaw where the object hangs, above the floor,
    and stows. Success leaves the console `idle`; the record's status is `succeeded` again with
    `step` "placed back" or "released".
    """

    start_step = "put_down"

    def __init__(
        self,
        driver: RobotDriver,
        ik: VehicleArmIK,
        kinematics: RobotKinematics,
        config: Config,
        store: GraspStore,
        record: GraspRecord,
        T_world_grasp: np.ndarray,
        *,
        mode: PutDownMode,
        hand_at_grasp_world: npt.ArrayLike,
        stow_joints: Mapping[str, float],
        on_update: Callable[[GraspRecord], None] | None = None,
        recorder: ExecutionRecorder | None = None,
        on_end: EndCallback | None = None,
    ) -> None:
        super().__init__(
            driver,
            ik,
            kinematics,
            config,
            store,
            record,
            T_world_grasp,
            on_update=on_update,
            recorder=recorder,
            on_end=on_end,
        )
        self.mode = mode
        self.hand_at_grasp = np.asarray(hand_at_grasp_world, dtype=np.float64)
        self.stow_joints = dict(stow_joints)
        self._start_mode = mode

    def outcome_phase(self, status: str) -> str:
        return "idle" if status == "succeeded" else status

    def _task(self) -> str:
        if self.mode == "place":
            above = self._lower()
            self._open()
            self._step("rise")
            # Unloaded, the vehicle gets there; a slow rise is no reason to keep the arm out.
            self._vehicle_to(
                above, "the vehicle to rise back", settle=False, within_s=self.cfg.lift_timeout_s
            )
        else:
            self._open()
        self._stow()
        return "placed back" if self.mode == "place" else "released"

    def _lower(self) -> Pose:
        """The vehicle brings the hand back over where it closed (a heavy load drags the
        vehicle a few cm off while it hangs), then heaves down by the hand's rise since the
        grasp, so the object is back at its grasp height (`PLACE_CLEARANCE_M` above) and comes
        down vertically. Returns the pose over the spot (to rise back to, straight up)."""
        self._step("lower")
        v = self.driver.read_state().vehicle
        back = self.hand_at_grasp - self._hand_world()
        above = Pose(v.x + back[0], v.y + back[1], v.z, v.yaw)
        self._vehicle_to(
            above, "the vehicle over the grasp spot", settle=False, within_s=self.cfg.lift_timeout_s
        )
        over = self.driver.read_state().vehicle
        drop_m = float(self.hand_at_grasp[2] + PLACE_CLEARANCE_M - self._hand_world()[2])
        arrived = self._vehicle_to(
            Pose(above.x, above.y, over.z + drop_m, v.yaw),
            "the vehicle to lower the object",
            within_s=self.cfg.lift_timeout_s,
        )
        # Short of it, the object met the floor early (it settled higher): it is down either way.
        self._note(
            ExecutionStep(
                "lowered",
                self._robot_time(),
                lowered_m=float(over.z - self.driver.read_state().vehicle.z),
                of_m=-drop_m,
                arrived=arrived,
            )
        )
        return above

    def _open(self) -> None:
        self._step("open")
        target = self.driver.send_joint_targets(
            {self.jaw: self.record.jaw_open_rad}, {self.jaw: self.robot.max_speed[self.jaw]}
        )[self.jaw]
        tolerance = JAW_OPEN_TOLERANCE[self._types[self.jaw]]

        def opened() -> bool:
            return abs(self.driver.read_state().joints[self.jaw] - target) < tolerance

        self._wait(opened, "the jaw to open", settle_s=0.3)
        if jaw_holds(self.driver.read_state(), self.robot, self.cfg):
            raise TaskStopped(
                "failed",
                "the jaw opened but still presses on the object: open it by hand (POST /api/jaw)",
            )

    def _stow(self) -> None:
        self._step("stow")
        sent = self._arm_targets(self.stow_joints)
        self._wait(lambda: self._arm_arrived(sent), "the arm to stow", settle_s=0.3)

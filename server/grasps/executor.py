"""Executing an approved grasp plan, in its own thread.

Steps: the vehicle goes to the pre-grasp pose (station keeping), which puts the hand above G,
while the arm takes its planned grasp posture with the jaw open; the vehicle heaves down G's
Z to the planned pose (the arm alone would move the hand on an arc), and the arm re-solves the
IK for the same G from where the vehicle really is (drift correction); the jaw closes under
the grip-force limit; the vehicle rises with the object (recovery). The outcome comes from
the console's own sensing (jaw angle and effort, joint states), never from sim truth.
A drift beyond tolerance, a lost driver, an abort or an e-stop end the execution; whatever
ends it, the arm is commanded to hold where it is and the jaw keeps its grip.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import numpy as np

from server.config import Config, ExecutionConfig
from server.drivers.base import RobotDriver, VehiclePose
from server.errors import SeagraspError
from server.grasps.planner import GraspPlanner
from server.grasps.store import GraspRecord, GraspStore
from server.pipeline.ik import IK_ARM_JOINTS

if TYPE_CHECKING:
    from server.recording import ExecutionRecorder

log = logging.getLogger(__name__)

# Joints within this of their targets count as arrived [rad].
ARRIVED_RAD = 0.01


def grip_effort_Nm(cfg: ExecutionConfig) -> float:  # noqa: N802
    """Jaw actuator torque [N m] for the grip-force limit: one actuator drives both fingers
    (the second mirrors the first), each pressing `grip_force_N` at `finger_lever_m`."""
    return 2.0 * cfg.grip_force_N * cfg.finger_lever_m


class _Stop(Exception):
    def __init__(self, status: str, reason: str) -> None:
        super().__init__(reason)
        self.status = status


class ExecutionRunner:
    """Runs one approved plan; `record.step` and `record.status` follow it. `recorder`
    (optional) gets the plan, each step and the outcome."""

    def __init__(self, driver: RobotDriver, planner: GraspPlanner, config: Config, store: GraspStore,
                 record: GraspRecord, T_world_grasp: np.ndarray,
                 on_update: Callable[[GraspRecord], None] | None = None,
                 recorder: ExecutionRecorder | None = None) -> None:
        self.driver = driver
        self.recorder = recorder
        self.planner = planner
        self.cfg = config.execution
        self.store = store
        self.record = record
        self.T_G = T_world_grasp
        self._on_update = on_update
        self._stop_request: tuple[str, str] | None = None
        self.finished = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.record.status, self.record.error = "executing", None
        if self.recorder is not None:
            self.recorder.begin(self.record.as_dict())
        self._step("start")
        self._thread = threading.Thread(target=self._run, name=f"grasp-{self.record.id}", daemon=True)
        self._thread.start()

    def stop(self, status: str, reason: str) -> None:
        self._stop_request = (status, reason)

    def join(self, timeout_s: float | None = None) -> bool:
        return self.finished.wait(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and not self.finished.is_set()

    # -- the steps -------------------------------------------------------------------------

    def _run(self) -> None:
        rec = self.record
        try:
            self._to_pregrasp()
            self._approach()
            self._close()
            self._lift()
            rec.status, rec.step = "succeeded", "done"
        except _Stop as stop:
            rec.status, rec.error = stop.status, str(stop)  # type: ignore[assignment]
        except SeagraspError as exc:
            rec.status, rec.error = "failed", exc.message
        except Exception as exc:
            log.exception("execution of %s failed", rec.id)
            rec.status, rec.error = "failed", f"internal error: {exc}"
        finally:
            self._hold()
            self._finish_recording()
            self._step(rec.step or "end", final=True)
            self.finished.set()

    def _step(self, name: str, final: bool = False, **details: object) -> None:
        rec = self.record
        if not final:
            rec.step = name
            rec.steps.append({"step": name, "robot_time_s": self._robot_time(), **details})
            if self.recorder is not None:
                self.recorder.step(rec.steps[-1])
        self.store.save(rec)
        if self._on_update is not None:
            self._on_update(rec)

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

    def _check(self) -> None:
        if self._stop_request is not None:
            raise _Stop(*self._stop_request)
        if not self.driver.is_connected:
            raise _Stop("failed", "lost the robot driver")

    def _wait(self, done: Callable[[], bool], what: str, settle_s: float | None = None) -> None:
        """Wait, frame by frame, until `done()` holds for `settle_s` of robot time."""
        settle = self.cfg.settle_s if settle_s is None else settle_s
        deadline = time.monotonic() + self.cfg.move_timeout_s
        since: float | None = None
        frame = self.driver.latest_frame()
        seq = frame.seq if frame else 0
        while True:
            self._check()
            frame = self.driver.wait_frame(seq, 2.0)
            if frame is None:
                raise _Stop("failed", "no camera frame for 2 s: lost the robot")
            seq = frame.seq
            now = self.driver.read_state().stamp_s
            if done():
                since = now if since is None else since
                if now - since >= settle:
                    return
            else:
                since = None
            if time.monotonic() > deadline:
                raise _Stop("failed", f"timed out waiting for {what}")

    def _vehicle_error(self, goal: VehiclePose) -> tuple[float, float]:
        return self.driver.read_state().vehicle.distance_to(goal)

    def _vehicle_to(self, goal: VehiclePose, what: str, settle: bool = True) -> None:
        self.driver.send_vehicle_setpoint(goal)
        tol = self.cfg.vehicle_tolerance_m if settle else 3 * self.cfg.vehicle_tolerance_m

        def there() -> bool:
            d, dyaw = self._vehicle_error(goal)
            return d < tol and dyaw < self.cfg.vehicle_yaw_tolerance_rad

        self._wait(there, what, settle_s=self.cfg.settle_s if settle else 0.0)

    def _arm_targets(self, joints: Mapping[str, float], jaw: float | None = None) -> dict[str, float]:
        targets = {n: float(joints[n]) for n in IK_ARM_JOINTS}
        if jaw is not None:
            targets["JawOpening"] = jaw
        return self.driver.send_joint_targets(targets, dict.fromkeys(targets, self.cfg.arm_speed_rad_s))

    def _arm_arrived(self, sent: Mapping[str, float]) -> bool:
        q = self.driver.read_state().joints
        return all(abs(q[n] - sent[n]) < ARRIVED_RAD for n in IK_ARM_JOINTS)

    def _to_pregrasp(self) -> None:
        """Vehicle to the pre-grasp pose (H above G) while the arm takes its grasp posture."""
        self._step("pre_grasp")
        sent = self._arm_targets(self.record.arm_joints, jaw=self.record.jaw_open_rad)
        self._vehicle_to(VehiclePose(**self.record.pregrasp_vehicle_pose), "the vehicle to reach the pre-grasp")
        self._wait(lambda: self._arm_arrived(sent), "the arm to reach its grasp posture")

    def _approach(self) -> None:
        """Down G's Z: the vehicle heaves along it with the arm held (the arm alone moves the
        hand on an arc), then the arm corrects for the vehicle's remaining drift."""
        self._step("approach")
        planned = VehiclePose(**self.record.vehicle_pose)
        pre = VehiclePose(**self.record.pregrasp_vehicle_pose)
        steps = self.cfg.approach_steps
        for i in range(1, steps + 1):
            s = i / steps
            goal = VehiclePose(pre.x + s * (planned.x - pre.x), pre.y + s * (planned.y - pre.y),
                               pre.z + s * (planned.z - pre.z), planned.yaw)
            self._check_drift(planned)
            self._vehicle_to(goal, "the vehicle on the approach", settle=(i == steps))
        self._correct_arm(planned)

    def _check_drift(self, planned: VehiclePose) -> None:
        v = self.driver.read_state().vehicle
        pre = VehiclePose(**self.record.pregrasp_vehicle_pose)
        # Distance from the approach line (pre-grasp -> planned), and heading error.
        a = np.array([pre.x, pre.y, pre.z])
        b = np.array([planned.x, planned.y, planned.z])
        p = np.array([v.x, v.y, v.z])
        t = float(np.clip((p - a) @ (b - a) / max((b - a) @ (b - a), 1e-12), 0.0, 1.0))
        off = float(np.linalg.norm(p - (a + t * (b - a))))
        dyaw = abs((v.yaw - planned.yaw + math.pi) % (2 * math.pi) - math.pi)
        if off > self.cfg.correction_tolerance_m or dyaw > self.cfg.correction_tolerance_rad:
            raise _Stop("failed", f"the vehicle drifted {1e3 * off:.0f} mm / {math.degrees(dyaw):.1f} deg off the "
                                  "approach, beyond what may be corrected")

    def _correct_arm(self, planned: VehiclePose) -> None:
        """Re-solve the arm for the same G from where the vehicle really is."""
        self._check_drift(planned)
        v = self.driver.read_state().vehicle
        r = self.planner.ik.solve_arm(self.T_G, (v.x, v.y, v.z, v.yaw), arm_seed_rad=self.record.arm_joints)
        if r.converged or (r.position_error_m < 0.005 and r.orientation_error_rad < 0.05):
            sent = self._arm_targets(r.arm_joints)
            self._wait(lambda: self._arm_arrived(sent), "the arm's drift correction", settle_s=0.3)
            self.record.steps.append({"step": "correction", "robot_time_s": self._robot_time(),
                                      "residual_m": r.position_error_m})

    def _close(self) -> None:
        self._step("close")
        effort = grip_effort_Nm(self.cfg)
        self.driver.send_joint_targets({"JawOpening": self.cfg.jaw_closed_rad}, {"JawOpening": 0.5},
                                       {"JawOpening": effort})

        def still() -> bool:
            return abs(self.driver.read_state().joint_velocities.get("JawOpening", 0.0)) < 0.01

        self._wait(still, "the jaw to close")
        self._check_holding("the jaw closed on nothing")

    def _lift(self) -> None:
        """Recovery: the vehicle rises along -G's Z with the arm and jaw held."""
        self._step("lift")
        planned = VehiclePose(**self.record.vehicle_pose)
        up = -self.cfg.lift_m * self.T_G[:3, 2]
        v = self.driver.read_state().vehicle
        self._vehicle_to(VehiclePose(v.x + up[0], v.y + up[1], v.z + up[2], planned.yaw), "the lift")
        self._check_holding("the object slipped out of the jaw during the lift")
        # Hold it up a moment: a grip that only just holds lets go now rather than later.
        self._wait(lambda: True, "the lifted object to settle", settle_s=2.0)
        self._check_holding("the object slipped out of the jaw after the lift")

    def _check_holding(self, reason: str) -> None:
        """Held when the fingers stand off fully closed, pressing (the console's own sensing)."""
        state = self.driver.read_state()
        q = state.joints["JawOpening"]
        effort = abs(state.joint_efforts.get("JawOpening", 0.0))
        if q < self.cfg.jaw_closed_rad + self.cfg.holding_margin_rad or effort < 0.2 * grip_effort_Nm(self.cfg):
            raise _Stop("failed", f"{reason} (jaw at {q:.2f} rad, effort {effort:.2f} N m)")

    def _hold(self) -> None:
        """Stop motion: the arm holds where it is (the jaw keeps its command), station keeping
        holds the vehicle where it is."""
        try:
            state = self.driver.read_state()
            self.driver.send_joint_targets({n: state.joints[n] for n in IK_ARM_JOINTS})
            if self.record.status != "succeeded":
                self.driver.send_vehicle_setpoint(state.vehicle)
        except SeagraspError as exc:
            log.warning("grasp %s: could not command the robot to hold: %s", self.record.id, exc)

"""The console's state machine: what the robot is doing (phase) and the scan that runs.

One `Console` per app. Commands that move the robot go through it, so that a scan cannot
start while another runs (409) and the phase is always the robot's real state.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from server.config import CONFIG_DIR, Config
from server.drivers.base import ARM_JOINTS, CameraFrame, RobotDriver, VehiclePose
from server.errors import (
    ConflictError,
    DriverError,
    InvalidInputError,
    PipelineError,
    SeagraspError,
)
from server.grasps.executor import (
    PLACE_MAX_OFFSET_M,
    PUT_DOWN_MODES,
    ExecutionRunner,
    PutDownMode,
    PutDownRunner,
    grip_effort_Nm,
    hand_in_world,
    jaw_holds,
)
from server.grasps.planner import GraspPlanner, ik_summary
from server.grasps.store import AuditLog, GraspRecord, GraspStore
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.scan import ScanFrameResult
from server.pipeline.transforms import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from server.recording import RECORDING_FILE, ExecutionRecorder, ScanRecorder, is_complete, repair
from server.recording.disk import DataDisk
from server.scans import ScanParams, ScanRecord, ScanRunner, ScanStore

log = logging.getLogger(__name__)

Phase = Literal["idle", "scanning", "scanned", "planned", "executing", "succeeded", "failed",
                "aborted", "stopped"]
PHASES: tuple[str, ...] = ("idle", "scanning", "scanned", "planned", "executing", "succeeded",
                           "failed", "aborted", "stopped")
_SCAN_OUTCOME: dict[str, Phase] = {"done": "scanned", "failed": "failed", "aborted": "aborted"}
# Where `POST /api/arm/stow` puts the arm [rad]: folded up under the vehicle.
STOW_JOINTS_RAD = {"Slew": 0.0, "Shoulder": 0.1, "Elbow": 2.1, "JawRotate": 0.0}
# Largest single jog step [rad].
MAX_JOG_RAD = 0.2
JAW_OPEN_RAD = 0.6
# A put-down's recording, next to its grasp's (`put_down-2.mcap` and on for later ones).
PUT_DOWN_RECORDING = "put_down"
# Most stripe peaks sent per frame in a `scan_frame` event.
OVERLAY_PEAKS = 240

EventSink = Callable[[dict[str, Any]], None]
CloudSink = Callable[[str, npt.NDArray[np.float64], npt.NDArray[np.uint8]], None]


class Console:
    """Phase, scans and (later) grasps of one robot. Thread-safe."""

    def __init__(self, config: Config, driver: RobotDriver, *, events: EventSink | None = None,
                 cloud: CloudSink | None = None) -> None:
        self.config = config
        self.driver = driver
        self.kinematics = RobotKinematics.from_mjcf(CONFIG_DIR / "robot.xml")
        self.scans = ScanStore(config.server.data_dir)
        self.grasps = GraspStore(config.server.data_dir)
        self.audit = AuditLog(config.server.data_dir)
        # The data dir's usage and free-space floor, and the recordings' retention rule.
        self.disk = DataDisk(config.server.data_dir, config.recording)
        self._planner = GraspPlanner(RobotKinematics(self.kinematics.model), config)
        self._plan_lock = threading.Lock()
        self._execution: ExecutionRunner | None = None
        # Plans made before the last e-stop must be made again.
        self._stop_epoch_utc = ""
        # Plans and scans from before the last sim reset saw another scene.
        self._reset_epoch_utc = ""
        # A sim reset is rebuilding the scene: nothing else may start meanwhile.
        self._resetting = False
        self._events = events
        self._cloud = cloud
        self._lock = threading.Lock()
        self._phase: Phase = "idle"
        self._scan: ScanRunner | None = None
        self._repair_recordings()
        # A replay runs each recorded scan it reaches as a new scan entry.
        set_scan_handler, play = getattr(driver, "set_scan_handler", None), getattr(driver, "play", None)
        if callable(set_scan_handler) and callable(play):
            set_scan_handler(self._replayed_scan)
            set_end_handler = getattr(driver, "set_end_handler", None)
            if callable(set_end_handler):
                set_end_handler(self._replay_ended)
            play()

    @property
    def replaying(self) -> bool:
        """The driver plays a recording back: there is no robot to command."""
        return getattr(self.driver, "kind", "") == "replay"

    @property
    def phase(self) -> Phase:
        with self._lock:
            return self._phase_locked()

    def _phase_locked(self) -> Phase:
        # A scan or an execution that has just ended decides the phase even before its own
        # callback reaches the console.
        scan, execution = self._scan, self._execution
        if self._phase == "scanning" and scan is not None and scan.record.status != "running":
            self._phase = _SCAN_OUTCOME[scan.record.status]
        if self._phase == "executing" and execution is not None and execution.record.status != "executing":
            self._phase = execution.outcome_phase  # type: ignore[assignment]
        return self._phase

    def set_sinks(self, events: EventSink | None, cloud: CloudSink | None) -> None:
        self._events, self._cloud = events, cloud

    # -- scans -----------------------------------------------------------------------------

    def _refuse_if_busy(self, what: str, *, stopped_too: bool = True) -> None:
        busy = ("scanning", "executing", "stopped") if stopped_too else ("scanning", "executing")
        if self._resetting:
            raise ConflictError(f"cannot {what} while the scene is being reset: try again in a moment")
        if self._phase_locked() in busy:
            hint = " (clear the stop first)" if self._phase == "stopped" else ""
            raise ConflictError(f"cannot {what} while the console is {self._phase}{hint}")

    def _refuse_on_replay(self, what: str) -> None:
        if self.replaying:
            raise ConflictError(f"cannot {what}: the console is replaying a recording (its scans start "
                                "when playback reaches them; serve with --driver sim or zenoh to drive a robot)")

    def _require_link(self, what: str) -> None:
        """503 up front while the robot's link is lost: a command sent now would not arrive
        (and a task started now would fail at its first wait)."""
        if self.driver.is_connected:
            return
        age = getattr(getattr(self.driver, "link_status", None), "last_message_age_s", None)
        silent = f" (no joint state for {age:.1f} s)" if age is not None else ""
        raise DriverError(f"cannot {what}: the link to the robot is lost{silent}; not commanding until it is back")

    @property
    def holding(self) -> bool:
        """The jaw holds an object, by the console's own sensing: the test an execution's
        success uses (`server.grasps.executor.jaw_holds`). False before any robot state."""
        try:
            return jaw_holds(self.driver.read_state(), self.config.execution)
        except SeagraspError:
            return False

    def _held_grasp(self) -> tuple[GraspRecord, list[float]] | None:
        """The grasp whose object the jaw holds, with where its hand closed [m, world]: the
        last task's grasp once its jaw closed on something (its `lift` step), until a
        put-down of it succeeded."""
        runner = self._execution
        if runner is None or (isinstance(runner, PutDownRunner) and runner.record.status == "succeeded"):
            return None
        hand = next((st["hand_world_m"] for st in reversed(runner.record.steps)
                     if st.get("step") == "lift" and "hand_world_m" in st), None)
        return (runner.record, hand) if hand is not None else None

    def _refuse_if_holding(self, what: str, why: str = "") -> None:
        if not self.holding:
            return
        held = self._held_grasp()
        if held is None:  # closed by hand, or by a console that has since restarted
            raise ConflictError(f"cannot {what}: the jaw holds an object{why}: open the jaw first (POST /api/jaw)")
        raise ConflictError(f"cannot {what}: the jaw holds an object{why}: put it down first "
                            f"(POST /api/grasps/{held[0].id}/place) or open the jaw (POST /api/jaw)")

    def start_scan(self, params: ScanParams) -> ScanRecord:
        self._refuse_on_replay("start a scan")
        self._require_link("start a scan")
        with self._lock:
            self._refuse_if_busy("start a scan")
            self._refuse_if_holding("start a scan", " (it would hide the floor patch the scan tracks)")
            runner = self._new_scan(params)
            self._scan = runner
            self._phase = "scanning"
        return runner.start()

    def _new_scan(self, params: ScanParams, replay: bool = False) -> ScanRunner:
        # Kinematics is not thread-safe: each scan gets its own scratch data.
        runner = ScanRunner(self.driver, RobotKinematics(self.kinematics.model), self.config,
                            self.scans, params, on_progress=self._scan_progress, on_cloud=self._cloud,
                            on_frame=self._scan_frame, replay=replay)
        if self.config.recording.enabled:
            runner.recorder = ScanRecorder(self.scans.dir(runner.record.id) / RECORDING_FILE, self.config,
                                           self.driver, watch=self.disk)
        return runner

    def _replayed_scan(self, meta: dict[str, Any]) -> bool:
        """Playback reached a recorded scan (`meta`: its /seagrasp/scan/meta): run it as a new
        scan entry on the replayed frames, with the recorded sweep and floor template. False
        (the frames just play) while the console is busy or stopped."""
        p, roi = meta.get("params", {}), meta.get("roi")
        params = ScanParams(elbow_from=p.get("elbow_from"), elbow_to=p.get("elbow_to"), speed=p.get("speed"),
                            roi=tuple(roi) if roi else None)
        with self._lock:
            if self._phase in ("scanning", "executing", "stopped"):
                log.warning("replay: recorded scan %s not run: the console is %s", meta.get("scan_id"), self._phase)
                return False
            runner = self._new_scan(params, replay=True)
            self._scan = runner
            self._phase = "scanning"
        runner.start()
        log.info("replay: recorded scan %s runs as scan %s", meta.get("scan_id"), runner.record.id)
        return True

    def _replay_ended(self, playback: Any) -> None:
        """Playback reached the end of the recording (`playback`: the driver's Playback)."""
        log.info("replay: %s has played to its end", playback.recording)
        if self._events is not None:
            self._events({"type": "replay_ended", "recording": playback.recording,
                          "position_s": playback.position_s, "duration_s": playback.duration_s})

    def _repair_recordings(self) -> None:
        """Recordings cut short by a crash are rewritten whole (in the background: a big one
        takes a while; until then they read as they are); then the retention rule runs, on the
        same thread, so that it never removes a file being rewritten."""
        root = self.scans.root.parent
        broken = [p for p in (*root.glob(f"scans/*/{RECORDING_FILE}"), *root.glob(f"grasps/*/{RECORDING_FILE}"),
                              *root.glob(f"grasps/*/{PUT_DOWN_RECORDING}*.mcap"))
                  if not is_complete(p)]

        def run() -> None:
            for path in broken:
                try:
                    kept = repair(path)
                    log.info("recording %s was cut short: rewritten with its %s messages", path, kept)
                except Exception:  # one bad file must not keep the others broken
                    log.exception("could not repair recording %s", path)
            try:
                self.disk.apply_retention()
                self.disk.measure()
            except Exception:
                log.exception("could not apply the recordings' retention rule")

        threading.Thread(target=run, name="recording-repair", daemon=True).start()

    def abort_scan(self, scan_id: str) -> ScanRecord:
        record = self.scans.get(scan_id)
        runner = self._scan
        if runner is None or runner.record.id != scan_id or not runner.running:
            raise ConflictError(f"scan '{scan_id}' is not running (status {record.status})")
        runner.stop("aborted", "aborted by the operator")
        runner.join(10.0)
        return runner.record

    def running_scan(self) -> ScanRunner | None:
        runner = self._scan
        return runner if runner is not None and runner.running else None

    def stop_all(self, reason: str) -> None:
        """End whatever moves the robot (e-stop, link loss, shutdown)."""
        status = "aborted" if reason.startswith("aborted") else "failed"
        runner = self.running_scan()
        if runner is not None:
            runner.stop(status, reason)
            runner.join(10.0)
        execution = self._execution
        if execution is not None and execution.running:
            execution.stop(status, reason)
            execution.join(10.0)

    # -- grasps ----------------------------------------------------------------------------

    def plan_grasp(self, scan_id: str, p1: list[float], p2: list[float], width_m: float | None) -> GraspRecord:
        """Plan on a finished scan's cloud (nothing moves). Raises 404 / 409 / 422."""
        scan = self.scans.get(scan_id)
        with self._lock:
            self._refuse_if_busy("plan a grasp", stopped_too=False)
        if scan.status == "running":
            raise ConflictError(f"scan '{scan_id}' is still running")
        if scan.T_world_camera is None or scan.points == 0:
            raise PipelineError(f"scan '{scan_id}' has no points to plan on")
        points, _ = self.scans.load_cloud(scan_id)
        info = self.driver.camera_info
        nav = self.driver.read_state().vehicle
        with self._plan_lock:
            planned = self._planner.plan(points, np.array(scan.T_world_camera), info.K, (info.width, info.height),
                                         p1, p2, width_m, (nav.x, nav.y, nav.z, nav.yaw))
        plan, ik, T_G = planned.plan, planned.ik, planned.T_world_grasp
        record = GraspRecord(
            id=self.grasps.new_id(), scan_id=scan_id, created_utc=datetime.now(UTC).isoformat(),
            p1=[float(v) for v in p1], p2=[float(v) for v in p2],
            width_m=float(width_m if width_m is not None else self.config.grasp.slab_width_m),
            grasp={"position": T_G[:3, 3].tolist(), "quaternion_wxyz": matrix_to_quat_wxyz(T_G[:3, :3]).tolist()},
            depth_m=plan.depth_m, points_used=plan.points_used, object_width_m=plan.width_m,
            vehicle_pose=dict(zip(("x", "y", "z", "yaw"), map(float, ik.q_vehicle), strict=True)),
            arm_joints={n: float(v) for n, v in ik.arm_joints.items()},
            ik=ik_summary(ik), jaw_open_rad=planned.jaw_open_rad,
            pregrasp_vehicle_pose=dict(zip(("x", "y", "z", "yaw"), planned.pregrasp_vehicle, strict=True)),
            floor_z_m=plan.floor_z_m, planned_from_vehicle=nav.as_dict(),
            cropped_points=plan.points_world.tolist())
        self.grasps.add(record)
        with self._lock:
            if self._phase not in ("scanning", "executing", "stopped"):
                self._phase = "planned"
        return record

    def approve(self, grasp_id: str, client: str | None) -> GraspRecord:
        record = self.grasps.get(grasp_id)
        try:
            self._refuse_on_replay("execute a grasp")
            self._require_link("execute a grasp")
            with self._lock:
                self._refuse_if_busy("execute a grasp")
                self._refuse_if_holding("execute a grasp")
                if record.status != "planned":
                    raise ConflictError(f"grasp '{grasp_id}' is {record.status}, not planned: plan again")
                if record.created_utc < self._stop_epoch_utc:
                    raise ConflictError(f"grasp '{grasp_id}' was planned before the last stop: plan again")
                if record.created_utc < self._reset_epoch_utc:
                    raise ConflictError(f"grasp '{grasp_id}' is stale: it was planned before the scene was reset; "
                                        "scan and plan again")
                if self.scans.get(record.scan_id).created_utc < self._reset_epoch_utc:
                    raise ConflictError(f"grasp '{grasp_id}' is stale: its scan '{record.scan_id}' was taken before "
                                        "the scene was reset; scan and plan again")
                latest = self.scans.latest()
                if latest is not None and latest.id != record.scan_id:
                    raise ConflictError(f"grasp '{grasp_id}' is stale: scan '{latest.id}' is newer; plan on it")
                nav = self.driver.read_state().vehicle
                d, dyaw = nav.distance_to(VehiclePose(**record.planned_from_vehicle))
                if d > self.config.execution.stale_m or dyaw > self.config.execution.stale_rad:
                    raise ConflictError(f"grasp '{grasp_id}' is stale: the vehicle moved {1e3 * d:.0f} mm since "
                                        "planning; plan again")
                q = record.grasp["quaternion_wxyz"]
                T_G = np.eye(4)
                T_G[:3, :3] = quat_wxyz_to_matrix(q)
                T_G[:3, 3] = record.grasp["position"]
                recorder = (ExecutionRecorder(self.grasps.root / record.id / RECORDING_FILE, self.config,
                                              self.driver, watch=self.disk)
                            if self.config.recording.enabled else None)
                runner = ExecutionRunner(self.driver, self._planner, self.config, self.grasps, record, T_G,
                                         on_update=self._grasp_update, recorder=recorder)
                self._execution = runner
                self._phase = "executing"
                runner.start()
        except SeagraspError as exc:
            self.audit.append(client, "approve", f"refused: {exc.message}", grasp_id=grasp_id)
            raise
        self.audit.append(client, "approve", "executing", grasp_id=grasp_id)
        return record

    def abort_grasp(self, grasp_id: str, client: str | None) -> GraspRecord:
        record = self.grasps.get(grasp_id)
        runner = self._execution
        if runner is None or runner.record.id != grasp_id or not runner.running:
            self.audit.append(client, "abort", "refused: not executing", grasp_id=grasp_id)
            raise ConflictError(f"grasp '{grasp_id}' is not executing (status {record.status})")
        runner.stop("aborted", "aborted by the operator")
        runner.join(10.0)
        self.audit.append(client, "abort", runner.record.status, grasp_id=grasp_id)
        return runner.record

    def put_down(self, grasp_id: str, mode: PutDownMode, client: str | None) -> GraspRecord:
        """Put down what grasp `grasp_id` holds, as a robot task on its record
        (`PutDownRunner`: "place" sets it back where it was grasped, "release" lets go where
        it is; both stow the arm): phase `executing`, then `idle`. 409 while busy or stopped,
        when the jaw holds nothing or not this grasp's object; 503 while the link is lost."""
        if mode not in PUT_DOWN_MODES:
            raise InvalidInputError(f"mode '{mode}' is unknown: allowed {' | '.join(PUT_DOWN_MODES)}")
        record = self.grasps.get(grasp_id)
        try:
            self._refuse_on_replay("put an object down")
            self._require_link("put the object down")
            with self._lock:
                self._refuse_if_busy("put the object down")
                held = self._held_grasp()
                if not self.holding:
                    raise ConflictError(f"grasp '{grasp_id}' holds nothing: the jaw holds no object (it stands "
                                        "fully closed or open), so there is nothing to put down")
                if held is None or held[0].id != grasp_id:
                    whose = (f"grasp '{held[0].id}' holds it" if held is not None else
                             "no grasp of this console closed it (open the jaw by hand: POST /api/jaw)")
                    raise ConflictError(f"grasp '{grasp_id}' does not hold what the jaw holds: {whose}")
                hand_at_grasp = np.asarray(held[1])
                T_G = np.eye(4)
                T_G[:3, :3] = quat_wxyz_to_matrix(record.grasp["quaternion_wxyz"])
                T_G[:3, 3] = record.grasp["position"]
                if mode == "place":
                    # The lift went up -G's Z: how far the hand is off that line, not off the vertical.
                    hand = hand_in_world(RobotKinematics(self.kinematics.model), self.driver.read_state())
                    d, up = hand - hand_at_grasp, -T_G[:3, 2]
                    beside = float(np.linalg.norm(d - (d @ up) * up))
                    if beside > PLACE_MAX_OFFSET_M:
                        raise ConflictError(f"cannot place grasp '{grasp_id}' back: the hand is {1e3 * beside:.0f} mm "
                                            "off the line it was lifted along; release it here (mode \"release\")")
                grasp_dir = self.grasps.root / record.id
                n = len(list(grasp_dir.glob(f"{PUT_DOWN_RECORDING}*.mcap"))) if grasp_dir.is_dir() else 0
                path = grasp_dir / (f"{PUT_DOWN_RECORDING}.mcap" if n == 0 else f"{PUT_DOWN_RECORDING}-{n + 1}.mcap")
                recorder = (ExecutionRecorder(path, self.config, self.driver, watch=self.disk)
                            if self.config.recording.enabled else None)
                runner = PutDownRunner(self.driver, self._planner, self.config, self.grasps, record, T_G, mode=mode,
                                       hand_at_grasp_world=hand_at_grasp, stow_joints_rad=STOW_JOINTS_RAD,
                                       on_update=self._grasp_update, recorder=recorder)
                self._execution = runner
                self._phase = "executing"
                runner.start()
        except SeagraspError as exc:
            self.audit.append(client, "put_down", f"refused: {exc.message}", grasp_id=grasp_id, mode=mode)
            raise
        self.audit.append(client, "put_down", "executing", grasp_id=grasp_id, mode=mode)
        return record

    def _grasp_update(self, record: GraspRecord) -> None:
        if record.status != "executing":
            runner = self._execution
            outcome = runner.outcome_phase if runner is not None and runner.record is record else record.status
            with self._lock:
                if self._phase == "executing":
                    self._phase = outcome  # type: ignore[assignment]
        if self._events is not None:
            self._events({"type": "grasp_progress", "id": record.id, "status": record.status,
                          "step": record.step, "error": record.error})

    # -- e-stop and manual control -----------------------------------------------------------

    def stop(self, client: str | None) -> None:
        """E-stop: end scans and executions, hold arm and vehicle where they are (station
        keeping stays on, the jaw keeps its grip); `stopped` until `clear_stop`."""
        with self._lock:
            self._phase = "stopped"
            self._stop_epoch_utc = datetime.now(UTC).isoformat()
        self.stop_all("aborted: emergency stop")
        self._hold()
        with self._lock:
            self._phase = "stopped"
        self.audit.append(client, "stop", "stopped")
        if self._events is not None:
            self._events({"type": "stop", "stopped": True})

    def clear_stop(self, client: str | None) -> None:
        with self._lock:
            if self._phase != "stopped":
                self.audit.append(client, "stop_clear", f"refused: {self._phase}")
                raise ConflictError(f"the console is not stopped (phase {self._phase})")
            self._phase = "idle"
        resume = getattr(self.driver, "resume", None)
        if self.replaying and callable(resume):
            resume()
        self.audit.append(client, "stop_clear", "idle")
        if self._events is not None:
            self._events({"type": "stop", "stopped": False})

    def _hold(self) -> None:
        pause = getattr(self.driver, "pause", None)
        if self.replaying and callable(pause):
            pause()  # a replay's stop pauses playback: there is no robot to hold
            return
        state = self.driver.read_state()
        self.driver.send_joint_targets({n: state.joints[n] for n in ARM_JOINTS if n != "JawOpening"})
        self.driver.send_vehicle_setpoint(state.vehicle)

    def _manual(self, client: str | None, command: str, targets: dict[str, float],
                speeds: dict[str, float] | None = None) -> dict[str, float]:
        try:
            self._refuse_on_replay(f"run '{command}'")
            self._require_link(f"run '{command}'")
            with self._lock:
                self._refuse_if_busy(f"run '{command}'")
        except SeagraspError as exc:
            self.audit.append(client, command, f"refused: {exc.message}")
            raise
        sent = self.driver.send_joint_targets(targets, speeds)
        self.audit.append(client, command, "sent", targets=sent)
        return sent

    def jaw(self, open_: bool, client: str | None) -> dict[str, float]:
        target = JAW_OPEN_RAD if open_ else self.config.execution.jaw_closed_rad
        effort = None if open_ else {"JawOpening": grip_effort_Nm(self.config.execution)}
        try:
            self._refuse_on_replay("move the jaw")
            self._require_link("move the jaw")
            with self._lock:
                self._refuse_if_busy("move the jaw")
        except SeagraspError as exc:
            self.audit.append(client, "jaw", f"refused: {exc.message}")
            raise
        sent = self.driver.send_joint_targets({"JawOpening": target}, None, effort)
        self.audit.append(client, "jaw", "sent", targets=sent)
        return sent

    def stow(self, client: str | None) -> dict[str, float]:
        return self._manual(client, "stow", dict(STOW_JOINTS_RAD))

    def jog(self, joint: str, delta_rad: float, client: str | None) -> dict[str, float]:
        if joint not in ARM_JOINTS:
            raise InvalidInputError(f"joint '{joint}' is unknown: allowed {', '.join(ARM_JOINTS)}")
        if not (abs(delta_rad) <= MAX_JOG_RAD):
            raise InvalidInputError(f"delta_rad must be within +/-{MAX_JOG_RAD} rad, got {delta_rad}")
        current = self.driver.read_state().joints[joint]
        return self._manual(client, "jog", {joint: current + delta_rad})

    def current_scan(self) -> ScanRecord | None:
        """The newest scan of the scene as it is now: None after a sim reset until the next
        scan (the scans from before it stay listed, but show a world that is gone)."""
        latest = self.scans.latest()
        if latest is None or latest.created_utc < self._reset_epoch_utc:
            return None
        return latest

    def reset_scene(self, rebuild: Callable[[int, str], object], seed: int, scene: str,
                    client: str | None) -> Phase:
        """Sim only: `rebuild(seed, scene)` (the sim driver's reset, which poses the robot at
        its start, holding still) and return to `idle`. Refused (409) while a scan or an
        execution runs or while stopped, since their commands would carry on in the new scene.
        Plans and scans from before it are stale from then on. Returns the phase after it
        (`stopped` if a stop came in meanwhile)."""
        try:
            with self._lock:
                self._refuse_if_busy("reset the scene")
                self._resetting = True
        except ConflictError as exc:
            self.audit.append(client, "sim_reset", f"refused: {exc.message}", seed=seed, scene=scene)
            raise
        try:
            rebuild(seed, scene)
        except Exception as exc:
            with self._lock:
                self._resetting = False
            self.audit.append(client, "sim_reset", f"failed: {exc}", seed=seed, scene=scene)
            raise
        with self._lock:
            self._resetting = False
            self._reset_epoch_utc = datetime.now(UTC).isoformat()
            if self._phase != "stopped":  # an e-stop during the rebuild stands
                self._phase = "idle"
            phase = self._phase
        self.audit.append(client, "sim_reset", phase, seed=seed, scene=scene)
        if self._events is not None:
            self._events({"type": "sim_reset", "seed": seed, "scene": scene, "phase": phase})
        return phase

    def _scan_frame(self, record: ScanRecord, frame: CameraFrame, result: ScanFrameResult) -> None:
        """Per-frame overlay for the pages: the stripe's peaks [u, v] (at most
        `OVERLAY_PEAKS`) and the tracked floor patch (centre [px], angle [rad], size [px])."""
        if self._events is None:
            return
        step = max(1, (len(result.peaks) + OVERLAY_PEAKS - 1) // OVERLAY_PEAKS)
        peaks = result.peaks[::step, ::-1]  # [row, col] -> [u, v]
        roi = record.roi or [0, 0, 0, 0]
        self._events({"type": "scan_frame", "id": record.id, "seq": frame.seq, "stamp_s": frame.stamp_s,
                      "converged": result.converged, "peaks": np.round(peaks, 1).tolist(),
                      "template": {"x": result.track_x_px, "y": result.track_y_px,
                                   "theta": result.track_theta_rad, "w": roi[2], "h": roi[3]}})

    def _scan_progress(self, record: ScanRecord) -> None:
        if not self._scan or record.id != self._scan.record.id:
            return
        if record.status != "running":
            with self._lock:
                if self._phase == "scanning":
                    self._phase = _SCAN_OUTCOME[record.status]
        if self._events is not None:
            self._events({"type": "scan_progress", "id": record.id, "status": record.status,
                          "progress": record.progress, "frames": record.frames,
                          "frames_received": record.frames_received, "points": record.points,
                          "error": record.error})

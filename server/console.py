"""The console's state machine: what the robot is doing (its phase) and the task that runs.

One `Console` per app. Every command that moves the robot goes through it: it is refused
(409) unless the console's phase may go where the command leads (`TRANSITIONS`, today's
behaviour written down), while the link is lost (503), while the jaw holds an object where
that matters, during a replay or a sim reset. The phase changes in one place, `_enter`, which
also publishes it; a task (`server.tasks`) reports its end through one callback,
`_task_ended`, which enters the task's outcome phase in the same critical section in which
the task writes its outcome into its record. No phase is ever inferred from a task's state.
"""

from __future__ import annotations

import logging
import threading
import weakref
from collections.abc import Callable, Mapping
from dataclasses import replace
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.base import CameraFrame, Playback, RemoteLink, RobotDriver
from server.errors import (
    ConflictError,
    DriverError,
    InvalidInputError,
    NotFoundError,
    PipelineError,
    SeagraspError,
)
from server.events import (
    Event,
    GraspProgressEvent,
    Phase,
    PhaseEvent,
    ReplayEndedEvent,
    ScanFrameEvent,
    ScanProgressEvent,
    SimResetEvent,
    StopEvent,
)
from server.grasps.store import AuditLog, GraspRecord, GraspStore, Point3
from server.pipeline.coverage import CoverageMap, later_sweeps_of, scan_coverage
from server.pipeline.grasp import PreparedCloud
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import GraspPose, IKSummary, plan_grasp_motion
from server.pipeline.pose import Pose
from server.pipeline.relocalisation import Relocalisation, Relocaliser
from server.pipeline.scan import ScanFrameResult
from server.pipeline.suggest import Candidates, Suggestions, find_candidates, suggest_grasps
from server.recording import RECORDING_FILE, ExecutionRecorder, ScanRecorder
from server.recording.disk import DataDisk
from server.robot.model import DescribedJoint, Description, JointType, read_description
from server.scans.store import ScanRecord, ScanStore
from server.tasks import (
    PLACE_MAX_OFFSET_M,
    PUT_DOWN_MODES,
    GraspTask,
    PutDownMode,
    PutDownTask,
    RobotTask,
    ScanParams,
    ScanTask,
    TaskKind,
    grip_effort,
    hand_in_world,
    jaw_holds,
)
from server.tasks.calibration import (
    CalibrationRecord,
    CalibrationStore,
    CalibrationTask,
    calibrate_from_recordings,
    record_transform,
)
from server.tasks.floor_watch import FloorWatch

log = logging.getLogger(__name__)

# Where a phase may go. From a settled phase: a scan (`scanning`), a plan on a finished scan
# (`planned`), a robot task on a grasp (`executing`: approving a plan, which its own checks
# keep to a fresh one, so in practice from `planned`; or putting down what a grasp holds,
# from wherever its grasp left the console, a cleared stop's `idle` included), an e-stop, and
# a sim reset (`idle`). A task ends in its outcome (a put-down that succeeded in `idle`) or,
# after an e-stop, stays `stopped`; a second e-stop changes nothing; clearing it gives `idle`.
SETTLED: tuple[Phase, ...] = ("idle", "scanned", "planned", "succeeded", "failed", "aborted")
TRANSITIONS: Mapping[Phase, frozenset[Phase]] = {
    **{
        p: frozenset({"scanning", "calibrating", "planned", "executing", "stopped", "idle"})
        for p in SETTLED
    },
    "scanning": frozenset({"scanned", "failed", "aborted", "stopped"}),
    # A laser calibration ends in the phase it left (or stopped).
    "calibrating": frozenset({*SETTLED, "stopped"}),
    "executing": frozenset({"succeeded", "failed", "aborted", "stopped", "idle"}),
    "stopped": frozenset({"idle", "stopped"}),
}
# The phase a running task of each kind keeps the console in.
_TASK_PHASE: dict[str, Phase] = {
    "scan": "scanning",
    "grasp": "executing",
    "calibration": "calibrating",
}
_SCAN_OUTCOME: dict[str, Phase] = {"done": "scanned", "failed": "failed", "aborted": "aborted"}
# Largest single jog step of a revolute joint [rad] and of a prismatic one [m].
MAX_JOG_RAD = 0.2
MAX_JOG_M = 0.05
MAX_JOG: Mapping[JointType, float] = {"revolute": MAX_JOG_RAD, "prismatic": MAX_JOG_M}
# The unit of a joint's value, by its type.
JOINT_UNIT: Mapping[JointType, str] = {"revolute": "rad", "prismatic": "m"}
# A put-down's recording, next to its grasp's (`put_down-2.mcap` and on for later ones).
PUT_DOWN_RECORDING = "put_down"
# Most stripe peaks sent per frame in a `scan_frame` event.
OVERLAY_PEAKS = 240

EventSink = Callable[[Event], None]
CloudSink = Callable[[str, npt.NDArray[np.float64], npt.NDArray[np.uint8]], None]


def _T_world_grasp(record: GraspRecord) -> npt.NDArray[np.float64]:  # noqa: N802
    """(4, 4) G of a plan; ConflictError for a record without one (it was never planned)."""
    if record.grasp is None:
        raise ConflictError(f"grasp '{record.id}' has no grasp frame: plan again")
    return record.grasp.as_matrix()


class Console:
    """Phase, scans and grasps of one robot. Thread-safe."""

    def __init__(
        self,
        config: Config,
        driver: RobotDriver,
        *,
        events: EventSink | None = None,
        cloud: CloudSink | None = None,
    ) -> None:
        self.config = config
        self.driver = driver
        self.robot = config.robot
        # The robot's description: its joints' types and limits, its mimic joints.
        self.description: Description = read_description(config.robot.description_path)
        self.kinematics = RobotKinematics.from_robot(config.robot)
        # The camera's OpenCV optical frame in the vehicle frame (4, 4) [m]: it is on the hull,
        # so its pose for the vehicle at the origin is the mount.
        self.T_vehicle_camera = self.kinematics.copy().T_world_camera(np.zeros(4))
        self.scans = ScanStore(config.server.data_dir)
        self.grasps = GraspStore(config.server.data_dir)
        # The laser calibration: the one in use (applied to every scan's kinematics from now
        # on), the latest attempt and the task that runs one.
        self.calibrations = CalibrationStore(config.server.data_dir, config.robot.name)
        self._calibration_in_use: CalibrationRecord | None = self.calibrations.in_use()
        self._calibration_latest: CalibrationRecord | None = (
            self.calibrations.latest() or self._calibration_in_use
        )
        self._calibration: CalibrationTask | None = None
        self._calibration_from: Phase = "idle"
        self.kinematics.laser_correction = record_transform(self._calibration_in_use)
        self.audit = AuditLog(config.server.data_dir)
        # The data dir's usage and free-space floor, and the recordings' retention rule.
        self.disk = DataDisk(config.server.data_dir, config.recording)
        # Planning's own solver and scratch data (neither is thread-safe), under `_plan_lock`.
        self._ik = VehicleArmIK.from_robot(config.robot, config.ik)
        self._plan_kinematics = self.kinematics.copy()
        self._plan_lock = threading.Lock()
        # The last scan planned on: its cloud prepared for many plans and, once asked for, the
        # suggestions' candidates on it (`_prepared_cloud`), under `_plan_lock`.
        self._prepared: tuple[str, tuple[int, int], PreparedCloud, Candidates | None] | None = None
        # The last task of each kind (the execution's record tells what the jaw holds).
        self._scan: ScanTask | None = None
        self._execution: GraspTask | None = None
        # The finished scan whose floor the camera follows (its relocalisation), until the
        # next scan or a sim reset: None when no scan is being held.
        self._floor_watch: FloorWatch | None = None
        # Plans made before the last e-stop must be made again.
        self._stop_epoch_utc = ""
        # Plans and scans from before the last sim reset saw another scene.
        self._reset_epoch_utc = ""
        # A sim reset is rebuilding the scene: nothing else may start meanwhile.
        self._resetting = False
        self._events = events
        self._cloud = cloud
        # Reentrant: a task that fails to start reports its end on the caller's thread.
        self._lock = threading.RLock()
        self._phase: Phase = "idle"
        # A replay runs each recorded scan it reaches as a new scan entry.
        if isinstance(driver, Playback):
            driver.set_scan_handler(self._replayed_scan)
            driver.set_end_handler(self._replay_ended)
            driver.play()

    # -- the state machine -----------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        with self._lock:
            return self._phase

    def _enter(self, phase: Phase) -> None:
        """Go to `phase` (the lock held) and tell the pages; ConflictError if `TRANSITIONS`
        does not allow it from the current phase."""
        if phase not in TRANSITIONS[self._phase]:
            raise ConflictError(f"the console cannot go from {self._phase} to {phase}")
        self._phase = phase
        self._publish(PhaseEvent(phase))

    def _task_ended(self, task: RobotTask, status: str, settle: Callable[[], None]) -> None:
        """A task's end (its `on_end`, on its thread): the console enters the task's outcome,
        if the task is the one the phase is about (not after an e-stop, which stands), and the
        task writes its outcome into its record, both under the lock: whoever reads the phase
        afterwards reads the outcome too, and a record that says it ended comes with its phase."""
        if isinstance(task, CalibrationTask):
            self._calibration_ended(task, status, settle)
            return
        with self._lock:
            current = self._scan if task.kind == "scan" else self._execution
            if task is current and self._phase == _TASK_PHASE[task.kind]:
                if isinstance(task, GraspTask):
                    self._enter(task.outcome_phase(status))  # type: ignore[arg-type]
                else:
                    self._enter(_SCAN_OUTCOME[status])
            settle()
        if isinstance(task, ScanTask) and status == "done" and task is self._scan:
            # Off the task's end: its record is persisted once this returns.
            threading.Thread(
                target=self._hold_floor, args=(task,), name="floor-hold", daemon=True
            ).start()
        if isinstance(task, ScanTask) and task.record.points and task.record.T_world_camera:
            # A plan or suggestions come next: prepare for them meanwhile.
            threading.Thread(
                target=self._warm_up, args=(task.record,), name="plan-warm-up", daemon=True
            ).start()

    # -- relocalisation ----------------------------------------------------------------------

    def _hold_floor(self, task: ScanTask) -> None:
        """Follow a finished scan's floor on the live frames from now on (`FloorWatch`); a scan
        the odometry cannot go on from is held by nothing (its plans run on the navigation).
        Nothing is held once another scan or a reset has come meanwhile."""
        rec = task.record
        anchor = task.floor_anchor()
        if anchor is None or rec.T_world_camera is None:
            return
        try:
            r, g, b = self.config.laser.color_rgb
            relocaliser = Relocaliser(
                anchor,
                np.asarray(rec.T_world_camera, dtype=np.float64),
                self.T_vehicle_camera,
                self.kinematics.copy(),
                points_world=task.cloud()[0],
                laser_rgb=(int(r), int(g), int(b)),
                drift_m=self.config.execution.navigation_drift_m,
                drift_rate_mps=self.config.execution.navigation_drift_mps,
            )
        except SeagraspError as exc:
            log.warning("scan %s: its floor cannot be followed: %s", rec.id, exc)
            return
        watch = FloorWatch(self.driver, relocaliser, rec.id)
        with self._lock:
            if (
                self._scan is not task
                or self._phase == "scanning"
                or self._resetting
                or rec.created_utc < self._reset_epoch_utc
            ):
                return
            previous, self._floor_watch = self._floor_watch, watch
            watch.start()
        # A console dropped without `close` (scripts, tests) does not leave it running.
        weakref.finalize(self, watch.stop, 0.0)
        if previous is not None:
            previous.stop()

    def _release_floor(self) -> None:
        with self._lock:
            watch, self._floor_watch = self._floor_watch, None
        if watch is not None:
            watch.stop()

    def relocalisation(self, scan_id: str | None = None) -> Relocalisation | None:
        """The held scan's relocalisation (visual minus navigation, world frame), None when no
        scan is being held (or, with `scan_id`, when that scan is not the one held) or before
        its first frame."""
        watch = self._floor_watch
        if watch is None or (scan_id is not None and watch.scan_id != scan_id):
            return None
        return watch.latest

    def _relocalisation_of(self, scan_id: str) -> Callable[[], Relocalisation | None] | None:
        """What an execution of a plan on `scan_id` corrects its targets by: the held scan's
        relocalisation, None (the navigation alone) when that scan's floor is not held."""
        watch = self._floor_watch
        if watch is None or watch.scan_id != scan_id:
            return None
        return lambda: watch.latest

    def relocalisation_state(self) -> dict[str, float | bool] | None:
        """`/api/state` `relocalisation`: {ok, dx_m, dy_m, dz_m, dyaw_rad, age_s}, or None when
        no scan is being held."""
        watch = self._floor_watch
        if watch is None:
            return None
        latest = watch.latest
        try:
            now_s = self.driver.read_state().stamp_s
        except SeagraspError:
            now_s = latest.stamp_s if latest is not None else 0.0
        if latest is None:  # held, not yet seen on a live frame
            return {
                "ok": False,
                "dx_m": 0.0,
                "dy_m": 0.0,
                "dz_m": 0.0,
                "dyaw_rad": 0.0,
                "age_s": 0.0,
            }
        return latest.as_dict(now_s)

    def close(self) -> None:
        """Stop following the floor (the app's shutdown)."""
        self._release_floor()

    def _warm_up(self, scan: ScanRecord) -> None:
        """Prepare a finished scan's cloud and the suggestions' candidates on it (off the
        request's time: `POST /api/scans/{id}/suggestions` then only plans)."""
        try:
            with self._plan_lock:
                self._prepared_cloud(scan, candidates=True)
        except Exception as exc:  # the route does it again, and reports what fails
            log.warning("scan %s: could not prepare it for planning: %s", scan.id, exc)

    def _publish(self, event: Event) -> None:
        if self._events is not None:
            self._events(event)

    @property
    def replaying(self) -> bool:
        """The driver plays a recording back: there is no robot to command."""
        return isinstance(self.driver, Playback)

    def set_sinks(self, events: EventSink | None, cloud: CloudSink | None) -> None:
        self._events, self._cloud = events, cloud

    # -- refusals ----------------------------------------------------------------------------

    def _refuse_if_busy(self, what: str, *, stopped_too: bool = True) -> None:
        busy = (
            ("scanning", "executing", "calibrating", "stopped")
            if stopped_too
            else ("scanning", "executing", "calibrating")
        )
        if self._resetting:
            raise ConflictError(
                f"cannot {what} while the scene is being reset: try again in a moment"
            )
        if self._phase in busy:
            hint = " (clear the stop first)" if self._phase == "stopped" else ""
            raise ConflictError(f"cannot {what} while the console is {self._phase}{hint}")

    def _refuse_on_replay(self, what: str) -> None:
        if self.replaying:
            raise ConflictError(
                f"cannot {what}: the console is replaying a recording (its scans start "
                "when playback reaches them; serve with --driver sim or zenoh to drive a robot)"
            )

    def _require_link(self, what: str) -> None:
        """503 up front while the robot's link is lost: a command sent now would not arrive
        (and a task started now would fail at its first wait)."""
        if self.driver.is_connected:
            return
        age = (
            self.driver.link_status.last_message_age_s
            if isinstance(self.driver, RemoteLink)
            else None
        )
        silent = f" (no joint state for {age:.1f} s)" if age is not None else ""
        raise DriverError(
            f"cannot {what}: the link to the robot is lost{silent}; not commanding until it is back"
        )

    @property
    def holding(self) -> bool:
        """The jaw holds an object, by the console's own sensing: the test an execution's
        success uses (`server.tasks.grasp.jaw_holds`). False before any robot state."""
        try:
            return jaw_holds(self.driver.read_state(), self.robot, self.config.execution)
        except SeagraspError:
            return False

    def _held_grasp(self) -> tuple[GraspRecord, Point3] | None:
        """The grasp whose object the jaw holds, with where its hand closed [m, world]: the
        last task's grasp once its jaw closed on something (its `lift` step), until a
        put-down of it succeeded."""
        task = self._execution
        if task is None or (isinstance(task, PutDownTask) and task.record.status == "succeeded"):
            return None
        hand = next(
            (
                st.hand_world_m
                for st in reversed(task.record.steps)
                if st.step == "lift" and st.hand_world_m is not None
            ),
            None,
        )
        return (task.record, hand) if hand is not None else None

    def _refuse_if_holding(self, what: str, why: str = "") -> None:
        if not self.holding:
            return
        held = self._held_grasp()
        if held is None:  # closed by hand, or by a console that has since restarted
            raise ConflictError(
                f"cannot {what}: the jaw holds an object{why}: open the jaw first (POST /api/jaw)"
            )
        raise ConflictError(
            f"cannot {what}: the jaw holds an object{why}: put it down first "
            f"(POST /api/grasps/{held[0].id}/place) or open the jaw (POST /api/jaw)"
        )

    # -- scans -----------------------------------------------------------------------------

    def start_scan(self, params: ScanParams) -> ScanRecord:
        self._refuse_on_replay("start a scan")
        self._require_link("start a scan")
        with self._lock:
            self._refuse_if_busy("start a scan")
            self._refuse_if_holding(
                "start a scan", " (it would hide the floor patch the scan tracks)"
            )
            task = self._new_scan(params)
            self._scan = task
            self._enter("scanning")
        self._release_floor()
        task.start()
        return task.record

    def _new_scan(self, params: ScanParams, replay: bool = False) -> ScanTask:
        # Kinematics is not thread-safe: each scan gets its own scratch data.
        task = ScanTask(
            self.driver,
            self.kinematics.copy(),
            self.config,
            self.scans,
            params,
            on_progress=self._scan_progress,
            on_cloud=self._cloud,
            on_frame=self._scan_frame,
            on_end=self._task_ended,
            replay=replay,
        )
        # The calibration the scan's kinematics (a copy) carries, in its meta and recording.
        task.record.laser_calibration = self.laser_calibration_in_use()
        if self.config.recording.enabled:
            task.recorder = ScanRecorder(
                self.scans.dir(task.record.id) / RECORDING_FILE,
                self.config,
                self.driver,
                watch=self.disk,
            )
        return task

    def _replayed_scan(self, meta: dict[str, Any]) -> bool:
        """Playback reached a recorded scan (`meta`: its /seagrasp/scan/meta): run it as a new
        scan entry on the replayed frames, with the recorded sweep and floor template. False
        (the frames just play) while the console is busy or stopped."""
        p, roi = meta.get("params", {}), meta.get("roi")
        # Scans recorded before robot packages name the sweep by its ARM 5E joint.
        params = ScanParams(
            sweep_from=p.get("sweep_from", p.get("elbow_from")),
            sweep_to=p.get("sweep_to", p.get("elbow_to")),
            speed=p.get("speed"),
            roi=tuple(roi) if roi else None,
        )
        with self._lock:
            if self._phase in ("scanning", "executing", "stopped"):
                log.warning(
                    "replay: recorded scan %s not run: the console is %s",
                    meta.get("scan_id"),
                    self._phase,
                )
                return False
            task = self._new_scan(params, replay=True)
            self._scan = task
            self._enter("scanning")
        self._release_floor()
        task.start()
        log.info("replay: recorded scan %s runs as scan %s", meta.get("scan_id"), task.record.id)
        return True

    def _replay_ended(self, playback: Any) -> None:
        """Playback reached the end of the recording (`playback`: the driver's Playback)."""
        log.info("replay: %s has played to its end", playback.recording)
        self._publish(
            ReplayEndedEvent(playback.recording, playback.position_s, playback.duration_s)
        )

    def abort_scan(self, scan_id: str) -> ScanRecord:
        record = self.scans.get(scan_id)
        task = self._scan
        if task is None or task.record.id != scan_id or not task.running:
            raise ConflictError(f"scan '{scan_id}' is not running (status {record.status})")
        task.stop("aborted", "aborted by the operator")
        task.join(10.0)
        return task.record

    def wait_scan_wrapped_up(self, scan_id: str, timeout_s: float = 10.0) -> None:
        """Once a scan's status has left "running", its task still closes its recording:
        wait (up to `timeout_s`, wall) for that, so its files are whole when read."""
        task = self._scan
        if task is not None and task.record.id == scan_id and task.record.status != "running":
            task.join(timeout_s)

    def running_scan(self) -> ScanTask | None:
        task = self._scan
        return task if task is not None and task.running else None

    def running_task(self) -> RobotTask | None:
        """The scan, grasp or calibration task that runs now, if any."""
        for task in (self._scan, self._execution, self._calibration):
            if task is not None and task.running:
                return task
        return None

    def abort(self, client: str | None) -> tuple[TaskKind, str]:
        """Abort whatever task runs (a scan, an execution or a put-down) and return its kind
        and id (a put-down's is its grasp's). 409 when nothing runs. Audited."""
        task = self.running_task()
        if task is None:
            self.audit.append(client, "abort", "refused: nothing runs")
            raise ConflictError("nothing to abort: no scan, execution or put-down runs")
        if isinstance(task, GraspTask):
            self.abort_grasp(task.id, client)
            return "grasp", task.id
        if isinstance(task, CalibrationTask):
            task.stop("aborted", "aborted by the operator")
            task.join(10.0)
            self.audit.append(client, "abort", task.record.status, calibration_id=task.id)
            return "calibration", task.id
        try:
            record = self.abort_scan(task.id)
        except ConflictError as exc:
            self.audit.append(client, "abort", f"refused: {exc.message}", scan_id=task.id)
            raise
        self.audit.append(client, "abort", record.status, scan_id=task.id)
        return "scan", task.id

    def stop_all(self, reason: str) -> None:
        """End whatever moves the robot (e-stop, link loss, shutdown)."""
        status = "aborted" if reason.startswith("aborted") else "failed"
        task = self.running_scan()
        if task is not None:
            task.stop(status, reason)
            task.join(10.0)
        execution = self._execution
        if execution is not None and execution.running:
            execution.stop(status, reason)
            execution.join(10.0)
        calibration = self._calibration
        if calibration is not None and calibration.running:
            calibration.stop(status, reason)
            calibration.join(10.0)

    # -- the laser calibration ---------------------------------------------------------------

    def laser_calibration(self) -> dict[str, Any]:
        """The latest calibration attempt as `GET /api/calibration/laser` gives it, with the
        one in use as `current` when that is an earlier one; 404 before any."""
        with self._lock:
            latest, in_use = self._calibration_latest, self._calibration_in_use
            if latest is None:
                raise NotFoundError("no laser calibration yet: POST /api/calibration/laser")
            latest_in_use = in_use is not None and in_use.id == latest.id
            current = (
                in_use.as_dict(in_use=True) if in_use is not None and not latest_in_use else None
            )
            return latest.as_dict(in_use=latest_in_use) | {"current": current}

    def laser_calibration_in_use(self) -> dict[str, Any] | None:
        """The calibration the scans use now (its GET body), or None for the kinematic model."""
        with self._lock:
            rec = self._calibration_in_use
            return rec.as_dict(in_use=True) if rec is not None else None

    def start_calibration(
        self, scan_ids: list[str] | None = None, client: str | None = None
    ) -> CalibrationRecord:
        """Start a laser calibration: new sweeps where the vehicle is (a task, in the phase
        `calibrating`), or with `scan_ids` the fit on those scans' recordings. 409 while a task
        runs."""
        if scan_ids:
            paths = []
            for sid in scan_ids:
                self.scans.get(sid)  # 404 for an unknown scan
                path = self.scans.dir(sid) / RECORDING_FILE
                if not path.exists():
                    raise InvalidInputError(f"scan '{sid}' has no recording to calibrate from")
                paths.append(path)
            if len(paths) < 2:
                raise InvalidInputError(
                    f"scan_ids: calibration needs at least 2 scans of the same floor, got "
                    f"{len(paths)}"
                )
            with self._lock:
                self._refuse_if_busy("calibrate the laser")
                if self._calibration is not None and self._calibration.running:
                    raise ConflictError("a laser calibration runs already")
                record = CalibrationRecord(source=list(scan_ids))
                self._calibration_latest = record
            threading.Thread(
                target=self._calibrate_from_scans,
                args=(record, paths),
                name=f"calibration-{record.id}",
                daemon=True,
            ).start()
            self.audit.append(client, "calibrate", "started", calibration_id=record.id)
            return record
        self._refuse_on_replay("calibrate the laser")
        self._require_link("calibrate the laser")
        with self._lock:
            self._refuse_if_busy("calibrate the laser")
            self._refuse_if_holding(
                "calibrate the laser", " (it would hide the floor patch the sweeps track)"
            )
            task = CalibrationTask(
                self.driver, self.kinematics.copy(), self.config, on_end=self._task_ended
            )
            self._calibration = task
            self._calibration_latest = task.record
            self._calibration_from = self._phase
            self._enter("calibrating")
        task.start()
        self.audit.append(client, "calibrate", "started", calibration_id=task.id)
        return task.record

    def _calibrate_from_scans(self, record: CalibrationRecord, paths: list[Any]) -> None:
        """The fit on recorded sweeps, on its own thread (nothing moves)."""
        try:
            cal, _ = calibrate_from_recordings(paths, self.kinematics.copy(), self.config)
            record.done(cal)
            status, error = "done", None
        except SeagraspError as exc:
            status, error = "failed", exc.message
        except Exception as exc:  # a bug must not leave the attempt running
            log.exception("calibration %s failed", record.id)
            status, error = "failed", f"internal error: {exc}"
        with self._lock:
            record.status, record.error = status, error
            record.finished_utc = datetime.now(UTC).isoformat()
            self._calibration_done(record)

    def _calibration_ended(
        self, task: CalibrationTask, status: str, settle: Callable[[], None]
    ) -> None:
        """A calibration task's end: back to the phase it left (an e-stop's stands), its
        outcome settled, and a done one in use."""
        with self._lock:
            if task is self._calibration and self._phase == "calibrating":
                self._enter(self._calibration_from)
            settle()
            self._calibration_done(task.record)

    def _calibration_done(self, record: CalibrationRecord) -> None:
        """Store an ended attempt (the lock held); a done one goes in use."""
        try:
            self.calibrations.save_latest(record)
            if record.status == "done":
                self.calibrations.use(record)
        except OSError as exc:
            log.warning("calibration %s: could not store it: %s", record.id, exc)
        if record.status == "done":
            self._calibration_in_use = record
            self.kinematics.laser_correction = record_transform(record)

    def delete_calibration(self, client: str | None = None) -> None:
        """Back to the kinematic model (the in-use calibration forgotten); 409 while one runs."""
        with self._lock:
            running = self._calibration is not None and self._calibration.running
            if running or (
                self._calibration_latest is not None
                and self._calibration_latest.status == "running"
            ):
                raise ConflictError("a laser calibration runs: wait for it or POST /api/abort")
            self.calibrations.clear()
            self._calibration_in_use = None
            self.kinematics.laser_correction = np.eye(4)
        self.audit.append(client, "calibration", "deleted")

    # -- grasps ----------------------------------------------------------------------------

    def plan_grasp(
        self, scan_id: str, p1: list[float], p2: list[float], width_m: float | None
    ) -> GraspRecord:
        """Plan on a finished scan's cloud (nothing moves). Raises 404 / 409 / 422."""
        scan = self.scans.get(scan_id)
        with self._lock:
            self._refuse_if_busy("plan a grasp", stopped_too=False)
        if scan.status == "running":
            raise ConflictError(f"scan '{scan_id}' is still running")
        if scan.T_world_camera is None or scan.points == 0:
            raise PipelineError(f"scan '{scan_id}' has no points to plan on")
        info = self.driver.camera_info
        state = self.driver.read_state()
        nav = state.vehicle
        with self._plan_lock:
            prepared = self._prepared_cloud(scan)
            planned = plan_grasp_motion(
                prepared.points_world,
                prepared.T_world_camera,
                info.K,
                (info.width, info.height),
                p1,
                p2,
                width_m,
                (nav.x, nav.y, nav.z, nav.yaw),
                ik=self._ik,
                kinematics=self._plan_kinematics,
                grasp=self.config.grasp,
                approach=self.config.execution,
                prepared=prepared,
                # The swing to the grasp posture starts where the arm is now (it holds there);
                # a driver that has not reported every joint yet gives a plan without one.
                arm_start=(
                    {n: state.joints[n] for n in self.config.robot.joint_names}
                    if all(n in state.joints for n in self.config.robot.joint_names)
                    else None
                ),
            )
        plan, ik, T_G = planned.plan, planned.ik, planned.T_world_grasp
        record = GraspRecord(
            id=self.grasps.new_id(),
            scan_id=scan_id,
            created_utc=datetime.now(UTC).isoformat(),
            p1=(float(p1[0]), float(p1[1])),
            p2=(float(p2[0]), float(p2[1])),
            width_m=float(width_m if width_m is not None else self.config.grasp.slab_width_m),
            grasp=GraspPose.from_matrix(T_G),
            depth_m=plan.depth_m,
            points_used=plan.points_used,
            object_width_m=plan.width_m,
            vehicle_pose=Pose(*map(float, ik.q_vehicle)),
            arm_joints={n: float(v) for n, v in ik.arm_joints.items()},
            ik=IKSummary.of(ik),
            jaw_open_rad=planned.jaw_open_rad,
            pregrasp_vehicle_pose=planned.pregrasp_vehicle,
            staging_vehicle_pose=planned.staging_vehicle,
            floor_z_m=plan.floor_z_m,
            planned_from_vehicle=replace(nav, roll=0.0, pitch=0.0),
            cropped_points=tuple((x, y, z) for x, y, z in plan.points_world.tolist()),
        )
        self.grasps.add(record)
        with self._lock:
            # A plan made while stopped is kept, and the console stays stopped.
            if "planned" in TRANSITIONS[self._phase]:
                self._enter("planned")
        return record

    def _prepared_cloud(self, scan: ScanRecord, *, candidates: bool = False) -> PreparedCloud:
        """The scan's cloud and WMC0 prepared for plans (`_plan_lock` held), and with
        `candidates` the suggestions' candidates on it (`_candidates`): kept for the last scan,
        so that suggestions and the plans made of them share the work (and the numbers)."""
        path = self.scans.cloud_path(scan.id)
        stat = path.stat()
        stamp = (stat.st_mtime_ns, stat.st_size)
        if self._prepared is None or self._prepared[:2] != (scan.id, stamp):
            points, _ = self.scans.load_cloud(scan.id)
            prepared = PreparedCloud.of(
                points, np.array(scan.T_world_camera), self.config.grasp.floor_percentile
            )
            self._prepared = (scan.id, stamp, prepared, None)
        if candidates and self._prepared[3] is None:
            found = find_candidates(
                self._prepared[2],
                kinematics=self._plan_kinematics,
                grasp=self.config.grasp,
                approach=self.config.execution,
            )
            self._prepared = (*self._prepared[:3], found)
        return self._prepared[2]

    def _candidates(self) -> Candidates | None:
        """The candidates `_prepared_cloud(..., candidates=True)` made (`_plan_lock` held)."""
        return self._prepared[3] if self._prepared is not None else None

    def suggest_grasps(
        self,
        scan_id: str,
        k: int,
        *,
        weights: Mapping[str, float] | None = None,
        shuffle: np.random.Generator | None = None,
    ) -> Suggestions:
        """Up to `k` ranked grasps on a scan, each one `plan_grasp` accepts with its clicks and
        slab (`server.pipeline.suggest`); nothing moves and nothing is recorded. Refused as a
        plan is: 404 for an unknown scan, 409 while it runs or the console scans or executes;
        a scan without points has nothing to suggest (an empty list with the reason).
        `weights` and `shuffle` are `suggest_grasps`' (the benchmark's ablation and baseline)."""
        scan = self.scans.get(scan_id)
        if scan.status == "running":
            raise ConflictError(
                f"scan '{scan_id}' is still running: suggestions come once it has ended"
            )
        with self._lock:
            self._refuse_if_busy("suggest grasps", stopped_too=False)
        if scan.T_world_camera is None or scan.points == 0:
            return Suggestions([], f"scan '{scan_id}' has no points to plan on", 0, 0)
        info = self.driver.camera_info
        nav = self.driver.read_state().vehicle
        with self._plan_lock:
            prepared = self._prepared_cloud(scan, candidates=True)
            return suggest_grasps(
                prepared,
                info.K,
                (info.width, info.height),
                (nav.x, nav.y, nav.z, nav.yaw),
                k=k,
                ik=self._ik,
                kinematics=self._plan_kinematics,
                grasp=self.config.grasp,
                approach=self.config.execution,
                weights=weights,
                shuffle=shuffle,
                candidates=self._candidates(),
            )

    def scan_coverage(self, scan_id: str) -> tuple[CoverageMap, ScanRecord, Any]:
        """A scan's coverage map (`server.pipeline.coverage.scan_coverage`), the record it
        was made from and the floor it used (a `FloorModel` or None): from the cloud so far
        while the scan runs. The view's swept region is the first sweep's, up to where its
        progress has taken the sweep joint, and each registered later sweep's, mapped into
        the first view. 404 for an unknown scan; nothing moves."""
        record = self.scans.get(scan_id)
        task = self._scan
        running = task is not None and task.record.id == scan_id and task.running
        if running and task is not None:
            points = task.cloud()[0]
        else:
            try:
                points = self.scans.load_cloud(scan_id)[0]
            except NotFoundError:
                points = np.empty((0, 3))
        info = self.driver.camera_info
        size = (info.width, info.height)
        if record.T_world_camera is None:  # before the first frame: nothing seen yet
            return CoverageMap((0, 0, *size), "view", 1, np.zeros((0, 0), np.uint8)), record, None
        sweep = None
        if record.params is not None:
            a, b = record.params.sweep_from, record.params.sweep_to
            if running:
                # Progress covers every planned sweep (and the moves between them).
                n = max(1, len(getattr(record, "planned_sweeps", []) or []))
                b = a + min(1.0, record.progress * n) * (b - a)
            sweep = (a, b)
        state = self.driver.read_state()
        v = state.vehicle
        range_m = self.kinematics.camera_range_m(state.altitude_m, v.roll, v.pitch)
        roi_object = getattr(record, "roi_object", None)
        # The first sweep's frames (a multi-sweep scan's `frames` counts them all).
        sweeps = getattr(record, "sweeps", None) or []
        frames = int(sweeps[0].get("frames", record.frames)) if sweeps else record.frames
        with self._plan_lock:
            cmap, floor = scan_coverage(
                points,
                np.asarray(record.T_world_camera, dtype=np.float64),
                info.K,
                size,
                self._plan_kinematics,
                sweep,
                frames=frames,
                roi_object=roi_object,
                fan_deg=self.config.laser.fan_deg,
                floor_percentile=self.config.grasp.floor_percentile,
                camera_range_m=range_m,
                later_sweeps=later_sweeps_of(sweeps),
            )
        return cmap, record, floor

    def approve(self, grasp_id: str, client: str | None) -> GraspRecord:
        record = self.grasps.get(grasp_id)
        try:
            self._refuse_on_replay("execute a grasp")
            self._require_link("execute a grasp")
            with self._lock:
                self._refuse_if_busy("execute a grasp")
                self._refuse_if_holding("execute a grasp")
                if record.status != "planned":
                    raise ConflictError(
                        f"grasp '{grasp_id}' is {record.status}, not planned: plan again"
                    )
                if record.created_utc < self._stop_epoch_utc:
                    raise ConflictError(
                        f"grasp '{grasp_id}' was planned before the last stop: plan again"
                    )
                if record.created_utc < self._reset_epoch_utc:
                    raise ConflictError(
                        f"grasp '{grasp_id}' is stale: it was planned before the scene was reset; "
                        "scan and plan again"
                    )
                if self.scans.get(record.scan_id).created_utc < self._reset_epoch_utc:
                    raise ConflictError(
                        f"grasp '{grasp_id}' is stale: its scan '{record.scan_id}' was taken before "
                        "the scene was reset; scan and plan again"
                    )
                latest = self.scans.latest()
                if latest is not None and latest.id != record.scan_id:
                    raise ConflictError(
                        f"grasp '{grasp_id}' is stale: scan '{latest.id}' is newer; plan on it"
                    )
                nav = self.driver.read_state().vehicle
                d, dyaw = nav.distance_to(record.planned_from_vehicle or nav)
                if d > self.config.execution.stale_m or dyaw > self.config.execution.stale_rad:
                    raise ConflictError(
                        f"grasp '{grasp_id}' is stale: the vehicle moved {1e3 * d:.0f} mm since "
                        "planning; plan again"
                    )
                T_G = _T_world_grasp(record)
                recorder = (
                    ExecutionRecorder(
                        self.grasps.root / record.id / RECORDING_FILE,
                        self.config,
                        self.driver,
                        watch=self.disk,
                    )
                    if self.config.recording.enabled
                    else None
                )
                task = GraspTask(
                    self.driver,
                    self._ik,
                    self.kinematics,
                    self.config,
                    self.grasps,
                    record,
                    T_G,
                    on_update=self._grasp_update,
                    recorder=recorder,
                    on_end=self._task_ended,
                    relocalisation=self._relocalisation_of(record.scan_id),
                )
                self._execution = task
                self._enter("executing")
                task.start()
        except SeagraspError as exc:
            self.audit.append(client, "approve", f"refused: {exc.message}", grasp_id=grasp_id)
            raise
        self.audit.append(client, "approve", "executing", grasp_id=grasp_id)
        return record

    def abort_grasp(self, grasp_id: str, client: str | None) -> GraspRecord:
        record = self.grasps.get(grasp_id)
        task = self._execution
        if task is None or task.record.id != grasp_id or not task.running:
            self.audit.append(client, "abort", "refused: not executing", grasp_id=grasp_id)
            raise ConflictError(f"grasp '{grasp_id}' is not executing (status {record.status})")
        task.stop("aborted", "aborted by the operator")
        task.join(10.0)
        self.audit.append(client, "abort", task.record.status, grasp_id=grasp_id)
        return task.record

    def put_down(self, grasp_id: str, mode: PutDownMode, client: str | None) -> GraspRecord:
        """Put down what grasp `grasp_id` holds, as a robot task on its record
        (`PutDownTask`: "place" sets it back where it was grasped, "release" lets go where
        it is; both stow the arm): phase `executing`, then `idle`. 409 while busy or stopped,
        when the jaw holds nothing or not this grasp's object; 503 while the link is lost."""
        if mode not in PUT_DOWN_MODES:
            raise InvalidInputError(
                f"mode '{mode}' is unknown: allowed {' | '.join(PUT_DOWN_MODES)}"
            )
        record = self.grasps.get(grasp_id)
        try:
            self._refuse_on_replay("put an object down")
            self._require_link("put the object down")
            with self._lock:
                self._refuse_if_busy("put the object down")
                held = self._held_grasp()
                if not self.holding:
                    raise ConflictError(
                        f"grasp '{grasp_id}' holds nothing: the jaw holds no object (it stands "
                        "fully closed or open), so there is nothing to put down"
                    )
                if held is None or held[0].id != grasp_id:
                    whose = (
                        f"grasp '{held[0].id}' holds it"
                        if held is not None
                        else "no grasp of this console closed it (open the jaw by hand: POST /api/jaw)"
                    )
                    raise ConflictError(
                        f"grasp '{grasp_id}' does not hold what the jaw holds: {whose}"
                    )
                hand_at_grasp = np.asarray(held[1])
                T_G = _T_world_grasp(record)
                if mode == "place":
                    # The lift went up -G's Z: how far the hand is off that line, not off the vertical.
                    hand = hand_in_world(self.kinematics.copy(), self.driver.read_state())
                    d, up = hand - hand_at_grasp, -T_G[:3, 2]
                    beside = float(np.linalg.norm(d - (d @ up) * up))
                    if beside > PLACE_MAX_OFFSET_M:
                        raise ConflictError(
                            f"cannot place grasp '{grasp_id}' back: the hand is {1e3 * beside:.0f} mm "
                            'off the line it was lifted along; release it here (mode "release")'
                        )
                grasp_dir = self.grasps.root / record.id
                n = (
                    len(list(grasp_dir.glob(f"{PUT_DOWN_RECORDING}*.mcap")))
                    if grasp_dir.is_dir()
                    else 0
                )
                path = grasp_dir / (
                    f"{PUT_DOWN_RECORDING}.mcap" if n == 0 else f"{PUT_DOWN_RECORDING}-{n + 1}.mcap"
                )
                recorder = (
                    ExecutionRecorder(path, self.config, self.driver, watch=self.disk)
                    if self.config.recording.enabled
                    else None
                )
                task = PutDownTask(
                    self.driver,
                    self._ik,
                    self.kinematics,
                    self.config,
                    self.grasps,
                    record,
                    T_G,
                    mode=mode,
                    hand_at_grasp_world=hand_at_grasp,
                    stow_joints=self.robot.postures.stow,
                    on_update=self._grasp_update,
                    recorder=recorder,
                    on_end=self._task_ended,
                )
                self._execution = task
                self._enter("executing")
                task.start()
        except SeagraspError as exc:
            self.audit.append(
                client, "put_down", f"refused: {exc.message}", grasp_id=grasp_id, mode=mode
            )
            raise
        self.audit.append(client, "put_down", "executing", grasp_id=grasp_id, mode=mode)
        return record

    def _grasp_update(self, record: GraspRecord) -> None:
        self._publish(GraspProgressEvent(record.id, record.status, record.step, record.error))

    # -- e-stop and manual control -----------------------------------------------------------

    def stop(self, client: str | None) -> None:
        """E-stop: end scans and executions, hold arm and vehicle where they are (station
        keeping stays on, the jaw keeps its grip); `stopped` until `clear_stop`."""
        with self._lock:
            self._enter("stopped")
            self._stop_epoch_utc = datetime.now(UTC).isoformat()
        # The tasks end as aborted; the phase stays stopped (their end enters nothing now).
        self.stop_all("aborted: emergency stop")
        self._hold()
        self.audit.append(client, "stop", "stopped")
        self._publish(StopEvent(True))

    def clear_stop(self, client: str | None) -> None:
        with self._lock:
            if self._phase != "stopped":
                self.audit.append(client, "stop_clear", f"refused: {self._phase}")
                raise ConflictError(f"the console is not stopped (phase {self._phase})")
            self._enter("idle")
        if isinstance(self.driver, Playback):
            self.driver.resume()
        self.audit.append(client, "stop_clear", "idle")
        self._publish(StopEvent(False))

    def _hold(self) -> None:
        if isinstance(self.driver, Playback):
            self.driver.pause()  # a replay's stop pauses playback: there is no robot to hold
            return
        state = self.driver.read_state()
        self.driver.send_joint_targets({n: state.joints[n] for n in self.robot.arm_joints})
        # Station keeping controls x, y, z and yaw only: the setpoint is level.
        self.driver.send_vehicle_setpoint(replace(state.vehicle, roll=0.0, pitch=0.0))

    def _manual(
        self,
        client: str | None,
        command: str,
        targets: dict[str, float],
        speeds: dict[str, float] | None = None,
    ) -> dict[str, float]:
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
        jaw = self.robot.jaw_joint
        target = self.robot.jaw.open if open_ else self.robot.jaw.closed
        effort = None if open_ else {jaw: grip_effort(self.robot, self.config.execution)}
        try:
            self._refuse_on_replay("move the jaw")
            self._require_link("move the jaw")
            with self._lock:
                self._refuse_if_busy("move the jaw")
        except SeagraspError as exc:
            self.audit.append(client, "jaw", f"refused: {exc.message}")
            raise
        sent = self.driver.send_joint_targets({jaw: target}, None, effort)
        self.audit.append(client, "jaw", "sent", targets=sent)
        return sent

    def stow(self, client: str | None) -> dict[str, float]:
        """The arm to the robot's stow posture (`robot.postures.stow`)."""
        return self._manual(client, "stow", dict(self.robot.postures.stow))

    def joint(self, name: str) -> DescribedJoint:
        """One of the robot's joints (`robot.joint_names`: the arm's and the jaw's) as its
        description gives it (type, limits); InvalidInputError naming the joints for another."""
        if name not in self.robot.joint_names:
            raise InvalidInputError(
                f"joint '{name}' is unknown: allowed {', '.join(self.robot.joint_names)}"
            )
        return self.description.joints[name]

    def jog(
        self, joint: str, delta: float, client: str | None, *, field: str = "delta"
    ) -> dict[str, float]:
        """Move one joint by `delta` [rad for a revolute joint, m for a prismatic one], at most
        `MAX_JOG` of its type (the driver clips the target to the joint's limits). `field`:
        the request's name for `delta`, for the message that refuses it."""
        kind = self.joint(joint).type
        limit, unit = MAX_JOG[kind], JOINT_UNIT[kind]
        if not (abs(delta) <= limit):
            raise InvalidInputError(
                f"{field} must be within +/-{limit:g} {unit} for the {kind} joint '{joint}', "
                f"got {delta}"
            )
        current = self.driver.read_state().joints[joint]
        return self._manual(client, "jog", {joint: current + delta})

    def current_scan(self) -> ScanRecord | None:
        """The newest scan of the scene as it is now: None after a sim reset until the next
        scan (the scans from before it stay listed, but show a world that is gone)."""
        latest = self.scans.latest()
        if latest is None or latest.created_utc < self._reset_epoch_utc:
            return None
        return latest

    def reset_scene(
        self, rebuild: Callable[[int, str], object], seed: int, scene: str, client: str | None
    ) -> Phase:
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
            self.audit.append(
                client, "sim_reset", f"refused: {exc.message}", seed=seed, scene=scene
            )
            raise
        self._release_floor()  # the floor it follows is gone with the world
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
                self._enter("idle")
            phase = self._phase
        self.audit.append(client, "sim_reset", phase, seed=seed, scene=scene)
        self._publish(SimResetEvent(seed, scene, phase))
        return phase

    def _scan_frame(self, record: ScanRecord, frame: CameraFrame, result: ScanFrameResult) -> None:
        """Per-frame overlay for the pages: the stripe's peaks [u, v] (at most
        `OVERLAY_PEAKS`) and the tracked floor patch (centre [px], angle [rad], size [px])."""
        if self._events is None:
            return
        step = max(1, (len(result.peaks) + OVERLAY_PEAKS - 1) // OVERLAY_PEAKS)
        peaks = result.peaks[::step, ::-1]  # [row, col] -> [u, v]
        roi = record.roi or [0, 0, 0, 0]
        self._publish(
            ScanFrameEvent(
                record.id,
                frame.seq,
                frame.stamp_s,
                result.converged,
                np.round(peaks, 1).tolist(),
                {
                    "x": result.track_x_px,
                    "y": result.track_y_px,
                    "theta": result.track_theta_rad,
                    "w": roi[2],
                    "h": roi[3],
                },
            )
        )

    def _scan_progress(self, record: ScanRecord) -> None:
        if not self._scan or record.id != self._scan.record.id:
            return
        self._publish(
            ScanProgressEvent(
                record.id,
                record.status,
                record.progress,
                record.frames,
                record.frames_received,
                record.points,
                record.error,
            )
        )

"""The sweeps after the first of a multi-sweep scan (`ScanParams.sweeps`, coverage "auto").

After the first sweep (`ScanTask._sweep`, unchanged for a scan of one sweep), the floor
odometry (`Relocaliser`, from the first sweep's end state `ScanTask.floor_anchor`, the first
sweep's points telling floor from object) follows the floor on every frame, while:

1. the vehicle moves to the sweep's offset: station keeping to the navigation pose at the
   scan's first frame composed with the offset, a large yaw in steps along the screw motion
   that keeps the object in place (`arc_waypoints`), so the floor stays in view; the arm goes
   to the sweep's start meanwhile; both wait, on the robot's clock, to arrive and settle;
2. the sweep runs with a fresh `ScanReconstructor` whose template is chosen on its first frame
   (camk0); its points and trajectory go into the first sweep's cam0 by the odometry's
   T_cam0_camk0 at that frame, refined on the surfaces both sweeps saw
   (`server.pipeline.sweep_fusion.refine_registration`);
3. after the last sweep the vehicle returns to the zero offset (the first sweep's view, which
   the 2D view, the plan and the console's floor watch go on from) and the template's pose
   there is predicted for the floor watch's start (`FloorAnchor.last_track`).

A sweep whose frame the odometry has lost, or whose registration is refused, adds nothing and
says why in its `sweeps[i].reason`; the scan still ends done with the first sweep's cloud. A
stop, a lost link or a move that times out ends the scan (keeping what it has) and the task's
hold commands the vehicle and the arm to stay where they are. The finished cloud is the fused
points cleaned together (`clean_cloud`).
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from server.drivers.base import CameraFrame
from server.errors import SeagraspError
from server.pipeline.attitude import AttitudeSamples
from server.pipeline.floor_odometry import OdometryStep
from server.pipeline.lens import Lens
from server.pipeline.motion import TrajectorySample
from server.pipeline.pose import Pose
from server.pipeline.relocalisation import NOT_FLOOR_HEIGHT_M, Relocaliser, floor_heights
from server.pipeline.scan import ScanReconstructor, clean_cloud
from server.pipeline.sweep import SweepMonitor, choose_template
from server.pipeline.sweep_fusion import (
    arc_waypoints,
    floor_residual_mm,
    refine_registration,
    template_pose,
    transform_points,
)
from server.pipeline.sweep_plan import PlannedSweep, VehicleOffset
from server.pipeline.transforms import wrap_angle
from server.robot.model import read_description
from server.tasks.base import TaskStopped
from server.tasks.station_keeping import NAV_MEAN_S

if TYPE_CHECKING:
    from server.tasks.config import ScanConfig
    from server.tasks.scan import ScanParams, ScanTask

log = logging.getLogger(__name__)

# A vehicle move counts this much of a sweep in the scan's progress [1].
MOVE_WEIGHT = 0.5
# An intermediate setpoint of a turn counts as passed within this [m] and this fraction of
# the turn's step (the next is sent then, so the vehicle turns on without stopping).
WAYPOINT_PASSED_M = 0.05
WAYPOINT_PASSED_STEP = 0.5
ARC_STEP_RAD = math.radians(10.0)
# The arm at a sweep's start: within these [rad, m], the sweep joint slower than these.
AT_START_RAD = 0.004
AT_START_M = 0.001
STILL_RAD_S = 0.01
STILL_M_S = 0.0025


def sweep_entry(offset: VehicleOffset) -> dict[str, Any]:
    """A new `ScanRecord.sweeps` entry for a sweep taken at `offset`."""
    return {
        "frames": 0,
        "points": 0,
        "residual_mm": None,
        "reason": None,
        "vehicle_offset": offset.as_dict(),
    }


def planned_stages(params: ScanParams, cfg: ScanConfig) -> float:
    """The scan's stages in units of one sweep (each later sweep, its move, and the move back
    count): 1.0 for a single sweep."""
    if params.sweeps is not None:
        n = len(params.sweeps)
    elif params.coverage == "auto":
        n = cfg.coverage_max_sweeps
    else:
        n = 1
    return n + (n - 1) * MOVE_WEIGHT + (MOVE_WEIGHT if n > 1 else 0.0)


@dataclass
class LaterSweep:
    """A sweep after the first: its entry in the record, its reconstructor, its first camera
    in cam0 (as registered, and as the floor odometry gave it), the stamps of the frames its
    cloud took, its points in camk0 and (once fused) in the world."""

    entry: dict[str, Any]
    recon: ScanReconstructor | None = None
    T_cam0_camk: npt.NDArray[np.float64] | None = None
    T_odometry: npt.NDArray[np.float64] | None = None
    taken_s: list[float] = field(default_factory=list)
    points_camk: list[npt.NDArray[np.float64]] = field(default_factory=list)
    points_world: npt.NDArray[np.float64] | None = None
    # The sweep joint's values from its start to where it reached [its unit].
    swept: tuple[float, float] | None = None


def _compose(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The planar pose b (x, y, yaw) given in frame a, in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-(c * a[0] + s * a[1]), s * a[0] - c * a[1], -a[2])


class _Sweeps:
    """The later sweeps of one scan (module docstring); one call of `run`."""

    def __init__(self, task: ScanTask) -> None:
        self.task = task
        self.rec = task.record
        self.cfg = task.cfg
        self.exe = task.config.execution
        self.driver = task.driver
        assert task._camera0 is not None and self.rec.T_world_camera is not None
        self.nav0 = np.asarray(task._camera0[0], dtype=np.float64)
        self.T_vehicle_camera = task._camera0[1]
        self.T_world_cam0 = np.asarray(self.rec.T_world_camera, dtype=np.float64)
        self.K = self.driver.camera_info.K
        self.offset = VehicleOffset()
        self.step: OdometryStep | None = None
        self.reloc: Relocaliser | None = None
        self._attitude_s: float | None = None
        # The joints at the last frame tracked (its stamp [s], positions), for their speeds.
        self._last_joints: tuple[float, dict[str, float]] | None = None
        joints = read_description(task.robot.description_path).joints
        self._revolute = {n: joints[n].type == "revolute" for n in task.robot.arm_joints}

    # -- the odometry ------------------------------------------------------------------

    def start_odometry(self) -> str | None:
        """The floor odometry from the first sweep's end; the reason when there is none."""
        task = self.task
        anchor = task.floor_anchor()
        if anchor is None or not task._points:
            return "the first sweep tracked no floor to register later sweeps on"
        first = np.concatenate(task._points)
        try:
            self.reloc = Relocaliser(
                anchor,
                self.T_world_cam0,
                self.T_vehicle_camera,
                task.kinematics,
                points_world=first,
                laser_rgb=task._reference_rgb(),
            )
        except SeagraspError as exc:
            return f"no floor odometry from the first sweep: {exc.message}"
        self.ref_cam0 = transform_points(np.linalg.inv(self.T_world_cam0), first)
        n0 = self.reloc.odometry.n0
        self.ref_floor = self.ref_cam0[
            np.abs(floor_heights(self.ref_cam0, n0)) <= NOT_FLOOR_HEIGHT_M
        ]
        return None

    def _attitude(self, stamp_s: float) -> AttitudeSamples:
        since = self._attitude_s if self._attitude_s is not None else stamp_s - 1.0
        states = [
            s for s in self.driver.states_between(since, stamp_s) if since < s.stamp_s <= stamp_s
        ]
        if states:
            self._attitude_s = states[-1].stamp_s
        return AttitudeSamples(
            np.array([s.stamp_s for s in states], dtype=np.float64),
            np.array([[s.vehicle.roll, s.vehicle.pitch] for s in states], dtype=np.float64).reshape(
                -1, 2
            ),
        )

    def track(self, frame: CameraFrame) -> OdometryStep:
        """The odometry on one frame."""
        assert self.reloc is not None
        states = self.driver.states_between(frame.stamp_s - 0.05, frame.stamp_s + 0.05)
        state = (
            min(states, key=lambda s: abs(s.stamp_s - frame.stamp_s))
            if states
            else self.driver.read_state()
        )
        joints, _, _ = self.task._state_at(frame.stamp_s)
        # The joints' speeds from the frames' own interpolated joints, not the states': a
        # replay, whose recording holds other state samples, must track the same templates.
        velocities = None
        if self._last_joints is not None and frame.stamp_s > self._last_joints[0]:
            t0, q0 = self._last_joints
            dt = frame.stamp_s - t0
            velocities = {n: (q - q0[n]) / dt for n, q in joints.items() if n in q0}
        self._last_joints = (frame.stamp_s, dict(joints))
        self.reloc.update(
            frame.rgb,
            frame.stamp_s,
            state.vehicle,
            joints,
            self._attitude(frame.stamp_s),
            velocities,
        )
        assert self.reloc.last_step is not None
        self.step = self.reloc.last_step
        return self.step

    # -- the vehicle -------------------------------------------------------------------

    def _goal(self, offset: tuple[float, float, float]) -> Pose:
        """The navigation pose of the vehicle at `offset` from its pose at the first frame."""
        x0, y0, z0, yaw0 = (float(v) for v in self.nav0)
        x, y, yaw = _compose((x0, y0, yaw0), offset)
        return Pose(x, y, z0, float(wrap_angle(yaw)))

    def _navigation(self, now_s: float) -> Pose:
        states = [
            s for s in self.driver.states_between(now_s - NAV_MEAN_S, now_s) if s.stamp_s <= now_s
        ] or [self.driver.read_state()]
        p = [s.vehicle for s in states]
        return Pose(
            float(np.mean([v.x for v in p])),
            float(np.mean([v.y for v in p])),
            float(np.mean([v.z for v in p])),
            math.atan2(
                float(np.mean([math.sin(v.yaw) for v in p])),
                float(np.mean([math.cos(v.yaw) for v in p])),
            ),
        )

    def _arm_there(self, sent: dict[str, float]) -> bool:
        state = self.driver.read_state()
        sweep = self.task.sweep_joint.name
        for n, q in sent.items():
            near = AT_START_RAD if self._revolute.get(n, True) else AT_START_M
            if abs(state.joints[n] - q) >= near:
                return False
        still = STILL_RAD_S if self.task.sweep_joint.unit == "rad" else STILL_M_S
        return abs(state.joint_velocities.get(sweep, 0.0)) < still

    def move(self, to: VehicleOffset, arm_start: float | None, what: str) -> CameraFrame:
        """The vehicle from the current offset to `to` (and the arm to the scan posture with
        the sweep joint at `arm_start`, None: where it is), every frame tracked; returns the
        frame at which both have arrived and settled."""
        task, rec = self.task, self.rec
        here = (self.offset.x_m, self.offset.y_m, self.offset.yaw_rad)
        target = (to.x_m, to.y_m, to.yaw_rad)
        rel = _compose(_inverse(here), target)
        steps = [_compose(here, w) for w in arc_waypoints(*rel, step_rad=ARC_STEP_RAD)]
        sent: dict[str, float] = {}
        if arm_start is not None:
            robot, sweep = task.robot, task.sweep_joint.name
            start = {**robot.postures.scan, sweep: arm_start}
            sent = self.driver.send_joint_targets(start, {n: robot.max_speed[n] for n in start})
        turn_step = abs(rel[2]) / max(1, len(steps))
        t0: float | None = None
        since: float | None = None
        k = 0
        goal = self._goal(steps[0])
        self.driver.send_vehicle_setpoint(goal)
        task._vehicle_commanded = True
        while True:
            frame = task._next_frame()
            self.track(frame)
            now = frame.stamp_s
            t0 = now if t0 is None else t0
            d, dyaw = self._navigation(now).distance_to(goal)
            last = k == len(steps) - 1
            if not last:
                if d < WAYPOINT_PASSED_M and dyaw < WAYPOINT_PASSED_STEP * turn_step + 1e-3:
                    k += 1
                    goal = self._goal(steps[k])
                    self.driver.send_vehicle_setpoint(goal)
            elif (
                d < self.exe.vehicle_tolerance_m
                and dyaw < self.exe.vehicle_yaw_tolerance_rad
                and (not sent or self._arm_there(sent))
            ):
                since = now if since is None else since
                if now - since >= self.exe.settle_s:
                    self.offset = to
                    rec.progress = task._progress(1.0)
                    task.vehicle_moves_s.append(now - t0)
                    log.info(
                        "scan %s: the vehicle reached %s in %.1f s of robot time (%.0f deg)",
                        rec.id,
                        what,
                        now - t0,
                        math.degrees(abs(rel[2])),
                    )
                    return frame
            else:
                since = None
            rec.progress = task._progress(min(0.99, k / len(steps)))
            if now - t0 > self.cfg.vehicle_move_timeout_s:
                raise TaskStopped(
                    "failed",
                    f"the vehicle did not reach {what} within "
                    f"{self.cfg.vehicle_move_timeout_s:.0f} s of robot time ({d * 1e3:.0f} mm, "
                    f"{math.degrees(dyaw):.1f} deg off)",
                )

    # -- one sweep ---------------------------------------------------------------------

    def sweep(
        self,
        frame0: CameraFrame,
        sweep_from: float,
        sweep_to: float,
        later: LaterSweep,
        speed: float,
    ) -> None:
        """One later sweep from `frame0` (arrived, tracked) from `sweep_from` to `sweep_to` at
        `speed` [the sweep joint's unit, per s]; its points into cam0 and the cloud, or its
        reason."""
        task, rec, cfg = self.task, self.rec, self.cfg
        entry = later.entry
        step = self.step
        if step is None or not step.ok:
            entry["reason"] = (
                "the floor odometry lost the floor on the way: this sweep is not registered"
            )
            return
        T_cam0_camk0 = step.T_cam0_camt.copy()
        info = self.driver.camera_info
        joints0, altitude0, _ = task._state_at(frame0.stamp_s)
        if altitude0 is None:
            entry["reason"] = "the robot reports no altitude at this sweep's start"
            return
        h, w = frame0.rgb.shape[:2]
        view = Lens(self.K, info.distortion, (w, h)).undistort_image(frame0.rgb)
        roi = choose_template(view, task.kinematics, self.K, joints0, sweep_to, cfg.template_px)
        sweep = task.sweep_joint.name
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="peaks") as pool:
            recon = ScanReconstructor(
                frame0.rgb,
                self.K,
                roi,
                task.kinematics,
                altitude0,
                reference_rgb=task._reference_rgb(),
                executor=pool,
                motion_compensation=cfg.motion_compensation,
                # A tilting vehicle's sweep gets the 6-DOF motion, as the first sweep does.
                attitude_samples=task.attitude.before(frame0.stamp_s),
                distortion=info.distortion,
                stripe_filter=cfg.stripe_filter,
                fan_deg=task.config.laser.fan_deg,
            )
            later.recon = recon
            result0 = recon.process(frame0.rgb, frame0.stamp_s, joints0, altitude0)
            trajectory: list[tuple[float, npt.NDArray[np.float64]]] = []
            later.taken_s.append(frame0.stamp_s)
            if len(result0.points_cam0):
                later.points_camk.append(result0.points_cam0)
            entry["frames"] = 1
            rec.frames += 1
            recorder = task.recorder
            T_world_camk = self.T_world_cam0 @ T_cam0_camk0
            if recorder is not None:
                recorder.sweep(
                    frame0.stamp_s,
                    {
                        "index": len(rec.sweeps) - 1,
                        "vehicle_offset": entry["vehicle_offset"],
                        "sweep_from": sweep_from,
                        "sweep_to": sweep_to,
                        "roi": [int(v) for v in roi],
                        "altitude0_m": altitude0,
                        "started_robot_s": frame0.stamp_s,
                        "first_frame_seq": frame0.seq,
                        "T_cam0_camk": T_cam0_camk0.tolist(),
                    },
                )
                recorder.frame(frame0, joints0, altitude0, result0, T_world_camk)
            last_stamp_s = frame0.stamp_s
            self.driver.send_joint_targets({sweep: sweep_to}, {sweep: speed})
            monitor = SweepMonitor(sweep_from, sweep_to, cfg.max_lost_frames)
            last_publish = last_persist = time.monotonic()
            while True:
                frame = task._next_frame()
                self.track(frame)
                joints, altitude, _ = task._state_at(frame.stamp_s)
                samples = task.attitude.since_last(frame.stamp_s) if recon.six_dof else None
                t = time.perf_counter()
                result = recon.process(
                    frame.rgb, frame.stamp_s, joints, altitude, attitude_samples=samples
                )
                task.pipeline_s += time.perf_counter() - t
                if recorder is not None:
                    recorder.frame(frame, joints, altitude, result, T_world_camk)
                last_stamp_s = frame.stamp_s
                rec.frames += 1
                entry["frames"] += 1
                if task._on_frame is not None:
                    task._on_frame(rec, frame, result)
                end = monitor.update(joints[sweep], result.converged, len(result.peaks))
                later.swept = (sweep_from, float(joints[sweep]))
                if end is not None and end.status == "failed":
                    entry["reason"] = f"the sweep ended early: {end.message or end.reason}"
                    break
                if result.converged:
                    later.taken_s.append(frame.stamp_s)
                    if len(result.points_cam0):
                        later.points_camk.append(result.points_cam0)
                        n = len(result.points_cam0)
                        rec.points += n
                        entry["points"] += n
                    if np.all(np.isfinite(result.T_cam0_camt)):
                        trajectory.append((frame.stamp_s, result.T_cam0_camt))
                rec.progress = task._progress(monitor.progress)
                now = time.monotonic()
                if now - last_publish >= cfg.publish_interval_s:
                    last_publish = now
                    task._publish()
                if now - last_persist >= cfg.persist_interval_s:
                    last_persist = now
                    task._persist(final=False)
                if end is not None:
                    break
        self._register(later, T_cam0_camk0, trajectory)
        if recorder is not None:
            T = later.T_cam0_camk
            recorder.sweep(
                last_stamp_s,
                {
                    "index": len(rec.sweeps) - 1,
                    "registered": T is not None,
                    "T_cam0_camk": T.tolist() if T is not None else None,
                    "residual_mm": entry["residual_mm"],
                    "reason": entry["reason"],
                },
            )

    def _register(
        self,
        later: LaterSweep,
        T_cam0_camk0: npt.NDArray[np.float64],  # noqa: N803
        trajectory: list[tuple[float, npt.NDArray[np.float64]]],
    ) -> None:
        rec, entry = self.rec, later.entry
        later.T_odometry = T_cam0_camk0
        pts = np.concatenate(later.points_camk) if later.points_camk else np.empty((0, 3))
        rec.points -= int(entry["points"])
        entry["points"] = 0
        reg = refine_registration(self.ref_cam0, pts, T_cam0_camk0)
        if not reg.refined:
            # Too little overlap to check the floor odometry's pose is no registration either: a
            # pose gone wrong on the way (a lost or mistaken template) puts the sweep anywhere.
            entry["reason"] = f"not registered: {reg.reason}"
            later.points_camk = []
            return
        T = reg.T_cam0_camk
        later.T_cam0_camk = T
        # For the coverage map's swept region (`Console.scan_coverage`).
        entry["T_cam0_camk"] = np.round(T, 9).tolist()
        entry["swept"] = list(later.swept) if later.swept is not None else None
        mapped = transform_points(T, pts)
        assert self.reloc is not None
        if len(mapped):
            floor = mapped[
                np.abs(floor_heights(mapped, self.reloc.odometry.n0)) <= NOT_FLOOR_HEIGHT_M
            ]
            entry["residual_mm"] = floor_residual_mm(self.ref_floor, floor)
        later.points_world = transform_points(self.T_world_cam0, mapped)
        entry["points"] = len(mapped)
        rec.points += len(mapped)
        t_start = rec.started_robot_s or 0.0
        rec.trajectory.extend(
            TrajectorySample.from_transform(stamp - t_start, T @ T_k) for stamp, T_k in trajectory
        )
        log.info(
            "scan %s: sweep %d registered (%s, %d matches, corrected by %.1f mm %.2f deg)",
            rec.id,
            len(rec.sweeps),
            "refined" if reg.refined else "odometry",
            reg.matches,
            reg.shift_m * 1e3,
            math.degrees(reg.turn_rad),
        )

    # -- the scan ----------------------------------------------------------------------

    def points_cam0(self) -> npt.NDArray[np.float64]:
        """Every point so far in cam0 [m]: the first sweep's and the registered later ones'."""
        parts = [self.ref_cam0] + [
            transform_points(np.linalg.inv(self.T_world_cam0), s.points_world)
            for s in self.task._later
            if s.points_world is not None
        ]
        return np.concatenate(parts)

    def next_auto(self) -> PlannedSweep | None:
        """Coverage "auto": the next sweep (its offset, range, speed and reason), or None
        (the reason why in the last sweep's entry): the viewpoint that lights the shadow of
        the cloud so far in the first sweep's view (`server.pipeline.coverage`, the map of
        `GET /api/scans/{id}/coverage`, every sweep's swept region in it), its range and speed
        planned over the box as seen from there (`plan_over_box`: a viewpoint yawed about the
        object keeps it at its pixels; another's box is the object's extent projected)."""
        from server.pipeline.coverage import (
            box_seen_from,
            later_sweeps_of,
            plan_viewpoint,
            scan_coverage,
        )
        from server.tasks.sweep_planning import plan_over_box

        task, rec, cfg = self.task, self.rec, self.cfg
        if len(rec.sweeps) >= cfg.coverage_max_sweeps:
            return None
        info = self.driver.camera_info
        size = (info.width, info.height)
        assert task._recon is not None
        range_m = task._recon.altitude0_m
        fan = task.config.laser.fan_deg
        pts_cam0 = self.points_cam0()
        cmap, _ = scan_coverage(
            transform_points(self.T_world_cam0, pts_cam0),
            self.T_world_cam0,
            self.K,
            size,
            task.kinematics,
            (task.sweep_from, task.sweep_to),
            frames=int(rec.sweeps[0]["frames"]),
            roi_object=task.params.roi_object,
            fan_deg=fan,
            floor_percentile=task.config.grasp.floor_percentile,
            camera_range_m=range_m,
            later_sweeps=later_sweeps_of(rec.sweeps),
        )
        taken = [
            VehicleOffset(
                e["vehicle_offset"]["x"], e["vehicle_offset"]["y"], e["vehicle_offset"]["yaw"]
            )
            for e in rec.sweeps
        ]
        choice = plan_viewpoint(
            pts_cam0,
            cmap,
            task.kinematics,
            self.K,
            range_m,
            self.T_vehicle_camera,
            taken,
            cfg=cfg,
            image_size=size,
            fan_deg=fan,
        )
        if choice.offset is None:
            note = f"no further sweep: {choice.reason}"
            last = rec.sweeps[-1]
            last["reason"] = note if last["reason"] is None else f"{last['reason']}; {note}"
            return None
        offset = choice.offset
        box = cmap.box
        if not choice.keeps_box:
            seen = box_seen_from(
                pts_cam0, cmap.box, self.K, size, range_m, self.T_vehicle_camera, offset
            )
            box = seen if seen is not None else box
        a, b, speed = task.sweep_from, task.sweep_to, task.speed
        why = choice.reason
        try:
            plan = plan_over_box(self.driver, task.kinematics, task.config, box, task.sweep_joint)
            a, b, speed = plan.sweep_from, plan.sweep_to, plan.speed
            why = f"{why}; the sweep planned over the box {list(box)} from there"
        except SeagraspError as exc:
            why = f"{why}; the first sweep's range ({exc.message})"
            log.info("scan %s: the auto sweep keeps the first sweep's range: %s", rec.id, exc)
        if task.params.speed is not None:
            speed = task.params.speed  # a speed given is every sweep's
        return PlannedSweep(offset, a, b, speed, why)


def later_planned_sweeps(task: ScanTask) -> list[PlannedSweep]:
    """The sweeps after the first that `ScanParams.sweeps` asks for, each range as given, else
    planned over `roi_object` (the box stays at its pixel from a viewpoint yawed about the
    object), else the first sweep's; at the speed given, else the one planned over
    `roi_object`, else the scan's."""
    params = task.params
    if params.sweeps is None:
        return []
    out = []
    for i, spec in enumerate(params.sweeps[1:], start=1):
        rng = params.sweep_range(i, task.cfg, task.sweep_joint)
        reason = None
        speed = task.speed
        if rng is None:
            a, b = task.sweep_from, task.sweep_to
            if params.roi_object is not None:
                from server.tasks.sweep_planning import plan_over_box

                plan = plan_over_box(
                    task.driver, task.kinematics, task.config, params.roi_object, task.sweep_joint
                )
                a = plan.sweep_from if spec.sweep_from is None else spec.sweep_from
                b = plan.sweep_to if spec.sweep_to is None else spec.sweep_to
                reason = plan.reason
                if params.speed is None:
                    speed = plan.speed
            rng = (a, b)
        out.append(PlannedSweep(spec.vehicle_offset, rng[0], rng[1], speed, reason))
    return out


def later_sweeps(task: ScanTask) -> None:
    """The scan's sweeps after the first (module docstring), then the vehicle back."""
    rec = task.record
    run = _Sweeps(task)
    reason = run.start_odometry()
    if reason is not None:
        rec.sweeps[0]["reason"] = f"no later sweeps: {reason}"
        return
    # The listener takes frames again (the first sweep's end stopped it).
    task._sweep_over = False
    task._stage_done = 1.0
    specs = list(task.params.sweeps[1:]) if task.params.sweeps is not None else []
    i = 1
    while True:
        if task.params.coverage == "auto":
            planned = run.next_auto()
            if planned is None:
                break
            offset, why = planned.vehicle_offset, planned.reason
            a, b, speed = planned.sweep_from, planned.sweep_to, planned.speed
            rec.planned_sweeps.append(planned.as_dict())
        elif i <= len(specs):
            planned_i = task.record.planned_sweeps[i]
            offset = specs[i - 1].vehicle_offset
            a, b = float(planned_i["sweep_from"]), float(planned_i["sweep_to"])
            speed = float(planned_i["speed"])
            why = None
        else:
            break
        entry = sweep_entry(offset)
        entry["reason"] = why
        rec.sweeps.append(entry)
        later = LaterSweep(entry)
        task._later.append(later)
        task._stage_weight = MOVE_WEIGHT
        frame0 = run.move(offset, a, f"sweep {i + 1}'s viewpoint")
        task._stage_done += MOVE_WEIGHT
        task._stage_weight = 1.0
        if why is not None:
            entry["reason"] = None  # the sweep's own outcome; the choice's reason is in the plan
        run.sweep(frame0, a, b, later, speed)
        task._stage_done += 1.0
        task._persist(final=False)
        i += 1
    task._sweep_over = True
    if not task._vehicle_commanded:
        return  # no later sweep: the vehicle never left
    task._sweep_over = False
    task._stages_total = task._stage_done + MOVE_WEIGHT
    task._stage_weight = MOVE_WEIGHT
    run.move(VehicleOffset(), None, "the scan's start pose")
    # The floor watch starts its search for the first sweep's template where it is now.
    step, odo = run.step, run.reloc.odometry if run.reloc is not None else None
    if step is not None and step.ok and odo is not None and rec.roi is not None:
        x, y, w, h = rec.roi
        pose = template_pose(
            (int(x), int(y), int(w), int(h)), run.K, odo.n0, odo.h0, step.T_cam0_camt
        )
        if pose is not None:
            task._last_track = pose
    task._sweep_over = True


def fuse_later_sweeps(task: ScanTask) -> None:
    """The finished cloud of a multi-sweep scan: every sweep's points (a 6-DOF sweep's from
    its final pass) cleaned together; each sweep's entry counts its points that stay."""
    rec = task.record
    T_world_cam0 = np.asarray(rec.T_world_camera, dtype=np.float64)
    parts = [np.concatenate(task._points) if task._points else np.empty((0, 3))]
    for s in task._later:
        if s.points_world is None or s.T_cam0_camk is None:
            parts.append(np.empty((0, 3)))
            continue
        refined = s.recon.refined_path() if s.recon is not None else None
        if refined is not None:
            taken = set(s.taken_s)
            pts = [f.points_cam0 for f in refined if f.stamp_s in taken and len(f.points_cam0)]
            camk = np.concatenate(pts) if pts else np.empty((0, 3))
            s.points_world = transform_points(T_world_cam0 @ s.T_cam0_camk, camk)
        parts.append(s.points_world)
    labels = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    fused = np.concatenate(parts)
    keep = clean_cloud(fused) if len(fused) else np.zeros(0, dtype=bool)
    task._points = [fused[keep]] if len(fused) else []
    for s in task._later:
        s.points_world = None
    counts = np.bincount(labels[keep].astype(np.intp), minlength=len(parts))
    rec.points = int(keep.sum())
    for k, entry in enumerate(rec.sweeps[: len(parts)]):
        entry["points"] = int(counts[k])


def _replayed_frame(task: ScanTask) -> CameraFrame | None:
    """A replay's next frame of the recorded scan, None once the recording has left it."""
    playing = getattr(task.driver, "scan_playing", False)
    while True:
        task._check_stop()
        frame = task._frames.get(0.1)
        if frame is not None or not playing:
            return frame
        playing = getattr(task.driver, "scan_playing", False)


def _recorded_registration(task: ScanTask, index: int) -> dict[str, Any] | None:
    """The recorded registration of later sweep `index`, waiting while the replay plays on to
    it; None when the recording has none."""
    while True:
        task._check_stop()
        docs: list[dict[str, Any]] = task.driver.sweep_documents()  # type: ignore[attr-defined]
        for doc in docs:
            if doc.get("index") == index and "registered" in doc:
                return doc
        if not getattr(task.driver, "scan_playing", False):
            return None
        time.sleep(0.02)


def replay_later_sweeps(task: ScanTask) -> None:
    """A replayed multi-sweep scan's sweeps after the first (`ReplayDriver` plays their
    recorded frames and `/seagrasp/scan/sweep` documents): each from its recorded first frame
    and template, by the live scan's stop rules, its points into cam0 by the recorded
    registration, as `seagrasp reprocess` does. Nothing is commanded: the recorded robot
    moves."""
    if not getattr(task.driver, "has_later_sweeps", False):
        return
    rec, cfg = task.record, task.cfg
    T_world_cam0 = np.asarray(rec.T_world_camera, dtype=np.float64)
    info = task.driver.camera_info
    sweep = task.sweep_joint.name
    while True:
        frame0 = _replayed_frame(task)
        if frame0 is None:
            break
        docs: list[dict[str, Any]] = task.driver.sweep_documents()  # type: ignore[attr-defined]
        doc = next((d for d in docs if "registered" not in d and _starts(d, frame0)), None)
        if doc is None:
            continue
        o = doc["vehicle_offset"]
        entry = sweep_entry(VehicleOffset(o["x"], o["y"], o["yaw"]))
        rec.sweeps.append(entry)
        later = LaterSweep(entry)
        task._later.append(later)
        joints0, altitude0, _ = task._state_at(frame0.stamp_s)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="peaks") as pool:
            recon = ScanReconstructor(
                frame0.rgb,
                info.K,
                tuple(doc["roi"]),
                task.kinematics,
                float(doc["altitude0_m"]),
                reference_rgb=task._reference_rgb(),
                executor=pool,
                motion_compensation=cfg.motion_compensation,
                attitude_samples=task.attitude.before(frame0.stamp_s),
                distortion=info.distortion,
                stripe_filter=cfg.stripe_filter,
                fan_deg=task.config.laser.fan_deg,
            )
            later.recon = recon
            result0 = recon.process(frame0.rgb, frame0.stamp_s, joints0, float(doc["altitude0_m"]))
            later.taken_s.append(frame0.stamp_s)
            if len(result0.points_cam0):
                later.points_camk.append(result0.points_cam0)
            entry["frames"] = 1
            rec.frames += 1
            monitor = SweepMonitor(doc["sweep_from"], doc["sweep_to"], cfg.max_lost_frames)
            while True:
                frame = task._next_frame()
                joints, altitude, _ = task._state_at(frame.stamp_s)
                samples = task.attitude.since_last(frame.stamp_s) if recon.six_dof else None
                result = recon.process(
                    frame.rgb, frame.stamp_s, joints, altitude, attitude_samples=samples
                )
                rec.frames += 1
                entry["frames"] += 1
                end = monitor.update(joints[sweep], result.converged, len(result.peaks))
                later.swept = (float(doc["sweep_from"]), float(joints[sweep]))
                if end is not None and end.status == "failed":
                    entry["reason"] = f"the sweep ended early: {end.message or end.reason}"
                    break
                if result.converged:
                    later.taken_s.append(frame.stamp_s)
                    if len(result.points_cam0):
                        later.points_camk.append(result.points_cam0)
                if end is not None:
                    break
        registration = _recorded_registration(task, int(doc["index"]))
        if registration is None or registration.get("T_cam0_camk") is None:
            entry["reason"] = (registration or {}).get("reason") or "no registration recorded"
            later.points_camk = []
            continue
        entry["reason"] = registration.get("reason")
        entry["residual_mm"] = registration.get("residual_mm")
        T = np.asarray(registration["T_cam0_camk"], dtype=np.float64)
        later.T_cam0_camk = T
        entry["T_cam0_camk"] = np.round(T, 9).tolist()
        entry["swept"] = list(later.swept) if later.swept is not None else None
        pts = np.concatenate(later.points_camk) if later.points_camk else np.empty((0, 3))
        later.points_world = transform_points(T_world_cam0, transform_points(T, pts))
        entry["points"] = len(pts)
        rec.points += len(pts)
    task._replay_gate = False


def _starts(doc: dict[str, Any], frame: CameraFrame) -> bool:
    """`frame` is the first of the recorded later sweep `doc`."""
    return abs(float(doc["started_robot_s"]) - frame.stamp_s) < 1e-9

"""The MuJoCo simulation as a robot driver: physics, controllers and camera in one thread.

The robot is the config's package (`config.robot`): its description, its joints
(`robot.joint_names`, each driven by the position actuator of the same name), its vehicle's
controlled DOF, thrusters and station-keeping gains (`robot.vehicle`), its start posture
(`robot.postures.start`) and its mimic joints (the description's joint equalities).

One thread owns the model, the data and the GL context. It steps the physics at the model's
timestep, runs the vehicle's station keeping and the arm's joint controllers at `CONTROL_HZ`,
renders the camera at its frame rate, and publishes frames and state under a lock. With
`sim.realtime` it paces itself to the wall clock; when the machine cannot keep up the robot
clock slows (physics is never skipped) and `real_time_factor` drops below 1.

The state's `vehicle` is the navigation's estimate (`navigation.Navigation`: the true pose in
ideal, a drifting DVL-aided INS under dive) and station keeping runs on it; `altitude_m` is the
`dvl` site's vertical distance to the floor (`dvl.Dvl`). Under dive the vehicle also rolls and
pitches, righted by buoyancy (the scene's tilt hinges, the moment applied here).

Stepped (`set_stepped(True)`, for headless scans): after each frame the sim holds until a
caller asks for a newer one (`wait_frame`), so the robot clock only runs while its user waits
for it. Every command sent in between lands at the same control tick however long the caller
took, which makes a scan on an unpaced sim the same, bit for bit, on every run.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.base import (
    BufferedReads,
    CameraFrame,
    CameraInfo,
    RobotState,
)
from server.drivers.sim.assets import ObjectAsset
from server.drivers.sim.config import REALISMS, SCENES
from server.drivers.sim.dvl import Dvl
from server.drivers.sim.floor import FloorTruth
from server.drivers.sim.navigation import Navigation
from server.drivers.sim.render import CameraRenderer, RenderedFrame, T_world_site
from server.drivers.sim.scene import (
    OBJECT_NAME,
    VEHICLE_PITCH_JOINT,
    VEHICLE_ROLL_JOINT,
    BuiltScene,
    build_scene,
    start_vehicle_qpos,
)
from server.drivers.sim.settle import settle_on_relief
from server.errors import DriverError, InvalidInputError, NotFoundError
from server.pipeline.pose import Pose
from server.pipeline.transforms import wrap_angle
from server.robot.model import read_description

log = logging.getLogger(__name__)

CONTROL_HZ = 100.0
ROTATIONS = ("roll", "pitch", "yaw")
# Robot time of state history kept for interpolation at frame stamps [s].
STATE_HISTORY_S = 20.0
# Robot time of per-frame truth kept for `frame_truth` [s].
FRAME_TRUTH_HISTORY_S = 900.0
# Sim time the object is left to settle on the floor before a scene starts [s].
SETTLE_S = 1.0
MAX_DISTURB_FORCE_N = 500.0
MAX_DISTURB_TORQUE_NM = 200.0


@dataclass(frozen=True)
class ObjectTruth:
    """Ground truth of one object: pose and visual surface in the world frame [m]."""

    name: str
    position: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]
    vertices_world: npt.NDArray[np.float64]  # (N, 3)
    faces: npt.NDArray[np.int32]  # (M, 3)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ObjectTruth:
        """The inverse of `as_dict` (an object of `GET /api/sim/truth`)."""
        x, y, z = (float(v) for v in values["position"])
        w, qx, qy, qz = (float(v) for v in values["quaternion_wxyz"])
        return cls(
            name=str(values["name"]),
            position=(x, y, z),
            quaternion_wxyz=(w, qx, qy, qz),
            vertices_world=np.asarray(values["mesh"]["vertices"], dtype=np.float64),
            faces=np.asarray(values["mesh"]["faces"], dtype=np.int32),
        )

    def as_dict(self) -> dict[str, object]:
        return {
            "name": self.name,
            "position": list(self.position),
            "quaternion_wxyz": list(self.quaternion_wxyz),
            "mesh": {"vertices": self.vertices_world.tolist(), "faces": self.faces.tolist()},
        }


@dataclass(frozen=True)
class LaserMountError:
    """The true laser frame in the modelled one: extrinsic x-y-z Euler angles [deg] and a
    translation [m] in the modelled laser frame (x: the light plane's normal). Zero in the
    ideal profile."""

    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, object]:
        return {"rotation_deg": list(self.rotation_deg), "offset_m": list(self.offset_m)}


@dataclass(frozen=True)
class SimTruth:
    """What the sim knows and a real robot would not: for tests and benchmarks only.

    `vehicle` is the true pose, `navigation` the driver's estimate at the same instant (the
    navigation error is their difference), `floor` the true seafloor (world frame, z up).
    """

    stamp_s: float
    vehicle: Pose
    navigation: Pose
    floor: FloorTruth
    objects: tuple[ObjectTruth, ...]
    T_world_camera: npt.NDArray[np.float64]  # (4, 4) true camera optical frame (OpenCV)
    laser_mount_error: LaserMountError = LaserMountError()

    @property
    def floor_z(self) -> float:
        """The floor's mean height [m]."""
        return self.floor.z_mean

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SimTruth:
        """The inverse of `as_dict` (the body of `GET /api/sim/truth`)."""
        field = values["floor"]["heightfield"]
        mount = values.get("laser_mount_error", {})
        return cls(
            stamp_s=float(values["stamp_s"]),
            vehicle=Pose(**values["vehicle"]),
            navigation=Pose(**values["navigation"]),
            floor=FloorTruth(
                z_mean=float(values["floor"]["z_mean"]),
                origin_xy=(float(field["origin_xy"][0]), float(field["origin_xy"][1])),
                spacing_m=float(field["spacing_m"]),
                z=np.asarray(field["z"], dtype=np.float64),
            ),
            objects=tuple(ObjectTruth.from_dict(o) for o in values["objects"]),
            T_world_camera=np.asarray(values["T_world_camera"], dtype=np.float64),
            laser_mount_error=LaserMountError(
                _triple(mount.get("rotation_deg", (0.0, 0.0, 0.0))),
                _triple(mount.get("offset_m", (0.0, 0.0, 0.0))),
            ),
        )

    def as_dict(self) -> dict[str, object]:
        return {
            "stamp_s": self.stamp_s,
            "vehicle": _pose_dict(self.vehicle),
            "navigation": _pose_dict(self.navigation),
            "floor_z": self.floor_z,
            "floor": self.floor.as_dict(),
            "objects": [o.as_dict() for o in self.objects],
            "T_world_camera": self.T_world_camera.tolist(),
            "laser_mount_error": self.laser_mount_error.as_dict(),
        }


@dataclass(frozen=True)
class FrameTruth:
    """The truth at one camera frame: for tests and benchmarks that compare a scan with it."""

    stamp_s: float  # robot time of the frame [s]
    T_world_camera: npt.NDArray[np.float64]  # (4, 4) true camera optical frame (OpenCV)
    vehicle: Pose  # true vehicle pose
    navigation: Pose  # the navigation estimate at that frame

    def as_dict(self) -> dict[str, object]:
        return {
            "stamp_s": self.stamp_s,
            "T_world_camera": self.T_world_camera.tolist(),
            "vehicle": _pose_dict(self.vehicle),
            "navigation": _pose_dict(self.navigation),
        }


def _triple(values: Any) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in values)
    return a, b, c


def _pose_dict(pose: Pose) -> dict[str, float]:
    """x, y, z [m] and REP 103 roll, pitch, yaw [rad]."""
    return pose.as_xyz_yaw_dict() | {"roll": pose.roll, "pitch": pose.pitch}


@dataclass(frozen=True)
class _ResetRequest:
    """A rebuild asked for by `reset`, done by the sim thread at its next step."""

    seed: int
    scene: str
    realism: str
    mesh: ObjectAsset | None
    done: threading.Event
    out: list[CameraFrame]


@dataclass
class _Commands:
    """Commands from other threads, applied by the sim thread at its next control tick."""

    joint_goal: dict[str, float] = field(default_factory=dict)
    joint_speed: dict[str, float] = field(default_factory=dict)
    joint_effort: dict[str, float] = field(default_factory=dict)
    vehicle_setpoint: Pose | None = None
    station_keeping: bool = True
    disturb: tuple[npt.NDArray[np.float64], float] | None = None  # (wrench (6,), duration_s)
    # An injected navigation drift: (vx, vy, vz [m/s], yaw rate [rad/s]).
    navigation_drift: tuple[float, float, float, float] | None = None


def _wrap_rotations(v: npt.NDArray[np.float64], rotations: npt.NDArray[np.bool_]) -> None:
    """Wrap the angles of `v` (the entries where `rotations`) to [-pi, pi), in place."""
    for i in np.flatnonzero(rotations):
        v[i] = wrap_angle(v[i])


class _StationKeeping:
    """PID per controlled DOF (`robot.vehicle`) on the world-frame pose error, output as
    body-frame thruster efforts (the translations turned by the vehicle's yaw; roll and pitch
    efforts act about the body's axes)."""

    def __init__(self, config: Config) -> None:
        v = config.robot.vehicle
        self.kp, self.ki, self.kd = (np.asarray(g, dtype=np.float64) for g in (v.kp, v.ki, v.kd))
        self.max_effort = np.asarray(v.max_effort, dtype=np.float64)
        self.rotations = np.array([d in ROTATIONS for d in v.dof])
        self._x = v.dof.index("x") if "x" in v.dof else None
        self._y = v.dof.index("y") if "y" in v.dof else None
        self._yaw = v.dof.index("yaw") if "yaw" in v.dof else None
        self.integral = np.zeros(len(v.dof))

    def reset(self) -> None:
        self.integral[:] = 0.0

    def effort(
        self,
        pose: npt.NDArray[np.float64],
        vel: npt.NDArray[np.float64],
        goal: npt.NDArray[np.float64],
        dt: float,
        goal_vel: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float64]:
        """Thruster efforts toward `goal`, which moves at `goal_vel` (world, per DOF)."""
        err = goal - pose
        _wrap_rotations(err, self.rotations)
        self.integral = np.clip(
            self.integral + err * dt,
            -self.max_effort / np.maximum(self.ki, 1e-9),
            self.max_effort / np.maximum(self.ki, 1e-9),
        )
        ref_vel = np.zeros(len(err)) if goal_vel is None else goal_vel
        world = self.kp * err + self.ki * self.integral + self.kd * (ref_vel - vel)
        body = world.copy()
        yaw = pose[self._yaw] if self._yaw is not None else 0.0
        c, s = math.cos(yaw), math.sin(yaw)
        fx = world[self._x] if self._x is not None else 0.0
        fy = world[self._y] if self._y is not None else 0.0
        if self._x is not None:
            body[self._x] = c * fx + s * fy
        if self._y is not None:
            body[self._y] = -s * fx + c * fy
        return np.clip(body, -self.max_effort, self.max_effort)


class SimDriver(BufferedReads):
    """MuJoCo robot driver (`driver.type = "sim"`), see the module docstring."""

    kind = "sim"
    _renderer: CameraRenderer  # set by the first `_load`, on the sim thread

    def __init__(self, config: Config) -> None:
        self.config = config
        self.robot = config.robot
        # The robot state's joints: the package's arm joints and jaw, in chain order.
        self.joint_names: tuple[str, ...] = config.robot.joint_names
        self._lock = threading.Lock()
        self._frame_cond = threading.Condition(self._lock)
        self._commands = _Commands()
        self._thread: threading.Thread | None = None
        self._running = False
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._frame: CameraFrame | None = None
        self._state: RobotState | None = None
        self._history: collections.deque[RobotState] = collections.deque(
            maxlen=int(STATE_HISTORY_S * CONTROL_HZ)
        )
        self._truth: tuple | None = None
        # (stamp_s, T_world_camera, true vehicle pose, navigation) of each frame since the reset.
        self._frame_truths: collections.deque[FrameTruth] = collections.deque(
            maxlen=int(FRAME_TRUTH_HISTORY_S * config.camera.fps)
        )
        # Wall-clock UTC of the latest (re)build of the world: what came before is another world.
        self.reset_utc = ""
        self._rtf = 1.0
        self._reset_request: _ResetRequest | None = None
        self._frame_listeners: list[Callable[[CameraFrame], None]] = []
        self._seq = 0
        # Stepped: the sim holds after frame `_seq` until a frame numbered `_wanted_seq` > `_seq`
        # is waited for (both under `_lock`).
        self._stepped = False
        self._wanted_seq = 0
        self.seed = config.sim.seed
        self.scene: str = config.sim.scene  # any of SCENES: reset() takes a name from the API
        self.mesh: ObjectAsset | None = None  # the object of scene "mesh"

    # -- RobotDriver -----------------------------------------------------------------------

    def __enter__(self) -> SimDriver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def connect(self, timeout_s: float = 120.0) -> None:
        if self._thread is not None:
            return
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sim", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise DriverError(f"simulation did not start within {timeout_s:.0f} s")
        if self._error is not None:
            self._thread.join()
            self._thread = None
            raise self._error

    def disconnect(self) -> None:
        with self._frame_cond:
            self._running = False
            self._frame_cond.notify_all()  # a stepped sim holding for its next frame lets go
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None
        with self._frame_cond:
            self._frame_cond.notify_all()

    @property
    def is_connected(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and self._error is None

    @property
    def camera_info(self) -> CameraInfo:
        """The camera's calibration under the current profile: under dive its lens is the
        sim's (`sim.camera.distortion`, what the frames are rendered through), under ideal the
        config's (`camera.distortion`). A reset that switches the profile switches it."""
        config = self.config
        cam = config.camera
        distortion = config.sim.camera.distortion if config.sim.dive else cam.distortion
        return CameraInfo(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, distortion)

    @property
    def real_time_factor(self) -> float:
        return self._rtf

    def read_state(self) -> RobotState:
        with self._lock:
            if self._state is None:
                raise DriverError("the simulation has not started: call connect() first")
            return self._state

    def wait_frame(self, after_seq: int, timeout_s: float) -> CameraFrame | None:
        with self._frame_cond:
            if after_seq + 1 > self._wanted_seq:
                self._wanted_seq = after_seq + 1
                self._frame_cond.notify_all()  # a stepped sim steps on to it
        return super().wait_frame(after_seq, timeout_s)

    def send_joint_targets(
        self,
        targets: Mapping[str, float],
        max_velocity_rad_s: Mapping[str, float] | None = None,
        max_effort: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """Move arm joints to `targets` [rad], each at most `max_velocity_rad_s` [rad/s]
        (the controller ramps its setpoint at constant speed), with the actuator effort
        limited to `max_effort` [N m] where given (the jaw's grip-force limit). Returns the
        clipped targets."""
        unknown = sorted(set(targets) - set(self.joint_names))
        if unknown:
            raise InvalidInputError(
                f"unknown joint '{unknown[0]}': allowed {', '.join(self.joint_names)}"
            )
        sent = {name: float(np.clip(q, *self.joint_limits[name])) for name, q in targets.items()}
        with self._lock:
            self._commands.joint_goal.update(sent)
            for name in sent:
                # No speed given: the joint's speed limit (`robot.max_speed`).
                speed = (max_velocity_rad_s or {}).get(name, self.robot.max_speed[name])
                self._commands.joint_speed[name] = float(max(speed, 1e-3))
            for name, effort in (max_effort or {}).items():
                if name in sent:
                    self._commands.joint_effort[name] = float(max(effort, 0.0))
        return sent

    def send_vehicle_setpoint(self, pose: Pose) -> Pose:
        """Move the station-keeping setpoint to `pose` (world), reached at the trajectory
        generator's speeds, in the navigation's world. Station keeping controls the vehicle's
        DOF (`robot.vehicle.dof`) only: roll and pitch are level in ideal, free (righted by
        buoyancy) under dive."""
        with self._lock:
            self._commands.vehicle_setpoint = pose
        return pose

    # -- sim-only --------------------------------------------------------------------------

    @property
    def realism(self) -> str:
        """The profile the world runs in: "ideal" or "dive" (`sim.realism`, then each reset's)."""
        return self.config.sim.realism

    @property
    def joint_limits(self) -> dict[str, tuple[float, float]]:
        return self._joint_limits

    @property
    def stepped(self) -> bool:
        """The sim holds after each frame until a newer one is waited for (module docstring)."""
        return self._stepped

    @property
    def waits_for_consumers(self) -> bool:
        """The robot clock holds for the pipeline: stepped, or not paced to the wall clock
        (`sim.realtime = false`: with no wall clock to keep, a frame listener that blocks only
        slows the robot clock down)."""
        return self._stepped or not self.config.sim.realtime

    def set_stepped(self, stepped: bool) -> None:
        """Hold after each frame until `wait_frame` asks for a newer one (True), or run freely."""
        with self._frame_cond:
            self._stepped = bool(stepped)
            self._frame_cond.notify_all()

    def reset(
        self,
        seed: int,
        scene: str,
        timeout_s: float = 120.0,
        *,
        realism: str | None = None,
        mesh: ObjectAsset | None = None,
    ) -> CameraFrame:
        """Rebuild the world for (seed, scene) and return its first frame (same seed, scene,
        realism and mesh, same frames, as long as the same commands follow).

        `realism` ("ideal" or "dive") switches the profile from then on; None keeps the
        current one. Scene "mesh" takes the caller's object, `mesh` (its collision pieces
        already decomposed: see `server.drivers.sim.mesh`)."""
        if scene not in SCENES:
            raise InvalidInputError(f"scene '{scene}' is unknown: allowed {', '.join(SCENES)}")
        if realism is not None and realism not in REALISMS:
            raise InvalidInputError(
                f"realism '{realism}' is unknown: allowed {', '.join(REALISMS)}"
            )
        if (scene == "mesh") != (mesh is not None):
            raise InvalidInputError("scene 'mesh' needs a mesh, and only it takes one")
        if not self.is_connected:
            raise DriverError("the simulation is not running: call connect() first")
        done = threading.Event()
        out: list[CameraFrame] = []
        with self._frame_cond:
            self._reset_request = _ResetRequest(
                int(seed), scene, realism or self.realism, mesh, done, out
            )
            self._frame_cond.notify_all()  # a stepped sim holding for its next frame
        if not done.wait(timeout_s):
            raise DriverError(f"reset did not finish within {timeout_s:.0f} s")
        if self._error is not None:
            raise self._error
        return out[0]

    def truth(self) -> SimTruth:
        """The true scene at the latest frame (its mesh is transformed here, on demand)."""
        with self._lock:
            raw, asset = self._truth, self._built.asset if self._truth is not None else None
        if raw is None or asset is None:
            raise DriverError("the simulation has not started: call connect() first")
        stamp, vehicle, navigation, pos, R, quat, T_wc = raw
        obj = ObjectTruth(
            name=asset.name,
            position=(float(pos[0]), float(pos[1]), float(pos[2])),
            quaternion_wxyz=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
            vertices_world=asset.visual.vertices @ R.T + pos,
            faces=asset.visual.faces,
        )
        return SimTruth(
            stamp_s=stamp,
            vehicle=vehicle,
            navigation=navigation,
            floor=self._built.floor,
            objects=(obj,),
            T_world_camera=T_wc,
            laser_mount_error=LaserMountError(*self._built.laser_mount_error),
        )

    def frame_truth(self, stamp_s: float) -> FrameTruth:
        """The truth at the frame stamped `stamp_s` [s robot time] since the latest reset.

        Raises:
            NotFoundError: no frame of the current world has that stamp (before the reset,
                or longer ago than `FRAME_TRUTH_HISTORY_S`).
        """
        with self._lock:
            truths = list(self._frame_truths)
        stamps = np.array([t.stamp_s for t in truths])
        i = int(np.argmin(np.abs(stamps - stamp_s))) if stamps.size else -1
        if i < 0 or abs(stamps[i] - stamp_s) > 1e-6:
            raise NotFoundError(
                f"no frame at robot time {stamp_s:.3f} s in the current sim world (reset at "
                f"{self.reset_utc}; the last {FRAME_TRUTH_HISTORY_S:.0f} s are kept)"
            )
        return truths[i]

    def disturb(
        self,
        force_world_N: tuple[float, float, float],
        torque_z_Nm: float,  # noqa: N803
        duration_s: float,
    ) -> None:
        """Push the vehicle with a world-frame force [N] and yaw torque [N m] for `duration_s`."""
        f = np.asarray(force_world_N, dtype=np.float64)
        if f.shape != (3,) or not np.all(np.isfinite(f)) or np.abs(f).max() > MAX_DISTURB_FORCE_N:
            raise InvalidInputError(
                f"force_N must be 3 finite numbers within +/-{MAX_DISTURB_FORCE_N} N"
            )
        if not math.isfinite(torque_z_Nm) or abs(torque_z_Nm) > MAX_DISTURB_TORQUE_NM:
            raise InvalidInputError(f"torque_z_Nm must be within +/-{MAX_DISTURB_TORQUE_NM} N m")
        if not 0.0 < duration_s <= 30.0:
            raise InvalidInputError("duration_s must be in (0, 30] s")
        with self._lock:
            self._commands.disturb = (np.array([*f, 0.0, 0.0, torque_z_Nm]), float(duration_s))

    def set_station_keeping(self, enabled: bool) -> None:
        with self._lock:
            self._commands.station_keeping = bool(enabled)

    def drift_navigation(
        self, velocity_mps: tuple[float, float, float], yaw_rate_rad_s: float = 0.0
    ) -> None:
        """From the next control tick on, the navigation estimate drifts off the truth at this
        world-frame velocity [m/s] and yaw rate [rad/s] (`Navigation.inject_drift`; station
        keeping follows the estimate, so the true vehicle drifts the other way). Tests and
        benchmarks only; a reset ends it."""
        vx, vy, vz = (float(v) for v in velocity_mps)
        with self._lock:
            self._commands.navigation_drift = (vx, vy, vz, float(yaw_rate_rad_s))

    # -- the sim thread --------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._load(self.seed, self.scene)
        except BaseException as exc:  # reported to connect() in the caller's thread
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            self._loop()
        except Exception as exc:
            log.exception("simulation thread failed")
            self._error = DriverError(f"simulation failed: {exc}")
        finally:
            self._renderer.close()
            self._running = False
            with self._frame_cond:
                self._frame_cond.notify_all()

    def _load(self, seed: int, scene: str) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
        self.seed, self.scene = seed, scene
        built: BuiltScene = build_scene(self.config, seed, scene, mesh=self.mesh)
        m = built.model
        self._built = built
        self.model, self.data = m, mujoco.MjData(m)
        self._renderer = CameraRenderer(m, self.config, seed)
        self._rng = np.random.default_rng([seed, 0xC0FFEE])
        names, vehicle = self.joint_names, self.robot.vehicle
        self._vehicle_qpos = np.array([m.joint(n).qposadr[0] for n in vehicle.joints])
        self._vehicle_dof = np.array([m.joint(n).dofadr[0] for n in vehicle.joints])
        self._vehicle_rotations = np.array([d in ROTATIONS for d in vehicle.dof])
        self._arm_qpos = {n: m.joint(n).qposadr[0] for n in names}
        self._arm_dof = {n: m.joint(n).dofadr[0] for n in names}
        self._thruster_ids = np.array([m.actuator(n).id for n in vehicle.thrusters])
        self._arm_act = {n: m.actuator(n).id for n in names}
        self._joint_limits = {
            n: (float(m.jnt_range[m.joint(n).id][0]), float(m.jnt_range[m.joint(n).id][1]))
            for n in names
        }
        # The model's actuator force ranges are the hardware's; commands may only lower them.
        self._effort_limits = {n: float(m.actuator_forcerange[self._arm_act[n]][1]) for n in names}
        self._mimics = _mimic_polynomials(m, self.robot.description_path)
        # The vehicle's body is the one its thrust is applied to (pushes and the DVL's ray too).
        self._vehicle_body = int(m.site_bodyid[m.site(self.robot.sites.thrusters).id])
        self._object_body = m.body(OBJECT_NAME).id
        self._floor_geom = m.geom("floor").id
        # Dive: the vehicle's free roll and pitch (hinges the scene adds; none in ideal), and
        # the righting moment per unit of sin(tilt) of buoyancy above gravity, m g h [N m].
        tilt = {"roll": VEHICLE_ROLL_JOINT, "pitch": VEHICLE_PITCH_JOINT}
        self._tilt_axes = tuple(a for a, j in tilt.items() if _has_joint(m, j))
        self._tilt_qpos = np.array([m.joint(tilt[a]).qposadr[0] for a in self._tilt_axes], int)
        self._tilt_dof = np.array([m.joint(tilt[a]).dofadr[0] for a in self._tilt_axes], int)
        self._righting_Nm = (
            float(m.body_subtreemass[self._vehicle_body])
            * float(np.linalg.norm(m.opt.gravity))
            * self.config.sim.vehicle.metacentric_height_m
        )
        self._navigation = Navigation(
            self.config.sim.navigation, seed, enabled=self.config.sim.dive
        )
        self._dvl = Dvl(m, self.config, seed)
        self._station = _StationKeeping(self.config)
        self._current_noise = np.zeros(3)
        self._disturb_until = -1.0
        self._disturb_wrench = np.zeros(6)
        self._steps_per_control = max(1, round(1.0 / (CONTROL_HZ * m.opt.timestep)))
        self._frame_period_s = 1.0 / self.config.camera.fps
        d = self.data
        # Let the object come to rest on the floor, then start the clock with the robot posed.
        mujoco.mj_resetData(m, d)
        self._pose_robot(d)
        for _ in range(round(SETTLE_S / m.opt.timestep)):
            mujoco.mj_step(m, d)
        if self.config.sim.dive:
            # On the relief it may come to rest balanced and tip later: jiggle it, wait.
            settle_on_relief(m, d, self._object_body, seed)
        object_qpos = d.qpos[m.jnt_qposadr[m.body_jntadr[self._object_body]] :][:7].copy()
        mujoco.mj_resetData(m, d)
        d.qpos[m.jnt_qposadr[m.body_jntadr[self._object_body]] :][:7] = object_qpos
        self._pose_robot(d)
        mujoco.mj_forward(m, d)
        self._setpoint = {n: float(d.qpos[self._arm_qpos[n]]) for n in names}
        self._goal = dict(self._setpoint)
        self._speed = {n: float(self.robot.max_speed[n]) for n in names}
        self._vehicle_goal = np.array(
            list(start_vehicle_qpos(self.config).values()), dtype=np.float64
        )
        # What the PID follows: ramps toward `_vehicle_goal` at the configured speeds.
        self._vehicle_ref = self._vehicle_goal.copy()
        with self._lock:
            self._commands = _Commands()
            self._history.clear()
            self._frame_truths.clear()
            self.reset_utc = datetime.now(UTC).isoformat()
        self._next_frame_t = 0.0

    def _pose_robot(self, d: mujoco.MjData) -> None:
        """The vehicle at `sim.start_pose`, the arm in the package's start posture (a joint it
        leaves out at the model's reference value), mimic joints following their joints."""
        d.qpos[self._vehicle_qpos] = list(start_vehicle_qpos(self.config).values())
        start = self.robot.postures.start
        for name in self.joint_names:
            q = float(start.get(name, d.qpos[self._arm_qpos[name]]))
            d.qpos[self._arm_qpos[name]] = q
            d.ctrl[self._arm_act[name]] = q
        m = self.model
        for mimic, master, coef in self._mimics:
            # MuJoCo's joint equality: y - y0 = sum c_k (x - x0)^k about the reference values.
            x = d.qpos[master] - m.qpos0[master]
            d.qpos[mimic] = m.qpos0[mimic] + sum(c * x**k for k, c in enumerate(coef))
        # Hold the vehicle still while the object settles.
        d.qvel[:] = 0.0

    def _loop(self) -> None:
        m, d = self.model, self.data
        wall0, sim0 = time.monotonic(), d.time
        rtf_window: collections.deque[tuple[float, float]] = collections.deque(maxlen=64)
        while self._running:
            with self._lock:
                request, self._reset_request = self._reset_request, None
            if request is not None:
                # The profile is the driver's config from then on: every effect reads it there.
                self.config = self.config.replace(**{"sim.realism": request.realism})
                self.mesh = request.mesh
                self._load(request.seed, request.scene)
                m, d = self.model, self.data
                self._publish_frame(request.out)
                request.done.set()
                wall0, sim0 = time.monotonic(), d.time
                rtf_window.clear()
                continue
            if d.time + 1e-9 >= self._next_frame_t:
                self._publish_frame()
                now = time.monotonic()
                rtf_window.append((now, d.time))
                if len(rtf_window) > 1 and now > rtf_window[0][0]:
                    self._rtf = (rtf_window[-1][1] - rtf_window[0][1]) / (now - rtf_window[0][0])
                if self.config.sim.realtime:
                    ahead = (d.time - sim0) - (now - wall0)
                    if ahead > 0:
                        time.sleep(ahead)
                    elif ahead < -0.25:
                        # Behind by more than a frame or so: let the robot clock slow down
                        # instead of racing to catch up.
                        wall0, sim0 = now, d.time
            if self._stepped and not self._hold_for_demand():
                continue
            self._control_tick()
            for _ in range(self._steps_per_control):
                mujoco.mj_step(m, d)
                if self.config.sim.lock_vehicle:
                    d.qpos[self._vehicle_qpos] = self._vehicle_ref
                    d.qvel[self._vehicle_dof] = 0.0
                    d.qpos[self._tilt_qpos] = 0.0
                    d.qvel[self._tilt_dof] = 0.0

    def _hold_for_demand(self) -> bool:
        """Stepped: wait until a frame newer than the last one is wanted. True to step on;
        False when a reset, a stop or the end of stepping came first (the loop looks again)."""
        with self._frame_cond:
            while self._wanted_seq <= self._seq:
                if not (self._stepped and self._running) or self._reset_request is not None:
                    return False
                self._frame_cond.wait()
        return True

    def _control_tick(self) -> None:
        m, d = self.model, self.data
        dt = self._steps_per_control * m.opt.timestep
        with self._lock:
            cmd = self._commands
            self._goal.update(cmd.joint_goal)
            self._speed.update(cmd.joint_speed)
            efforts = dict(cmd.joint_effort)
            cmd.joint_goal.clear()
            cmd.joint_speed.clear()
            cmd.joint_effort.clear()
            if cmd.vehicle_setpoint is not None:
                sp = cmd.vehicle_setpoint
                self._vehicle_goal = np.array([getattr(sp, dof) for dof in self.robot.vehicle.dof])
                cmd.vehicle_setpoint = None
            station_keeping = cmd.station_keeping
            if cmd.disturb is not None:
                self._disturb_wrench, duration = cmd.disturb
                self._disturb_until = d.time + duration
                cmd.disturb = None
            drift, cmd.navigation_drift = cmd.navigation_drift, None
        if drift is not None:
            self._navigation.inject_drift(float(d.time), drift[:3], drift[3])
        for name, effort in efforts.items():
            act = self._arm_act[name]
            limit = min(effort, self._effort_limits[name])
            m.actuator_forcerange[act] = (-limit, limit)
        # Arm: ramp each setpoint toward its goal at the commanded speed (constant velocity).
        for name in self.joint_names:
            step = self._speed[name] * dt
            delta = self._goal[name] - self._setpoint[name]
            self._setpoint[name] += float(np.clip(delta, -step, step))
            d.ctrl[self._arm_act[name]] = self._setpoint[name]
        # Vehicle: station keeping on the navigation's estimate (ideal: the true pose), as the
        # vehicle's own controller does; its velocities are the DVL's, taken as exact.
        if self._navigation.enabled or self._navigation.drifting:
            estimate = self._navigation.estimate(float(d.time), self._true_vehicle())
            pose = np.array([getattr(estimate, dof) for dof in self.robot.vehicle.dof])
        else:
            pose = d.qpos[self._vehicle_qpos]
        vel = d.qvel[self._vehicle_dof]
        if self._tilt_dof.size:
            # Buoyancy rights the tilted vehicle: the generalised forces of the potential
            # m g h (1 - cos(roll) cos(pitch)) on the roll and pitch hinges.
            tilt = self._tilt()
            roll, pitch = tilt.get("roll", 0.0), tilt.get("pitch", 0.0)
            righting = {
                "roll": -self._righting_Nm * math.sin(roll) * math.cos(pitch),
                "pitch": -self._righting_Nm * math.cos(roll) * math.sin(pitch),
            }
            d.qfrc_applied[self._tilt_dof] = [righting[a] for a in self._tilt_axes]
        if station_keeping:
            vehicle_step = np.asarray(self.robot.vehicle.max_speed) * dt
            vehicle_delta = self._vehicle_goal - self._vehicle_ref
            _wrap_rotations(vehicle_delta, self._vehicle_rotations)
            move = np.clip(vehicle_delta, -vehicle_step, vehicle_step)
            self._vehicle_ref = self._vehicle_ref + move
            d.ctrl[self._thruster_ids] = self._station.effort(
                pose, vel, self._vehicle_ref, dt, move / dt
            )
        else:
            self._station.reset()
            d.ctrl[self._thruster_ids] = 0.0
        # Current: mean plus a first-order Gauss-Markov process per axis.
        cur = self.config.sim.current
        a = math.exp(-dt / cur.noise_tau_s)
        self._current_noise = a * self._current_noise + cur.noise_mps * math.sqrt(
            1 - a * a
        ) * self._rng.standard_normal(3)
        m.opt.wind[:] = np.asarray(cur.mean_mps) + self._current_noise
        d.xfrc_applied[self._vehicle_body] = (
            self._disturb_wrench if d.time < self._disturb_until else 0.0
        )
        self._update_state()

    def _update_state(self) -> None:
        d = self.data
        vehicle = self._navigation.estimate(float(d.time), self._true_vehicle())
        names = self.joint_names
        joints = {name: float(d.qpos[self._arm_qpos[name]]) for name in names}
        velocities = {name: float(d.qvel[self._arm_dof[name]]) for name in names}
        efforts = {name: float(d.actuator_force[self._arm_act[name]]) for name in names}
        state = RobotState(
            stamp_s=float(d.time),
            vehicle=vehicle,
            joints=joints,
            joint_velocities=velocities,
            joint_efforts=efforts,
            altitude_m=self._dvl.altitude(d),
        )
        with self._lock:
            if self._history and self._history[-1].stamp_s >= state.stamp_s:
                # The frame's own update repeats the control tick's stamp: keep one per stamp.
                self._history.pop()
            self._history.append(state)
            self._state = state

    def _publish_frame(self, out: list[CameraFrame] | None = None) -> None:
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        rendered: RenderedFrame = self._renderer.render(d)
        self._seq += 1
        frame = CameraFrame(seq=self._seq, stamp_s=float(d.time), rgb=rendered.rgb)
        self._last_render = rendered
        self._update_state()
        truth = self._make_truth()
        frame_truth = FrameTruth(frame.stamp_s, truth[-1], truth[1], truth[2])
        with self._frame_cond:
            self._frame = frame
            self._truth = truth
            self._frame_truths.append(frame_truth)
            listeners = list(self._frame_listeners)
            self._frame_cond.notify_all()
        for cb in listeners:
            cb(frame)
        if out is not None:
            out.append(frame)
        self._next_frame_t = d.time + self._frame_period_s - 1e-9

    def _make_truth(
        self,
    ) -> tuple[
        float,
        Pose,
        Pose,
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
    ]:
        """The raw truth of this instant; `truth()` builds the rest only when asked."""
        m, d = self.model, self.data
        b = self._object_body
        vehicle = self._true_vehicle()
        return (
            float(d.time),
            vehicle,
            self._state.vehicle if self._state is not None else vehicle,
            d.xpos[b].copy(),
            d.xmat[b].reshape(3, 3).copy(),
            d.xquat[b].copy(),
            T_world_site(m, d, self.robot.sites.camera),
        )

    def _tilt(self) -> dict[str, float]:
        """The vehicle's free roll and pitch hinges' values (dive; none in ideal) [rad]."""
        q = self.data.qpos[self._tilt_qpos]
        return {a: float(v) for a, v in zip(self._tilt_axes, q, strict=True)}

    def _true_vehicle(self) -> Pose:
        """The vehicle's true pose: its joints' values, and under dive its free roll and pitch."""
        pose = self._vehicle_pose(self.data.qpos[self._vehicle_qpos])
        if not self._tilt_axes:
            return pose
        tilt = self._tilt()
        roll, pitch = tilt.get("roll", pose.roll), tilt.get("pitch", pose.pitch)
        return Pose(pose.x, pose.y, pose.z, pose.yaw, roll=roll, pitch=pitch)

    def _vehicle_pose(self, q: npt.NDArray[np.float64]) -> Pose:
        """The pose of vehicle joint values `q`, one per controlled DOF (a DOF the vehicle does
        not control has no joint: it stays 0)."""
        values = {dof: float(v) for dof, v in zip(self.robot.vehicle.dof, q, strict=True)}
        return Pose(
            values.get("x", 0.0),
            values.get("y", 0.0),
            values.get("z", 0.0),
            values.get("yaw", 0.0),
            roll=values.get("roll", 0.0),
            pitch=values.get("pitch", 0.0),
        )


def _has_joint(model: mujoco.MjModel, name: str) -> bool:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) >= 0


def _mimic_polynomials(
    model: mujoco.MjModel, description: Path
) -> list[tuple[int, int, tuple[float, ...]]]:
    """(qpos address of the mimic joint, that of the joint it mirrors, the polynomial's
    coefficients c0..c4) for every joint equality of the description
    (`read_description(...).mimics`), with the coefficients the model compiled."""
    mimics = read_description(description).mimics
    out: list[tuple[int, int, tuple[float, ...]]] = []
    for mimic, master in mimics.items():
        j1, j2 = model.joint(mimic).id, model.joint(master).id
        coef: tuple[float, ...] = (0.0, 1.0)
        for i in range(model.neq):
            if model.eq_type[i] == mujoco.mjtEq.mjEQ_JOINT and (
                int(model.eq_obj1id[i]),
                int(model.eq_obj2id[i]),
            ) == (j1, j2):
                coef = tuple(float(c) for c in model.eq_data[i][:5])
        out.append((int(model.jnt_qposadr[j1]), int(model.jnt_qposadr[j2]), coef))
    return out

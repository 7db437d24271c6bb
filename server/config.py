"""Console configuration: TOML files loaded into frozen, validated dataclasses (one per subsystem).

`config/default.toml` holds every default; a user file passed with `--config` overrides any
subset of it. Unknown keys and bad values raise `ConfigError` naming the key and what is allowed.
Each field's unit, range and allowed values are in its `setting(...)` (server/settings.py);
rules between fields are each class's `check()`. Robot geometry (joint ranges) comes from
`config/robot.xml`, never a number here.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, get_args, get_origin

from server.errors import ConfigError, InvalidInputError
from server.pipeline.grasp import GraspConfig
from server.pipeline.ik import IKConfig
from server.pipeline.kinematics import ARM_JOINTS, mjcf_joint_ranges
from server.settings import Settings, setting

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG_PATH = CONFIG_DIR / "default.toml"
ROBOT_MJCF_PATH = CONFIG_DIR / "robot.xml"
# The joint ranges the settings are checked against [rad], as the robot's MJCF gives them.
ELBOW_RANGE_RAD: tuple[float, float] = mjcf_joint_ranges(ROBOT_MJCF_PATH)["Elbow"]
JAW_RANGE_RAD: tuple[float, float] = mjcf_joint_ranges(ROBOT_MJCF_PATH)["JawOpening"]

_log = logging.getLogger(__name__)

SceneName = Literal["amphora", "urchin"]
SCENES: tuple[str, ...] = get_args(SceneName)
DriverType = Literal["sim", "zenoh", "replay"]
DRIVER_TYPES: tuple[str, ...] = get_args(DriverType)
ZenohMode = Literal["peer", "client"]
ZENOH_MODES: tuple[str, ...] = get_args(ZenohMode)
FrameConvention = Literal["enu", "ned"]
FRAME_CONVENTIONS: tuple[str, ...] = get_args(FrameConvention)
ChunkCompression = Literal["zstd", "lz4", "none"]
CHUNK_COMPRESSIONS: tuple[str, ...] = get_args(ChunkCompression)
ImageFormat = Literal["png", "jpeg"]
IMAGE_FORMATS: tuple[str, ...] = get_args(ImageFormat)


def _check(ok: bool, key: str, allowed: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"config key '{key}' = {value!r} is invalid: allowed {allowed}")


# ---------------------------------------------------------------------------------------------
# Console: the server itself and which driver it talks to (server/api, server/cli.py).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ServerConfig(Settings):
    """Network endpoints and storage of the console."""

    SECTION = "server"

    host: str = "127.0.0.1"
    port: int = setting(8000, ge=0, le=65535)
    viser_host: str = "127.0.0.1"
    viser_port: int = setting(8080, ge=0, le=65535)
    data_dir: str = "data"
    telemetry_hz: float = setting(20.0, unit="Hz", ge=1.0, le=100.0)


@dataclass(frozen=True)
class DriverConfig(Settings):
    """Which robot driver the console talks to."""

    SECTION = "driver"

    type: DriverType = setting("sim", choices=DRIVER_TYPES)


# ---------------------------------------------------------------------------------------------
# The robot, whatever drives it (sim, remote robot or replay): its camera and laser.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraConfig(Settings):
    """Pinhole camera, OpenCV convention (integer pixel coordinates are pixel centres)."""

    SECTION = "camera"

    width: int = setting(640, unit="px", ge=16, le=4096)
    height: int = setting(480, unit="px", ge=16, le=4096)
    fps: float = setting(15.0, unit="Hz", ge=0.5, le=120.0)
    hfov_deg: float = setting(60.0, unit="deg", ge=10.0, le=150.0)
    # OpenCV's k1 k2 p1 p2 k3; zeros for the simulated camera.
    distortion: tuple[float, float, float, float, float] = setting(
        (0.0, 0.0, 0.0, 0.0, 0.0), length=5
    )
    jpeg_quality: int = setting(80, ge=10, le=100)
    # Where a remote robot's frames come from: "" for its camera topic, else an OpenCV source
    # read on the console (RTSP/HTTP URL, GStreamer pipeline, V4L2 device or video file).
    source: str = ""
    # Exposure-to-arrival delay of a `source` stream, taken off its arrival stamps [s].
    source_latency_s: float = setting(0.0, unit="s", ge=0.0, le=10.0)

    @property
    def fx(self) -> float:
        """Focal length in pixels (square pixels: fy == fx)."""
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view, as MuJoCo's camera wants it."""
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))


@dataclass(frozen=True)
class LaserConfig(Settings):
    """The stripe emitter on the forearm (a plane of light): what the pipeline looks for."""

    SECTION = "laser"

    fan_deg: float = setting(64.0, unit="deg", ge=1.0, le=170.0)
    color_rgb: tuple[int, int, int] = setting((40, 255, 60), ge=0, le=255, length=3)


# ---------------------------------------------------------------------------------------------
# The MuJoCo sim driver (server/drivers/sim): the world around the robot and how it renders.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimLaserConfig(Settings):
    """How the sim renders the laser's light on the scene (the laser itself is `[laser]`)."""

    SECTION = "sim.laser"

    # Gaussian cross-profile of the light sheet: 1-sigma half-thickness at the surface [m].
    sheet_sigma_m: float = setting(0.0025, unit="m", ge=1e-5, le=0.02)
    # Peak added radiance on a white surface at 1 m, in 8-bit units before water effects.
    power: float = setting(220.0, ge=0.0, le=2000.0)


@dataclass(frozen=True)
class WaterConfig(Settings):
    """Look of the water in the simulated camera; `enabled = false` turns every effect off."""

    SECTION = "sim.water"

    enabled: bool = True
    # Beam attenuation per channel [1/m] over the camera path (r, g, b).
    attenuation_per_m: tuple[float, float, float] = setting(
        (0.55, 0.12, 0.09), unit="1/m", ge=0.0, le=10.0, length=3
    )
    # Colour the water veils toward with distance (backscatter), 8-bit (r, g, b).
    backscatter_rgb: tuple[float, float, float] = setting(
        (8.0, 45.0, 60.0), ge=0.0, le=255.0, length=3
    )
    # Standard deviation of additive sensor noise, 8-bit units.
    noise_sigma: float = setting(2.0, ge=0.0, le=50.0)


@dataclass(frozen=True)
class CurrentConfig(Settings):
    """Water current acting on the vehicle and arm: a mean plus slowly varying noise [m/s]."""

    SECTION = "sim.current"

    mean_mps: tuple[float, float, float] = setting(
        (0.05, 0.02, 0.0), unit="m/s", ge=-2.0, le=2.0, length=3
    )
    noise_mps: float = setting(0.03, unit="m/s", ge=0.0, le=1.0)
    # Correlation time of the noise (first-order Gauss-Markov process) [s].
    noise_tau_s: float = setting(3.0, unit="s", gt=0.0)


@dataclass(frozen=True)
class StationKeepingConfig(Settings):
    """PID gains of the vehicle's station-keeping controller (per axis: x, y, z, yaw)."""

    SECTION = "sim.station_keeping"

    enabled: bool = True
    kp: tuple[float, float, float, float] = setting((120.0, 120.0, 200.0, 40.0), ge=0.0, length=4)
    ki: tuple[float, float, float, float] = setting((10.0, 10.0, 20.0, 3.0), ge=0.0, length=4)
    kd: tuple[float, float, float, float] = setting((200.0, 200.0, 250.0, 40.0), ge=0.0, length=4)
    # Thruster saturation: force [N] for x, y, z and torque [N m] for yaw.
    max_effort: tuple[float, float, float, float] = setting(
        (150.0, 150.0, 150.0, 40.0), unit="N (N m for yaw)", ge=0.0, length=4
    )
    # The setpoint the PID follows moves toward the commanded one at most this fast (the
    # vehicle's trajectory generator): x, y, z [m/s] and yaw [rad/s].
    max_speed: tuple[float, float, float, float] = setting(
        (0.1, 0.1, 0.1, 0.15), unit="m/s (rad/s for yaw)", ge=0.0, length=4
    )


@dataclass(frozen=True)
class NavigationConfig(Settings):
    """The navigation estimate the sim reports (exact by default, as the method assumes)."""

    SECTION = "sim.navigation"

    position_noise_m: float = setting(0.0, unit="m", ge=0.0, le=1.0)
    yaw_noise_rad: float = setting(0.0, unit="rad", ge=0.0, le=1.0)


@dataclass(frozen=True)
class SimConfig(Settings):
    """The MuJoCo simulation of vehicle, arm, camera, laser, water and seafloor."""

    SECTION = "sim"

    scene: SceneName = setting("amphora", choices=SCENES)
    seed: int = 0
    timestep_s: float = setting(0.002, unit="s", ge=1e-4, le=0.01)
    # Run the physics at wall-clock speed (serve) or as fast as possible (headless tools).
    realtime: bool = True
    # Hold the vehicle exactly at its setpoint (no drift): for benchmarks of the scan alone.
    lock_vehicle: bool = False
    # Vehicle start pose in the world (z up, yaw from +x about +z) [m, rad].
    start_pose: tuple[float, float, float, float] = setting((0.0, 0.0, 1.25, 0.0), length=4)
    current: CurrentConfig = field(default_factory=CurrentConfig)
    station_keeping: StationKeepingConfig = field(default_factory=StationKeepingConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    water: WaterConfig = field(default_factory=WaterConfig)
    laser: SimLaserConfig = field(default_factory=SimLaserConfig)


# ---------------------------------------------------------------------------------------------
# The scan task (server/tasks/scan.py, server/pipeline/scan.py and sweep.py).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanConfig(Settings):
    """The laser sweep: the elbow moves at constant speed while the stripe crosses the image."""

    SECTION = "scan"

    elbow_from: float = 0.95
    elbow_to: float = 2.0
    speed_rad_s: float = setting(0.1, unit="rad/s", ge=0.005, le=1.0)
    # The rest of the arm during a sweep [rad].
    slew: float = setting(0.0, unit="rad")
    shoulder: float = setting(0.2, unit="rad")
    jaw_rotate: float = setting(0.0, unit="rad")
    # Speed of the move to the sweep's start [rad/s].
    approach_speed_rad_s: float = setting(0.5, unit="rad/s", ge=0.01, le=2.0)
    # Side of the square floor template at 640 px image width (scaled with the width) [px].
    template_px: int = setting(200, unit="px", ge=32, le=400)
    # Consecutive frames without a converged track before the scan fails.
    max_lost_frames: int = setting(3, ge=1, le=100)
    # Wall time without a camera frame before the scan fails for a lost driver [s].
    frame_timeout_s: float = setting(2.0, unit="s", ge=0.1, le=60.0)
    # How often a running scan is written to disk [s, wall time].
    persist_interval_s: float = setting(1.0, unit="s", ge=0.1, le=60.0)
    # How often the live cloud is pushed to viewers [s, wall time].
    publish_interval_s: float = setting(0.25, unit="s", ge=0.05, le=10.0)
    # Transform each frame's points by the estimated camera motion (0Mt). Off only to measure
    # what the compensation is worth.
    motion_compensation: bool = True

    def check(self) -> None:
        lo, hi = ELBOW_RANGE_RAD
        for name in ("elbow_from", "elbow_to"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and lo <= value <= hi):
                self.invalid(
                    name, f"must be in {lo:g}..{hi:g} rad (the Elbow's range in config/robot.xml)"
                )
        if abs(self.elbow_to - self.elbow_from) < 0.05:
            self.invalid("elbow_to", "must be at least 0.05 rad away from elbow_from")


# ---------------------------------------------------------------------------------------------
# The grasp: planning (server/pipeline/grasp.py `GraspConfig`, server/pipeline/ik.py `IKConfig`,
# which own their settings already) and execution (server/tasks/grasp.py).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExecutionConfig(Settings):
    """Executing an approved grasp: vehicle move, pre-grasp, approach along G's Z, close, lift."""

    SECTION = "execution"

    # The vehicle counts as at the planned pose within these, held for `settle_s` [m, rad, s].
    vehicle_tolerance_m: float = setting(0.01, unit="m", gt=0.0)
    vehicle_yaw_tolerance_rad: float = setting(0.02, unit="rad", gt=0.0)
    settle_s: float = setting(1.0, unit="s", gt=0.0)
    # Longest wait for the vehicle or the arm to get somewhere [s, wall time].
    move_timeout_s: float = setting(120.0, unit="s", gt=0.0)
    # Pre-grasp: this far back from G along its Z (above the object) [m].
    pregrasp_offset_m: float = setting(0.12, unit="m", gt=0.0)
    # Approach waypoints from pre-grasp to G, each re-solved for the vehicle's drift.
    approach_steps: int = setting(8, ge=1, le=100)
    arm_speed_rad_s: float = setting(0.3, unit="rad/s", gt=0.0)
    # Drift of the vehicle from the planned pose beyond which the execution stops [m, rad].
    correction_tolerance_m: float = setting(0.05, unit="m", gt=0.0)
    correction_tolerance_rad: float = setting(0.1, unit="rad", gt=0.0)
    # The jaw: opening for the approach beyond the object's width, closed command, and the
    # grip-force limit at the fingertips (for fragile finds) [m, rad, N].
    jaw_margin_m: float = setting(0.08, unit="m", gt=0.0)
    jaw_closed_rad: float = -0.35
    grip_force_N: float = setting(40.0, unit="N", gt=0.0)
    # Lever of the fingers from their hinge to where they touch [m] (grip torque = F * lever).
    finger_lever_m: float = setting(0.08, unit="m", gt=0.0)
    # A held object stops the fingers short of closed by at least this [rad].
    holding_margin_rad: float = setting(0.05, unit="rad", gt=0.0)
    # Lift after closing, along -G's Z [m]. A lift still short of it after `lift_timeout_s`
    # [s, robot time] (a heavy load) ends there, held, if the hand rose at least `min_lift_m`.
    lift_m: float = setting(0.15, unit="m", gt=0.0)
    lift_timeout_s: float = setting(30.0, unit="s", gt=0.0)
    min_lift_m: float = setting(0.02, unit="m", gt=0.0)
    # A plan is stale when the vehicle moved this far since planning [m, rad].
    stale_m: float = setting(0.05, unit="m", gt=0.0)
    stale_rad: float = setting(0.1, unit="rad", gt=0.0)
    # Arm link radius for the approach path check against the cloud [m].
    link_clearance_m: float = setting(0.015, unit="m", gt=0.0)
    # Cloud points count as an obstacle to the approach where they form a surface: at least
    # `obstacle_min_neighbours` others within `obstacle_radius_m` [m].
    obstacle_radius_m: float = setting(0.01, unit="m", gt=0.0, le=0.1)
    obstacle_min_neighbours: int = setting(10, ge=0, le=1000)

    def check(self) -> None:
        lo, _ = JAW_RANGE_RAD
        if not (isinstance(self.jaw_closed_rad, int | float) and lo <= self.jaw_closed_rad <= 0.0):
            self.invalid(
                "jaw_closed_rad",
                f"must be in {lo:g}..0 rad (JawOpening's closed end in config/robot.xml)",
            )
        if self.min_lift_m > self.lift_m:
            self.invalid("min_lift_m", f"must be at most lift_m ({self.lift_m})")


# ---------------------------------------------------------------------------------------------
# Recording and replay (server/recording, server/drivers/replay).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordingConfig(Settings):
    """MCAP recordings of every scan and grasp execution (`<data_dir>/scans/<id>/recording.mcap`,
    `<data_dir>/grasps/<id>/recording.mcap`), written incrementally by their own thread."""

    SECTION = "recording"

    enabled: bool = True
    # zlib level of the PNG each raw camera frame is stored as (lossless). 0 stores the rows
    # as they are and leaves the compression to the chunk's zstd: as small a file as level 1
    # on its own, at a tenth of the encoding and a third of the decoding time (bench/reprocess.py).
    png_compression: int = setting(0, ge=0, le=9)
    # MCAP chunks close at this size, or at each flush, whichever comes first [KiB].
    chunk_size_kib: int = setting(1024, unit="KiB", ge=64, le=65536)
    chunk_compression: ChunkCompression = setting("zstd", choices=CHUNK_COMPRESSIONS)
    # Everything queued is on disk at most this long after it was recorded [s, wall time]:
    # a crash (kill -9) loses at most this much.
    flush_interval_s: float = setting(0.5, unit="s", ge=0.05, le=1.0)
    # fsync after each flush, so that a power cut loses no more than a crash does.
    fsync: bool = True
    # Frames waiting for the writer; when the disk cannot keep up the newest are dropped
    # (and counted) rather than holding up the robot loop.
    queue_frames: int = setting(16, ge=2, le=1000)
    # The growing cloud is written this often during a scan [s, wall time] (and at its end).
    cloud_interval_s: float = setting(1.0, unit="s", ge=0.1, le=60.0)
    # Camera frames during a grasp execution (no pipeline reads them): JPEG at
    # camera.jpeg_quality, or lossless PNG.
    execution_image_format: ImageFormat = setting("jpeg", choices=IMAGE_FORMATS)
    # Retention (server.recording.disk): all recordings together are kept within this many MB
    # (10^6 bytes), the oldest removed first; 0: no budget.
    max_total_mb: float = setting(20000.0, unit="MB (0: off)", ge=0.0)
    # Recordings last written longer ago than this are removed [days]; 0: kept forever.
    max_age_days: float = setting(0.0, unit="days (0: off)", ge=0.0)
    # Free-space floor of the data disk [MB]: below it no recording starts and a running one
    # stops (the scan or grasp carries on without), and the page warns.
    min_free_mb: float = setting(1000.0, unit="MB (0: off)", ge=0.0)


@dataclass(frozen=True)
class ReplayConfig(Settings):
    """Playing a recording back as the robot (`driver.type = "replay"`)."""

    SECTION = "replay"

    # The MCAP file to play (`serve --recording FILE.mcap`).
    recording: str = ""
    # Robot time played per wall time: a number (1.0: as recorded), or "max" (as fast as
    # the pipeline takes the frames).
    speed: float | str = 1.0

    def check(self) -> None:
        ok = self.speed == "max" or (
            isinstance(self.speed, int | float)
            and not isinstance(self.speed, bool)
            and 0.01 <= self.speed <= 1000.0
        )
        if not ok:
            self.invalid("speed", 'allowed 0.01..1000 or "max"')

    @property
    def speed_factor(self) -> float | None:
        """Robot seconds per wall second, None for as fast as possible."""
        return None if self.speed == "max" else float(self.speed)


# ---------------------------------------------------------------------------------------------
# The remote robot link (server/drivers/zenoh).
# ---------------------------------------------------------------------------------------------

# A ROS 2 topic name: absolute or relative, '/'-separated tokens of [A-Za-z0-9_].
_ROS_TOPIC = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_TOPIC = (_ROS_TOPIC, "a ROS 2 topic name like /robot/joint_states")
# A Zenoh endpoint as the CLI takes it: <protocol>/<address>[#<config>].
_ZENOH_ENDPOINT = re.compile(r"^[a-z0-9]+/\S+$")
_ENDPOINT = (_ZENOH_ENDPOINT, "endpoints like tcp/192.168.1.2:7447")


@dataclass(frozen=True)
class ZenohTopicsConfig(Settings):
    """ROS 2 topics of the robot link (empty `altitude`: the robot reports none).

    Each maps to a Zenoh key as zenoh-bridge-ros2dds maps it: the leading '/' dropped and
    `zenoh.namespace` in front (`/robot/joint_states` -> `robot/joint_states`).
    """

    SECTION = "zenoh.topics"

    # Robot -> console.
    camera: str = setting(
        "/robot/camera/image_raw/compressed", pattern=_TOPIC
    )  # sensor_msgs/msg/CompressedImage (JPEG)
    camera_info: str = setting(
        "/robot/camera/camera_info", pattern=_TOPIC
    )  # sensor_msgs/msg/CameraInfo
    joint_states: str = setting("/robot/joint_states", pattern=_TOPIC)  # sensor_msgs/msg/JointState
    odometry: str = setting("/robot/odometry", pattern=_TOPIC)  # nav_msgs/msg/Odometry
    altitude: str = setting(
        "/robot/altitude", pattern=_TOPIC, allow_empty=True
    )  # sensor_msgs/msg/Range
    # Console -> robot.
    joint_commands: str = setting(
        "/robot/joint_commands", pattern=_TOPIC
    )  # sensor_msgs/msg/JointState
    pose_setpoint: str = setting(
        "/robot/pose_setpoint", pattern=_TOPIC
    )  # geometry_msgs/msg/PoseStamped
    heartbeat: str = setting("/seagrasp/heartbeat", pattern=_TOPIC)  # std_msgs/msg/Header


@dataclass(frozen=True)
class ZenohConfig(Settings):
    """The remote robot link (`driver.type = "zenoh"`) and `seagrasp robot-sim`'s side of it."""

    SECTION = "zenoh"

    # Zenoh session: `peer` talks to a zenoh-bridge-ros2dds, rmw_zenoh router or robot-sim
    # directly; `client` goes through a Zenoh router.
    mode: ZenohMode = setting("peer", choices=ZENOH_MODES)
    # Endpoints of the robot (its bridge or router) the console connects to.
    connect: tuple[str, ...] = setting(("tcp/127.0.0.1:7447",), pattern=_ENDPOINT)
    # Endpoints this side listens on (robot-sim: where the console connects).
    listen: tuple[str, ...] = setting((), pattern=_ENDPOINT)
    # UDP multicast discovery of other Zenoh nodes; off so that only `connect` is used.
    multicast_scouting: bool = False
    # zenoh-bridge-ros2dds's `namespace` on the robot, prefixed to every key ("" for none).
    namespace: str = setting(
        "", pattern=(_ROS_TOPIC, "a ROS 2 namespace like /bot1"), allow_empty=True
    )
    # World and body frames on the wire: "enu" (REP 103: ENU world, FLU body) or "ned"
    # (NED world, FRD body, as marine vehicles often report). The console itself is ENU/FLU.
    frames: FrameConvention = setting("enu", choices=FRAME_CONVENTIONS)
    world_frame_id: str = "world"
    body_frame_id: str = "base_link"
    camera_frame_id: str = "camera_optical_frame"
    # The robot's names for the arm joints Slew, Shoulder, Elbow, JawRotate, JawOpening.
    joint_names: tuple[str, str, str, str, str] = setting(ARM_JOINTS, length=5)
    # Send each commanded joint's speed limit in JointState.velocity (false: positions only).
    command_velocities: bool = True
    # Speed sent for a commanded joint that was given none while others were [rad/s].
    default_joint_speed_rad_s: float = setting(0.3, unit="rad/s", ge=0.01, le=5.0)
    # The link is lost when no joint state arrived for this long [s, wall time].
    link_timeout_s: float = setting(1.0, unit="s", ge=0.05, le=60.0)
    # The console's heartbeat rate, sent while the link is alive [Hz].
    heartbeat_hz: float = setting(10.0, unit="Hz", ge=0.5, le=100.0)
    # robot-sim holds the robot still when no heartbeat arrived for this long [s, wall time].
    deadman_timeout_s: float = setting(1.0, unit="s", ge=0.05, le=60.0)
    # Longest wait at start-up for the robot's first joint state, odometry and camera info [s].
    connect_timeout_s: float = setting(20.0, unit="s", ge=0.5, le=600.0)
    topics: ZenohTopicsConfig = field(default_factory=ZenohTopicsConfig)

    def check(self) -> None:
        if len(set(self.joint_names)) != 5 or not all(self.joint_names):
            self.invalid(
                "joint_names",
                "allowed 5 distinct names (Slew, Shoulder, Elbow, JawRotate, JawOpening "
                "on the robot)",
            )


# ---------------------------------------------------------------------------------------------
# The whole file, and the keys that moved.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Config:
    """The whole console configuration."""

    server: ServerConfig = field(default_factory=ServerConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)

    def replace(self, **changes: Any) -> Config:
        """A copy with dotted-path overrides, e.g. `replace(**{"camera.width": 160})`."""
        return from_dict(_merge(dataclasses.asdict(self), migrate_moved_keys(_unflatten(changes))))


# Keys that moved, old dotted key -> new one. The laser is the robot's, not the sim's: a real
# robot reads `[laser]`. Files and recordings (whose meta embeds the whole config) written
# before the move still load, with one deprecation line per old key.
MOVED_KEYS: dict[str, str] = {
    "sim.laser.color_rgb": "laser.color_rgb",
    "sim.laser.fan_deg": "laser.fan_deg",
}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return list(a) == list(b)
    return bool(a == b)


def migrate_moved_keys(data: dict[str, Any], source: str = "") -> dict[str, Any]:
    """`data` (nested dicts, any subset of the file) with the keys of `MOVED_KEYS` at their new
    place, logging one deprecation line for each old key found (`source`: where it came from).

    Both an old key and its new one with different values is a `ConfigError`.
    """
    out = data
    for old, new in MOVED_KEYS.items():
        *old_parents, old_leaf = old.split(".")
        node: Any = out
        for part in old_parents:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or old_leaf not in node:
            continue
        value = node[old_leaf]
        out = dict(out)  # and each table on the way down: the caller's dicts stay as they were
        parent = out
        for part in old_parents:
            parent[part] = dict(parent[part])
            parent = parent[part]
        del parent[old_leaf]
        *new_parents, new_leaf = new.split(".")
        target = out
        for part in new_parents:
            existing = target.get(part)
            target[part] = dict(existing) if isinstance(existing, dict) else {}
            target = target[part]
        if new_leaf in target and not _same(target[new_leaf], value):
            raise ConfigError(
                f"config key '{old}' (deprecated) = {value!r} and its new name '{new}' = "
                f"{target[new_leaf]!r} disagree: give only '{new}'"
            )
        target[new_leaf] = value
        where = f" in {source}" if source else ""
        _log.warning("config key '%s'%s is deprecated: it is now '%s'", old, where, new)
    return out


T = TypeVar("T", bound="DataclassInstance")


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for dotted, value in flat.items():
        node = nested
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a config section's class
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{key}' must be a table, got {value!r}")
        return _build(tp, value, key)
    if origin is Literal:
        allowed = get_args(tp)
        _check(value in allowed, key, " | ".join(map(str, allowed)), value)
        return value
    if origin is tuple and len(get_args(tp)) == 2 and get_args(tp)[1] is Ellipsis:
        item = get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key '{key}' = {value!r} is invalid: allowed a list")
        return tuple(_coerce(item, v, key) for v in value)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(
                f"config key '{key}' = {value!r} is invalid: allowed a list of {len(args)} numbers"
            )
        return tuple(_coerce(a, v, key) for a, v in zip(args, value, strict=True))
    if origin in (types.UnionType, typing.Union):
        return value
    if tp is bool:
        _check(isinstance(value, bool), key, "true | false", value)
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, "an integer", value)
        return value
    if tp is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool), key, "a number", value
        )
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, "a string", value)
        return value
    return value


def _build(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"[{prefix}]" if prefix else "the top level"
        raise ConfigError(
            f"unknown config key '{prefix + '.' if prefix else ''}{unknown[0]}' in {where}: "
            f"allowed {', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(hints[k], v, f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except InvalidInputError as exc:  # the pipeline's own configs validate with this class
        raise ConfigError(f"[{prefix}] {exc.message}") from None


def from_dict(data: dict[str, Any]) -> Config:
    """Build a validated `Config` from nested dicts (missing keys take their defaults; keys
    that moved, `MOVED_KEYS`, are read at their old place too)."""
    return _build(Config, migrate_moved_keys(data))


def load_config(path: str | Path | None = None) -> Config:
    """Load `config/default.toml`, then override it with the user's TOML file at `path`."""
    data = migrate_moved_keys(_read_toml(DEFAULT_CONFIG_PATH), str(DEFAULT_CONFIG_PATH))
    if path is not None:
        data = _merge(data, migrate_moved_keys(_read_toml(Path(path)), str(path)))
    return from_dict(data)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not valid TOML: {exc}") from None

"""Console configuration: TOML files loaded into frozen, validated dataclasses (one per subsystem).

`config/default.toml` holds every default; a user file passed with `--config` overrides any
subset of it. Unknown keys and bad values raise `ConfigError` naming the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from server.errors import ConfigError, InvalidInputError
from server.pipeline.grasp import GraspConfig
from server.pipeline.ik import IKConfig

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG_PATH = CONFIG_DIR / "default.toml"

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


@dataclass(frozen=True)
class ServerConfig:
    """Network endpoints and storage of the console."""

    host: str = "127.0.0.1"
    port: int = 8000
    viser_host: str = "127.0.0.1"
    viser_port: int = 8080
    data_dir: str = "data"
    telemetry_hz: float = 20.0

    def __post_init__(self) -> None:
        for key in ("port", "viser_port"):
            value = getattr(self, key)
            _check(0 <= value <= 65535, f"server.{key}", "0..65535", value)
        _check(1.0 <= self.telemetry_hz <= 100.0, "server.telemetry_hz", "1..100", self.telemetry_hz)


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera, OpenCV convention (integer pixel coordinates are pixel centres)."""

    width: int = 640
    height: int = 480
    fps: float = 15.0
    hfov_deg: float = 60.0
    # OpenCV's k1 k2 p1 p2 k3; zeros for the simulated camera.
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    jpeg_quality: int = 80
    # Where a remote robot's frames come from: "" for its camera topic, else an OpenCV source
    # read on the console (RTSP/HTTP URL, GStreamer pipeline, V4L2 device or video file).
    source: str = ""
    # Exposure-to-arrival delay of a `source` stream, taken off its arrival stamps [s].
    source_latency_s: float = 0.0

    def __post_init__(self) -> None:
        _check(16 <= self.width <= 4096, "camera.width", "16..4096", self.width)
        _check(16 <= self.height <= 4096, "camera.height", "16..4096", self.height)
        _check(0.5 <= self.fps <= 120.0, "camera.fps", "0.5..120", self.fps)
        _check(10.0 <= self.hfov_deg <= 150.0, "camera.hfov_deg", "10..150", self.hfov_deg)
        _check(len(self.distortion) == 5, "camera.distortion", "5 numbers", self.distortion)
        _check(10 <= self.jpeg_quality <= 100, "camera.jpeg_quality", "10..100", self.jpeg_quality)
        _check(0.0 <= self.source_latency_s <= 10.0, "camera.source_latency_s", "0..10", self.source_latency_s)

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
class LaserConfig:
    """The stripe emitter on the forearm (a plane of green light)."""

    fan_deg: float = 64.0
    color_rgb: tuple[int, int, int] = (40, 255, 60)
    # Gaussian cross-profile of the light sheet: 1-sigma half-thickness at the surface [m].
    sheet_sigma_m: float = 0.0025
    # Peak added radiance on a white surface at 1 m, in 8-bit units before water effects.
    power: float = 220.0

    def __post_init__(self) -> None:
        _check(1.0 <= self.fan_deg <= 170.0, "laser.fan_deg", "1..170", self.fan_deg)
        _check(1e-5 <= self.sheet_sigma_m <= 0.02, "laser.sheet_sigma_m", "1e-5..0.02", self.sheet_sigma_m)
        _check(0.0 <= self.power <= 2000.0, "laser.power", "0..2000", self.power)


@dataclass(frozen=True)
class WaterConfig:
    """Look of the water in the simulated camera; `enabled = false` turns every effect off."""

    enabled: bool = True
    # Beam attenuation per channel [1/m] over the camera path (r, g, b).
    attenuation_per_m: tuple[float, float, float] = (0.55, 0.12, 0.09)
    # Colour the water veils toward with distance (backscatter), 8-bit (r, g, b).
    backscatter_rgb: tuple[float, float, float] = (8.0, 45.0, 60.0)
    # Standard deviation of additive sensor noise, 8-bit units.
    noise_sigma: float = 2.0

    def __post_init__(self) -> None:
        _check(all(0.0 <= a <= 10.0 for a in self.attenuation_per_m), "water.attenuation_per_m",
               "3 numbers in 0..10", self.attenuation_per_m)
        _check(all(0.0 <= a <= 255.0 for a in self.backscatter_rgb), "water.backscatter_rgb",
               "3 numbers in 0..255", self.backscatter_rgb)
        _check(0.0 <= self.noise_sigma <= 50.0, "water.noise_sigma", "0..50", self.noise_sigma)


@dataclass(frozen=True)
class CurrentConfig:
    """Water current acting on the vehicle and arm: a mean plus slowly varying noise [m/s]."""

    mean_mps: tuple[float, float, float] = (0.05, 0.02, 0.0)
    noise_mps: float = 0.03
    # Correlation time of the noise (first-order Gauss-Markov process) [s].
    noise_tau_s: float = 3.0

    def __post_init__(self) -> None:
        _check(all(abs(v) <= 2.0 for v in self.mean_mps), "current.mean_mps", "|v| <= 2", self.mean_mps)
        _check(0.0 <= self.noise_mps <= 1.0, "current.noise_mps", "0..1", self.noise_mps)
        _check(self.noise_tau_s > 0.0, "current.noise_tau_s", "> 0", self.noise_tau_s)


@dataclass(frozen=True)
class StationKeepingConfig:
    """PID gains of the vehicle's station-keeping controller (per axis: x, y, z, yaw)."""

    enabled: bool = True
    kp: tuple[float, float, float, float] = (120.0, 120.0, 200.0, 40.0)
    ki: tuple[float, float, float, float] = (10.0, 10.0, 20.0, 3.0)
    kd: tuple[float, float, float, float] = (200.0, 200.0, 250.0, 40.0)
    # Thruster saturation: force [N] for x, y, z and torque [N m] for yaw.
    max_effort: tuple[float, float, float, float] = (150.0, 150.0, 150.0, 40.0)
    # The setpoint the PID follows moves toward the commanded one at most this fast (the
    # vehicle's trajectory generator): x, y, z [m/s] and yaw [rad/s].
    max_speed: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.15)

    def __post_init__(self) -> None:
        for key in ("kp", "ki", "kd", "max_effort", "max_speed"):
            value = getattr(self, key)
            _check(len(value) == 4 and all(v >= 0 for v in value), f"station_keeping.{key}",
                   "4 non-negative numbers (x, y, z, yaw)", value)


@dataclass(frozen=True)
class NavigationConfig:
    """The navigation estimate the sim reports (exact by default, as the method assumes)."""

    position_noise_m: float = 0.0
    yaw_noise_rad: float = 0.0

    def __post_init__(self) -> None:
        _check(0.0 <= self.position_noise_m <= 1.0, "navigation.position_noise_m", "0..1", self.position_noise_m)
        _check(0.0 <= self.yaw_noise_rad <= 1.0, "navigation.yaw_noise_rad", "0..1", self.yaw_noise_rad)


@dataclass(frozen=True)
class SimConfig:
    """The MuJoCo simulation of vehicle, arm, camera, laser, water and seafloor."""

    scene: SceneName = "amphora"
    seed: int = 0
    timestep_s: float = 0.002
    # Run the physics at wall-clock speed (serve) or as fast as possible (headless tools).
    realtime: bool = True
    # Hold the vehicle exactly at its setpoint (no drift): for benchmarks of the scan alone.
    lock_vehicle: bool = False
    # Vehicle start pose in the world (z up, yaw from +x about +z) [m, rad].
    start_pose: tuple[float, float, float, float] = (0.0, 0.0, 1.25, 0.0)
    current: CurrentConfig = field(default_factory=CurrentConfig)
    station_keeping: StationKeepingConfig = field(default_factory=StationKeepingConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    water: WaterConfig = field(default_factory=WaterConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)

    def __post_init__(self) -> None:
        _check(self.scene in SCENES, "sim.scene", " | ".join(SCENES), self.scene)
        _check(1e-4 <= self.timestep_s <= 0.01, "sim.timestep_s", "1e-4..0.01", self.timestep_s)
        _check(len(self.start_pose) == 4, "sim.start_pose", "[x, y, z, yaw]", self.start_pose)


@dataclass(frozen=True)
class ScanConfig:
    """The laser sweep: the elbow moves at constant speed while the stripe crosses the image."""

    elbow_from: float = 0.95
    elbow_to: float = 2.0
    speed_rad_s: float = 0.1
    # The rest of the arm during a sweep [rad].
    slew: float = 0.0
    shoulder: float = 0.2
    jaw_rotate: float = 0.0
    # Speed of the move to the sweep's start [rad/s].
    approach_speed_rad_s: float = 0.5
    # Side of the square floor template at 640 px image width (scaled with the width) [px].
    template_px: int = 200
    # Consecutive frames without a converged track before the scan fails.
    max_lost_frames: int = 3
    # Wall time without a camera frame before the scan fails for a lost driver [s].
    frame_timeout_s: float = 2.0
    # How often a running scan is written to disk [s, wall time].
    persist_interval_s: float = 1.0
    # How often the live cloud is pushed to viewers [s, wall time].
    publish_interval_s: float = 0.25
    # Transform each frame's points by the estimated camera motion (0Mt). Off only to measure
    # what the compensation is worth.
    motion_compensation: bool = True

    def __post_init__(self) -> None:
        for key in ("elbow_from", "elbow_to"):
            value = getattr(self, key)
            _check(0.0 <= value <= 2.153, f"scan.{key}", "0..2.153 rad (the Elbow's range)", value)
        _check(abs(self.elbow_to - self.elbow_from) >= 0.05, "scan.elbow_to",
               "at least 0.05 rad away from elbow_from", self.elbow_to)
        _check(0.005 <= self.speed_rad_s <= 1.0, "scan.speed_rad_s", "0.005..1 rad/s", self.speed_rad_s)
        _check(0.01 <= self.approach_speed_rad_s <= 2.0, "scan.approach_speed_rad_s", "0.01..2 rad/s",
               self.approach_speed_rad_s)
        _check(32 <= self.template_px <= 400, "scan.template_px", "32..400", self.template_px)
        _check(1 <= self.max_lost_frames <= 100, "scan.max_lost_frames", "1..100", self.max_lost_frames)
        _check(0.1 <= self.frame_timeout_s <= 60.0, "scan.frame_timeout_s", "0.1..60", self.frame_timeout_s)
        _check(0.1 <= self.persist_interval_s <= 60.0, "scan.persist_interval_s", "0.1..60",
               self.persist_interval_s)
        _check(0.05 <= self.publish_interval_s <= 10.0, "scan.publish_interval_s", "0.05..10",
               self.publish_interval_s)


@dataclass(frozen=True)
class ExecutionConfig:
    """Executing an approved grasp: vehicle move, pre-grasp, approach along G's Z, close, lift."""

    # The vehicle counts as at the planned pose within these, held for `settle_s` [m, rad, s].
    vehicle_tolerance_m: float = 0.01
    vehicle_yaw_tolerance_rad: float = 0.02
    settle_s: float = 1.0
    # Longest wait for the vehicle or the arm to get somewhere [s, wall time].
    move_timeout_s: float = 120.0
    # Pre-grasp: this far back from G along its Z (above the object) [m].
    pregrasp_offset_m: float = 0.12
    # Approach waypoints from pre-grasp to G, each re-solved for the vehicle's drift.
    approach_steps: int = 8
    arm_speed_rad_s: float = 0.3
    # Drift of the vehicle from the planned pose beyond which the execution stops [m, rad].
    correction_tolerance_m: float = 0.05
    correction_tolerance_rad: float = 0.1
    # The jaw: opening for the approach beyond the object's width, closed command, and the
    # grip-force limit at the fingertips (for fragile finds) [m, rad, N].
    jaw_margin_m: float = 0.08
    jaw_closed_rad: float = -0.35
    grip_force_N: float = 40.0
    # Lever of the fingers from their hinge to where they touch [m] (grip torque = F * lever).
    finger_lever_m: float = 0.08
    # A held object stops the fingers short of closed by at least this [rad].
    holding_margin_rad: float = 0.05
    # Lift after closing, along -G's Z [m]. A lift still short of it after `lift_timeout_s`
    # [s, robot time] (a heavy load) ends there, held, if the hand rose at least `min_lift_m`.
    lift_m: float = 0.15
    lift_timeout_s: float = 30.0
    min_lift_m: float = 0.02
    # A plan is stale when the vehicle moved this far since planning [m, rad].
    stale_m: float = 0.05
    stale_rad: float = 0.1
    # Arm link radius for the approach path check against the cloud [m].
    link_clearance_m: float = 0.015
    # Cloud points count as an obstacle to the approach where they form a surface: at least
    # `obstacle_min_neighbours` others within `obstacle_radius_m` [m].
    obstacle_radius_m: float = 0.01
    obstacle_min_neighbours: int = 10

    def __post_init__(self) -> None:
        for key in ("vehicle_tolerance_m", "pregrasp_offset_m", "correction_tolerance_m", "jaw_margin_m",
                    "grip_force_N", "finger_lever_m", "lift_m", "stale_m", "link_clearance_m", "settle_s",
                    "vehicle_yaw_tolerance_rad", "correction_tolerance_rad", "stale_rad", "holding_margin_rad",
                    "arm_speed_rad_s", "move_timeout_s", "lift_timeout_s", "min_lift_m"):
            value = getattr(self, key)
            _check(math.isfinite(value) and value > 0, f"execution.{key}", "a positive number", value)
        _check(1 <= self.approach_steps <= 100, "execution.approach_steps", "1..100", self.approach_steps)
        _check(0 < self.obstacle_radius_m <= 0.1, "execution.obstacle_radius_m", "0 (exclusive)..0.1",
               self.obstacle_radius_m)
        _check(0 <= self.obstacle_min_neighbours <= 1000, "execution.obstacle_min_neighbours", "0..1000",
               self.obstacle_min_neighbours)
        _check(-0.35 <= self.jaw_closed_rad <= 0.0, "execution.jaw_closed_rad", "-0.35..0", self.jaw_closed_rad)
        _check(self.min_lift_m <= self.lift_m, "execution.min_lift_m", f"at most lift_m ({self.lift_m})",
               self.min_lift_m)


@dataclass(frozen=True)
class RecordingConfig:
    """MCAP recordings of every scan and grasp execution (`<data_dir>/scans/<id>/recording.mcap`,
    `<data_dir>/grasps/<id>/recording.mcap`), written incrementally by their own thread."""

    enabled: bool = True
    # zlib level of the PNG each raw camera frame is stored as (lossless). 0 stores the rows
    # as they are and leaves the compression to the chunk's zstd: as small a file as level 1
    # on its own, at a tenth of the encoding and a third of the decoding time (bench/reprocess.py).
    png_compression: int = 0
    # MCAP chunks close at this size, or at each flush, whichever comes first [KiB].
    chunk_size_kib: int = 1024
    chunk_compression: ChunkCompression = "zstd"
    # Everything queued is on disk at most this long after it was recorded [s, wall time]:
    # a crash (kill -9) loses at most this much.
    flush_interval_s: float = 0.5
    # fsync after each flush, so that a power cut loses no more than a crash does.
    fsync: bool = True
    # Frames waiting for the writer; when the disk cannot keep up the newest are dropped
    # (and counted) rather than holding up the robot loop.
    queue_frames: int = 16
    # The growing cloud is written this often during a scan [s, wall time] (and at its end).
    cloud_interval_s: float = 1.0
    # Camera frames during a grasp execution (no pipeline reads them): JPEG at
    # camera.jpeg_quality, or lossless PNG.
    execution_image_format: ImageFormat = "jpeg"
    # Retention (server.recording.disk): all recordings together are kept within this many MB
    # (10^6 bytes), the oldest removed first; 0: no budget.
    max_total_mb: float = 20000.0
    # Recordings last written longer ago than this are removed [days]; 0: kept forever.
    max_age_days: float = 0.0
    # Free-space floor of the data disk [MB]: below it no recording starts and a running one
    # stops (the scan or grasp carries on without), and the page warns.
    min_free_mb: float = 1000.0

    def __post_init__(self) -> None:
        for key in ("max_total_mb", "max_age_days", "min_free_mb"):
            value = getattr(self, key)
            _check(math.isfinite(value) and value >= 0, f"recording.{key}", "a number >= 0 (0: off)", value)
        _check(0 <= self.png_compression <= 9, "recording.png_compression", "0..9", self.png_compression)
        _check(64 <= self.chunk_size_kib <= 65536, "recording.chunk_size_kib", "64..65536",
               self.chunk_size_kib)
        _check(self.chunk_compression in CHUNK_COMPRESSIONS, "recording.chunk_compression",
               " | ".join(CHUNK_COMPRESSIONS), self.chunk_compression)
        _check(0.05 <= self.flush_interval_s <= 1.0, "recording.flush_interval_s", "0.05..1 s",
               self.flush_interval_s)
        _check(2 <= self.queue_frames <= 1000, "recording.queue_frames", "2..1000", self.queue_frames)
        _check(0.1 <= self.cloud_interval_s <= 60.0, "recording.cloud_interval_s", "0.1..60",
               self.cloud_interval_s)
        _check(self.execution_image_format in IMAGE_FORMATS, "recording.execution_image_format",
               " | ".join(IMAGE_FORMATS), self.execution_image_format)


@dataclass(frozen=True)
class ReplayConfig:
    """Playing a recording back as the robot (`driver.type = "replay"`)."""

    # The MCAP file to play (`serve --recording FILE.mcap`).
    recording: str = ""
    # Robot time played per wall time: a number (1.0: as recorded), or "max" (as fast as
    # the pipeline takes the frames).
    speed: float | str = 1.0

    def __post_init__(self) -> None:
        ok = self.speed == "max" or (isinstance(self.speed, int | float) and not isinstance(self.speed, bool)
                                     and 0.01 <= self.speed <= 1000.0)
        _check(ok, "replay.speed", '0.01..1000 or "max"', self.speed)

    @property
    def speed_factor(self) -> float | None:
        """Robot seconds per wall second, None for as fast as possible."""
        return None if self.speed == "max" else float(self.speed)


@dataclass(frozen=True)
class DriverConfig:
    """Which robot driver the console talks to."""

    type: DriverType = "sim"

    def __post_init__(self) -> None:
        _check(self.type in DRIVER_TYPES, "driver.type", " | ".join(DRIVER_TYPES), self.type)


# A ROS 2 topic name: absolute or relative, '/'-separated tokens of [A-Za-z0-9_].
_ROS_TOPIC = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
# A Zenoh endpoint as the CLI takes it: <protocol>/<address>[#<config>].
_ZENOH_ENDPOINT = re.compile(r"^[a-z0-9]+/\S+$")


@dataclass(frozen=True)
class ZenohTopicsConfig:
    """ROS 2 topics of the robot link (empty `altitude`: the robot reports none).

    Each maps to a Zenoh key as zenoh-bridge-ros2dds maps it: the leading '/' dropped and
    `zenoh.namespace` in front (`/robot/joint_states` -> `robot/joint_states`).
    """

    # Robot -> console.
    camera: str = "/robot/camera/image_raw/compressed"  # sensor_msgs/msg/CompressedImage (JPEG)
    camera_info: str = "/robot/camera/camera_info"  # sensor_msgs/msg/CameraInfo
    joint_states: str = "/robot/joint_states"  # sensor_msgs/msg/JointState
    odometry: str = "/robot/odometry"  # nav_msgs/msg/Odometry
    altitude: str = "/robot/altitude"  # sensor_msgs/msg/Range
    # Console -> robot.
    joint_commands: str = "/robot/joint_commands"  # sensor_msgs/msg/JointState
    pose_setpoint: str = "/robot/pose_setpoint"  # geometry_msgs/msg/PoseStamped
    heartbeat: str = "/seagrasp/heartbeat"  # std_msgs/msg/Header

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "altitude" and value == "":
                continue
            _check(bool(_ROS_TOPIC.match(value)), f"zenoh.topics.{f.name}",
                   "a ROS 2 topic name like /robot/joint_states", value)


@dataclass(frozen=True)
class ZenohConfig:
    """The remote robot link (`driver.type = "zenoh"`) and `seagrasp robot-sim`'s side of it."""

    # Zenoh session: `peer` talks to a zenoh-bridge-ros2dds, rmw_zenoh router or robot-sim
    # directly; `client` goes through a Zenoh router.
    mode: ZenohMode = "peer"
    # Endpoints of the robot (its bridge or router) the console connects to.
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    # Endpoints this side listens on (robot-sim: where the console connects).
    listen: tuple[str, ...] = ()
    # UDP multicast discovery of other Zenoh nodes; off so that only `connect` is used.
    multicast_scouting: bool = False
    # zenoh-bridge-ros2dds's `namespace` on the robot, prefixed to every key ("" for none).
    namespace: str = ""
    # World and body frames on the wire: "enu" (REP 103: ENU world, FLU body) or "ned"
    # (NED world, FRD body, as marine vehicles often report). The console itself is ENU/FLU.
    frames: FrameConvention = "enu"
    world_frame_id: str = "world"
    body_frame_id: str = "base_link"
    camera_frame_id: str = "camera_optical_frame"
    # The robot's names for the arm joints Slew, Shoulder, Elbow, JawRotate, JawOpening.
    joint_names: tuple[str, str, str, str, str] = ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening")
    # Send each commanded joint's speed limit in JointState.velocity (false: positions only).
    command_velocities: bool = True
    # Speed sent for a commanded joint that was given none while others were [rad/s].
    default_joint_speed_rad_s: float = 0.3
    # The link is lost when no joint state arrived for this long [s, wall time].
    link_timeout_s: float = 1.0
    # The console's heartbeat rate, sent while the link is alive [Hz].
    heartbeat_hz: float = 10.0
    # robot-sim holds the robot still when no heartbeat arrived for this long [s, wall time].
    deadman_timeout_s: float = 1.0
    # Longest wait at start-up for the robot's first joint state, odometry and camera info [s].
    connect_timeout_s: float = 20.0
    topics: ZenohTopicsConfig = field(default_factory=ZenohTopicsConfig)

    def __post_init__(self) -> None:
        _check(self.mode in ZENOH_MODES, "zenoh.mode", " | ".join(ZENOH_MODES), self.mode)
        _check(self.frames in FRAME_CONVENTIONS, "zenoh.frames", " | ".join(FRAME_CONVENTIONS), self.frames)
        for key in ("connect", "listen"):
            for endpoint in getattr(self, key):
                _check(bool(_ZENOH_ENDPOINT.match(endpoint)), f"zenoh.{key}",
                       "endpoints like tcp/192.168.1.2:7447", endpoint)
        _check(self.namespace == "" or bool(_ROS_TOPIC.match(self.namespace)), "zenoh.namespace",
               '"" or a ROS 2 namespace like /bot1', self.namespace)
        _check(len(set(self.joint_names)) == 5 and all(self.joint_names), "zenoh.joint_names",
               "5 distinct names (Slew, Shoulder, Elbow, JawRotate, JawOpening on the robot)",
               self.joint_names)
        _check(0.01 <= self.default_joint_speed_rad_s <= 5.0, "zenoh.default_joint_speed_rad_s", "0.01..5",
               self.default_joint_speed_rad_s)
        _check(0.05 <= self.link_timeout_s <= 60.0, "zenoh.link_timeout_s", "0.05..60", self.link_timeout_s)
        _check(0.5 <= self.heartbeat_hz <= 100.0, "zenoh.heartbeat_hz", "0.5..100", self.heartbeat_hz)
        _check(0.05 <= self.deadman_timeout_s <= 60.0, "zenoh.deadman_timeout_s", "0.05..60",
               self.deadman_timeout_s)
        _check(0.5 <= self.connect_timeout_s <= 600.0, "zenoh.connect_timeout_s", "0.5..600",
               self.connect_timeout_s)


@dataclass(frozen=True)
class Config:
    """The whole console configuration."""

    server: ServerConfig = field(default_factory=ServerConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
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
        return from_dict(_merge(dataclasses.asdict(self), _unflatten(changes)))


T = TypeVar("T")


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
    if dataclasses.is_dataclass(tp):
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
            raise ConfigError(f"config key '{key}' = {value!r} is invalid: allowed a list of {len(args)} numbers")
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
        _check(isinstance(value, int | float) and not isinstance(value, bool), key, "a number", value)
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, "a string", value)
        return value
    return value


def _build(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"[{prefix}]" if prefix else "the top level"
        raise ConfigError(f"unknown config key '{prefix + '.' if prefix else ''}{unknown[0]}' in {where}: "
                          f"allowed {', '.join(sorted(names))}")
    kwargs = {k: _coerce(hints[k], v, f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except InvalidInputError as exc:  # the pipeline's own configs validate with this class
        raise ConfigError(f"[{prefix}] {exc.message}") from None


def from_dict(data: dict[str, Any]) -> Config:
    """Build a validated `Config` from nested dicts (missing keys take their defaults)."""
    return _build(Config, data)


def load_config(path: str | Path | None = None) -> Config:
    """Load `config/default.toml`, then override it with the user's TOML file at `path`."""
    data = _read_toml(DEFAULT_CONFIG_PATH)
    if path is not None:
        data = _merge(data, _read_toml(Path(path)))
    return from_dict(data)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not valid TOML: {exc}") from None

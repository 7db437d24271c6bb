"""The link's ROS 2 messages, CDR-encoded with rosbags (no ROS installation needed).

One encode / decode pair per message the link carries. Stamps are robot time [s] as the
header's `builtin_interfaces/Time` (used as they are: nothing is re-stamped here). Poses go
through `_frames` for the wire's ENU or NED convention.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from rosbags.typesys import Stores, get_typestore

from server.config import FrameConvention
from server.drivers.base import CameraInfo, VehiclePose
from server.drivers.zenoh._frames import (
    body_vector_to_wire,
    pose_from_wire,
    pose_to_wire,
)
from server.errors import DriverError

JOINT_STATE = "sensor_msgs/msg/JointState"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
RANGE = "sensor_msgs/msg/Range"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
HEADER = "std_msgs/msg/Header"

# The message definitions of ROS 2 Humble (the ones used here are the same in later releases).
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types
# What image_transport's compressed plugin writes for an rgb8 image sent as JPEG.
JPEG_FORMAT = "rgb8; jpeg compressed bgr8"
# The altitude sensor's (a DVL's) reported span [m] and beam width [rad].
RANGE_MIN_M, RANGE_MAX_M, RANGE_FOV_RAD = 0.05, 100.0, 0.05


class JointStateMsg(NamedTuple):
    """A decoded JointState: per-joint arrays in `names` order (empty where not sent)."""

    stamp_s: float
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class Stamped(NamedTuple):
    """A decoded message's robot stamp [s], frame id and payload."""

    stamp_s: float
    frame_id: str
    value: Any


def _time(stamp_s: float) -> Any:
    sec = math.floor(stamp_s)
    nanosec = min(round((stamp_s - sec) * 1e9), 999_999_999)
    return _T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))


def _header(stamp_s: float, frame_id: str) -> Any:
    return _T[HEADER](stamp=_time(stamp_s), frame_id=frame_id)


def _stamp_s(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _encode(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def _decode(data: bytes, typename: str) -> Any:
    try:
        return TYPESTORE.deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises several kinds for a malformed buffer
        raise DriverError(f"received a message that is not a valid {typename}: {exc}") from None


def _f64(values: Sequence[float]) -> npt.NDArray[np.float64]:
    return np.asarray(values, dtype=np.float64).reshape(-1)


# --- sensor_msgs/msg/JointState: states (robot -> console) and commands (console -> robot) -----

def encode_joint_state(stamp_s: float, names: Sequence[str], position: Sequence[float],
                       velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
    """Positions [rad], velocities [rad/s] and efforts [N m] per joint (the last two may be
    empty). As a command: position targets, speed limits and effort limits."""
    for label, values in (("velocity", velocity), ("effort", effort)):
        if len(values) not in (0, len(names)):
            raise ValueError(f"JointState.{label} must be empty or one per name")
    return _encode(_T[JOINT_STATE](header=_header(stamp_s, ""), name=list(names), position=_f64(position),
                                   velocity=_f64(velocity), effort=_f64(effort)))


def decode_joint_state(data: bytes) -> JointStateMsg:
    msg = _decode(data, JOINT_STATE)
    names = tuple(msg.name)
    if len(msg.position) != len(names):
        raise DriverError(f"JointState with {len(names)} names and {len(msg.position)} positions")
    return JointStateMsg(_stamp_s(msg.header), names, tuple(float(v) for v in msg.position),
                         tuple(float(v) for v in msg.velocity), tuple(float(v) for v in msg.effort))


# --- nav_msgs/msg/Odometry: the vehicle's navigation --------------------------------------

def encode_odometry(stamp_s: float, pose: VehiclePose, v_body_flu: Sequence[float],
                    w_body_flu: Sequence[float], frames: FrameConvention, world_frame_id: str,
                    body_frame_id: str) -> bytes:
    """Pose in the world, twist in the body frame (as ROS has it) [m, m/s, rad/s]."""
    p, q = pose_to_wire(pose, frames)
    v = body_vector_to_wire(v_body_flu, frames)
    w = body_vector_to_wire(w_body_flu, frames)
    Point, Quat, Vec = _T["geometry_msgs/msg/Point"], _T["geometry_msgs/msg/Quaternion"], _T["geometry_msgs/msg/Vector3"]
    msg = _T[ODOMETRY](
        header=_header(stamp_s, world_frame_id), child_frame_id=body_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](
            pose=_T["geometry_msgs/msg/Pose"](position=Point(x=p[0], y=p[1], z=p[2]),
                                              orientation=Quat(x=q[1], y=q[2], z=q[3], w=q[0])),
            covariance=np.zeros(36)),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](
            twist=_T["geometry_msgs/msg/Twist"](linear=Vec(x=v[0], y=v[1], z=v[2]),
                                                angular=Vec(x=w[0], y=w[1], z=w[2])),
            covariance=np.zeros(36)))
    return _encode(msg)


def decode_odometry(data: bytes, frames: FrameConvention) -> Stamped:
    """Stamped(stamp, world frame id, VehiclePose in the console's ENU world)."""
    msg = _decode(data, ODOMETRY)
    return Stamped(_stamp_s(msg.header), msg.header.frame_id, _pose(msg.pose.pose, frames))


def _pose(pose: Any, frames: FrameConvention) -> VehiclePose:
    p, o = pose.position, pose.orientation
    if not (o.w or o.x or o.y or o.z):
        raise DriverError("pose with a zero quaternion (orientation unknown)")
    return pose_from_wire((p.x, p.y, p.z), (o.w, o.x, o.y, o.z), frames)


# --- sensor_msgs/msg/Range: altitude over the floor ---------------------------------------

def encode_range(stamp_s: float, range_m: float | None, frame_id: str) -> bytes:
    """Altitude [m]; None (no bottom lock) is sent as +inf, as REP 117 has it for 'no return'."""
    value = math.inf if range_m is None else float(range_m)
    return _encode(_T[RANGE](header=_header(stamp_s, frame_id), radiation_type=_T[RANGE].ULTRASOUND,
                             field_of_view=RANGE_FOV_RAD, min_range=RANGE_MIN_M, max_range=RANGE_MAX_M,
                             range=value))


def decode_range(data: bytes) -> Stamped:
    """Stamped(stamp, frame id, range [m] or None when out of the sensor's span or not finite)."""
    msg = _decode(data, RANGE)
    r = float(msg.range)
    ok = math.isfinite(r) and msg.min_range <= r <= msg.max_range
    return Stamped(_stamp_s(msg.header), msg.header.frame_id, r if ok else None)


# --- sensor_msgs/msg/CompressedImage and CameraInfo ---------------------------------------

def encode_compressed_image(stamp_s: float, jpeg: bytes, frame_id: str) -> bytes:
    return _encode(_T[COMPRESSED_IMAGE](header=_header(stamp_s, frame_id), format=JPEG_FORMAT,
                                        data=np.frombuffer(jpeg, dtype=np.uint8)))


def decode_compressed_image(data: bytes) -> Stamped:
    """Stamped(stamp, frame id, (format, compressed bytes))."""
    msg = _decode(data, COMPRESSED_IMAGE)
    return Stamped(_stamp_s(msg.header), msg.header.frame_id, (msg.format, msg.data.tobytes()))


def encode_camera_info(stamp_s: float, info: CameraInfo, frame_id: str) -> bytes:
    fx, fy, cx, cy = info.fx, info.fy, info.cx, info.cy
    msg = _T[CAMERA_INFO](
        header=_header(stamp_s, frame_id), height=info.height, width=info.width,
        distortion_model="plumb_bob", d=_f64(info.distortion),
        k=_f64([fx, 0, cx, 0, fy, cy, 0, 0, 1]), r=_f64([1, 0, 0, 0, 1, 0, 0, 0, 1]),
        p=_f64([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]), binning_x=0, binning_y=0,
        roi=_T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                   do_rectify=False))
    return _encode(msg)


def decode_camera_info(data: bytes) -> Stamped:
    """Stamped(stamp, frame id, CameraInfo); plumb_bob's k1 k2 p1 p2 k3 are OpenCV's order."""
    msg = _decode(data, CAMERA_INFO)
    k = msg.k
    if k[0] <= 0 or k[4] <= 0:
        raise DriverError(f"CameraInfo without focal lengths (K = {list(k)})")
    d = [float(v) for v in msg.d[:5]] + [0.0] * max(0, 5 - len(msg.d))
    if msg.distortion_model not in ("plumb_bob", "rational_polynomial", "") and any(d):
        raise DriverError(f"camera distortion model '{msg.distortion_model}' is not supported: "
                          "allowed plumb_bob")
    info = CameraInfo(int(msg.width), int(msg.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]),
                      tuple(d))  # type: ignore[arg-type]
    return Stamped(_stamp_s(msg.header), msg.header.frame_id, info)


# --- geometry_msgs/msg/PoseStamped: the vehicle's station-keeping setpoint ---------------

def encode_pose_stamped(stamp_s: float, pose: VehiclePose, frames: FrameConvention, frame_id: str) -> bytes:
    p, q = pose_to_wire(pose, frames)
    msg = _T[POSE_STAMPED](
        header=_header(stamp_s, frame_id),
        pose=_T["geometry_msgs/msg/Pose"](
            position=_T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=_T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))
    return _encode(msg)


def decode_pose_stamped(data: bytes, frames: FrameConvention) -> Stamped:
    """Stamped(stamp, frame id, VehiclePose in the console's ENU world)."""
    msg = _decode(data, POSE_STAMPED)
    return Stamped(_stamp_s(msg.header), msg.header.frame_id, _pose(msg.pose, frames))


# --- std_msgs/msg/Header: the console's heartbeat -----------------------------------------

def encode_heartbeat(wall_s: float, sender: str) -> bytes:
    """The console's heartbeat: its wall clock (Unix time) [s] and its name in frame_id."""
    return _encode(_header(wall_s, sender))


def decode_heartbeat(data: bytes) -> Stamped:
    msg = _decode(data, HEADER)
    return Stamped(_stamp_s(msg), msg.frame_id, None)

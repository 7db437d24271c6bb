"""The ROS 2 message types (rosbags' Humble typestore) and the CDR encode / decode every
message of the link and of the recordings goes through.

Stamps are robot time [s] as a header's `builtin_interfaces/Time`: whole seconds and
nanoseconds, rounded to the nanosecond (never up into the next second).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from rosbags.typesys import Stores, get_typestore

from server.errors import DriverError

JOINT_STATE = "sensor_msgs/msg/JointState"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
RANGE = "sensor_msgs/msg/Range"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
HEADER = "std_msgs/msg/Header"
STRING = "std_msgs/msg/String"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# The message definitions of ROS 2 Humble (the ones used here are the same in later releases).
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
# The message classes are generated at run time: their fields and constants are not typed.
TYPES: Mapping[str, Any] = TYPESTORE.types


def time_msg(stamp_s: float) -> Any:
    """A `builtin_interfaces/msg/Time` of a stamp [s]."""
    sec = math.floor(stamp_s)
    nanosec = min(round((stamp_s - sec) * 1e9), 999_999_999)
    return TYPES["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))


def header(stamp_s: float, frame_id: str) -> Any:
    """A `std_msgs/msg/Header` at a stamp [s] in `frame_id`."""
    return TYPES[HEADER](stamp=time_msg(stamp_s), frame_id=frame_id)


def stamp_of(header: Any) -> float:
    """A header's stamp [s]."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def encode(msg: Any) -> bytes:
    """A message as CDR (little-endian, as ROS 2 sends it)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, typename: str) -> Any:
    """The message of type `typename` in CDR `data`; DriverError naming the type if it is not one."""
    try:
        return TYPESTORE.deserialize_cdr(bytes(data), typename)
    except Exception as exc:  # rosbags raises several kinds for a malformed buffer
        raise DriverError(f"received a message that is not a valid {typename}: {exc}") from None


def msgdef(msgtype: str) -> bytes:
    """The ROS 2 message definition text (dependencies appended) of an MCAP "ros2msg" schema."""
    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text.encode()

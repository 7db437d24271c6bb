"""The ROS 2 messages of a recording: topics, their types, and CDR encode / decode (rosbags).

The link's own messages (JointState, Odometry, Range, CameraInfo) reuse the Zenoh driver's
codec, so that a recording and the robot link put the same bytes on the same types. Stamps
are robot time [s]; the world is ENU (z up), the vehicle body FLU (REP 103).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from server.drivers.base import ARM_JOINTS, CameraInfo, RobotState
from server.drivers.zenoh import _codec as codec
from server.drivers.zenoh._frames import quaternion_from_rotation, rotation_from_quaternion
from server.errors import InvalidInputError

TYPESTORE = codec.TYPESTORE
_T = TYPESTORE.types

STRING = "std_msgs/msg/String"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

WORLD_FRAME = "world"
BODY_FRAME = "base_link"
CAMERA_FRAME = "camera_optical_frame"
# The camera's optical frame at scan start (the paper's frame 0): cam0 in server.pipeline.
SCAN_FRAME = "scan_camera0"
# The image plane in pixels (x right, y down, OpenCV pixel centres).
IMAGE_FRAME = "camera_image"

_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)
_PNG_SUB = ((cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB) if hasattr(cv2, "IMWRITE_PNG_FILTER") else ())
# The format strings image_transport's compressed plugin writes for an rgb8 image.
PNG_FORMAT = "rgb8; png compressed bgr8"
JPEG_FORMAT = codec.JPEG_FORMAT


class Topic(NamedTuple):
    name: str
    msgtype: str
    doc: str


# Every topic a recording may hold (scans and executions share the sensor topics).
TOPICS: tuple[Topic, ...] = (
    Topic("/camera/image_raw/compressed", codec.COMPRESSED_IMAGE,
          "camera frames: the PNG (raw source) or JPEG (compressed source) the pipeline decoded"),
    Topic("/camera/camera_info", codec.CAMERA_INFO, "intrinsics, with every frame"),
    Topic("/joint_states", codec.JOINT_STATE, "arm joints [rad, rad/s, N m], every driver state"),
    Topic("/odometry", codec.ODOMETRY, "vehicle navigation, world ENU / body FLU; twist not known (zeros)"),
    Topic("/altitude", codec.RANGE, "altitude over the floor [m] (+inf: none), every driver state"),
    Topic("/tf_static", TF_MESSAGE, "world -> scan_camera0 (the camera at scan start, WMC0)"),
    Topic("/seagrasp/scan/meta", STRING, "JSON: scan id, params, roi, K, WMC0, the whole config"),
    Topic("/seagrasp/scan/joints", codec.JOINT_STATE,
          "arm joints interpolated at each processed frame's stamp: what the pipeline used"),
    Topic("/seagrasp/scan/altitude", codec.RANGE, "altitude interpolated at each processed frame's stamp"),
    Topic("/seagrasp/scan/track", codec.POSE_STAMPED,
          "floor template pose in the image: x, y [px], rotation about the optical axis"),
    Topic("/seagrasp/scan/camera_motion", codec.POSE_STAMPED,
          "camera at t in scan_camera0 (0Mt) [m]; only for frames whose track converged"),
    Topic("/seagrasp/scan/peaks", POINT_CLOUD2, "stripe peaks kept: fields u (column), v (row) [px], float64"),
    Topic("/seagrasp/scan/points", POINT_CLOUD2, "the frame's new points, world frame [m], float64"),
    Topic("/seagrasp/scan/cloud", POINT_CLOUD2, "the whole cloud so far, world [m], float32 + rgb"),
    Topic("/seagrasp/scan/status", STRING, "JSON: the scan record when it ended"),
    Topic("/seagrasp/grasp/plan", STRING, "JSON: the approved grasp plan"),
    Topic("/seagrasp/grasp/step", STRING, "JSON: each execution step as it starts"),
    Topic("/seagrasp/grasp/status", STRING, "JSON: the grasp record when the execution ended"),
)
TOPIC_TYPES: dict[str, str] = {t.name: t.msgtype for t in TOPICS}

_POINT_FIELD = _T["sensor_msgs/msg/PointField"]
_DATATYPES = {np.dtype("<f4"): _POINT_FIELD.FLOAT32, np.dtype("<f8"): _POINT_FIELD.FLOAT64,
              np.dtype("<u4"): _POINT_FIELD.UINT32}


def msgdef(msgtype: str) -> bytes:
    """The ROS 2 message definition text (dependencies appended) of an MCAP "ros2msg" schema."""
    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def to_ns(stamp_s: float) -> int:
    """Robot time [s] as the integer nanoseconds of an MCAP log time (>= 0)."""
    return max(0, round(stamp_s * 1e9))


def encode(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, msgtype: str) -> Any:
    return TYPESTORE.deserialize_cdr(bytes(data), msgtype)


def stamp_of(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _header(stamp_s: float, frame_id: str) -> Any:
    sec = math.floor(stamp_s)
    nanosec = min(round((stamp_s - sec) * 1e9), 999_999_999)
    return _T["std_msgs/msg/Header"](stamp=_T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec)),
                                     frame_id=frame_id)


# --- images ---------------------------------------------------------------------------------

def encode_png(rgb: npt.NDArray[np.uint8], level: int) -> bytes:
    """Lossless PNG of an RGB uint8 (H, W, 3) image, zlib `level` 0..9, every row filtered
    with "sub" (on camera frames as small as the adaptive choice, and faster both ways)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, level, *_PNG_SUB])
    if not ok:
        raise InvalidInputError("could not encode a camera frame as PNG")
    return buf.tobytes()


def encode_jpeg(rgb: npt.NDArray[np.uint8], quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise InvalidInputError("could not encode a camera frame as JPEG")
    return buf.tobytes()


def compressed_image(stamp_s: float, fmt: str, data: bytes) -> bytes:
    return encode(_T[codec.COMPRESSED_IMAGE](header=_header(stamp_s, CAMERA_FRAME), format=fmt,
                                             data=np.frombuffer(data, dtype=np.uint8)))


def decode_image(data: bytes | memoryview) -> tuple[float, str, bytes, npt.NDArray[np.uint8]]:
    """(stamp [s], format, compressed bytes, RGB uint8 (H, W, 3)) of a CompressedImage."""
    msg = decode(data, codec.COMPRESSED_IMAGE)
    raw = msg.data.tobytes()
    if _IMREAD_RGB is not None:  # OpenCV >= 4.10 decodes to RGB directly
        rgb = cv2.imdecode(msg.data, _IMREAD_RGB)
    else:
        bgr = cv2.imdecode(msg.data, cv2.IMREAD_COLOR)
        rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if rgb is None:
        raise InvalidInputError(f"a recorded camera frame ({msg.format}) does not decode")
    return stamp_of(msg.header), msg.format, raw, rgb


def camera_info(stamp_s: float, info: CameraInfo) -> bytes:
    return codec.encode_camera_info(stamp_s, info, CAMERA_FRAME)


def decode_camera_info(data: bytes | memoryview) -> CameraInfo:
    return codec.decode_camera_info(bytes(data)).value


# --- robot state ----------------------------------------------------------------------------

def robot_state(state: RobotState) -> list[tuple[str, bytes]]:
    """One driver state as (topic, CDR) for /odometry, /altitude and /joint_states, in that
    order (a replay completes the state when its JointState arrives)."""
    t = state.stamp_s
    names = [n for n in ARM_JOINTS if n in state.joints]
    velocity = [state.joint_velocities[n] for n in names] if all(n in state.joint_velocities for n in names) else []
    effort = [state.joint_efforts[n] for n in names] if all(n in state.joint_efforts for n in names) else []
    return [
        ("/odometry", codec.encode_odometry(t, state.vehicle, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "enu",
                                            WORLD_FRAME, BODY_FRAME)),
        ("/altitude", codec.encode_range(t, state.altitude_m, CAMERA_FRAME)),
        ("/joint_states", codec.encode_joint_state(t, names, [state.joints[n] for n in names], velocity, effort)),
    ]


def joints_at(stamp_s: float, joints: Mapping[str, float]) -> bytes:
    names = [n for n in ARM_JOINTS if n in joints]
    return codec.encode_joint_state(stamp_s, names, [joints[n] for n in names])


def altitude_at(stamp_s: float, altitude_m: float | None) -> bytes:
    return codec.encode_range(stamp_s, altitude_m, CAMERA_FRAME)


decode_joint_state = codec.decode_joint_state
decode_range = codec.decode_range


def decode_odometry(data: bytes | memoryview) -> codec.Stamped:
    return codec.decode_odometry(bytes(data), "enu")


# --- poses ----------------------------------------------------------------------------------

def _pose(position: Sequence[float], q_wxyz: Sequence[float]) -> Any:
    return _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=float(position[2])),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=float(q_wxyz[1]), y=float(q_wxyz[2]),
                                                      z=float(q_wxyz[3]), w=float(q_wxyz[0])))


def pose_stamped(stamp_s: float, frame_id: str, T: npt.NDArray[np.float64]) -> bytes:  # noqa: N803
    """A (4, 4) transform as a PoseStamped in `frame_id`."""
    return encode(_T[codec.POSE_STAMPED](header=_header(stamp_s, frame_id),
                                         pose=_pose(T[:3, 3], quaternion_from_rotation(T[:3, :3]))))


def template_pose(stamp_s: float, x_px: float, y_px: float, theta_rad: float) -> bytes:
    """The tracked template in the image: position (x, y, 0) [px], rotation theta about +z."""
    q = (math.cos(theta_rad / 2.0), 0.0, 0.0, math.sin(theta_rad / 2.0))
    return encode(_T[codec.POSE_STAMPED](header=_header(stamp_s, IMAGE_FRAME), pose=_pose((x_px, y_px, 0.0), q)))


def decode_pose(data: bytes | memoryview) -> tuple[float, str, npt.NDArray[np.float64]]:
    """(stamp [s], frame id, (4, 4) transform) of a PoseStamped."""
    msg = decode(data, codec.POSE_STAMPED)
    p, o = msg.pose.position, msg.pose.orientation
    T = np.eye(4)
    T[:3, :3] = rotation_from_quaternion((o.w, o.x, o.y, o.z))
    T[:3, 3] = (p.x, p.y, p.z)
    return stamp_of(msg.header), msg.header.frame_id, T


def static_transform(stamp_s: float, parent: str, child: str, T: npt.NDArray[np.float64]) -> bytes:  # noqa: N803
    q = quaternion_from_rotation(T[:3, :3])
    tf = _T["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp_s, parent), child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](
            translation=_T["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=_T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))))
    return encode(_T[TF_MESSAGE](transforms=[tf]))


# --- point clouds ---------------------------------------------------------------------------

def point_cloud(stamp_s: float, frame_id: str, columns: Mapping[str, npt.NDArray[Any]]) -> bytes:
    """A PointCloud2 (height 1) of named per-point columns, each (N,) of float32, float64 or uint32."""
    arrays = {name: np.ascontiguousarray(col).reshape(-1) for name, col in columns.items()}
    n = len(next(iter(arrays.values()))) if arrays else 0
    dtype = np.dtype([(name, a.dtype.newbyteorder("<")) for name, a in arrays.items()])
    packed = np.empty(n, dtype=dtype)
    for name, a in arrays.items():
        packed[name] = a
    fields = [_POINT_FIELD(name=name, offset=dtype.fields[name][1], datatype=_DATATYPES[dtype.fields[name][0]],
                           count=1) for name in arrays]
    return encode(_T[POINT_CLOUD2](header=_header(stamp_s, frame_id), height=1, width=n, fields=fields,
                                   is_bigendian=False, point_step=dtype.itemsize, row_step=dtype.itemsize * n,
                                   data=packed.view(np.uint8), is_dense=True))


def decode_point_cloud(data: bytes | memoryview) -> tuple[float, str, npt.NDArray[Any]]:
    """(stamp [s], frame id, structured array with one named column per field)."""
    msg = decode(data, POINT_CLOUD2)
    names = {v: k for k, v in _DATATYPES.items()}
    dtype = np.dtype({"names": [f.name for f in msg.fields], "formats": [names[f.datatype] for f in msg.fields],
                      "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
    return stamp_of(msg.header), msg.header.frame_id, np.frombuffer(msg.data.tobytes(), dtype=dtype,
                                                                    count=msg.width * msg.height)


def packed_rgb(colors: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint32]:
    """RGB uint8 (N, 3) as PCL's packed 0x00RRGGBB, which Foxglove and RViz colour by."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


# --- JSON documents -------------------------------------------------------------------------

def json_string(value: Any) -> bytes:
    return encode(_T[STRING](data=json.dumps(value, default=_jsonable)))


def decode_json(data: bytes | memoryview) -> Any:
    return json.loads(decode(data, STRING).data)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | set):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")

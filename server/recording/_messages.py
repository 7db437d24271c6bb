"""The ROS 2 messages of a recording: topics, their types, frame ids, and the camera frames'
PNG / JPEG; every message is built and decoded by `server.ros`.

The link's own messages (JointState, Odometry, Range, CameraInfo) are the Zenoh link's, so
that a recording and the robot link put the same bytes on the same types. Stamps are robot
time [s]; the world is ENU (z up), the vehicle body FLU (REP 103).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple, cast

import cv2
import numpy as np
import numpy.typing as npt

from server.drivers.base import CameraInfo, RobotState
from server.errors import InvalidInputError
from server.ros import _codec as codec
from server.ros import _messages as ros
from server.ros._messages import (
    decode_json,
    decode_point_cloud,
    json_string,
    packed_rgb,
    point_cloud,
    pose_stamped,
    static_transform,
)
from server.ros._typestore import (
    POINT_CLOUD2,
    STRING,
    TF_MESSAGE,
    TYPESTORE,
    decode,
    encode,
    msgdef,
    stamp_of,
)

__all__ = [
    "POINT_CLOUD2",
    "STRING",
    "TF_MESSAGE",
    "TYPESTORE",
    "decode",
    "decode_json",
    "decode_point_cloud",
    "encode",
    "json_string",
    "msgdef",
    "packed_rgb",
    "point_cloud",
    "pose_stamped",
    "stamp_of",
    "static_transform",
]

WORLD_FRAME = "world"
BODY_FRAME = "base_link"
CAMERA_FRAME = "camera_optical_frame"
DVL_FRAME = "dvl"
# The camera's optical frame at scan start (the paper's frame 0): cam0 in server.pipeline.
SCAN_FRAME = "scan_camera0"
# The image plane in pixels (x right, y down, OpenCV pixel centres).
IMAGE_FRAME = "camera_image"

_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)
_PNG_SUB = (
    (cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB)
    if hasattr(cv2, "IMWRITE_PNG_FILTER")
    else ()
)
# The format strings image_transport's compressed plugin writes for an rgb8 image.
PNG_FORMAT = "rgb8; png compressed bgr8"
JPEG_FORMAT = codec.JPEG_FORMAT


class Topic(NamedTuple):
    name: str
    msgtype: str
    doc: str


# Every topic a recording may hold (scans and executions share the sensor topics).
TOPICS: tuple[Topic, ...] = (
    Topic(
        "/camera/image_raw/compressed",
        codec.COMPRESSED_IMAGE,
        "camera frames: the PNG (raw source) or JPEG (compressed source) the pipeline decoded",
    ),
    Topic("/camera/camera_info", codec.CAMERA_INFO, "intrinsics, with every frame"),
    Topic("/joint_states", codec.JOINT_STATE, "arm joints [rad, rad/s, N m], every driver state"),
    Topic(
        "/odometry",
        codec.ODOMETRY,
        "vehicle navigation, world ENU / body FLU; twist not known (zeros)",
    ),
    Topic(
        "/altitude",
        codec.RANGE,
        "the DVL's vertical distance to the floor [m] (+inf: none), every driver state",
    ),
    Topic("/tf_static", TF_MESSAGE, "world -> scan_camera0 (the camera at scan start, WMC0)"),
    Topic("/seagrasp/scan/meta", STRING, "JSON: scan id, params, roi, K, WMC0, the whole config"),
    Topic(
        "/seagrasp/scan/joints",
        codec.JOINT_STATE,
        "arm joints interpolated at each processed frame's stamp: what the pipeline used",
    ),
    Topic(
        "/seagrasp/scan/altitude",
        codec.RANGE,
        "altitude interpolated at each processed frame's stamp: the camera's range along its "
        "axis from the DVL, taking the floor as level (what reprocess feeds the pipeline)",
    ),
    Topic(
        "/seagrasp/scan/attitude",
        STRING,
        "JSON {stamps_s, roll_rad, pitch_rad}: the IMU samples each processed frame brought the "
        "pipeline (the first frame's: the second before it too); none for a level vehicle",
    ),
    Topic(
        "/seagrasp/scan/altitude_fused",
        codec.RANGE,
        "the floor's depth under the tracked template (z along the optical axis) that 0Mt used, "
        "fused from the DVL, the stripe and the template's scale; only with the attitude",
    ),
    Topic(
        "/seagrasp/scan/track",
        codec.POSE_STAMPED,
        "floor template pose in the image: x, y [px], rotation about the optical axis",
    ),
    Topic(
        "/seagrasp/scan/camera_motion",
        codec.POSE_STAMPED,
        "camera at t in scan_camera0 (0Mt) [m]; only for frames whose track converged",
    ),
    Topic(
        "/seagrasp/scan/peaks",
        POINT_CLOUD2,
        "stripe peaks kept: fields u (column), v (row) [px], float64",
    ),
    Topic(
        "/seagrasp/scan/points", POINT_CLOUD2, "the frame's new points, world frame [m], float64"
    ),
    Topic("/seagrasp/scan/cloud", POINT_CLOUD2, "the whole cloud so far, world [m], float32 + rgb"),
    Topic("/seagrasp/scan/status", STRING, "JSON: the scan record when it ended"),
    Topic(
        "/seagrasp/scan/sweep",
        STRING,
        "JSON: each later sweep of a multi-sweep scan, at its first frame (index, "
        "vehicle_offset, sweep_from, sweep_to, roi, altitude0_m, started_robot_s, the floor "
        "odometry's T_cam0_camk) and once registered (registered, T_cam0_camk or null)",
    ),
    Topic("/seagrasp/grasp/plan", STRING, "JSON: the approved grasp plan"),
    Topic("/seagrasp/grasp/step", STRING, "JSON: each execution step as it starts"),
    Topic("/seagrasp/grasp/status", STRING, "JSON: the grasp record when the execution ended"),
)
TOPIC_TYPES: dict[str, str] = {t.name: t.msgtype for t in TOPICS}


def to_ns(stamp_s: float) -> int:
    """Robot time [s] as the integer nanoseconds of an MCAP log time (>= 0)."""
    return max(0, round(stamp_s * 1e9))


# --- images ---------------------------------------------------------------------------------


def encode_png(rgb: npt.NDArray[np.uint8], level: int) -> bytes:
    """Lossless PNG of an RGB uint8 (H, W, 3) image, zlib `level` 0..9, every row filtered
    with "sub" (on camera frames as small as the adaptive choice, and faster both ways)."""
    ok, buf = cv2.imencode(
        ".png",
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_PNG_COMPRESSION, level, *_PNG_SUB],
    )
    if not ok:
        raise InvalidInputError("could not encode a camera frame as PNG")
    return buf.tobytes()


def encode_jpeg(rgb: npt.NDArray[np.uint8], quality: int) -> bytes:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise InvalidInputError("could not encode a camera frame as JPEG")
    return buf.tobytes()


def compressed_image(stamp_s: float, fmt: str, data: bytes) -> bytes:
    return codec.encode_compressed_image(stamp_s, data, CAMERA_FRAME, fmt)


def decode_image(data: bytes | memoryview) -> tuple[float, str, bytes, npt.NDArray[np.uint8]]:
    """(stamp [s], format, compressed bytes, RGB uint8 (H, W, 3)) of a CompressedImage."""
    stamp_s, _, (fmt, raw) = codec.decode_compressed_image(data)
    buf = np.frombuffer(raw, dtype=np.uint8)
    if _IMREAD_RGB is not None:  # OpenCV >= 4.10 decodes to RGB directly
        rgb = cv2.imdecode(buf, _IMREAD_RGB)
    else:
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if rgb is None:
        raise InvalidInputError(f"a recorded camera frame ({fmt}) does not decode")
    # imdecode of a colour image gives uint8 (OpenCV's stubs say only "numeric").
    return stamp_s, fmt, raw, cast(npt.NDArray[np.uint8], rgb)


def camera_info(stamp_s: float, info: CameraInfo) -> bytes:
    return codec.encode_camera_info(stamp_s, info, CAMERA_FRAME)


def decode_camera_info(data: bytes | memoryview) -> CameraInfo:
    return codec.decode_camera_info(data).value


# --- robot state ----------------------------------------------------------------------------


def _ordered(joints: Mapping[str, float], joint_names: Sequence[str]) -> list[str]:
    """The names of `joints` in the robot's order (`joint_names`), any others after them."""
    return [n for n in joint_names if n in joints] + [n for n in joints if n not in joint_names]


def robot_state(state: RobotState, joint_names: Sequence[str]) -> list[tuple[str, bytes]]:
    """One driver state as (topic, CDR) for /odometry, /altitude and /joint_states, in that
    order (a replay completes the state when its JointState arrives). The JointState names the
    joints in the robot's order, `joint_names` (`robot.joint_names`)."""
    t = state.stamp_s
    names = _ordered(state.joints, joint_names)
    velocity = (
        [state.joint_velocities[n] for n in names]
        if all(n in state.joint_velocities for n in names)
        else []
    )
    effort = (
        [state.joint_efforts[n] for n in names]
        if all(n in state.joint_efforts for n in names)
        else []
    )
    return [
        (
            "/odometry",
            codec.encode_odometry(
                t, state.vehicle, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "enu", WORLD_FRAME, BODY_FRAME
            ),
        ),
        ("/altitude", codec.encode_range(t, state.altitude_m, DVL_FRAME)),
        (
            "/joint_states",
            codec.encode_joint_state(t, names, [state.joints[n] for n in names], velocity, effort),
        ),
    ]


def joints_at(stamp_s: float, joints: Mapping[str, float], joint_names: Sequence[str]) -> bytes:
    """A JointState of `joints`, named in the robot's order (`joint_names`)."""
    names = _ordered(joints, joint_names)
    return codec.encode_joint_state(stamp_s, names, [joints[n] for n in names])


def altitude_at(stamp_s: float, altitude_m: float | None) -> bytes:
    return codec.encode_range(stamp_s, altitude_m, CAMERA_FRAME)


def attitude_samples(stamps_s: Sequence[float], roll_pitch_rad: npt.ArrayLike) -> bytes:
    """IMU samples as JSON (exact float64: the pipeline's input, read back by reprocess)."""
    rp = np.asarray(roll_pitch_rad, dtype=np.float64).reshape(-1, 2)
    return json_string(
        {
            "stamps_s": [float(t) for t in stamps_s],
            "roll_rad": rp[:, 0].tolist(),
            "pitch_rad": rp[:, 1].tolist(),
        }
    )


def decode_attitude_samples(
    data: bytes | memoryview,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(stamps (N,) [s], roll and pitch (N, 2) [rad]) of an `attitude_samples` message."""
    values = decode_json(data)
    stamps = np.asarray(values["stamps_s"], dtype=np.float64).reshape(-1)
    rp = np.stack(
        [
            np.asarray(values["roll_rad"], dtype=np.float64),
            np.asarray(values["pitch_rad"], dtype=np.float64),
        ],
        axis=1,
    ).reshape(-1, 2)
    return stamps, rp


decode_joint_state = codec.decode_joint_state
decode_range = codec.decode_range


def decode_odometry(data: bytes | memoryview) -> codec.Stamped:
    return codec.decode_odometry(data, "enu")


# --- poses ----------------------------------------------------------------------------------


def template_pose(stamp_s: float, x_px: float, y_px: float, theta_rad: float) -> bytes:
    """The tracked template in the image: position (x, y, 0) [px], rotation theta about +z."""
    return ros.template_pose(stamp_s, IMAGE_FRAME, x_px, y_px, theta_rad)

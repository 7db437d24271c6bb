"""Generic ROS 2 messages built from numpy: poses and transforms, point clouds, JSON strings.

Quaternions are wxyz here (the messages' x, y, z, w fields are mapped in this one place);
transforms are (4, 4) homogeneous matrices [m].
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from server.ros._frames import quaternion_from_rotation
from server.ros._typestore import (
    POINT_CLOUD2,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    TYPES,
    decode,
    encode,
    header,
    stamp_of,
)

_POINT_FIELD = TYPES["sensor_msgs/msg/PointField"]
_DATATYPES = {
    np.dtype("<f4"): _POINT_FIELD.FLOAT32,
    np.dtype("<f8"): _POINT_FIELD.FLOAT64,
    np.dtype("<u4"): _POINT_FIELD.UINT32,
}


# --- poses ----------------------------------------------------------------------------------


def pose_msg(
    position: Sequence[float] | npt.NDArray[np.float64],
    q_wxyz: Sequence[float] | npt.NDArray[np.float64],
) -> Any:
    """A `geometry_msgs/msg/Pose` of a position (3,) [m] and a quaternion (w, x, y, z)."""
    return TYPES["geometry_msgs/msg/Pose"](
        position=TYPES["geometry_msgs/msg/Point"](
            x=float(position[0]), y=float(position[1]), z=float(position[2])
        ),
        orientation=TYPES["geometry_msgs/msg/Quaternion"](
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
        ),
    )


def pose_parts(pose: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """(position (x, y, z) [m], quaternion (w, x, y, z)) of a `geometry_msgs/msg/Pose`."""
    p, o = pose.position, pose.orientation
    return (p.x, p.y, p.z), (o.w, o.x, o.y, o.z)


def pose_stamped(stamp_s: float, frame_id: str, T: npt.NDArray[np.float64]) -> bytes:  # noqa: N803
    """A (4, 4) transform as a PoseStamped in `frame_id`."""
    return encode(
        TYPES[POSE_STAMPED](
            header=header(stamp_s, frame_id),
            pose=pose_msg(T[:3, 3], quaternion_from_rotation(T[:3, :3])),
        )
    )


def template_pose(
    stamp_s: float, frame_id: str, x_px: float, y_px: float, theta_rad: float
) -> bytes:
    """A pose in an image plane: position (x, y, 0) [px], rotation theta about +z."""
    q = (math.cos(theta_rad / 2.0), 0.0, 0.0, math.sin(theta_rad / 2.0))
    return encode(
        TYPES[POSE_STAMPED](header=header(stamp_s, frame_id), pose=pose_msg((x_px, y_px, 0.0), q))
    )


def static_transform(stamp_s: float, parent: str, child: str, T: npt.NDArray[np.float64]) -> bytes:  # noqa: N803
    """A TFMessage with one transform, `child` in `parent` [m]."""
    q = quaternion_from_rotation(T[:3, :3])
    tf = TYPES["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_s, parent),
        child_frame_id=child,
        transform=TYPES["geometry_msgs/msg/Transform"](
            translation=TYPES["geometry_msgs/msg/Vector3"](
                x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])
            ),
            rotation=TYPES["geometry_msgs/msg/Quaternion"](
                x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
            ),
        ),
    )
    return encode(TYPES[TF_MESSAGE](transforms=[tf]))


# --- point clouds ---------------------------------------------------------------------------


def point_cloud(stamp_s: float, frame_id: str, columns: Mapping[str, npt.NDArray[Any]]) -> bytes:
    """A PointCloud2 (height 1) of named per-point columns, each (N,) of float32, float64 or uint32."""
    arrays = {name: np.ascontiguousarray(col).reshape(-1) for name, col in columns.items()}
    n = len(next(iter(arrays.values()))) if arrays else 0
    dtype = np.dtype([(name, a.dtype.newbyteorder("<")) for name, a in arrays.items()])
    layout = dtype.fields
    assert layout is not None  # a structured dtype always has its fields
    packed = np.empty(n, dtype=dtype)
    for name, a in arrays.items():
        packed[name] = a
    fields = [
        _POINT_FIELD(
            name=name, offset=layout[name][1], datatype=_DATATYPES[layout[name][0]], count=1
        )
        for name in arrays
    ]
    return encode(
        TYPES[POINT_CLOUD2](
            header=header(stamp_s, frame_id),
            height=1,
            width=n,
            fields=fields,
            is_bigendian=False,
            point_step=dtype.itemsize,
            row_step=dtype.itemsize * n,
            data=packed.view(np.uint8),
            is_dense=True,
        )
    )


def decode_point_cloud(data: bytes | memoryview) -> tuple[float, str, npt.NDArray[Any]]:
    """(stamp [s], frame id, structured array with one named column per field)."""
    msg = decode(data, POINT_CLOUD2)
    names = {v: k for k, v in _DATATYPES.items()}
    dtype = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [names[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    return (
        stamp_of(msg.header),
        msg.header.frame_id,
        np.frombuffer(msg.data.tobytes(), dtype=dtype, count=msg.width * msg.height),
    )


def packed_rgb(colors: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint32]:
    """RGB uint8 (N, 3) as PCL's packed 0x00RRGGBB, which Foxglove and RViz colour by."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    # uint32 shifted by a Python int stays uint32 (numpy's stubs widen it to a signed integer).
    return cast(npt.NDArray[np.uint32], (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2])


# --- JSON documents -------------------------------------------------------------------------


def json_string(value: Any) -> bytes:
    """A `std_msgs/msg/String` holding `value` as JSON (numpy arrays and scalars as lists and numbers)."""
    return encode(TYPES[STRING](data=json.dumps(value, default=_jsonable)))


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

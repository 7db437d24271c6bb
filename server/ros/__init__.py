"""ROS 2 messages without ROS: the typestore, CDR encode / decode, the robot link's messages
and the generic ones recordings add, and the wire's world and body frames.

Shared by the Zenoh driver (`server.drivers.zenoh`), `robot-sim`, the recordings
(`server.recording`) and the replay driver, so that all of them put the same bytes on the
same types. Importing it imports neither zenoh nor mujoco.
"""

from server.ros import _codec as codec
from server.ros import _frames as frames
from server.ros import _messages as messages
from server.ros._typestore import TYPES, TYPESTORE, decode, encode, header, msgdef, stamp_of

__all__ = [
    "TYPES",
    "TYPESTORE",
    "codec",
    "decode",
    "encode",
    "frames",
    "header",
    "messages",
    "msgdef",
    "stamp_of",
]

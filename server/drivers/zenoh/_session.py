"""Zenoh sessions and keys shared by the console's driver and `robot-sim`."""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

from server.config import ZenohConfig
from server.errors import DriverError


def key_for(cfg: ZenohConfig, topic: str) -> str:
    """The Zenoh key of a ROS 2 topic as zenoh-bridge-ros2dds routes it: the leading '/'
    dropped, the bridge's namespace in front (`/robot/joint_states` -> `robot/joint_states`)."""
    return "/".join(part for part in (cfg.namespace.strip("/"), topic.strip("/")) if part)


def open_session(cfg: ZenohConfig, *, connect: Sequence[str], listen: Sequence[str]) -> zenoh.Session:
    """A Zenoh session in `cfg.mode` on these endpoints, retrying lost connections quickly
    (a restarted robot is back within about a second)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                   "period_increase_factor": 2}))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join([*(f"connect {e}" for e in connect), *(f"listen {e}" for e in listen)]) or "no endpoints"
        raise DriverError(f"cannot open the Zenoh session ({cfg.mode}; {where}): {exc}".split(" at /")[0]) from None

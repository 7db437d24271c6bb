"""A remote robot over Zenoh with ROS 2 messages: the console's driver and robot-sim's side."""

from server.drivers.zenoh.driver import ZenohDriver, joint_limits_from_mjcf

__all__ = ["ZenohDriver", "joint_limits_from_mjcf"]

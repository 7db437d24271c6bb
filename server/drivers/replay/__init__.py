"""A recorded scan or grasp execution (MCAP) played back as the robot, through the live pipeline."""

from server.drivers.replay.driver import ReplayDriver

__all__ = ["ReplayDriver"]

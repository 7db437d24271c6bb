"""Cameras the console reads itself (not through a robot driver's topics)."""

from server.cameras.stream import StreamCamera, open_capture

__all__ = ["StreamCamera", "open_capture"]

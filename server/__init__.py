"""seagrasp: operator console for semi-autonomous underwater grasping."""

__version__ = "0.1.0"

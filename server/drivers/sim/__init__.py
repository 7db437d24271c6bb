"""The MuJoCo simulated robot: vehicle, ARM 5E-like arm, camera, laser, water and seafloor."""

import os

# Headless rendering unless the caller chose a backend; must precede the first mujoco import.
os.environ.setdefault("MUJOCO_GL", "egl")

from server.drivers.sim.driver import ObjectTruth, SimDriver, SimTruth  # noqa: E402

__all__ = ["ObjectTruth", "SimDriver", "SimTruth"]

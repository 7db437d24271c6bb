"""The MuJoCo simulated robot: vehicle, ARM 5E-like arm, camera, laser, water and seafloor."""

from server.drivers.sim.driver import ObjectTruth, SimDriver, SimTruth

__all__ = ["ObjectTruth", "SimDriver", "SimTruth"]

"""Settings of the MuJoCo sim driver (`[sim]` and its tables): the world around the robot and
how it renders.

`sim.realism` picks the profile. `"ideal"` is the world the method's model describes exactly
(a level 4-DOF vehicle, exact navigation, a flat floor, a pinhole camera, the laser where the
kinematic model puts it, the stripe drawn as the detector's Gaussian): every dive effect is off
whatever its keys say. `"dive"` turns every effect below on, each with its own keys (units in
their names), so a user can tune one or switch it off (its magnitude at 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

from server.settings import Settings, setting

# Scenes whose object the sim makes itself; `mesh` takes the caller's triangles (the API's
# `POST /api/sim/reset`), so a config cannot name it.
BuiltinScene = Literal["amphora", "urchin", "sea_cucumber"]
BUILTIN_SCENES: tuple[str, ...] = get_args(BuiltinScene)
SceneName = Literal["amphora", "urchin", "sea_cucumber", "mesh"]
SCENES: tuple[str, ...] = get_args(SceneName)
Realism = Literal["ideal", "dive"]
REALISMS: tuple[str, ...] = get_args(Realism)
Turbidity = Literal["clear", "coastal", "turbid"]
TURBIDITIES: tuple[str, ...] = get_args(Turbidity)


@dataclass(frozen=True)
class SimLaserConfig(Settings):
    """How the sim renders the laser's light on the scene (the laser itself is `[laser]`), and
    where the mounted laser really is (dive only)."""

    SECTION = "sim.laser"

    # Gaussian cross-profile of the light sheet: 1-sigma half-thickness at the surface [m].
    sheet_sigma_m: float = setting(0.0025, unit="m", ge=1e-5, le=0.02)
    # Peak added radiance on a white surface at 1 m, in 8-bit units before water effects.
    power: float = setting(220.0, ge=0.0, le=2000.0)
    # -- dive --
    # Mount error of the laser against the kinematic model, drawn per seed, uniform in
    # +/- these bounds about each axis of the modelled laser frame and along each axis.
    mount_error_rotation_deg: float = setting(0.5, unit="deg", ge=0.0, le=5.0)
    mount_error_offset_m: float = setting(0.002, unit="m", ge=0.0, le=0.02)
    # Speckle: multiplicative contrast (std / mean) of the stripe's light on rough surfaces.
    speckle_contrast: float = setting(0.35, ge=0.0, le=1.0)
    # Sheet half-thickness growth with range from the emitter [m per m] (beam divergence).
    sigma_growth_per_m: float = setting(0.0015, unit="m/m", ge=0.0, le=0.02)
    # Widening with incidence: sigma / max(cos(incidence), this floor).
    min_incidence_cos: float = setting(0.25, ge=0.05, le=1.0)
    # Sensor full well: light above this (8-bit units, before clipping) blooms into the
    # neighbouring pixels instead of only clipping.
    saturation_level: float = setting(235.0, ge=50.0, le=255.0)


@dataclass(frozen=True)
class WaterConfig(Settings):
    """Look of the water in the simulated camera; `enabled = false` turns every effect off."""

    SECTION = "sim.water"

    enabled: bool = True
    # Beam attenuation per channel [1/m] over the camera path (r, g, b): coastal water.
    attenuation_per_m: tuple[float, float, float] = setting(
        (0.55, 0.12, 0.09), unit="1/m", ge=0.0, le=10.0, length=3
    )
    # Colour the water veils toward with distance (backscatter), 8-bit (r, g, b).
    backscatter_rgb: tuple[float, float, float] = setting(
        (8.0, 45.0, 60.0), ge=0.0, le=255.0, length=3
    )
    # Standard deviation of additive sensor noise, 8-bit units.
    noise_sigma: float = setting(2.0, ge=0.0, le=50.0)
    # -- dive --
    # Turbidity scales attenuation and backscatter: clear 0.5x, coastal 1x, turbid 2.5x.
    turbidity: Turbidity = setting("coastal", choices=TURBIDITIES)
    # Marine snow: particles per cubic metre of water and their radius range; the lamps light
    # them faintly, the laser sheet brightly where it crosses them.
    snow_per_m3: float = setting(400.0, unit="1/m^3", ge=0.0, le=20000.0)
    snow_radius_m: tuple[float, float] = setting(
        (0.0005, 0.002), unit="m", ge=1e-5, le=0.02, length=2
    )


@dataclass(frozen=True)
class SimCameraConfig(Settings):
    """The simulated camera's optics behind its flat port (dive only). The advertised
    calibration (`/api/camera` distortion) is this lens: the console's calibration is exact."""

    SECTION = "sim.camera"

    # OpenCV k1, k2, p1, p2, k3 of the rendered lens (monotonic out to the image corners).
    distortion: tuple[float, float, float, float, float] = setting(
        (-0.15, 0.03, 0.0005, -0.0004, 0.0), length=5, finite=True
    )
    # Exposure time: motion blur from the camera's velocity over it [s] (0: none).
    exposure_s: float = setting(0.008, unit="s", ge=0.0, le=0.1)
    # The vehicle's lamps: a cone about the optical axis, with a hot spot and falloff.
    lamp_cone_deg: float = setting(70.0, unit="deg", gt=1.0, le=170.0)
    # Relative brightness of the cone's centre over its edge (1: uniform).
    lamp_hotspot_gain: float = setting(1.6, ge=1.0, le=5.0)
    # Lens vignetting: relative illumination at the image corners.
    vignetting_corner: float = setting(0.7, gt=0.0, le=1.0)


@dataclass(frozen=True)
class FloorConfig(Settings):
    """The seafloor's relief (dive only; the ideal floor is the plane z = 0)."""

    SECTION = "sim.floor"

    ripple_height_m: tuple[float, float] = setting((0.01, 0.02), unit="m", ge=0.0, le=0.2, length=2)
    ripple_wavelength_m: tuple[float, float] = setting(
        (0.10, 0.20), unit="m", gt=0.01, le=2.0, length=2
    )
    # The floor's slope, drawn per seed up to this [deg], in a random direction.
    max_slope_deg: float = setting(5.0, unit="deg", ge=0.0, le=20.0)
    stones_per_m2: float = setting(3.0, unit="1/m^2", ge=0.0, le=100.0)
    shells_per_m2: float = setting(4.0, unit="1/m^2", ge=0.0, le=100.0)
    # Green algae patches on the floor whose colour is close to the laser's.
    algae_patches_per_m2: float = setting(1.5, unit="1/m^2", ge=0.0, le=50.0)
    # The truth's heightfield: sample spacing and the side of the square it covers around the
    # start pose.
    spacing_m: float = setting(0.01, unit="m", ge=0.002, le=0.01)
    extent_m: float = setting(3.0, unit="m", ge=2.0, le=10.0)
    # MuJoCo's height field (what the camera, the DVL and the physics see), rounded to a whole
    # multiple of spacing_m: the truth samples its triangles exactly. The renderer's cost
    # grows with its triangles in view (about 1 us each on a software GL).
    hfield_spacing_m: float = setting(0.02, unit="m", ge=0.002, le=0.05)


@dataclass(frozen=True)
class VehicleDynamicsConfig(Settings):
    """The vehicle's free roll and pitch (dive only; the ideal vehicle is level). The centre of
    buoyancy sits `metacentric_height_m` above the centre of gravity, so a tilt of angle a
    meets a restoring moment m g h sin(a)."""

    SECTION = "sim.vehicle"

    metacentric_height_m: float = setting(0.05, unit="m", gt=0.0, le=1.0)
    # (roll, pitch): the water's added inertia over the rigid vehicle's and arm's own [kg m^2]
    # (armature on the tilt hinges), and the linear damping of the turn [N m s].
    roll_pitch_inertia_kg_m2: tuple[float, float] = setting(
        (8.0, 12.0), unit="kg m^2", gt=0.0, le=1000.0, length=2
    )
    roll_pitch_damping_Nms: tuple[float, float] = setting(
        (30.0, 40.0), unit="N m s", ge=0.0, le=10000.0, length=2
    )


@dataclass(frozen=True)
class CurrentConfig(Settings):
    """Water current acting on the vehicle and arm: a mean plus slowly varying noise [m/s]."""

    SECTION = "sim.current"

    mean_mps: tuple[float, float, float] = setting(
        (0.05, 0.02, 0.0), unit="m/s", ge=-2.0, le=2.0, length=3
    )
    noise_mps: float = setting(0.03, unit="m/s", ge=0.0, le=1.0)
    # Correlation time of the noise (first-order Gauss-Markov process) [s].
    noise_tau_s: float = setting(3.0, unit="s", gt=0.0)


@dataclass(frozen=True)
class StationKeepingConfig(Settings):
    """The sim's station keeping of the vehicle (a PID per controlled DOF); its gains and limits
    are the robot's (`robot.vehicle`)."""

    SECTION = "sim.station_keeping"

    enabled: bool = True


@dataclass(frozen=True)
class NavigationConfig(Settings):
    """The navigation estimate the sim reports (dive only; the ideal one is the true pose): a
    DVL-aided INS that equals the truth at reset, then drifts. Its error is white noise per
    sample, plus a velocity bias drawn per seed, plus a random walk whose standard deviation
    grows as the square root of time."""

    SECTION = "sim.navigation"

    rate_hz: float = setting(20.0, unit="Hz", gt=0.0, le=200.0)
    white_position_m: float = setting(0.005, unit="m", ge=0.0, le=1.0)
    white_angle_deg: float = setting(0.2, unit="deg", ge=0.0, le=10.0)
    # Standard deviation of the per-seed velocity bias, per horizontal axis [m/s].
    velocity_bias_mps: float = setting(0.0002, unit="m/s", ge=0.0, le=0.1)
    # Random walk: standard deviation after 60 s, horizontally (per axis) and in yaw.
    walk_position_m_per_min: float = setting(0.03, unit="m", ge=0.0, le=10.0)
    walk_yaw_deg_per_min: float = setting(0.5, unit="deg", ge=0.0, le=90.0)
    # The IMU's roll and pitch: white noise [deg].
    imu_angle_noise_deg: float = setting(0.1, unit="deg", ge=0.0, le=10.0)


@dataclass(frozen=True)
class DvlConfig(Settings):
    """The altimeter: a DVL's four beams from the robot's `dvl` site (dive; the ideal one is
    one exact vertical ray from that site). Its altitude is the vertical distance to the floor,
    averaged over the beams' footprints (relief and the object included)."""

    SECTION = "sim.dvl"

    beam_angle_deg: float = setting(25.0, unit="deg", ge=0.0, le=45.0)
    rate_hz: float = setting(5.0, unit="Hz", gt=0.0, le=50.0)
    # Noise of each beam's range (the 4-beam altitude's: about noise_m cos(beam) / 2).
    noise_m: float = setting(0.01, unit="m", ge=0.0, le=1.0)
    # Fraction of samples that are a spurious reading (0.1-2 times the true altitude).
    outlier_fraction: float = setting(0.01, ge=0.0, le=0.5)
    max_range_m: float = setting(50.0, unit="m", gt=0.0)


@dataclass(frozen=True)
class SimConfig(Settings):
    """The MuJoCo simulation of vehicle, arm, camera, laser, water and seafloor."""

    SECTION = "sim"

    scene: BuiltinScene = setting("amphora", choices=BUILTIN_SCENES)
    seed: int = 0
    realism: Realism = setting("dive", choices=REALISMS)
    timestep_s: float = setting(0.002, unit="s", ge=1e-4, le=0.01)
    # Run the physics at wall-clock speed (serve) or as fast as possible (headless tools).
    realtime: bool = True
    # Hold the vehicle exactly at its setpoint in truth (no drift, no tilt): for benchmarks of
    # the scan alone. Setpoints still move it: a console holding the vehicle by its camera
    # (`calibration.vehicle = "hovering"`) would move it by the navigation's error.
    lock_vehicle: bool = False
    # Vehicle start pose in the world (z up, yaw from +x about +z) [m, rad].
    # Each robot package sets its own, at its hover altitude.
    start_pose: tuple[float, float, float, float] = setting(
        (0.0, 0.0, 1.0, 0.0), length=4, finite=True
    )
    current: CurrentConfig = field(default_factory=CurrentConfig)
    station_keeping: StationKeepingConfig = field(default_factory=StationKeepingConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    water: WaterConfig = field(default_factory=WaterConfig)
    laser: SimLaserConfig = field(default_factory=SimLaserConfig)
    camera: SimCameraConfig = field(default_factory=SimCameraConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    vehicle: VehicleDynamicsConfig = field(default_factory=VehicleDynamicsConfig)
    dvl: DvlConfig = field(default_factory=DvlConfig)

    @property
    def dive(self) -> bool:
        """Every dive effect is on (each at its keys' magnitude)."""
        return self.realism == "dive"

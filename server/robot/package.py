"""Robot packages: everything robot-specific, as data.

A package is a folder `<name>/` (searched in the `--robot-dir` folders, then `config/robots/`)
holding the robot's description, an MJCF that MuJoCo and pinocchio both load (or a URDF plus
the MuJoCo extras it lacks, compiled by `server.robot.urdf`), and `robot.toml`: the `[robot]`
table names the roles (which joints form the arm, which sweeps the laser, the jaw, the sites,
the vehicle's controlled DOF), the postures and the numbers the console needs; any other
table of `robot.toml` overrides `config/default.toml` for this robot (its camera, its laser,
its sweep). Limits, link geometry and the jaw's reach are read from the description itself.

Precedence: `config/default.toml` < the package's `robot.toml` < `--config` < flags.
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from server.errors import ConfigError
from server.settings import Settings, setting

ROBOTS_DIR = Path(__file__).resolve().parents[2] / "config" / "robots"
PACKAGE_FILE = "robot.toml"
DEFAULT_ROBOT = "arm5e-g500"

VehicleDof = Literal["x", "y", "z", "roll", "pitch", "yaw"]
VEHICLE_DOFS: tuple[str, ...] = get_args(VehicleDof)
JawOpeningModel = Literal["hinged", "linear"]
JAW_OPENING_MODELS: tuple[str, ...] = get_args(JawOpeningModel)


@dataclass(frozen=True)
class RobotSites(Settings):
    """Names of the description's frames the console uses (MJCF sites, URDF links)."""

    SECTION = "robot.sites"

    # The camera's OpenCV optical frame (z along the view, x right, y down).
    camera: str = "camera_optical"
    # The laser: its x axis is the light plane's normal, its origin on the plane.
    laser: str = "laser"
    # H, the hand frame the grasp frame G is reached with (z: approach, y: closing).
    hand: str = "hand"
    # Where the sim applies the vehicle's thrust (body frame).
    thrusters: str = "thrusters"
    # The DVL: its beams leave from here, and its altitude is this frame's height over the
    # floor (the frame's orientation is the beams' reference: z down along their axis).
    dvl: str = "dvl"


@dataclass(frozen=True)
class RobotVehicle(Settings):
    """The vehicle's controlled DOF, the description's joints that carry them, and the gains of
    the station keeping that holds them (the sim's controller; a real robot has its own)."""

    SECTION = "robot.vehicle"

    # Controlled DOF, in the order of the lists below (world frame z up, REP 103).
    dof: tuple[VehicleDof, ...] = setting(("x", "y", "z", "yaw"), choices=VEHICLE_DOFS)
    # The description's joints giving the vehicle's pose, one per DOF.
    joints: tuple[str, ...] = ("vehicle_x", "vehicle_y", "vehicle_z", "vehicle_yaw")
    # The sim's body-frame thrust actuators, one per DOF.
    thrusters: tuple[str, ...] = ("surge", "sway", "heave", "yaw")
    kp: tuple[float, ...] = setting((), ge=0.0)
    ki: tuple[float, ...] = setting((), ge=0.0)
    kd: tuple[float, ...] = setting((), ge=0.0)
    # Thrust limit per DOF: force [N] for translations, torque [N m] for rotations.
    max_effort: tuple[float, ...] = setting((), unit="N or N m", ge=0.0)
    # The trajectory generator's speed toward a new setpoint [m/s or rad/s].
    max_speed: tuple[float, ...] = setting((), unit="m/s or rad/s", ge=0.0)

    def check(self) -> None:
        n = len(self.dof)
        if len(set(self.dof)) != n:
            self.invalid("dof", "each DOF at most once")
        for name in ("joints", "thrusters", "kp", "ki", "kd", "max_effort", "max_speed"):
            values = getattr(self, name)
            # The gains are the sim's controller's: a package for a real robot may leave them.
            if len(values) != n and (values or name in ("joints", "thrusters")):
                self.invalid(name, f"must give {n} values, one per DOF {list(self.dof)}")


@dataclass(frozen=True)
class RobotJaw(Settings):
    """How the jaw joint's value maps to an opening and its effort to a grip force."""

    SECTION = "robot.jaw"

    # The joint's value fully open and the one commanded to close (past contact) [rad or m].
    open: float = setting(0.0, unit="rad or m", finite=True)
    closed: float = setting(0.0, unit="rad or m", finite=True)
    # "hinged": two fingers hinged on the wrist, opening = gap + 2 L sin(q), with L and the gap
    # read from the fingers' box geoms; "linear": opening = opening_at_zero_m + opening_per_unit * q.
    opening: JawOpeningModel = setting("hinged", choices=JAW_OPENING_MODELS)
    opening_at_zero_m: float = setting(0.0, unit="m", ge=0.0, le=1.0)
    opening_per_unit: float = setting(0.0, unit="m per rad or m", ge=0.0, le=100.0)
    # The jaw joint's effort per newton of grip at the fingertips (the fingers' lever for a
    # hinged jaw [N m / N], 1 for a sliding one that pushes its fingers directly).
    effort_per_newton: float = setting(1.0, gt=0.0, le=10.0)


@dataclass(frozen=True)
class RobotPostures(Settings):
    """Named arm postures, joint name -> value [rad or m]; any joint left out keeps its value."""

    SECTION = "robot.postures"

    # Folded, out of the camera's view: the arm after a reset and before a scan.
    stow: Mapping[str, float] = field(default_factory=dict)
    # The sim's arm at a reset.
    start: Mapping[str, float] = field(default_factory=dict)
    # The arm during a sweep, the sweep joint excepted (it moves sweep_from -> sweep_to).
    scan: Mapping[str, float] = field(default_factory=dict)
    # q_e, the IK's preferred posture for the arm joints (jaw pointing down, joints away from
    # their limits).
    equilibrium: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RobotConfig(Settings):
    """The robot: which package, and the roles and numbers its `robot.toml` gives."""

    SECTION = "robot"

    # The package's name (`--robot`), and folders searched before config/robots (`--robot-dir`).
    name: str = DEFAULT_ROBOT
    dirs: tuple[str, ...] = ()
    # Set when the package is read: its folder and the SHA-256 of its files (recordings and
    # calibrations carry both name and hash).
    package_dir: str = ""
    package_hash: str = ""
    description: str = ""
    # The description, relative to the package: an MJCF, or a URDF plus an MJCF fragment of
    # what MuJoCo needs besides (actuators, mimic equalities, added mass).
    mjcf: str = ""
    urdf: str = ""
    mujoco_extras: str = ""
    # Roles. The arm's joints in chain order (base to wrist), without the jaw.
    arm_joints: tuple[str, ...] = ()
    # The joint that turns the jaw about its approach axis ("" if none).
    wrist_rotate_joint: str = ""
    # The joint that sweeps the laser stripe over the scene.
    sweep_joint: str = ""
    # The jaw's driven joint (fingers that mirror it are equality constraints in the MJCF).
    jaw_joint: str = ""
    # Speed limit of every arm joint and the jaw [rad/s or m/s].
    max_speed: Mapping[str, float] = field(default_factory=dict)
    sites: RobotSites = field(default_factory=RobotSites)
    vehicle: RobotVehicle = field(default_factory=RobotVehicle)
    jaw: RobotJaw = field(default_factory=RobotJaw)
    postures: RobotPostures = field(default_factory=RobotPostures)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The arm's joints then the jaw, in chain order: the keys of `/api/state` `joints`."""
        return (*self.arm_joints, self.jaw_joint)

    @property
    def description_path(self) -> Path:
        """The MJCF both MuJoCo and pinocchio load (compiled from the URDF for a URDF package)."""
        from server.robot.model import description_mjcf

        return description_mjcf(self)

    def role_of(self, joint: str) -> Literal["arm", "wrist_rotate", "jaw"]:
        """The role of one of `joint_names`."""
        if joint == self.jaw_joint:
            return "jaw"
        if joint == self.wrist_rotate_joint:
            return "wrist_rotate"
        if joint in self.arm_joints:
            return "arm"
        raise ConfigError(f"'{joint}' is not one of the robot's joints {list(self.joint_names)}")


def find_package(name: str, dirs: Sequence[str | Path] = ()) -> Path:
    """The folder of the robot package `name`: the first `<dir>/<name>/robot.toml` in `dirs`,
    then in config/robots. Raises ConfigError listing the packages found."""
    if not name or "/" in name or name.startswith("."):
        raise ConfigError(f"config key 'robot.name' = {name!r} is invalid: allowed a package name")
    roots = [*(Path(d).expanduser() for d in dirs), ROBOTS_DIR]
    for root in roots:
        if (root / name / PACKAGE_FILE).is_file():
            return (root / name).resolve()
    found = sorted({p.parent.name for root in roots for p in root.glob(f"*/{PACKAGE_FILE}")})
    where = ", ".join(str(r) for r in roots)
    raise ConfigError(
        f"config key 'robot.name' = {name!r}: no robot package of that name in {where}; "
        f"found {', '.join(found) or 'none'}"
    )


def package_hash(package_dir: Path) -> str:
    """SHA-256 over the package's files (names and bytes, in name order), as 16 hex digits."""
    digest = hashlib.sha256()
    for path in sorted(p for p in package_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(package_dir).as_posix()
        if rel.startswith(".") or "/." in rel or rel.endswith((".pyc", "~")):
            continue
        digest.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def read_package(package_dir: Path) -> dict[str, Any]:
    """The package's `robot.toml` as a config layer: its tables, with `[robot]` told where the
    package is and its hash. Raises ConfigError naming the file for bad TOML."""
    path = package_dir / PACKAGE_FILE
    try:
        with path.open("rb") as fh:
            layer = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"robot package file '{path}' is not valid TOML: {exc}") from None
    robot = layer.get("robot")
    if not isinstance(robot, dict):
        raise ConfigError(f"robot package file '{path}' has no [robot] table")
    for key in ("name", "dirs", "package_dir", "package_hash"):
        if key in robot:
            raise ConfigError(
                f"robot package file '{path}': key 'robot.{key}' is set by the console, "
                "not the package"
            )
    layer["robot"] = {
        **robot,
        "name": package_dir.name,
        "package_dir": str(package_dir),
        "package_hash": package_hash(package_dir),
    }
    return layer

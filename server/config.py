"""Console configuration: TOML files loaded into frozen, validated dataclasses.

Each subsystem owns its section's dataclass next to its code (`ServerConfig` in server/api,
`SimConfig` in server/drivers/sim, `ScanConfig` in server/tasks, ...); this module puts them
together as `Config` and loads the files. `config/default.toml` holds every default; a user file
passed with `--config` overrides any subset of it. Unknown keys and bad values raise
`ConfigError` naming the key and what is allowed. Each field's unit, range and allowed values
are in its `setting(...)` (server/settings.py); rules between fields are each class's `check()`.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, get_args, get_origin

from server.api.config import ServerConfig
from server.cameras.config import CameraConfig
from server.drivers.config import DriverConfig
from server.drivers.replay.config import ReplayConfig
from server.drivers.sim.config import SimConfig
from server.drivers.zenoh.config import ZenohConfig
from server.errors import ConfigError, InvalidInputError
from server.pipeline.grasp import GraspConfig
from server.pipeline.ik import IKConfig
from server.pipeline.laser import LaserConfig
from server.recording.config import RecordingConfig
from server.robot.model import check_robot
from server.robot.package import DEFAULT_ROBOT, RobotConfig, find_package, read_package
from server.tasks.config import CalibrationConfig, ExecutionConfig, ScanConfig

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG_PATH = CONFIG_DIR / "default.toml"

_log = logging.getLogger(__name__)


def _check(ok: bool, key: str, allowed: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"config key '{key}' = {value!r} is invalid: allowed {allowed}")


@dataclass(frozen=True)
class Config:
    """The whole console configuration."""

    server: ServerConfig = field(default_factory=ServerConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)

    def __post_init__(self) -> None:
        # A loaded package is checked against its description, with the sections that hold
        # its numbers (a bare `Config()`, with no package, is only a set of defaults).
        if self.robot.package_dir:
            check_robot_config(self)

    def replace(self, **changes: Any) -> Config:
        """A copy with dotted-path overrides, e.g. `replace(**{"camera.width": 160})`. The
        robot stays the same package (`load_config(robot=...)` picks another)."""
        nested = migrate_moved_keys(_unflatten(changes))
        robot = nested.get("robot", {})
        for key in ("name", "dirs", "package_dir", "package_hash"):
            if key in robot and robot[key] != getattr(self.robot, key):
                raise ConfigError(
                    f"config key 'robot.{key}' cannot be replaced: load the config with "
                    "load_config(robot=...) to run another robot"
                )
        return from_dict(_merge(dataclasses.asdict(self), nested))


def check_robot_config(config: Config) -> None:
    """The robot package against its description, and the sweep, the IK posture and the
    jaw's numbers against the joints' limits: ConfigError naming the first wrong key."""
    desc = check_robot(config.robot)
    sweep = desc.joints[config.robot.sweep_joint]
    for key in ("sweep_from", "sweep_to"):
        value = getattr(config.scan, key)
        if not sweep.lower <= value <= sweep.upper:
            raise ConfigError(
                f"config key 'scan.{key}' = {value!r} is outside the range of the sweep joint "
                f"'{sweep.name}', {sweep.lower:g}..{sweep.upper:g} (robot package "
                f"'{config.robot.name}')"
            )
    if abs(config.scan.sweep_to - config.scan.sweep_from) < 0.05:
        raise ConfigError(
            f"config key 'scan.sweep_to' = {config.scan.sweep_to!r} must be at least 0.05 away "
            f"from scan.sweep_from = {config.scan.sweep_from!r}"
        )
    if not config.scan.speed > 0.0:
        raise ConfigError(
            f"config key 'scan.speed' = {config.scan.speed!r} is invalid: the sweep needs a "
            "speed > 0 (the robot package's [scan] gives it)"
        )
    missing = [j for j in config.robot.arm_joints if j not in config.robot.postures.equilibrium]
    if missing:
        raise ConfigError(
            f"config key 'robot.postures.equilibrium' lacks {missing[0]!r}: the IK's posture "
            "needs every arm joint"
        )
    names = config.zenoh.joint_names
    if names and len(names) != len(config.robot.joint_names):
        raise ConfigError(
            f"config key 'zenoh.joint_names' = {list(names)!r} is invalid: allowed one name per "
            f"joint of the robot {list(config.robot.joint_names)}, or none"
        )
    # The sim's dive lens must stay monotonic out to the corners of the package's image (the
    # rendered warp has to be invertible). Imported here: the sim's optics import the config.
    from server.drivers.sim.optics import check_lens

    check_lens(config.camera, config.sim.camera.distortion)


# Keys that moved, old dotted key -> new one. The laser is the robot's, not the sim's: a real
# robot reads `[laser]`. Files and recordings (whose meta embeds the whole config) written
# before the move still load, with one deprecation line per old key.
MOVED_KEYS: dict[str, str] = {
    "sim.laser.color_rgb": "laser.color_rgb",
    "sim.laser.fan_deg": "laser.fan_deg",
    # The sweep is the robot's sweep joint's, in that joint's unit.
    "sim.navigation.position_noise_m": "sim.navigation.white_position_m",
    "scan.elbow_from": "scan.sweep_from",
    "scan.elbow_to": "scan.sweep_to",
    "scan.speed_rad_s": "scan.speed",
    # The robot's numbers are its package's.
    "execution.finger_lever_m": "robot.jaw.effort_per_newton",
    "execution.jaw_closed_rad": "robot.jaw.closed",
    "execution.holding_margin_rad": "execution.holding_margin",
    "sim.station_keeping.kp": "robot.vehicle.kp",
    "sim.station_keeping.ki": "robot.vehicle.ki",
    "sim.station_keeping.kd": "robot.vehicle.kd",
    "sim.station_keeping.max_effort": "robot.vehicle.max_effort",
    "sim.station_keeping.max_speed": "robot.vehicle.max_speed",
}

# Keys that no longer exist, old dotted key -> what replaced them: read, logged once, dropped.
# Recordings made before robot packages carry them with the ARM 5E package's own values.
RETIRED_KEYS: dict[str, str] = {
    "scan.slew": "robot.postures.scan",
    "scan.shoulder": "robot.postures.scan",
    "scan.jaw_rotate": "robot.postures.scan",
    "scan.approach_speed_rad_s": "robot.max_speed",
    "execution.arm_speed_rad_s": "execution.arm_speed_fraction of robot.max_speed",
    "ik.equilibrium_rad": "robot.postures.equilibrium",
    "zenoh.default_joint_speed_rad_s": "robot.max_speed",
    "sim.navigation.yaw_noise_rad": "sim.navigation.white_angle_deg (in degrees; dive only)",
}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return list(a) == list(b)
    return bool(a == b)


def migrate_moved_keys(data: dict[str, Any], source: str = "") -> dict[str, Any]:
    """`data` (nested dicts, any subset of the file) with the keys of `MOVED_KEYS` at their new
    place, logging one deprecation line for each old key found (`source`: where it came from).

    Both an old key and its new one with different values is a `ConfigError`.
    """
    out = data
    for old, new in MOVED_KEYS.items():
        *old_parents, old_leaf = old.split(".")
        node: Any = out
        for part in old_parents:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or old_leaf not in node:
            continue
        value = node[old_leaf]
        out = dict(out)  # and each table on the way down: the caller's dicts stay as they were
        parent = out
        for part in old_parents:
            parent[part] = dict(parent[part])
            parent = parent[part]
        del parent[old_leaf]
        *new_parents, new_leaf = new.split(".")
        target = out
        for part in new_parents:
            existing = target.get(part)
            target[part] = dict(existing) if isinstance(existing, dict) else {}
            target = target[part]
        if new_leaf in target and not _same(target[new_leaf], value):
            raise ConfigError(
                f"config key '{old}' (deprecated) = {value!r} and its new name '{new}' = "
                f"{target[new_leaf]!r} disagree: give only '{new}'"
            )
        target[new_leaf] = value
        where = f" in {source}" if source else ""
        _log.warning("config key '%s'%s is deprecated: it is now '%s'", old, where, new)
    for old, instead in RETIRED_KEYS.items():
        *parents, leaf = old.split(".")
        node = out
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf in node:
            out = _merge(out, {})  # a copy of every table: the caller's dicts stay as they were
            node = out
            for part in parents:
                node = node[part]
            del node[leaf]
            where = f" in {source}" if source else ""
            _log.warning("config key '%s'%s is no longer read: see '%s'", old, where, instead)
    return out


T = TypeVar("T", bound="DataclassInstance")


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for dotted, value in flat.items():
        node = nested
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a config section's class
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{key}' must be a table, got {value!r}")
        return _build(tp, value, key)
    if origin in (Mapping, dict):
        if not isinstance(value, dict) or not all(
            isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool)
            for k, v in value.items()
        ):
            raise ConfigError(
                f"config key '{key}' = {value!r} is invalid: allowed a table of name = number"
            )
        return {k: float(v) for k, v in value.items()}
    if origin is Literal:
        allowed = get_args(tp)
        _check(value in allowed, key, " | ".join(map(str, allowed)), value)
        return value
    if origin is tuple and len(get_args(tp)) == 2 and get_args(tp)[1] is Ellipsis:
        item = get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key '{key}' = {value!r} is invalid: allowed a list")
        return tuple(_coerce(item, v, key) for v in value)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(
                f"config key '{key}' = {value!r} is invalid: allowed a list of {len(args)} numbers"
            )
        return tuple(_coerce(a, v, key) for a, v in zip(args, value, strict=True))
    if origin in (types.UnionType, typing.Union):
        return value
    if tp is bool:
        _check(isinstance(value, bool), key, "true | false", value)
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, "an integer", value)
        return value
    if tp is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool), key, "a number", value
        )
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, "a string", value)
        return value
    return value


def _build(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"[{prefix}]" if prefix else "the top level"
        raise ConfigError(
            f"unknown config key '{prefix + '.' if prefix else ''}{unknown[0]}' in {where}: "
            f"allowed {', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(hints[k], v, f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except InvalidInputError as exc:
        # The pipeline's own settings name their fields as the code does ("IKConfig.x"): in a
        # file they are the config's keys, named as every other section's are.
        own = re.match(rf"{re.escape(cls.__name__)}\.(\w+) (.*)$", exc.message)
        if own is not None:
            raise ConfigError(f"config key '{prefix}.{own[1]}' {own[2]}") from None
        raise ConfigError(f"[{prefix}] {exc.message}") from None


def from_dict(data: dict[str, Any]) -> Config:
    """Build a validated `Config` from nested dicts (missing keys take their defaults; keys
    that moved, `MOVED_KEYS`, are read at their old place too)."""
    return _build(Config, migrate_moved_keys(data))


def load_config(
    path: str | Path | None = None,
    *,
    robot: str | None = None,
    robot_dirs: Sequence[str | Path] = (),
) -> Config:
    """Load `config/default.toml`, the robot package's `robot.toml` over it, then the user's
    TOML file at `path` over both.

    The robot is `robot` if given, else the files' `robot.name`; its package is searched in
    `robot_dirs`, then the files' `robot.dirs`, then config/robots.
    """
    data = migrate_moved_keys(_read_toml(DEFAULT_CONFIG_PATH), str(DEFAULT_CONFIG_PATH))
    user: dict[str, Any] = {}
    if path is not None:
        user = migrate_moved_keys(_read_toml(Path(path)), str(path))
    chosen = _merge(data, user).get("robot", {})
    name = robot or chosen.get("name") or DEFAULT_ROBOT
    dirs = [*map(str, robot_dirs), *chosen.get("dirs", ())]
    package = read_package(find_package(name, dirs))
    package = migrate_moved_keys(package, str(Path(package["robot"]["package_dir"]) / "robot.toml"))
    data = _merge(_merge(data, package), user)
    owned = {k: package["robot"][k] for k in ("name", "package_dir", "package_hash")}
    data["robot"] = {**data["robot"], **owned, "dirs": dirs}
    return from_dict(data)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not valid TOML: {exc}") from None

"""What the console reads from a robot package's description: the MJCF's joints (type,
limits), sites, mimic joints and bodies, and the checks of `robot.toml` against them.

Parsed with ElementTree (no MuJoCo, no pinocchio): the configuration validates a package at
start-up in milliseconds, and a package with a missing role, a joint name the model does not
have or a sweep range outside the limits is refused there with one line naming the key.
"""

from __future__ import annotations

import functools
import hashlib
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from server.errors import ConfigError

if TYPE_CHECKING:
    from server.robot.package import RobotConfig

JointType = Literal["revolute", "prismatic"]


@dataclass(frozen=True)
class DescribedJoint:
    """One 1-DOF joint of the description: its type and position limits [rad or m]."""

    name: str
    type: JointType
    lower: float
    upper: float
    body: str  # the body the joint moves


@dataclass(frozen=True)
class DescribedGeom:
    """One geom as a capsule in its body's frame: the segment a-b [m] and a radius [m] that
    bound it (a box: along its longest side, the radius its cross-section's half diagonal)."""

    body: str
    kind: str  # MuJoCo's geom type: capsule, cylinder, box, sphere, ...
    a_body_m: tuple[float, float, float]
    b_body_m: tuple[float, float, float]
    radius_m: float
    # Along the segment: the box's or cylinder's own x axis in the body frame (for fingers).
    axis_body: tuple[float, float, float]
    # MuJoCo's `size` (half sizes of a box) [m].
    size_m: tuple[float, ...] = ()


@dataclass(frozen=True)
class Description:
    """The parts of an MJCF the console checks a package against."""

    path: Path
    joints: dict[str, DescribedJoint]
    sites: frozenset[str]
    actuators: frozenset[str]
    # joint -> the joint it mirrors (MJCF joint equalities: joint1 follows joint2).
    mimics: dict[str, str]
    # joint -> (offset, multiplier) of that equality: q1 = offset + multiplier q2.
    mimic_coef: dict[str, tuple[float, float]]
    # body -> its parent body.
    parents: dict[str, str]
    # site -> the body it is on.
    site_body: dict[str, str]
    # body -> its position in the parent's frame [m] (the `pos` attribute).
    body_pos_m: dict[str, tuple[float, float, float]]
    geoms: tuple[DescribedGeom, ...]

    def subtree(self, body: str) -> tuple[str, ...]:
        """`body` and every body below it, in document order."""
        below = {body}
        for child, parent in self.parents.items():  # document order: parents come first
            if parent in below:
                below.add(child)
        return tuple(b for b in self.parents if b in below)


def _joint_type(joint: ET.Element, defaults: dict[str, str]) -> str:
    return joint.get("type") or defaults.get(joint.get("class", ""), "hinge")


@functools.cache
def read_description(path: Path) -> Description:
    """Parse an MJCF's joints, sites, actuators, mimic equalities and body tree (once per path)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f"robot description '{path}' cannot be read: {exc}") from None
    defaults = {
        d.get("class", ""): j.get("type", "")
        for d in root.iter("default")
        for j in d.findall("joint")
        if j.get("type")
    }
    joints: dict[str, DescribedJoint] = {}
    parents: dict[str, str] = {}
    body_pos: dict[str, tuple[float, float, float]] = {}
    site_body: dict[str, str] = {}
    geoms: list[DescribedGeom] = []
    geom_class_type = {
        d.get("class", ""): g.get("type", "")
        for d in root.iter("default")
        for g in d.findall("geom")
        if g.get("type")
    }

    def walk(body: ET.Element, parent: str) -> None:
        name = body.get("name", "")
        parents[name] = parent
        body_pos[name] = _vec3(body.get("pos"))
        for site in body.findall("site"):
            if site.get("name"):
                site_body[site.get("name", "")] = name
        for geom in body.findall("geom"):
            kind = geom.get("type") or geom_class_type.get(geom.get("class", ""), "sphere")
            described = _geom_capsule(name, kind, geom)
            if described is not None:
                geoms.append(described)
        for joint in body.findall("joint"):
            kind = _joint_type(joint, defaults)
            if kind not in ("hinge", "slide") or not joint.get("name"):
                continue
            span = [float(v) for v in (joint.get("range") or "").split()]
            lo, hi = span if len(span) == 2 else (float("-inf"), float("inf"))
            joints[joint.get("name", "")] = DescribedJoint(
                joint.get("name", ""), "revolute" if kind == "hinge" else "prismatic", lo, hi, name
            )
        for child in body.findall("body"):
            walk(child, name)

    for world in root.findall("worldbody"):
        for body in world.findall("body"):
            walk(body, "world")
    equalities = [
        e
        for eq in root.findall("equality")
        for e in eq.findall("joint")
        if e.get("joint1") and e.get("joint2")
    ]
    mimics = {e.get("joint1", ""): e.get("joint2", "") for e in equalities}
    mimic_coef = {}
    for e in equalities:
        coef = [float(v) for v in (e.get("polycoef") or "0 1").split()] + [0.0, 1.0]
        mimic_coef[e.get("joint1", "")] = (coef[0], coef[1])
    return Description(
        path=path,
        joints=joints,
        sites=frozenset(s.get("name", "") for s in root.iter("site") if s.get("name")),
        actuators=frozenset(
            a.get("name", "") for act in root.findall("actuator") for a in act if a.get("name")
        ),
        mimics=mimics,
        mimic_coef=mimic_coef,
        parents=parents,
        site_body=site_body,
        body_pos_m=body_pos,
        geoms=tuple(geoms),
    )


def _vec3(text: str | None) -> tuple[float, float, float]:
    v = [float(x) for x in (text or "0 0 0").split()] + [0.0, 0.0, 0.0]
    return (v[0], v[1], v[2])


def _quat_matrix(text: str | None) -> list[list[float]]:
    w, x, y, z = [float(v) for v in (text or "1 0 0 0").split()]
    n = (w * w + x * x + y * y + z * z) ** 0.5
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def _geom_capsule(body: str, kind: str, geom: ET.Element) -> DescribedGeom | None:
    """The bounding capsule of a capsule, cylinder, box or sphere geom; None for others
    (planes, meshes, height fields: no link shape the console bounds)."""
    size = [float(v) for v in (geom.get("size") or "").split()]
    fromto = [float(v) for v in (geom.get("fromto") or "").split()]
    if kind in ("capsule", "cylinder") and len(fromto) == 6 and size:
        a, b = (fromto[0], fromto[1], fromto[2]), (fromto[3], fromto[4], fromto[5])
        d = [b[i] - a[i] for i in range(3)]
        n = max(sum(v * v for v in d) ** 0.5, 1e-12)
        return DescribedGeom(body, kind, a, b, size[0], (d[0] / n, d[1] / n, d[2] / n), tuple(size))
    pos = _vec3(geom.get("pos"))
    R = _quat_matrix(geom.get("quat"))
    if kind in ("capsule", "cylinder") and len(size) >= 2:
        radius, half, axis = size[0], size[1], 2
    elif kind == "box" and len(size) == 3:
        axis = max(range(3), key=lambda i: size[i])
        half = size[axis]
        radius = sum(size[i] ** 2 for i in range(3) if i != axis) ** 0.5
    elif kind == "sphere" and size:
        radius, half, axis = size[0], 0.0, 0
    else:
        return None
    u = (R[0][axis], R[1][axis], R[2][axis])
    a = (pos[0] - half * u[0], pos[1] - half * u[1], pos[2] - half * u[2])
    b = (pos[0] + half * u[0], pos[1] + half * u[1], pos[2] + half * u[2])
    x = (R[0][0], R[1][0], R[2][0])
    return DescribedGeom(body, kind, a, b, radius, x if kind == "box" else u, tuple(size))


def _compiled_dir() -> Path:
    return Path(tempfile.gettempdir()) / "seagrasp-robots"


def description_mjcf(robot: RobotConfig) -> Path:
    """The MJCF of the robot's package: its own, or the one compiled from its URDF (cached by
    the hash of the package, so a changed URDF is compiled again)."""
    if not robot.package_dir:
        raise ConfigError("no robot package is loaded (load the config with load_config)")
    root = Path(robot.package_dir)
    if robot.mjcf:
        return root / robot.mjcf
    if not robot.urdf:
        raise ConfigError(
            f"robot package '{robot.name}': robot.mjcf or robot.urdf must name its description"
        )
    key = hashlib.sha256(f"{root}\0{robot.package_hash}".encode()).hexdigest()[:16]
    out = _compiled_dir() / f"{robot.name}-{key}" / "robot.xml"
    if not out.is_file():
        from server.robot.urdf import compile_urdf

        out.parent.mkdir(parents=True, exist_ok=True)
        extras = root / robot.mujoco_extras if robot.mujoco_extras else None
        sites = (
            robot.sites.camera,
            robot.sites.laser,
            robot.sites.hand,
            robot.sites.thrusters,
            robot.sites.dvl,
        )
        compile_urdf(root / robot.urdf, extras, out, sites=sites)
    return out


def check_robot(robot: RobotConfig) -> Description:
    """Check the package's roles and numbers against its description; one ConfigError line
    naming the first key that is wrong."""
    where = f"robot package '{robot.name}' ({Path(robot.package_dir) / 'robot.toml'})"

    def bad(key: str, why: str) -> ConfigError:
        return ConfigError(f"{where}: key 'robot.{key}' {why}")

    for key in ("arm_joints", "sweep_joint", "jaw_joint"):
        if not getattr(robot, key):
            raise bad(key, "is missing: the package must name it")
    if not robot.mjcf and not robot.urdf:
        raise bad("mjcf", "is missing: the package must name its MJCF (or robot.urdf)")
    desc = read_description(robot.description_path)
    known = ", ".join(desc.joints)

    def joint(key: str, name: str) -> DescribedJoint:
        if name not in desc.joints:
            raise bad(key, f"= {name!r} is not a joint of {desc.path.name} (joints: {known})")
        return desc.joints[name]

    for name in robot.arm_joints:
        joint("arm_joints", name)
    if len(set(robot.joint_names)) != len(robot.joint_names):
        raise bad("arm_joints", "names a joint twice (or the jaw joint among the arm's)")
    joint("jaw_joint", robot.jaw_joint)
    if robot.sweep_joint not in robot.arm_joints:
        raise bad("sweep_joint", f"= {robot.sweep_joint!r} is not one of robot.arm_joints")
    if robot.wrist_rotate_joint and robot.wrist_rotate_joint not in robot.arm_joints:
        raise bad(
            "wrist_rotate_joint", f"= {robot.wrist_rotate_joint!r} is not one of robot.arm_joints"
        )
    for name in robot.vehicle.joints:
        joint("vehicle.joints", name)
    for role in ("camera", "laser", "hand", "thrusters", "dvl"):
        site = getattr(robot.sites, role)
        if site not in desc.sites:
            raise bad(f"sites.{role}", f"= {site!r} is not a site of {desc.path.name}")
    for name in robot.vehicle.thrusters:
        if name not in desc.actuators:
            raise bad("vehicle.thrusters", f"= {name!r} is not an actuator of {desc.path.name}")
    for name in robot.joint_names:
        if name not in desc.actuators:
            raise bad("arm_joints", f"{name!r} has no actuator of that name in {desc.path.name}")
        speed = robot.max_speed.get(name)
        if not isinstance(speed, int | float) or not speed > 0:
            raise bad(f"max_speed.{name}", f"= {speed!r}: every joint needs a speed limit > 0")
    for posture in ("stow", "start", "scan", "equilibrium"):
        for name, value in getattr(robot.postures, posture).items():
            j = joint(f"postures.{posture}", name)
            if not (isinstance(value, int | float) and j.lower <= value <= j.upper):
                raise bad(
                    f"postures.{posture}.{name}",
                    f"= {value!r} is outside the joint's range {j.lower:g}..{j.upper:g}",
                )
    jaw = desc.joints[robot.jaw_joint]
    for key in ("open", "closed"):
        value = getattr(robot.jaw, key)
        if not jaw.lower <= value <= jaw.upper:
            raise bad(
                f"jaw.{key}", f"= {value!r} is outside the jaw's range {jaw.lower:g}..{jaw.upper:g}"
            )
    if not robot.jaw.open > robot.jaw.closed:
        raise bad("jaw.open", "must be more than robot.jaw.closed")
    return desc

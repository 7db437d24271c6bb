"""Builds the simulated world: the robot MJCF plus seafloor, lights and one object, from a seed.

The robot comes from its package's description (`config.robot.description_path`) unchanged
(pinocchio reads the same file); this module adds what is scene-specific through
`mujoco.MjSpec`, so the same seed and scene always compile to the same model. It also adds
the camera the renderer draws from (`SIM_CAMERA`), at the robot's camera site: a package
needs no MuJoCo camera of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.sim import assets
from server.drivers.sim import floor as seafloor
from server.drivers.sim.floor import FloorTruth, flat_floor
from server.drivers.sim.optics import render_camera
from server.drivers.sim.render import SIM_CAMERA
from server.errors import ConfigError

# Side of the square floor patch one texture tile covers [m] (about 1.2 mm per texel).
FLOOR_TILE_M = 2.5
FLOOR_TEXTURE_PX = 2048
# The dive's height field is centred on a multiple of this many texels (a power of two: the
# mipmap levels up to 32 texels across average the same blocks as on the plane).
FLOOR_ALIGN_TEXELS = 32
# Where objects are laid, relative to the floor point under the camera at the start pose [m].
OBJECT_OFFSET_M = (0.05, -0.07)
OBJECT_JITTER_M = 0.04
OBJECT_NAME = "object"
# Dive: the object starts this far above the relief under it and settles onto it; no stone
# or shell lies within this margin of its footprint [m].
OBJECT_DROP_M = 0.003
OBJECT_CLEAR_M = 0.03
# Fraction of an object's closed volume that is material: an amphora is a ceramic shell whose
# inside floods, so it weighs its shell (about 6 kg for this size, not the 15 kg of a solid
# one) and is buoyed by the shell's volume only. Others are solid.
MATERIAL_FRACTION = {"amphora": 0.4}
# The dive's vehicle also pitches then rolls: hinges after the vehicle body's own joints, so
# that its orientation is Rz(yaw) Ry(pitch) Rx(roll) (REP 103).
VEHICLE_PITCH_JOINT = "seagrasp_vehicle_pitch"
VEHICLE_ROLL_JOINT = "seagrasp_vehicle_roll"
# The laser's mount error's own random stream: np.random.default_rng([seed, LASER_MOUNT_STREAM]).
LASER_MOUNT_STREAM = 0x1A5E3


class MountError(NamedTuple):
    """The true laser frame in the modelled one (the package's site): extrinsic x-y-z Euler
    angles [deg] and a translation in the modelled laser frame (x: the plane's normal) [m]."""

    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BuiltScene:
    """A compiled scene and what was put in it (object asset and its initial pose, the
    laser's mount error: zero but under dive)."""

    model: mujoco.MjModel
    asset: assets.ObjectAsset
    floor: FloorTruth
    object_pos_world: npt.NDArray[np.float64]  # (3,) initial position of the object frame [m]
    object_yaw_rad: float
    laser_mount_error: MountError = MountError()


def _vec(values: npt.ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _robot_model(config: Config) -> mujoco.MjModel:
    """The robot's description compiled alone (for what its spec leaves implicit)."""
    return mujoco.MjModel.from_xml_path(str(config.robot.description_path))


def _add_camera(spec: mujoco.MjSpec, robot: mujoco.MjModel, site: str, fovy_deg: float) -> None:
    """Add `SIM_CAMERA` at the camera site: in the site's body, at its pose turned by pi about
    x (the OpenCV optical frame looks along +z with y down, a MuJoCo camera along -z with y up).
    The pose is the compiled one, relative to the body, whatever way the MJCF wrote it."""
    i = robot.site(site).id
    body = robot.body(int(robot.site_bodyid[i])).name
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, robot.site_quat[i], np.array([0.0, 1.0, 0.0, 0.0]))
    spec.body(body).add_camera(
        name=SIM_CAMERA, pos=_vec(robot.site_pos[i]), quat=_vec(quat), fovy=fovy_deg
    )


def _robot_spec(config: Config) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(config.robot.description_path))
    # The camera the GL pass renders: the config's pinhole (ideal), or under dive the wider
    # one the lens's warp needs (`server.drivers.sim.optics.render_camera`).
    view = render_camera(config)
    spec.option.timestep = config.sim.timestep_s
    spec.visual.global_.offwidth = max(view.width, 640)
    spec.visual.global_.offheight = max(view.height, 480)
    # Multisampling and shadow maps cost more than everything else on a software GL; the water
    # effect washes fine detail out anyway.
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.75, 0.75, 0.75]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 50.0
    _add_camera(spec, _robot_model(config), config.robot.sites.camera, view.fovy_deg)
    return spec


def vehicle_body(robot: mujoco.MjModel, config: Config) -> int:
    """The id in `robot` of the vehicle's body: the one its thrust acts on (the body of the
    `thrusters` site), which carries the vehicle's joints, camera and DVL."""
    return int(robot.site_bodyid[robot.site(config.robot.sites.thrusters).id])


def _add_vehicle_tilt(spec: mujoco.MjSpec, robot: mujoco.MjModel, config: Config) -> None:
    """Free the vehicle's pitch and roll (dive): a hinge about the body's y axis, then one
    about its x axis, after the body's own joints, at its origin. Their armature is the
    water's added inertia over the rigid body's own [kg m^2], their damping linear [N m s]
    (`sim.vehicle`); the driver applies the restoring moment. A tilt the vehicle controls (in
    `robot.vehicle.dof`) has its own joint already."""
    body = spec.body(robot.body(vehicle_body(robot, config)).name)
    v = config.sim.vehicle
    hinges = (
        ("pitch", VEHICLE_PITCH_JOINT, [0.0, 1.0, 0.0], 1),
        ("roll", VEHICLE_ROLL_JOINT, [1.0, 0.0, 0.0], 0),
    )
    for dof, name, axis, i in hinges:
        if dof in config.robot.vehicle.dof:
            continue
        body.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=axis,
            armature=float(v.roll_pitch_inertia_kg_m2[i]),
            damping=float(v.roll_pitch_damping_Nms[i]),
        )


def laser_mount_error(config: Config, seed: int) -> MountError:
    """The laser's mount error for `seed`: uniform in +/- `sim.laser.mount_error_rotation_deg`
    about each axis and +/- `mount_error_offset_m` along each (dive; zero under ideal). Six
    uniforms are drawn whatever the bounds, so a bound at 0 leaves the other's draws alone."""
    if not config.sim.dive:
        return MountError()
    u = np.random.default_rng([seed, LASER_MOUNT_STREAM]).uniform(-1.0, 1.0, size=6)
    laser = config.sim.laser
    rot = u[:3] * laser.mount_error_rotation_deg
    off = u[3:] * laser.mount_error_offset_m
    return MountError(
        (float(rot[0]), float(rot[1]), float(rot[2])),
        (float(off[0]), float(off[1]), float(off[2])),
    )


def mount_error_transform(error: MountError) -> npt.NDArray[np.float64]:
    """4x4 pose of the true laser frame in the modelled one: R = Rz(c) Ry(b) Rx(a) for the
    extrinsic x-y-z angles (a, b, c), then the offset in the modelled frame."""
    a, b, c = np.radians(error.rotation_deg)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx
    T[:3, 3] = error.offset_m
    return T


def _mount_laser(spec: mujoco.MjSpec, robot: mujoco.MjModel, site: str, error: MountError) -> None:
    """Move the laser site of `spec` to where the mount error puts the true laser: its
    compiled pose in its body composed with `mount_error_transform(error)`. Only the sim's
    model moves; the package's description (pinocchio's, the console's) keeps the modelled
    one."""
    i = robot.site(site).id
    T_body_site = np.eye(4)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, robot.site_quat[i])
    T_body_site[:3, :3] = rot.reshape(3, 3)
    T_body_site[:3, 3] = robot.site_pos[i]
    T = T_body_site @ mount_error_transform(error)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
    s = spec.site(site)
    if s.frame is not None:
        # Posed in its frame, not in the body the compiled pose is relative to.
        raise ConfigError(
            f"robot package: the laser site '{site}' sits in a <frame>; put it in its body "
            "directly for the sim's mount error"
        )
    s.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    s.pos = _vec(T[:3, 3])
    s.quat = _vec(quat)


def start_vehicle_qpos(config: Config) -> dict[str, float]:
    """The vehicle joints' values at `sim.start_pose` (x, y, z, yaw; any other controlled DOF,
    roll or pitch, at 0), by joint name."""
    x, y, z, yaw = config.sim.start_pose
    pose = {"x": x, "y": y, "z": z, "yaw": yaw}
    vehicle = config.robot.vehicle
    return {
        j: float(pose.get(dof, 0.0)) for dof, j in zip(vehicle.dof, vehicle.joints, strict=True)
    }


def camera_floor_point(config: Config) -> tuple[float, float]:
    """World (x, y) of the floor under the camera at the start pose, the arm in its start
    posture (for object placement)."""
    model = _robot_model(config)
    data = mujoco.MjData(model)
    for name, value in (start_vehicle_qpos(config) | dict(config.robot.postures.start)).items():
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(model, data)
    x, y, _ = data.site_xpos[model.site(config.robot.sites.camera).id]
    return float(x), float(y)


def _dive_floor_texture(
    config: Config, seed: int, tex_rgb: npt.NDArray[np.uint8]
) -> npt.NDArray[np.uint8]:
    """The dive's floor texture: the ideal one with algae patches, shifted so that the height
    field (centred under the camera) shows it where the ideal plane does."""
    period_m = seafloor.texture_period_m(1.0 / FLOOR_TILE_M)
    algae = assets.add_algae_patches(
        tex_rgb, seed, config.sim.floor.algae_patches_per_m2, period_m, config.laser.color_rgb
    )
    return seafloor.align_texture(algae, _dive_floor_centre(config), period_m)


def _dive_floor_centre(config: Config) -> tuple[float, float]:
    """World (x, y) of the dive's height field's centre [m]: the floor point under the camera
    at the start pose, snapped to a grid of `FLOOR_ALIGN_TEXELS` texels of the floor texture,
    so that the shifted texture and its mipmaps are the ideal plane's exactly."""
    step_m = seafloor.texture_period_m(1.0 / FLOOR_TILE_M) / FLOOR_TEXTURE_PX * FLOOR_ALIGN_TEXELS
    x, y = camera_floor_point(config)
    return round(x / step_m) * step_m, round(y / step_m) * step_m


def _lay_dive_floor(
    spec: mujoco.MjSpec,
    config: Config,
    seed: int,
    centre_xy: tuple[float, float],
    asset: assets.ObjectAsset,
    pos: npt.NDArray[np.float64],
    yaw: float,
) -> FloorTruth:
    """Add the dive's height field "floor" to `spec` and set the object's initial height
    `pos[2]` so that its lowest collision vertex is `OBJECT_DROP_M` above the relief."""
    vertices = np.concatenate([piece.vertices for piece in asset.collision])
    c, s = math.cos(yaw), math.sin(yaw)
    xy = pos[:2] + vertices[:, :2] @ np.array([[c, s], [-s, c]])
    radius = float(np.hypot(vertices[:, 0], vertices[:, 1]).max())
    keep_clear = [seafloor.KeepClear(float(pos[0]), float(pos[1]), radius + OBJECT_CLEAR_M)]
    relief = seafloor.dive_floor(config.sim.floor, seed, centre_xy, keep_clear)
    seafloor.add_floor_hfield(spec, relief, "seafloor")
    pos[2] = seafloor.resting_height(relief, xy, vertices[:, 2]) + OBJECT_DROP_M
    return relief.resampled(seafloor.hfield_factor(config.sim.floor))


def build_scene(
    config: Config, seed: int, scene: str, mesh: assets.ObjectAsset | None = None
) -> BuiltScene:
    """Compile the world for `scene` (one of `SCENES`), deterministic from `seed`; scene
    "mesh" lays the caller's object `mesh`. `config.sim.realism` picks the profile."""
    rng = np.random.default_rng(seed)
    spec = _robot_spec(config)
    if config.sim.dive:
        _add_vehicle_tilt(spec, _robot_model(config), config)
    mount = laser_mount_error(config, seed)
    if mount != MountError():
        _mount_laser(spec, _robot_model(config), config.robot.sites.laser, mount)

    tex_rgb = assets.floor_texture(seed, FLOOR_TEXTURE_PX)
    if config.sim.dive:
        tex_rgb = _dive_floor_texture(config, seed, tex_rgb)
    tex = spec.add_texture(
        name="seafloor",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=tex_rgb.shape[1],
        height=tex_rgb.shape[0],
        nchannel=3,
    )
    tex.data = np.ascontiguousarray(tex_rgb).tobytes()
    floor_mat = spec.add_material(
        name="seafloor",
        texuniform=True,
        texrepeat=[1.0 / FLOOR_TILE_M, 1.0 / FLOOR_TILE_M],
        specular=0.05,
        shininess=0.1,
        reflectance=0.0,
    )
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "seafloor"
    if not config.sim.dive:
        spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[10, 10, 0.1],
            material="seafloor",
            friction=[1.0, 0.01, 0.001],
            condim=3,
        )

    asset = mesh if scene == "mesh" and mesh is not None else assets.make_object(scene, seed)
    fx, fy = camera_floor_point(config)
    jitter = rng.uniform(-OBJECT_JITTER_M, OBJECT_JITTER_M, size=2)
    pos = np.array([fx + OBJECT_OFFSET_M[0] + jitter[0], fy + OBJECT_OFFSET_M[1] + jitter[1], 0.0])
    yaw = float(rng.uniform(-0.35, 0.35))
    if config.sim.dive:
        # The relief, with no stone or shell where the object lies; the object just above it.
        floor = _lay_dive_floor(spec, config, seed, _dive_floor_centre(config), asset, pos, yaw)
    else:
        floor = flat_floor((fx, fy), config.sim.floor.extent_m, config.sim.floor.spacing_m)
        # The lowest collision point on the plane z = 0 (a caller's mesh has its origin
        # anywhere; the built-in objects have it there already: 0.0 - 0.0 = +0.0).
        pos[2] = 0.0 - min(float(p.vertices[:, 2].min()) for p in asset.collision)
    body = spec.worldbody.add_body(
        name=OBJECT_NAME, pos=_vec(pos), quat=[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    )
    body.add_freejoint(name="object_free")
    spec.add_material(name=f"{asset.name}_mat", rgba=list(asset.rgba), specular=0.2, shininess=0.3)
    vis = spec.add_mesh(name=f"{asset.name}_visual")
    vis.uservert = _vec(asset.visual.vertices)
    vis.userface = [int(i) for i in asset.visual.faces.ravel()]
    body.add_geom(
        name=f"{asset.name}_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=f"{asset.name}_visual",
        material=f"{asset.name}_mat",
        contype=0,
        conaffinity=0,
        group=0,
        density=0.0,
        mass=0.0,
    )
    for i, piece in enumerate(asset.collision):
        piece_mesh = spec.add_mesh(name=f"{asset.name}_col{i}")
        piece_mesh.uservert = _vec(piece.vertices)
        piece_mesh.userface = [int(k) for k in piece.faces.ravel()]
        body.add_geom(
            name=f"{asset.name}_col{i}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"{asset.name}_col{i}",
            group=3,
            rgba=[0.5, 0.5, 0.5, 0.0],
            density=asset.density_kg_m3 * MATERIAL_FRACTION.get(asset.name, 1.0),
            friction=[1.2, 0.02, 0.002],
            condim=4,
        )
    # MuJoCo's fluid model gives drag but no buoyancy, so buoyancy enters as gravity
    # compensation: the robot is trimmed neutral (as a real vehicle and arm are, with foam) and
    # an object is pushed up by the weight of the water it displaces.
    for b in spec.bodies:
        if b.name not in ("world", OBJECT_NAME):
            b.gravcomp = 1.0
    body.gravcomp = float(spec.option.density / asset.density_kg_m3)
    model = seafloor.compile_with_plane_statistics(spec) if config.sim.dive else spec.compile()
    return BuiltScene(
        model=model,
        asset=asset,
        floor=floor,
        object_pos_world=pos,
        object_yaw_rad=yaw,
        laser_mount_error=mount,
    )

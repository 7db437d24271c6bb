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

import mujoco
import numpy as np
import numpy.typing as npt

from server.config import Config
from server.drivers.sim import assets
from server.drivers.sim.floor import FloorTruth, flat_floor
from server.drivers.sim.render import SIM_CAMERA

# Side of the square floor patch one texture tile covers [m] (about 1.2 mm per texel).
FLOOR_TILE_M = 2.5
FLOOR_TEXTURE_PX = 2048
# Where objects are laid, relative to the floor point under the camera at the start pose [m].
OBJECT_OFFSET_M = (0.05, -0.07)
OBJECT_JITTER_M = 0.04
OBJECT_NAME = "object"
# Fraction of an object's closed volume that is material: an amphora is a ceramic shell whose
# inside floods, so it weighs its shell (about 6 kg for this size, not the 15 kg of a solid
# one) and is buoyed by the shell's volume only. Others are solid.
MATERIAL_FRACTION = {"amphora": 0.4}


@dataclass(frozen=True)
class BuiltScene:
    """A compiled scene and what was put in it (object asset and its initial pose)."""

    model: mujoco.MjModel
    asset: assets.ObjectAsset
    floor: FloorTruth
    object_pos_world: npt.NDArray[np.float64]  # (3,) initial position of the object frame [m]
    object_yaw_rad: float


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
    cam = config.camera
    spec.option.timestep = config.sim.timestep_s
    spec.visual.global_.offwidth = max(cam.width, 640)
    spec.visual.global_.offheight = max(cam.height, 480)
    # Multisampling and shadow maps cost more than everything else on a software GL; the water
    # effect washes fine detail out anyway.
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.75, 0.75, 0.75]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 50.0
    _add_camera(spec, _robot_model(config), config.robot.sites.camera, cam.fovy_deg)
    return spec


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


def build_scene(
    config: Config, seed: int, scene: str, mesh: assets.ObjectAsset | None = None
) -> BuiltScene:
    """Compile the world for `scene` (one of `SCENES`), deterministic from `seed`; scene
    "mesh" lays the caller's object `mesh`. `config.sim.realism` picks the profile."""
    rng = np.random.default_rng(seed)
    spec = _robot_spec(config)

    tex_rgb = assets.floor_texture(seed, FLOOR_TEXTURE_PX)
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
    model = spec.compile()
    floor = flat_floor((fx, fy), config.sim.floor.extent_m, config.sim.floor.spacing_m)
    return BuiltScene(
        model=model, asset=asset, floor=floor, object_pos_world=pos, object_yaw_rad=yaw
    )

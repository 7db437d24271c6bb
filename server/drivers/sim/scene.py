"""Builds the simulated world: the robot MJCF plus seafloor, lights and one object, from a seed.

The robot comes from `config/robot.xml` unchanged (pinocchio reads the same file); this module
adds what is scene-specific through `mujoco.MjSpec`, so the same seed and scene always compile
to the same model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from server.config import CONFIG_DIR, Config
from server.drivers.sim import assets

ROBOT_MJCF_PATH = CONFIG_DIR / "robot.xml"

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
    object_pos_world: npt.NDArray[np.float64]  # (3,) initial position of the object frame [m]
    object_yaw_rad: float


def _vec(values: npt.ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _robot_spec(config: Config) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(ROBOT_MJCF_PATH))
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
    spec.camera("down").fovy = cam.fovy_deg
    return spec


def camera_floor_point(config: Config) -> tuple[float, float]:
    """World (x, y) of the floor under the camera at the start pose (for object placement)."""
    model = mujoco.MjModel.from_xml_path(str(ROBOT_MJCF_PATH))
    cam_pos = model.cam_pos[model.camera("down").id]
    x, y, _, yaw = config.sim.start_pose
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * cam_pos[0] - s * cam_pos[1], y + s * cam_pos[0] + c * cam_pos[1]


def build_scene(config: Config, seed: int, scene: str) -> BuiltScene:
    """Compile the world for `scene` ("amphora" | "urchin"), deterministic from `seed`."""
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

    asset = assets.make_object(scene, seed)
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
        mesh = spec.add_mesh(name=f"{asset.name}_col{i}")
        mesh.uservert = _vec(piece.vertices)
        mesh.userface = [int(k) for k in piece.faces.ravel()]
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
    return BuiltScene(model=model, asset=asset, object_pos_world=pos, object_yaw_rad=yaw)

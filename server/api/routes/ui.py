"""`GET /api/ui`: what the operator page needs to set itself up (3D viewer address, defaults,
the sweep joint and its default range, the camera's mount on the vehicle, the sim's scenes).
The robot itself (its joints, types and limits) is `GET /api/robot`."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from server.api.deps import ConsoleDep
from server.api.viser_proxy import PREFIX as VISER_PREFIX
from server.console import JOINT_UNIT, MAX_JOG_M, MAX_JOG_RAD, Console
from server.drivers.base import SimControl
from server.drivers.sim.config import BUILTIN_SCENES

router = APIRouter(prefix="/ui", tags=["ui"])


class Viewer(BaseModel):
    url: str = Field(
        description="The 3D view on the console's own port, behind its token (same origin as "
        "the page, which embeds it)"
    )
    host: str = Field(
        description="Where viser itself listens (loopback: it has no auth of its own)"
    )
    port: int


class SimScenes(BaseModel):
    """What `POST /api/sim/reset` takes, and the scene the sim runs now."""

    scenes: list[str]
    scene: str
    seed: int


class UISettings(BaseModel):
    viewer: Viewer
    scan_speed_rad_s: float = Field(
        description="The sweep's default speed, in the sweep joint's unit per s (rad/s for a "
        "revolute joint; the same as scan_speed)"
    )
    scan_speed: float = Field(description="The sweep's default speed [sweep_unit per s]")
    sweep_joint: str = Field(description="The joint the sweep moves (robot.sweep_joint)")
    sweep_unit: str = Field(description="Its unit: rad (revolute) or m (prismatic)")
    sweep_from: float = Field(description="The sweep's default start [sweep_unit]")
    sweep_to: float = Field(description="The sweep's default end [sweep_unit]")
    slab_width_m: float = Field(description="The grasp slab's default thickness [m]")
    max_jog_rad: float = Field(description="Largest jog step of a revolute joint [rad]")
    max_jog_m: float = Field(description="Largest jog step of a prismatic joint [m]")
    joints: list[str] = Field(description="The robot's joints, in chain order (GET /api/robot)")
    T_vehicle_camera: list[list[float]] = Field(
        description="The camera's OpenCV optical frame in the vehicle frame (4x4, m)"
    )
    sim: SimScenes | None = Field(None, description="The sim's scenes (null with any other driver)")


@router.get("")
def ui_settings(request: Request, console: ConsoleDep) -> UISettings:
    viewer = request.app.state.viewer
    cfg, robot = console.config, console.robot
    sweep = console.description.joints[robot.sweep_joint]
    return UISettings(
        viewer=Viewer(url=VISER_PREFIX + "/", host=viewer.host, port=viewer.port),
        scan_speed_rad_s=cfg.scan.speed,
        scan_speed=cfg.scan.speed,
        sweep_joint=robot.sweep_joint,
        sweep_unit=JOINT_UNIT[sweep.type],
        sweep_from=cfg.scan.sweep_from,
        sweep_to=cfg.scan.sweep_to,
        slab_width_m=cfg.grasp.slab_width_m,
        max_jog_rad=MAX_JOG_RAD,
        max_jog_m=MAX_JOG_M,
        joints=list(robot.joint_names),
        T_vehicle_camera=console.T_vehicle_camera.tolist(),
        sim=_sim_scenes(console),
    )


def _sim_scenes(console: Console) -> SimScenes | None:
    driver = console.driver
    if not isinstance(driver, SimControl):
        return None
    # The sim driver keeps the scene it last built (`reset` changes it).
    return SimScenes(scenes=list(BUILTIN_SCENES), scene=str(driver.scene), seed=int(driver.seed))

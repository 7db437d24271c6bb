"""`/api/sim/*`: controls only the simulated robot has (reset, truth, pushes, station keeping).

With any other driver these routes answer 404 saying so. Each blocking driver call runs in
FastAPI's thread pool (plain `def` handlers), off the event loop.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.api.deps import CONTROL, ClientDep, ConsoleDep, SimDep
from server.api.models import SimDisturb, SimReset, StationKeeping
from server.errors import NotFoundError

router = APIRouter(prefix="/sim", tags=["sim"])


@router.post("/reset", dependencies=[CONTROL])
def reset(body: SimReset, sim: SimDep, console: ConsoleDep, client: ClientDep) -> SimReset:
    """Rebuild the scene from `seed`: the same seed and scene give the same frames. The robot
    starts over, holding still, and the console is `idle` again (409 while a scan or an
    execution runs, or while stopped); plans made before it can no longer be approved."""
    console.reset_scene(sim.reset, body.seed, body.scene, client)
    return body


@router.get("/truth")
def truth(sim: SimDep) -> JSONResponse:
    """The true vehicle pose, floor height and object meshes (world frame, m): tests only."""
    # Straight to JSON: the meshes are large and already plain lists.
    return JSONResponse(sim.truth().as_dict())


@router.get("/truth/scans/{scan_id}")
def scan_truth(scan_id: str, sim: SimDep, console: ConsoleDep) -> JSONResponse:
    """The true camera pose (`T_world_camera`, OpenCV optical frame) and vehicle pose, with the
    navigation estimate, at the scan's first frame: the scan's cloud and plans live in the
    navigation's world, so figures against the truth map them through this pose. Tests
    only. 404 for a scan from before the latest reset, or one that has no first frame yet."""
    record = console.scans.get(scan_id)
    if record.started_robot_s is None:
        raise NotFoundError(f"scan '{scan_id}' has no first frame yet")
    if record.created_utc < sim.reset_utc:
        raise NotFoundError(
            f"scan '{scan_id}' was made before the sim's latest reset ({sim.reset_utc}): its "
            "world is gone"
        )
    return JSONResponse(sim.frame_truth(record.started_robot_s).as_dict() | {"scan_id": scan_id})


@router.post("/disturb", dependencies=[CONTROL])
def disturb(body: SimDisturb, sim: SimDep) -> SimDisturb:
    """Push the vehicle with a world-frame force [N] and a yaw torque [N m] for `duration_s`."""
    sim.disturb(body.force_N, body.torque_z_Nm, body.duration_s)
    return body


@router.post("/station_keeping", dependencies=[CONTROL])
def station_keeping(body: StationKeeping, sim: SimDep) -> StationKeeping:
    """Turn the vehicle's station-keeping controller on or off."""
    sim.set_station_keeping(body.enabled)
    return body

"""`/api/sim/*`: controls only the simulated robot has (reset, truth, pushes, station keeping).

With any other driver these routes answer 404 saying so. Each blocking driver call runs in
FastAPI's thread pool (plain `def` handlers), off the event loop.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.api.deps import CONTROL, ClientDep, ConsoleDep, SimDep
from server.api.models import SimDisturb, SimReset, StationKeeping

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

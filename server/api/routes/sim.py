"""`/api/sim/*`: controls only the simulated robot has (reset, truth, pushes, station keeping).

With any other driver these routes answer 404 saying so. Each blocking driver call runs in
FastAPI's thread pool (plain `def` handlers), off the event loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.api.body_limit import limited_body_route
from server.api.deps import CONTROL, ClientDep, ConsoleDep, SimDep
from server.api.models import SimDisturb, SimReset, SimResetDone, StationKeeping
from server.console import Console
from server.errors import InvalidInputError, NotFoundError

if TYPE_CHECKING:
    from server.drivers.sim.assets import ObjectAsset

# The largest body a sim route takes: a mesh of up to 100,000 faces, as JSON [bytes].
MAX_BODY_BYTES = 4 * 2**20
# Under the data dir: convex decompositions of the meshes scene "mesh" was given.
MESH_CACHE_DIR = Path("cache") / "meshes"

router = APIRouter(prefix="/sim", tags=["sim"], route_class=limited_body_route(MAX_BODY_BYTES))


@router.post(
    "/reset",
    dependencies=[CONTROL],
    response_model_exclude_none=True,
    responses={413: {"description": "The body is over 4 MiB"}},
)
def reset(body: SimReset, sim: SimDep, console: ConsoleDep, client: ClientDep) -> SimResetDone:
    """Rebuild the scene from `seed`: the same seed, scene, realism and mesh give the same
    frames. The robot starts over, holding still, and the console is `idle` again (409 while
    a scan or an execution runs, or while stopped); plans made before it can no longer be
    approved. `realism` switches the profile from then on. Scene "mesh" lays the caller's
    `mesh` (its convex decomposition takes seconds the first time a mesh comes; it is cached
    by the mesh's hash); the answer comes once the new world runs."""
    mesh = _mesh_asset(body, console)  # here, in the thread pool: the sim thread runs on

    def rebuild(seed: int, scene: str) -> None:
        sim.reset(seed, scene, realism=body.realism, mesh=mesh)

    console.reset_scene(rebuild, body.seed, body.scene, client)
    return SimResetDone(
        seed=body.seed, scene=body.scene, realism=body.realism, mass_kg=body.mass_kg
    )


def _mesh_asset(body: SimReset, console: Console) -> ObjectAsset | None:
    """The object of scene "mesh", checked and decomposed (None for the other scenes)."""
    if body.scene != "mesh":
        if body.mesh is not None:
            raise InvalidInputError("body.mesh: only scene 'mesh' takes a mesh")
        if body.mass_kg is not None:
            raise InvalidInputError("body.mass_kg: only scene 'mesh' takes a mass")
        return None
    if body.mesh is None:
        raise InvalidInputError("body.mesh: scene 'mesh' needs a mesh {vertices, faces}")
    # The sim's own module (numpy and CoACD, no MuJoCo), loaded when a mesh first comes.
    from server.drivers.sim.mesh import mesh_asset

    try:
        return mesh_asset(
            body.mesh.vertices,
            body.mesh.faces,
            body.mass_kg,
            cache_dir=Path(console.config.server.data_dir) / MESH_CACHE_DIR,
        )
    except InvalidInputError as exc:  # "mesh.faces[3]: ..." -> "body.mesh.faces[3]: ..."
        raise InvalidInputError(f"body.{exc.message}") from None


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

"""`GET /api/state`: phase, driver link, vehicle pose, arm joints, the robot's clock, who has
control and the data disk."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ConsoleDep, DriverDep, LeaseDep
from server.api.models import State

router = APIRouter(prefix="/state", tags=["state"])


@router.get("")
def read_state(driver: DriverDep, console: ConsoleDep, lease: LeaseDep) -> State:
    # A plain `def`: FastAPI runs it in its thread pool, off the event loop.
    holder, holder_name = lease.holder_and_name
    return State.of(
        driver,
        console.phase,
        holder,
        console.disk.usage(),
        holder_name=holder_name,
        holding=console.holding,
        joint_names=console.robot.joint_names,
        relocalisation=console.relocalisation_state(),
    )

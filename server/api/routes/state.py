"""`GET /api/state`: phase, driver link, vehicle pose, arm joints and the robot's clock."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ConsoleDep, DriverDep
from server.api.models import State

router = APIRouter(prefix="/state", tags=["state"])


@router.get("")
def read_state(driver: DriverDep, console: ConsoleDep) -> State:
    # A plain `def`: FastAPI runs it in its thread pool, off the event loop.
    return State.of(driver, console.phase)

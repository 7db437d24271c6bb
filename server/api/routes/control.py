"""E-stop and manual commands.

`POST /api/abort` ends whatever task runs (scan, execution or put-down), 409 when none does.
`POST /api/stop` is accepted from every authenticated client in every phase, whoever holds
control (server.api.lease): motion stops, thrusters hold station, the jaw keeps its grip, and
the phase is `stopped` until `POST /api/stop/clear`. Manual: `POST /api/jaw {"open"}`,
`POST /api/arm/stow`, `POST /api/arm/jog {"joint", "delta_rad"}`, each 409 while a scan or an
execution runs, 503 while the robot's link is lost. Clear and the manual commands are 409 for everyone but the holder while a
client holds control.
"""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel, Field, StrictBool, StrictFloat, StrictInt

from server.api.deps import CONTROL, ClientDep, ConsoleDep
from server.api.models import Body

router = APIRouter(tags=["control"])


class StopState(BaseModel):
    phase: str


class JawCommand(Body):
    open: StrictBool = Field(
        description="true opens (releases), false closes with the grip-force limit"
    )


class JogCommand(Body):
    joint: str = Field(description="Slew | Shoulder | Elbow | JawRotate | JawOpening")
    delta_rad: StrictFloat | StrictInt = Field(description="Step [rad], at most 0.2 in size")


class AbortedTask(BaseModel):
    kind: Literal["scan", "grasp"] = Field(
        description="scan, or grasp (an execution or a put-down)"
    )
    id: str = Field(description="The scan's id, or the grasp's (a put-down's is its grasp's)")


class Aborted(BaseModel):
    aborted: AbortedTask


class Sent(BaseModel):
    sent: dict[str, float] = Field(description="Joint targets sent after clipping to limits [rad]")


@router.post("/stop")
async def stop(console: ConsoleDep, client: ClientDep) -> StopState:
    await asyncio.to_thread(console.stop, client)
    return StopState(phase=console.phase)


@router.post("/stop/clear", dependencies=[CONTROL])
async def clear_stop(console: ConsoleDep, client: ClientDep) -> StopState:
    await asyncio.to_thread(console.clear_stop, client)
    return StopState(phase=console.phase)


@router.post("/abort", dependencies=[CONTROL])
async def abort(console: ConsoleDep, client: ClientDep) -> Aborted:
    """Abort whatever task runs (scan, execution or put-down); 409 when nothing runs."""
    kind, task_id = await asyncio.to_thread(console.abort, client)
    return Aborted(aborted=AbortedTask(kind=kind, id=task_id))


@router.post("/jaw", dependencies=[CONTROL])
async def jaw(body: JawCommand, console: ConsoleDep, client: ClientDep) -> Sent:
    return Sent(sent=await asyncio.to_thread(console.jaw, body.open, client))


@router.post("/arm/stow", dependencies=[CONTROL])
async def stow(console: ConsoleDep, client: ClientDep) -> Sent:
    return Sent(sent=await asyncio.to_thread(console.stow, client))


@router.post("/arm/jog", dependencies=[CONTROL])
async def jog(body: JogCommand, console: ConsoleDep, client: ClientDep) -> Sent:
    return Sent(
        sent=await asyncio.to_thread(console.jog, body.joint, float(body.delta_rad), client)
    )

"""E-stop and manual commands.

`POST /api/abort` ends whatever task runs (scan, execution or put-down), 409 when none does.
`POST /api/stop` is accepted from every authenticated client (viewers too) in every phase,
whoever holds control (server.api.lease): motion stops, thrusters hold station, the jaw
keeps its grip, and the phase is `stopped` until `POST /api/stop/clear`. Manual:
`POST /api/jaw {"open"}`, `POST /api/arm/stow`, `POST /api/arm/jog {"joint", "delta"}`,
each 409 while a scan or an execution runs, 503 while the robot's link is lost. Clear and the manual commands are 409 for everyone but the holder while a
client holds control.
"""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel, Field, StrictBool, StrictFloat, StrictInt

from server.api.auth import VIEWERS_MAY
from server.api.deps import CONTROL, ClientDep, ConsoleDep
from server.api.models import Body
from server.console import MAX_JOG_M, MAX_JOG_RAD, Console
from server.errors import InvalidInputError

router = APIRouter(tags=["control"])


class StopState(BaseModel):
    phase: str


class JawCommand(Body):
    open: StrictBool = Field(
        description="true opens (releases), false closes with the grip-force limit"
    )


class JogCommand(Body):
    joint: str = Field(description="One of the robot's joints (GET /api/robot: joints[].name)")
    delta: StrictFloat | StrictInt | None = Field(
        None,
        description=f"Step in the joint's unit: at most {MAX_JOG_RAD:g} rad for a revolute "
        f"joint, {MAX_JOG_M:g} m for a prismatic one",
    )
    delta_rad: StrictFloat | StrictInt | None = Field(
        None, description="The step of a revolute joint [rad] (another name of delta)"
    )


class AbortedTask(BaseModel):
    kind: Literal["scan", "grasp", "calibration"] = Field(
        description="scan, grasp (an execution or a put-down), or calibration"
    )
    id: str = Field(
        description="The scan's id, the grasp's (a put-down's is its grasp's), or the calibration's"
    )


class Aborted(BaseModel):
    aborted: AbortedTask


class Sent(BaseModel):
    sent: dict[str, float] = Field(
        description="Joint targets sent after clipping to limits [rad, or m for a prismatic joint]"
    )


# Viewers may press Stop too: whoever sees trouble stops the robot.
@router.post("/stop", openapi_extra=VIEWERS_MAY)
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
    """Jog one joint by `delta` in its unit (`delta_rad` for a revolute joint, as before)."""
    field, delta = _jog_delta(body, console)
    return Sent(sent=await asyncio.to_thread(console.jog, body.joint, delta, client, field=field))


def _jog_delta(body: JogCommand, console: Console) -> tuple[str, float]:
    """(the field it came in, the step) of a jog; InvalidInputError (422) when neither or two
    different ones are given, or `delta_rad` for a joint that is not revolute."""
    if body.delta_rad is None:
        if body.delta is None:
            raise InvalidInputError("body.delta: Field required (the step, in the joint's unit)")
        return "delta", float(body.delta)
    joint = console.joint(body.joint)
    if joint.type != "revolute":
        raise InvalidInputError(
            f"body.delta_rad: '{body.joint}' is a {joint.type} joint, its step is in m: give delta"
        )
    if body.delta is not None and body.delta != body.delta_rad:
        raise InvalidInputError(
            f"body.delta = {body.delta} and body.delta_rad = {body.delta_rad} disagree: "
            "give one of them"
        )
    return "delta_rad", float(body.delta_rad)

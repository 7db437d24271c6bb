"""Grasps: plan from two clicks on a scan's 2D view, approve (execute), abort.

`POST /api/grasps` -> 201 with the plan (422 with the reason when no valid grasp exists,
404 for an unknown scan); `GET /api/grasps` (oldest first); `GET /api/grasps/{id}`;
`POST /api/grasps/{id}/approve` -> 202 (409 when stale or busy); `POST /api/grasps/{id}/abort`;
`POST /api/grasps/{id}/place` -> 202, puts down what the grasp holds (409 when nothing is held).
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import APIRouter, status
from fastapi import Body as BodyParam
from pydantic import BaseModel, Field, StrictFloat, StrictInt

from server.api.deps import CONTROL, ClientDep, ConsoleDep
from server.api.models import Body
from server.grasps.store import GraspRecord

router = APIRouter(prefix="/grasps", tags=["grasps"])

Pixel = tuple[StrictFloat | StrictInt, StrictFloat | StrictInt]


class GraspRequest(Body):
    scan_id: str = Field(description="The scan whose 2D view was clicked")
    p1: Pixel = Field(
        description="First antipodal point [u, v] (u = column, v = row) [px] on the scan's view "
        "(view.jpg: pinhole pixels of the camera's K)"
    )
    p2: Pixel = Field(description="Second antipodal point [u, v]; the jaw closes along p1 -> p2")
    width_m: StrictFloat | StrictInt | None = Field(
        None, description="Slab thickness [m] (default: config)"
    )


class PutDownRequest(Body):
    mode: Literal["place", "release"] = Field(
        "place",
        description="place: lower it back to where it was grasped, open, rise, stow; "
        "release: open the jaw where it is (above the floor), stow",
    )


class IKSummary(BaseModel):
    converged: bool
    position_error_m: float
    orientation_error_rad: float
    iterations: int


class GraspFrame(BaseModel):
    position: list[float] = Field(description="G's origin in the world [m]")
    quaternion_wxyz: list[float] = Field(description="G's orientation in the world (w, x, y, z)")


class GraspStatus(BaseModel):
    """A plan and its outcome. `status`: planned | executing | succeeded | failed | aborted."""

    id: str
    scan_id: str
    created_utc: str
    status: str
    p1: list[float]
    p2: list[float]
    width_m: float
    grasp: GraspFrame
    depth_m: float
    points_used: int
    object_width_m: float
    vehicle_pose: dict[str, float]
    arm_joints: dict[str, float]
    ik: IKSummary
    step: str | None
    error: str | None
    steps: list[dict[str, Any]]
    cropped_points: list[list[float]] = Field(description="The slab's filtered points, world [m]")

    @classmethod
    def of(cls, record: GraspRecord) -> GraspStatus:
        return cls(**record.as_dict())


@router.post("", status_code=status.HTTP_201_CREATED, dependencies=[CONTROL])
async def plan(body: GraspRequest, console: ConsoleDep) -> GraspStatus:
    width = float(body.width_m) if body.width_m is not None else None
    record = await asyncio.to_thread(
        console.plan_grasp,
        body.scan_id,
        [float(v) for v in body.p1],
        [float(v) for v in body.p2],
        width,
    )
    return GraspStatus.of(record)


@router.get("")
def list_grasps(console: ConsoleDep) -> list[GraspStatus]:
    return [GraspStatus.of(r) for r in console.grasps.list()]


@router.get("/{grasp_id}")
def read_grasp(grasp_id: str, console: ConsoleDep) -> GraspStatus:
    return GraspStatus.of(console.grasps.get(grasp_id))


@router.post("/{grasp_id}/approve", status_code=status.HTTP_202_ACCEPTED, dependencies=[CONTROL])
async def approve(grasp_id: str, console: ConsoleDep, client: ClientDep) -> GraspStatus:
    return GraspStatus.of(await asyncio.to_thread(console.approve, grasp_id, client))


@router.post("/{grasp_id}/abort", dependencies=[CONTROL])
async def abort(grasp_id: str, console: ConsoleDep, client: ClientDep) -> GraspStatus:
    return GraspStatus.of(await asyncio.to_thread(console.abort_grasp, grasp_id, client))


@router.post("/{grasp_id}/place", status_code=status.HTTP_202_ACCEPTED, dependencies=[CONTROL])
async def place(
    grasp_id: str,
    console: ConsoleDep,
    client: ClientDep,
    body: Annotated[PutDownRequest | None, BodyParam()] = None,
) -> GraspStatus:
    """Put down what the grasp holds, as a robot task reported in its record (`step`, `steps`,
    `grasp_progress` events; abort and stop end it): phase `executing`, then `idle`. 409 when
    the jaw holds nothing, or not this grasp's object, or while busy or stopped."""
    mode = (body or PutDownRequest()).mode
    return GraspStatus.of(await asyncio.to_thread(console.put_down, grasp_id, mode, client))

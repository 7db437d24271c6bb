"""The laser's self-calibration (`server.tasks.calibration`).

`POST /api/calibration/laser` (optional body `{"scan_ids": [...]}`: the fit on those scans'
recordings instead of new sweeps) -> 202 `{"id"}`, 409 while a task runs; `GET` -> the latest
attempt, 404 before any; `DELETE` -> 204, back to the kinematic model (409 while one runs).
The last `done` attempt is in use: every later scan's laser plane is corrected by it.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Response, status
from pydantic import BaseModel, Field

from server.api.deps import CONTROL, ClientDep, ConsoleDep
from server.api.models import Body as RequestBody

router = APIRouter(prefix="/calibration", tags=["calibration"])


class CalibrationStart(RequestBody):
    scan_ids: list[str] | None = Field(
        None,
        description="Calibrate from these scans' recordings (sweeps of one floor patch from a "
        "still vehicle, configurations that differ) instead of new sweeps",
    )


class CalibrationCreated(BaseModel):
    id: str


class CalibrationSigma(BaseModel):
    ry_deg: float | None = None
    rz_deg: float | None = None
    dx_m: float | None = None


class LaserCalibrationAttempt(BaseModel):
    """One attempt, in the convention of the sim truth's `laser_mount_error` (the true
    laser frame in the modelled one: R = Rz Ry Rx of extrinsic x-y-z angles, then the offset
    in the modelled frame); rx, dy and dz, which no stripe observes, are 0."""

    id: str
    status: Literal["running", "done", "failed"]
    rotation_deg: list[float] = Field(description="[rx, ry, rz] [deg]")
    offset_m: list[float] = Field(description="[dx, dy, dz] [m]")
    sigma: CalibrationSigma = Field(description="Standard deviations of ry, rz [deg], dx [m]")
    residual_mm: float | None = Field(description="RMS of the sweeps' disagreement [mm]")
    points: int
    error: str | None
    finished_utc: str | None
    in_use: bool = Field(description="Scans use this calibration now")


class LaserCalibrationStatus(LaserCalibrationAttempt):
    """The latest attempt; `current` is the one the scans use when that is an earlier one (the
    latest failed, or runs), so a failure after a good calibration does not hide it."""

    current: LaserCalibrationAttempt | None = Field(
        description="The calibration in use when it is not this attempt; null when this one is "
        "in use or none is (the kinematic model)"
    )


@router.get("/laser")
async def get_laser_calibration(console: ConsoleDep) -> LaserCalibrationStatus:
    """The latest laser calibration attempt; 404 before any."""
    return LaserCalibrationStatus.model_validate(console.laser_calibration())


@router.post("/laser", status_code=status.HTTP_202_ACCEPTED, dependencies=[CONTROL])
async def start_laser_calibration(
    console: ConsoleDep,
    client: ClientDep,
    body: Annotated[CalibrationStart | None, Body()] = None,
) -> CalibrationCreated:
    """Calibrate the laser: new sweeps where the vehicle is (phase `calibrating`; `POST
    /api/abort` stops it), or the fit on `scan_ids`' recordings. 409 while a task runs."""
    scan_ids = body.scan_ids if body is not None else None
    record = await asyncio.to_thread(console.start_calibration, scan_ids, client)
    return CalibrationCreated(id=record.id)


@router.delete(
    "/laser",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[CONTROL],
    response_class=Response,
)
async def delete_laser_calibration(console: ConsoleDep, client: ClientDep) -> Response:
    """Back to the kinematic model; 409 while a calibration runs."""
    await asyncio.to_thread(console.delete_calibration, client)
    return Response(status_code=status.HTTP_204_NO_CONTENT)

"""Scans: start a laser sweep, follow it, download its cloud and 2D view, abort it.

`POST /api/scans` -> 202 `{"id"}` (409 while a scan or an execution runs or the jaw holds an
object, 503 while the robot's link is lost);
`GET /api/scans` (oldest first); `GET /api/scans/{id}`; `GET /api/scans/{id}/cloud.ply`;
`GET /api/scans/{id}/view.jpg`; `GET /api/scans/{id}/recording.mcap` (the scan recorded as
MCAP with ROS 2 messages); `POST /api/scans/{id}/abort`;
`POST /api/scans/{id}/suggestions` -> 200 ranked grasps on the scan (viewers too; 409 while it
runs); `GET /api/scans/{id}/coverage` -> 200 which cells of its box the laser lit (viewers
too; while it runs as well). Unknown id: 404.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field, StrictFloat, StrictInt

from server.api.auth import VIEWERS_MAY
from server.api.deps import CONTROL, ConsoleDep, RepairsDep
from server.api.models import Body as _StrictBody
from server.api.models import Error as ErrorModel
from server.api.routes.grasps import GraspFrame
from server.console import Console
from server.errors import InvalidInputError, NotFoundError
from server.pipeline.motion import vehicle_trajectory_world
from server.pipeline.suggest import MAX_SUGGESTIONS
from server.pipeline.sweep_plan import VehicleOffset
from server.recording import RECORDING_FILE, removal_note
from server.scans import ScanRecord
from server.tasks import ScanParams
from server.tasks.scan import SweepSpec

router = APIRouter(prefix="/scans", tags=["scans"])


class VehicleOffsetBody(_StrictBody):
    """The vehicle's pose relative to its navigation pose at the scan's first frame, in that
    body frame (x forward, y left, z up) [m, m, rad]."""

    x: StrictFloat | StrictInt = Field(0.0, description="Forward [m], within +/-max offset")
    y: StrictFloat | StrictInt = Field(0.0, description="Left [m], within +/-max offset")
    yaw: StrictFloat | StrictInt = Field(0.0, description="Turn about up [rad], within +/-pi")


class SweepBody(_StrictBody):
    """One sweep of a multi-sweep scan."""

    vehicle_offset: VehicleOffsetBody = Field(
        default_factory=VehicleOffsetBody, description="Where the vehicle is for this sweep"
    )
    sweep_from: StrictFloat | StrictInt | None = Field(
        None, description="The sweep joint at this sweep's start [rad or m] (null: planned)"
    )
    sweep_to: StrictFloat | StrictInt | None = Field(
        None, description="The sweep joint at this sweep's end [rad or m] (null: planned)"
    )


class ScanStart(_StrictBody):
    """Per-scan overrides of the sweep, in the unit of the robot's sweep joint (`GET
    /api/robot`: `sweep_joint`, rad for a revolute joint, m for a prismatic one); any left out
    takes the config's value."""

    sweep_from: StrictFloat | StrictInt | None = Field(
        None, description="The sweep joint at the sweep start [rad or m]"
    )
    sweep_to: StrictFloat | StrictInt | None = Field(
        None, description="The sweep joint at the sweep end [rad or m]"
    )
    speed: StrictFloat | StrictInt | None = Field(
        None, description="The sweep joint's speed during the sweep [rad/s or m/s]"
    )
    elbow_from: StrictFloat | StrictInt | None = Field(
        None, description="Another name of sweep_from (both given: they must agree)"
    )
    elbow_to: StrictFloat | StrictInt | None = Field(
        None, description="Another name of sweep_to (both given: they must agree)"
    )
    roi: tuple[StrictInt, StrictInt, StrictInt, StrictInt] | None = Field(
        None,
        description="Floor template [x, y, w, h] in pixels of the scan's view (the first frame "
        "undistorted to the camera's K, `view.jpg`; default: chosen automatically)",
    )
    roi_object: tuple[StrictInt, StrictInt, StrictInt, StrictInt] | None = Field(
        None,
        description="The object's box [x, y, w, h] in pixels of K on the camera's current "
        "frame (at least 16x16, inside the image): the sweep range and speed not given are "
        "planned to put the stripe over it (`planned_sweeps`)",
    )
    sweeps: list[SweepBody] | None = Field(
        None,
        description="Sweeps from several places (1..4; the first at the zero offset), fused "
        "into one cloud; not with sweep_from, sweep_to, elbow_from, elbow_to or coverage",
    )
    coverage: Literal["single", "auto"] | None = Field(
        None,
        description="'single' (default): the sweeps asked for; 'auto': after the first sweep "
        "the console chooses up to scan.coverage_max_sweeps - 1 more viewpoints",
    )


class SuggestRequest(_StrictBody):
    k: Annotated[StrictInt, Field(ge=1, le=MAX_SUGGESTIONS)] = Field(
        5, description=f"How many suggestions, at most (1..{MAX_SUGGESTIONS})"
    )


class SuggestedGrasp(BaseModel):
    """Two clicks that `POST /api/grasps` plans (with `width_m` = `slab_width_m`) into `grasp`."""

    p1: list[float] = Field(description="First point [u, v] on the scan's 2D view [px]")
    p2: list[float] = Field(description="Second point [u, v]; the jaw closes along p1 -> p2")
    slab_width_m: float = Field(description="The slab to plan them with (`width_m`) [m]")
    object_width_m: float = Field(description="The object's width between them, as planned [m]")
    score: float = Field(description="In [0, 1], higher is better")
    grasp: GraspFrame = Field(description="G as the plan of these clicks gives it")
    why: str = Field(description="The dominant reasons, in words")


class SuggestionList(BaseModel):
    """Best first; empty when nothing on the scan is graspable, with the `reason`."""

    suggestions: list[SuggestedGrasp]
    reason: str | None


class PlannedSweepModel(BaseModel):
    """A sweep as planned: where the vehicle is, the sweep joint's range and speed (its
    unit), and why (null: the request's or the config's range, not planned)."""

    vehicle_offset: dict[str, float] = Field(
        description="{x, y, yaw} from the scan's start pose, in that body frame [m, m, rad]"
    )
    sweep_from: float = Field(description="The sweep joint at the sweep's start [rad or m]")
    sweep_to: float = Field(description="The sweep joint at the sweep's end [rad or m]")
    speed: float = Field(description="The sweep joint's speed [rad/s or m/s]")
    reason: str | None = Field(description="Why this range and speed, in words")


class ScanCreated(BaseModel):
    id: str
    planned_sweeps: list[PlannedSweepModel] = Field(
        default_factory=list, description="The sweeps planned at the start"
    )


class TrajectoryPoint(BaseModel):
    """A pose [m, rad]; its rotation is Rz(yaw) Ry(pitch) Rx(roll) (extrinsic x-y-z angles)."""

    t: float = Field(description="Robot time since the scan started [s]")
    x: float
    y: float
    z: float
    roll: float = Field(0.0, description="Turn about x [rad]; 0 in scans before it was estimated")
    pitch: float = Field(0.0, description="Turn about y [rad]; 0 in scans before it was estimated")
    yaw: float


class ScanStatus(BaseModel):
    """A scan. `T_world_camera` is WMC0, the camera's OpenCV optical frame at scan start in the
    world (a world point projects with K and its inverse); `trajectory` is the estimated
    camera displacement (0Mt) in the scan frame [m, rad], each entry {t, x, y, z, roll, pitch,
    yaw} (the angles extrinsic x-y-z of 0Mt's rotation in the scan-start optical frame);
    `trajectory_world` is the vehicle's path that it implies, in the world (WMC0 0Mt VMC^-1,
    VMC the camera's mount), its roll and pitch the vehicle's (REP 103)."""

    id: str
    created_utc: str
    status: str = Field(description="running | done | failed | aborted")
    progress: float
    frames: int
    frames_received: int
    points: int
    error: str | None
    T_world_camera: list[list[float]] | None
    trajectory: list[TrajectoryPoint]
    trajectory_world: list[TrajectoryPoint] = Field(
        default_factory=list,
        description="The vehicle's estimated pose in the world at each trajectory entry: "
        "t is robot time [s] (started_robot_s + the entry's t), x, y, z [m], roll, pitch, yaw "
        "[rad]; empty before the scan's first frame",
    )
    params: dict[str, Any]
    roi: list[int] | None
    roi_object: list[int] | None = Field(
        None, description="The object's box [x, y, w, h] the sweep was planned over [px of K]"
    )
    planned_sweeps: list[PlannedSweepModel] = Field(
        default_factory=list,
        description="The sweeps planned at the start and since (a scan without roi_object: "
        "its sweep, reason null)",
    )
    started_robot_s: float | None = Field(
        None, description="Robot time of the scan's first frame [s] (trajectory t counts from it)"
    )
    laser_calibration: dict[str, Any] | None = Field(
        None,
        description="The laser calibration the scan used (GET /api/calibration/laser's body "
        "then), null for the kinematic model alone",
    )
    coverage: str = Field("single", description="single | auto")
    sweeps: list[dict[str, Any]] = Field(
        default_factory=list,
        description="One entry per sweep run so far: {frames, points (in the fused cloud), "
        "residual_mm (RMS of its floor points to the first sweep's floor where they overlap, "
        "null for the first and where none), reason, vehicle_offset {x, y, yaw}}",
    )
    recording: str | None = Field(
        None,
        description="Path of the scan's MCAP recording under /api, "
        "null when it has none (never made, or removed by the retention rule)",
    )


def _status(console: Console, record: ScanRecord) -> ScanStatus:
    has = (console.scans.dir(record.id) / RECORDING_FILE).is_file()
    world = (
        vehicle_trajectory_world(
            record.T_world_camera,
            list(record.trajectory),
            console.T_vehicle_camera,
            record.started_robot_s,
        )
        if record.T_world_camera is not None and record.started_robot_s is not None
        else []
    )
    return ScanStatus(
        **record.as_dict(),
        trajectory_world=[s.as_dict() for s in world],
        recording=f"/api/scans/{record.id}/recording.mcap" if has else None,
    )


def _sweeps(body: ScanStart) -> tuple[SweepSpec, ...] | None:
    """The body's sweeps as the task takes them (422 for `sweeps` with `coverage`)."""
    if body.sweeps is None:
        return None
    if body.coverage is not None:
        raise InvalidInputError(
            "sweeps and coverage do not go together: coverage 'auto' chooses the sweeps itself"
        )
    return tuple(
        SweepSpec(
            VehicleOffset(
                float(s.vehicle_offset.x), float(s.vehicle_offset.y), float(s.vehicle_offset.yaw)
            ),
            None if s.sweep_from is None else float(s.sweep_from),
            None if s.sweep_to is None else float(s.sweep_to),
        )
        for s in body.sweeps
    )


@router.post("", status_code=status.HTTP_202_ACCEPTED, dependencies=[CONTROL])
def start_scan(
    console: ConsoleDep, body: Annotated[ScanStart | None, Body()] = None
) -> ScanCreated:
    body = body or ScanStart()
    params = ScanParams(
        sweep_from=body.sweep_from,
        sweep_to=body.sweep_to,
        speed=body.speed,
        roi=body.roi,
        roi_object=body.roi_object,
        elbow_from=body.elbow_from,
        elbow_to=body.elbow_to,
        sweeps=_sweeps(body),
        coverage=body.coverage or "single",
    )
    record = console.start_scan(params)
    return ScanCreated(id=record.id, planned_sweeps=list(record.planned_sweeps))


@router.get("")
def list_scans(console: ConsoleDep) -> list[ScanStatus]:
    return [_status(console, r) for r in console.scans.list()]


@router.get("/{scan_id}")
def read_scan(scan_id: str, console: ConsoleDep) -> ScanStatus:
    return _status(console, console.scans.get(scan_id))


@router.get(
    "/{scan_id}/cloud.ply",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def scan_cloud(scan_id: str, console: ConsoleDep) -> FileResponse:
    return FileResponse(
        console.scans.cloud_path(scan_id),
        media_type="application/octet-stream",
        filename=f"{scan_id}.ply",
    )


@router.get(
    "/{scan_id}/view.jpg",
    response_class=FileResponse,
    responses={200: {"content": {"image/jpeg": {}}}},
)
def scan_view(scan_id: str, console: ConsoleDep) -> FileResponse:
    """The scan's 2D view: its first frame undistorted to the camera's K at the same size (the
    pinhole image of `/api/camera`'s K; its distortion removed). Every pixel of the API
    (`roi`, `p1`, `p2`, suggestions) is a pixel of this view."""
    return FileResponse(console.scans.view_path(scan_id), media_type="image/jpeg")


@router.get(
    "/{scan_id}/recording.mcap",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}},
        503: {
            "description": "The recording is being repaired after a crash (header "
            "`Retry-After` [s])",
            "model": ErrorModel,
        },
    },
)
def scan_recording(scan_id: str, console: ConsoleDep, repairs: RepairsDep) -> FileResponse:
    """The scan as recorded (camera, joints, navigation, tracking, peaks, cloud; ROS 2 CDR),
    for Foxglove, `seagrasp reprocess` and `seagrasp serve --driver replay`. Complete once the
    scan has ended; a running scan's file reads up to its last flush. A recording a crash cut
    short is rewritten whole at start-up: until then it is refused with 503 and `Retry-After`."""
    record = console.scans.get(scan_id)
    # A scan that has just said "done" may still be closing its recording.
    console.wait_scan_wrapped_up(scan_id)
    path = console.scans.dir(scan_id) / RECORDING_FILE
    repairs.check(path)
    if not path.is_file():
        removed = removal_note(path)
        if removed is not None:
            raise NotFoundError(
                f"scan '{scan_id}' has no recording any more: it was removed by the retention "
                f"rule on {removed.get('removed_utc')} ({removed.get('reason')}); its cloud and "
                "view are kept"
            )
        raise NotFoundError(
            f"scan '{scan_id}' has no recording (recording.enabled was off"
            + (f", or: {record.error}" if record.error else "")
            + ")"
        )
    return FileResponse(path, media_type="application/octet-stream", filename=f"{scan_id}.mcap")


@router.post("/{scan_id}/suggestions", openapi_extra=VIEWERS_MAY)
async def suggest_grasps(
    scan_id: str,
    console: ConsoleDep,
    body: Annotated[SuggestRequest | None, Body()] = None,
) -> SuggestionList:
    """Ranked antipodal grasps on a finished scan, each a pair of clicks that `POST
    /api/grasps` plans. Nothing moves: viewers may ask too. 409 while the scan runs (or the
    console scans or executes); a failed or aborted scan with points is as plannable as with
    `POST /api/grasps`."""
    k = (body or SuggestRequest()).k
    result = await asyncio.to_thread(console.suggest_grasps, scan_id, k)
    return SuggestionList(
        suggestions=[SuggestedGrasp(**s.as_dict()) for s in result.suggestions],
        reason=result.reason,
    )


class Coverage(BaseModel):
    """Which cells of the box the laser lit, in the scan's view (pinhole pixels of K)."""

    box: list[int] = Field(description="[x, y, w, h] the cells cover [px]")
    box_source: str = Field(
        description="roi_object (the operator's box) | object (the box of the cloud's points "
        "over the floor, grown by the shadow joined to it) | view (the whole view)"
    )
    cell_px: int = Field(description="A cell's edge [px], from the box's corner")
    rows: int
    cols: int
    cells: list[str] = Field(
        description="`rows` strings of `cols` letters: L lit (a cloud point projects into the "
        "cell), S shadow (the stripe swept over it but left no point: hidden from the laser or "
        "the camera), U unswept (the stripe never reached it)"
    )
    lit_fraction: float
    shadow_fraction: float
    unswept_fraction: float


@router.get("/{scan_id}/coverage")
async def scan_coverage(scan_id: str, console: ConsoleDep) -> Coverage:
    """The scan's coverage map over its `roi_object` (else its object's box, else the whole
    view), from its cloud so far while it runs. Nothing moves: viewers may ask (a GET)."""
    cmap, _, _ = await asyncio.to_thread(console.scan_coverage, scan_id)
    return Coverage(**cmap.as_dict())


@router.post("/{scan_id}/abort", dependencies=[CONTROL])
async def abort_scan(scan_id: str, console: ConsoleDep) -> ScanStatus:
    record = await asyncio.to_thread(console.abort_scan, scan_id)
    return _status(console, record)

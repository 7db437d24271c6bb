"""The API's wire types, defined once: request bodies, responses and websocket events.

Pydantic lives here, at the edge; the rest of the console uses frozen dataclasses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt

from server.drivers.base import Playback, RemoteLink, RobotDriver
from server.drivers.sim.config import Realism, SceneName
from server.events import Phase

if TYPE_CHECKING:
    from server.recording.disk import DiskUsage


class Body(BaseModel):
    """A request body: no unknown fields (typos are errors); its fields take strict types
    (no "5" for 5, no true for 1.0)."""

    model_config = ConfigDict(extra="forbid")


class ErrorDetail(BaseModel):
    code: str = Field(description="Stable machine-readable name, e.g. invalid_input, conflict")
    message: str = Field(description="What was wrong and what would be right")


class Error(BaseModel):
    """Every error response: 4xx for the client's mistakes, never a traceback."""

    error: ErrorDetail


ERROR_RESPONSES: dict[int | str, dict[str, object]] = {
    401: {"model": Error, "description": "Missing or wrong operator token"},
    404: {"model": Error, "description": "Unknown scan, grasp or route"},
    409: {
        "model": Error,
        "description": "Not now: busy, stopped, stale plan, or another client holds control",
    },
    422: {
        "model": Error,
        "description": "Invalid input (the message names the field) or no valid grasp",
    },
}


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class DriverStatus(BaseModel):
    kind: str
    connected: bool


class Link(BaseModel):
    """A remote robot's link: alive while its joint states arrive; per-stream message rates
    [Hz] and ages [s, wall time] (null before a stream's first message)."""

    alive: bool
    last_message_age_s: float | None
    rates_hz: dict[str, float]
    ages_s: dict[str, float | None]


class Vehicle(BaseModel):
    """The driver's navigation estimate of the vehicle, world frame [m, rad]: REP 103 roll,
    pitch and yaw (roll and pitch from its IMU; 0 for a level vehicle)."""

    x: float
    y: float
    z: float
    yaw: float
    roll: float = 0.0
    pitch: float = 0.0


class RelocalisationState(BaseModel):
    """The camera's estimate of the vehicle's pose in the held scan's frame (its floor,
    followed since the scan ended) minus the navigation's, world frame [m, rad]: what the
    execution corrects its targets by. `ok` while the floor is tracked on the latest frame;
    `age_s` robot seconds since the last good fix (the offsets are that fix's)."""

    ok: bool
    dx_m: float
    dy_m: float
    dz_m: float
    dyaw_rad: float
    age_s: float


class Control(BaseModel):
    """The control lease: the client id that holds control, null when nobody does, and the
    name of the person who took it (`GET /api/me` `name`)."""

    holder: str | None = None
    holder_name: str | None = None


class Replay(BaseModel):
    """Playback of a recording (`--driver replay`): where it is [s of robot time from the
    recording's first message] of how long (null for a file cut short), paused by a stop, and
    `ended` once it has played to the end (the replayed scans stay; nothing more comes)."""

    recording: str = Field(description="The recording's file name")
    ended: bool
    paused: bool
    position_s: float
    duration_s: float | None


class Disk(BaseModel):
    """The data dir and its filesystem [bytes] (`server.recording.disk.DiskUsage`), measured at
    most a few seconds ago."""

    data_dir: str
    used_bytes: int = Field(description="Every file under the data dir, recordings included")
    recordings_bytes: int = Field(description="The MCAP recordings among them")
    free_bytes: int | None = Field(
        description="Free on the data dir's filesystem (null: unreadable)"
    )
    budget_bytes: int | None = Field(description="recording.max_total_mb, null without a budget")
    min_free_bytes: int = Field(description="recording.min_free_mb: the free-space floor")
    low: bool = Field(description="Free space is below the floor: nothing is being recorded")


class State(BaseModel):
    """What `GET /api/state` returns and each `telemetry` event carries."""

    phase: Phase
    driver: DriverStatus
    vehicle: Vehicle
    # The robot's joint positions by name [rad, or m for a prismatic joint], in its chain order
    # (`robot.joint_names`: the arm's, base to wrist, then the jaw's; GET /api/robot).
    joints: dict[str, float]
    robot_time_s: float
    real_time_factor: float
    # The robot link of a remote driver (null for the sim, which has none).
    link: Link | None = None
    control: Control = Field(default_factory=Control)
    # Playback of a recording (null for any driver but replay).
    replay: Replay | None = None
    # The data dir's size and the free space left (null outside a console).
    disk: Disk | None = None
    # The jaw holds an object, by the console's own sensing (fingers stopped short of
    # closed, pressing): a scan is refused until it is put down.
    holding: bool = False
    # Visual minus navigation in the held scan's frame (null when no scan is being held).
    relocalisation: RelocalisationState | None = None

    @classmethod
    def of(
        cls,
        driver: RobotDriver,
        phase: Phase = "idle",
        holder: str | None = None,
        disk: DiskUsage | None = None,
        *,
        holder_name: str | None = None,
        holding: bool = False,
        joint_names: Sequence[str] = (),
        relocalisation: Mapping[str, float | bool] | None = None,
    ) -> State:
        """Snapshot `driver` (blocks briefly on the driver's lock: call it off the event loop);
        `disk`: the console's cached data-disk figures; `joint_names`: the joints, in order
        (the robot's `joint_names`; empty: those the driver reports, in its order)."""
        state = driver.read_state()
        names = tuple(joint_names) or tuple(state.joints)
        return cls(
            phase=phase,
            driver=DriverStatus(kind=driver.kind, connected=driver.is_connected),
            vehicle=Vehicle(**state.vehicle.as_dict()),
            joints={name: float(state.joints[name]) for name in names},
            robot_time_s=state.stamp_s,
            real_time_factor=driver.real_time_factor,
            link=_link(driver),
            replay=_replay(driver),
            control=Control(holder=holder, holder_name=holder_name),
            disk=Disk(**disk.as_dict()) if disk is not None else None,
            holding=holding,
            relocalisation=(
                RelocalisationState.model_validate(dict(relocalisation))
                if relocalisation is not None
                else None
            ),
        )


def _link(driver: RobotDriver) -> Link | None:
    if not isinstance(driver, RemoteLink):
        return None
    status = driver.link_status
    return Link(
        alive=status.alive,
        last_message_age_s=status.last_message_age_s,
        rates_hz=dict(status.rates_hz),
        ages_s=dict(status.ages_s),
    )


def _replay(driver: RobotDriver) -> Replay | None:
    if not isinstance(driver, Playback):
        return None
    playback = driver.playback
    return Replay(
        recording=playback.recording,
        ended=playback.ended,
        paused=playback.paused,
        position_s=playback.position_s,
        duration_s=playback.duration_s,
    )


class Camera(BaseModel):
    """Pinhole intrinsics [px] and OpenCV's k1 k2 p1 p2 k3 distortion (the sim's: zeros in
    the ideal profile, its lens `sim.camera.distortion` under dive)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]


class SimMesh(Body):
    """Scene "mesh"'s object: triangles in the object frame (z up) [m]. At most 100,000
    faces, a size (largest bounding-box side) of 0.02-0.6 m; the sim checks the rest (422
    naming the problem)."""

    vertices: list[tuple[StrictFloat, StrictFloat, StrictFloat]] = Field(
        description="[x, y, z] per vertex [m], object frame, z up"
    )
    faces: list[tuple[StrictInt, StrictInt, StrictInt]] = Field(
        description="Vertex indices per triangle, counter-clockwise seen from outside"
    )


class SimReset(Body):
    seed: Annotated[StrictInt, Field(ge=0, le=2**32 - 1)]
    scene: SceneName
    realism: Realism | None = Field(
        None, description="The profile from then on (ideal | dive); null keeps the current one"
    )
    mesh: SimMesh | None = Field(None, description='The object of scene "mesh" (only it)')
    mass_kg: Annotated[StrictFloat, Field(gt=0.0, le=1000.0)] | None = Field(
        None,
        description='Scene "mesh": its mass [kg]; null: 1,500 kg/m^3 times its volume',
    )


class SimResetDone(BaseModel):
    """A reset's answer, once the new world runs: its seed and scene, and the realism and mass
    when the request gave them."""

    seed: int
    scene: SceneName
    realism: Realism | None = None
    mass_kg: float | None = None


class SimDisturb(Body):
    """A push on the vehicle; the sim driver bounds the values (422 beyond, naming the field)."""

    force_N: tuple[StrictFloat, StrictFloat, StrictFloat]  # [N], world frame
    torque_z_Nm: StrictFloat = 0.0
    duration_s: StrictFloat


class StationKeeping(Body):
    enabled: StrictBool


class FrameEvent(BaseModel):
    """Sent as text right before the JPEG (binary message) it describes.

    `stamp_s` is robot time at exposure; `wall_s` is the server's wall clock (Unix time) when
    the frame became available to the streamer, so `client time - wall_s` is the delivery
    latency on a machine sharing the clock.
    """

    type: Literal["frame"] = "frame"
    seq: int
    stamp_s: float
    width: int
    height: int
    wall_s: float


class TelemetryEvent(State):
    type: Literal["telemetry"] = "telemetry"

"""The console's websocket events, typed once: frozen dataclasses, serialised only at the API edge.

Each event has a `type` (the string the pages dispatch on) and JSON-ready fields, in the order
they go on the wire; `LiveStream.publish_event` (server/api/streaming.py) turns one into JSON
with `to_json()`. The camera's `frame` event and the `telemetry` event are the API's own wire
models (`server.api.models.FrameEvent`, `TelemetryEvent`): they carry `/api/state` and are
built by the streamer itself.

Nothing here imports the console, the API or a driver, so that all of them can import it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, ClassVar, Literal


@dataclass(frozen=True)
class Event:
    """A websocket event: `type` and the dataclass's fields."""

    type: ClassVar[str]

    def as_dict(self) -> dict[str, Any]:
        """`{"type": ..., <fields in order>}` (fields as they are: JSON-ready values)."""
        return {
            "type": self.type,
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)},
        }

    def to_json(self) -> str:
        return json.dumps(self.as_dict())

    def __getitem__(self, key: str) -> Any:
        """Read a field as the pages read the JSON (`event["type"]`, `event["id"]`)."""
        return self.as_dict()[key]


# What the console is doing (`server.console.Console.phase`; its `TRANSITIONS` say where each goes).
Phase = Literal[
    "idle",
    "scanning",
    "scanned",
    "planned",
    "executing",
    "succeeded",
    "failed",
    "aborted",
    "stopped",
    "calibrating",
]


@dataclass(frozen=True)
class PhaseEvent(Event):
    """The console entered `phase` (see `server.console.TRANSITIONS`)."""

    type: ClassVar[str] = "phase"
    phase: Phase


@dataclass(frozen=True)
class ScanProgressEvent(Event):
    """A scan's progress (share of the sweep, 0..1), counts and, at its end, its outcome."""

    type: ClassVar[str] = "scan_progress"
    id: str
    status: str
    progress: float
    frames: int
    frames_received: int
    points: int
    error: str | None


@dataclass(frozen=True)
class ScanFrameEvent(Event):
    """A swept frame's overlay: the stripe's peaks `[[u, v], ...]` [px] and the tracked floor
    patch `{x, y [px], theta [rad], w, h [px]}`."""

    type: ClassVar[str] = "scan_frame"
    id: str
    seq: int
    stamp_s: float
    converged: bool
    peaks: list[list[float]]
    template: dict[str, float]


@dataclass(frozen=True)
class GraspProgressEvent(Event):
    """A grasp task's step and status (an execution's, or a put-down's on the same record)."""

    type: ClassVar[str] = "grasp_progress"
    id: str
    status: str
    step: str | None
    error: str | None


@dataclass(frozen=True)
class StopEvent(Event):
    """The e-stop was pressed (`stopped` true) or cleared (false)."""

    type: ClassVar[str] = "stop"
    stopped: bool


@dataclass(frozen=True)
class ControlEvent(Event):
    """Who holds control now (the client id; None: nobody) and the person who took it."""

    type: ClassVar[str] = "control"
    holder: str | None
    holder_name: str | None = None


@dataclass(frozen=True)
class SimResetEvent(Event):
    """The sim's scene was rebuilt from `seed` and `scene`; `phase` is the console's after it."""

    type: ClassVar[str] = "sim_reset"
    seed: int
    scene: str
    phase: str


@dataclass(frozen=True)
class ReplayEndedEvent(Event):
    """Playback reached the end of `recording` (positions [s] in the recording)."""

    type: ClassVar[str] = "replay_ended"
    recording: str
    position_s: float
    duration_s: float


@dataclass(frozen=True)
class Pick3DEvent(Event):
    """Two points picked in the 3D view, projected into scan `scan_id`'s 2D view [u, v] [px]."""

    type: ClassVar[str] = "pick_3d"
    scan_id: str | None
    p1: list[float]
    p2: list[float]

"""Grasp plans and their outcomes on disk (`<data_dir>/grasps/<id>.json`), and the audit log
(`<data_dir>/audit.jsonl`: one JSON line per approval, abort, stop, clear, manual command).

Both survive a restart; a grasp found `executing` at start-up was cut short and comes back
`failed` with that reason.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Mapping
from contextvars import ContextVar
from dataclasses import KW_ONLY, dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from server.errors import InvalidInputError, NotFoundError
from server.pipeline.planning import GraspPose, IKSummary
from server.pipeline.pose import Pose
from server.scans.store import StorageError, _atomic_write, new_scan_id

log = logging.getLogger(__name__)

# The person a request acts for (`server.operators`), set by the API once it has checked the
# request's token. The audit log reads it here, so that every line a request writes names who
# did it without each console call carrying the name along; it follows the request into
# `asyncio.to_thread` and FastAPI's thread pool, which copy the context.
AUDIT_OPERATOR: ContextVar[str | None] = ContextVar("seagrasp_audit_operator", default=None)

GraspStatus = Literal["planned", "executing", "succeeded", "failed", "aborted"]

Pixel = tuple[float, float]  # [u, v] (u = column, v = row) [px]
Point3 = tuple[float, float, float]  # x, y, z [m]


@dataclass(frozen=True)
class ExecutionStep:
    """One entry of a grasp's `steps`: a step begun, or a fact within one, at `robot_time_s`
    [s] (None: the robot's state could not be read then). The details a step has are set, the
    rest None; JSON `{step, robot_time_s, <the details set>}` (the API's and the files')."""

    step: str
    robot_time_s: float | None
    _: KW_ONLY
    # The order of the JSON's keys (each step's details keep the order they always had).
    mode: str | None = None  # put_down: "place" | "release"
    hand_world_m: Point3 | None = None  # lift: H where the jaw closed, world [m]
    residual_m: float | None = None  # correction: the re-solved arm's position error [m]
    rise_m: float | None = None  # lifted: the hand's rise along -G's Z [m]
    slow: bool | None = None  # lifted: the lift ran out of time short of `lift_m`
    lowered_m: float | None = None  # lowered: how far the vehicle heaved down [m]
    of_m: float | None = None  # lowered: of how far it was to [m]
    arrived: bool | None = None  # lowered: it got there (short: the object met the floor early)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"step": self.step, "robot_time_s": self.robot_time_s}
        for name in _STEP_DETAILS:
            value = getattr(self, name)
            if value is not None:
                out[name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ExecutionStep:
        """From `as_dict`'s JSON (InvalidInputError naming a detail no step has)."""
        details = {k: v for k, v in values.items() if k not in ("step", "robot_time_s")}
        unknown = sorted(set(details) - set(_STEP_DETAILS))
        if unknown or "step" not in values or "robot_time_s" not in values:
            raise InvalidInputError(
                f"a grasp step has step, robot_time_s and details among {', '.join(_STEP_DETAILS)}; "
                f"got {sorted(values)}"
            )
        if "hand_world_m" in details:
            details["hand_world_m"] = _point3(details["hand_world_m"], "a step's hand_world_m")
        return cls(values["step"], values["robot_time_s"], **details)


_STEP_DETAILS = tuple(f.name for f in fields(ExecutionStep) if f.kw_only)


def _point3(values: Any, what: str) -> Point3:
    if len(values) != 3:
        raise InvalidInputError(f"{what} must have 3 values [m], got {len(values)}")
    return values[0], values[1], values[2]


@dataclass
class GraspRecord:
    """One plan and what became of it (the JSON of `GET /api/grasps/{id}`)."""

    id: str
    scan_id: str
    created_utc: str
    # The clicks on the scan's 2D view.
    p1: Pixel
    p2: Pixel
    width_m: float
    status: GraspStatus = "planned"
    # G in the world (None: not planned yet; `{}` in the JSON).
    grasp: GraspPose | None = None
    depth_m: float = 0.0
    points_used: int = 0
    object_width_m: float = 0.0
    # The vehicle pose of the plan (world frame).
    vehicle_pose: Pose | None = None
    arm_joints: dict[str, float] = field(default_factory=dict)
    ik: IKSummary | None = None
    # The vehicle pose that puts H at the pre-grasp above G (the approach runs from it along
    # G's Z), and the jaw opening for the approach [rad].
    pregrasp_vehicle_pose: Pose | None = None
    # The vehicle pose the arm swings to its grasp posture from, over the pre-grasp high
    # enough for the swing to clear the scanned surfaces (None: the pre-grasp's, as older
    # plans have it).
    staging_vehicle_pose: Pose | None = None
    jaw_open_rad: float = 0.6
    floor_z_m: float = 0.0
    # Vehicle navigation pose when the plan was made (a plan is stale once it drifted away).
    planned_from_vehicle: Pose | None = None
    # The slab's filtered points, world [m].
    cropped_points: tuple[Point3, ...] = ()
    step: str | None = None
    error: str | None = None
    steps: list[ExecutionStep] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The record as JSON types, keys in field order; poses as `{x, y, z, yaw}`, a missing
        pose, grasp or IK as `{}` (the API's and the files' shape)."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        for key in _POSE_FIELDS:
            pose = getattr(self, key)
            out[key] = pose.as_xyz_yaw_dict() if pose is not None else {}
        out |= {
            "p1": list(self.p1),
            "p2": list(self.p2),
            "grasp": self.grasp.as_dict() if self.grasp is not None else {},
            "arm_joints": dict(self.arm_joints),
            "ik": self.ik.as_dict() if self.ik is not None else {},
            "cropped_points": [list(p) for p in self.cropped_points],
            "steps": [s.as_dict() for s in self.steps],
        }
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> GraspRecord:
        """The record from `as_dict`'s JSON (an empty pose, grasp or IK, as older files may
        hold, is None). Raises InvalidInputError, KeyError or TypeError for another shape."""
        poses = {
            key: Pose.from_dict(values[key]) if values.get(key) else None for key in _POSE_FIELDS
        }
        typed: dict[str, Any] = {
            "p1": _pixel(values["p1"], "p1"),
            "p2": _pixel(values["p2"], "p2"),
            "grasp": GraspPose.from_dict(values["grasp"]) if values.get("grasp") else None,
            "ik": IKSummary.from_dict(values["ik"]) if values.get("ik") else None,
            "cropped_points": tuple(
                _point3(p, "a cropped point") for p in values.get("cropped_points", ())
            ),
            "steps": [ExecutionStep.from_dict(s) for s in values.get("steps", ())],
        }
        return cls(**{**values, **poses, **typed})


_POSE_FIELDS = (
    "vehicle_pose",
    "pregrasp_vehicle_pose",
    "staging_vehicle_pose",
    "planned_from_vehicle",
)


def _pixel(values: Any, what: str) -> Pixel:
    if len(values) != 2:
        raise InvalidInputError(f"{what} must be [u, v] [px], got {len(values)} values")
    return values[0], values[1]


class GraspStore:
    """All grasp plans of this console, in memory and on disk. Thread-safe."""

    def __init__(self, data_dir: str | Path) -> None:
        self.root = Path(data_dir) / "grasps"
        self._lock = threading.Lock()
        self._records: dict[str, GraspRecord] = {}
        if self.root.is_dir():
            for path in sorted(self.root.glob("*.json")):
                try:
                    record = GraspRecord.from_dict(json.loads(path.read_text()))
                except (OSError, ValueError, TypeError, KeyError, InvalidInputError) as exc:
                    log.warning("skipping unreadable grasp %s: %s", path.name, exc)
                    continue
                if record.status == "executing":
                    record.status = "failed"
                    record.error = "interrupted: the console stopped during the execution"
                    self._write(record)
                self._records[record.id] = record

    def new_id(self) -> str:
        return "g" + new_scan_id()

    def add(self, record: GraspRecord) -> None:
        with self._lock:
            self._records[record.id] = record
        self.save(record)

    def save(self, record: GraspRecord) -> None:
        self._write(record)

    def _write(self, record: GraspRecord) -> None:
        try:
            _atomic_write(self.root / f"{record.id}.json", json.dumps(record.as_dict()).encode())
        except StorageError as exc:
            log.error("%s", exc)

    def get(self, grasp_id: str) -> GraspRecord:
        with self._lock:
            record = self._records.get(grasp_id)
        if record is None:
            raise NotFoundError(f"no grasp '{grasp_id}'")
        return record

    def list(self) -> list[GraspRecord]:
        with self._lock:
            return sorted(self._records.values(), key=lambda r: (r.created_utc, r.id))


class AuditLog:
    """Append-only JSON lines: time, operator (the person, `AUDIT_OPERATOR`), client, command,
    result."""

    def __init__(self, data_dir: str | Path) -> None:
        self.path = Path(data_dir) / "audit.jsonl"
        self._lock = threading.Lock()

    def append(self, client: str | None, command: str, result: str, **details: Any) -> None:
        entry = {
            "time_utc": datetime.now(UTC).isoformat(),
            "operator": AUDIT_OPERATOR.get(),
            "client": client,
            "command": command,
            "result": result,
            **details,
        }
        line = json.dumps(entry, default=str) + "\n"
        with self._lock:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with self.path.open("a") as fh:
                    fh.write(line)
                    fh.flush()
            except OSError as exc:
                log.error("cannot append to the audit log %s: %s", self.path, exc)

    def entries(self) -> list[dict[str, Any]]:
        try:
            return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
        except FileNotFoundError:
            return []

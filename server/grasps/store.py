"""Grasp plans and their outcomes on disk (`<data_dir>/grasps/<id>.json`), and the audit log
(`<data_dir>/audit.jsonl`: one JSON line per approval, abort, stop, clear, manual command).

Both survive a restart; a grasp found `executing` at start-up was cut short and comes back
`failed` with that reason.
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from server.errors import InvalidInputError, NotFoundError
from server.pipeline.pose import Pose
from server.scans.store import StorageError, _atomic_write, new_scan_id

log = logging.getLogger(__name__)

GraspStatus = Literal["planned", "executing", "succeeded", "failed", "aborted"]


@dataclass
class GraspRecord:
    """One plan and what became of it (the JSON of `GET /api/grasps/{id}`)."""

    id: str
    scan_id: str
    created_utc: str
    p1: list[float]
    p2: list[float]
    width_m: float
    status: GraspStatus = "planned"
    # G in the world: position [m] and orientation (w, x, y, z).
    grasp: dict[str, list[float]] = field(default_factory=dict)
    depth_m: float = 0.0
    points_used: int = 0
    object_width_m: float = 0.0
    # The vehicle pose of the plan (world frame).
    vehicle_pose: Pose | None = None
    arm_joints: dict[str, float] = field(default_factory=dict)
    ik: dict[str, Any] = field(default_factory=dict)
    # The vehicle pose that puts H at the pre-grasp above G (the approach runs from it along
    # G's Z), and the jaw opening for the approach [rad].
    pregrasp_vehicle_pose: Pose | None = None
    jaw_open_rad: float = 0.6
    floor_z_m: float = 0.0
    # Vehicle navigation pose when the plan was made (a plan is stale once it drifted away).
    planned_from_vehicle: Pose | None = None
    cropped_points: list[list[float]] = field(default_factory=list)
    step: str | None = None
    error: str | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The record as JSON types; poses as `{x, y, z, yaw}` (the API's and the files' shape)."""
        out = asdict(self)
        for key in _POSE_FIELDS:
            pose = getattr(self, key)
            out[key] = pose.as_xyz_yaw_dict() if pose is not None else {}
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> GraspRecord:
        """The record from `as_dict`'s JSON (an empty pose, as older files may hold, is None)."""
        poses = {
            key: Pose.from_dict(values[key]) if values.get(key) else None for key in _POSE_FIELDS
        }
        return cls(**{**values, **poses})


_POSE_FIELDS = ("vehicle_pose", "pregrasp_vehicle_pose", "planned_from_vehicle")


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
    """Append-only JSON lines: time, client, command, result."""

    def __init__(self, data_dir: str | Path) -> None:
        self.path = Path(data_dir) / "audit.jsonl"
        self._lock = threading.Lock()

    def append(self, client: str | None, command: str, result: str, **details: Any) -> None:
        entry = {
            "time_utc": datetime.now(UTC).isoformat(),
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

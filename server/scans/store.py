"""Scans on disk under `<data_dir>/scans/<id>/`: meta.json, cloud.ply, view.jpg.

Every file is written atomically (a temporary file, then `os.replace`), so a crash leaves
the previous complete version. A scan found `running` at start-up was cut short by a crash or
a restart: it is listed as `failed` with that reason, and its points are kept.
"""

from __future__ import annotations

import io
import json
import logging
import os
import secrets
import tempfile
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from plyfile import PlyData, PlyElement

from server.errors import InvalidInputError, NotFoundError, SeagraspError
from server.pipeline.motion import TrajectorySample

log = logging.getLogger(__name__)

ScanStatus = Literal["running", "done", "failed", "aborted"]

Row4 = tuple[float, float, float, float]
# A (4, 4) homogeneous transform, row by row: immutable, and `np.asarray` gives the matrix.
Matrix4x4 = tuple[Row4, Row4, Row4, Row4]


def matrix4x4(T: npt.ArrayLike) -> Matrix4x4:  # noqa: N803
    """The (4, 4) transform `T` (an array or nested lists) as a `Matrix4x4` of floats."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise InvalidInputError(f"a transform must have shape (4, 4), got {M.shape}")
    a, b, c, d = (tuple(row) for row in M.tolist())
    return a, b, c, d


@dataclass(frozen=True)
class SweepParams:
    """The sweep a scan ran (its `ScanParams` with the config's values filled in): the robot's
    sweep joint `joint` from `sweep_from` to `sweep_to` at `speed` [the joint's unit: rad and
    rad/s, or m and m/s]. `joint` is None for a scan from before robot packages, which named
    no joint (it was the ARM 5E package's sweep joint).

    JSON (the API's and the files'): `{elbow_from, elbow_to, speed}` as scans have always had
    it (`elbow_from`, `elbow_to`: the sweep's range under its first names, whatever the
    joint), then `sweep_joint`, `sweep_from`, `sweep_to` once a joint is known."""

    sweep_from: float
    sweep_to: float
    speed: float
    joint: str | None = None

    def as_dict(self) -> dict[str, float | str]:
        out: dict[str, float | str] = {
            "elbow_from": self.sweep_from,
            "elbow_to": self.sweep_to,
            "speed": self.speed,
        }
        if self.joint is not None:
            out |= {
                "sweep_joint": self.joint,
                "sweep_from": self.sweep_from,
                "sweep_to": self.sweep_to,
            }
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SweepParams:
        """From `as_dict`'s JSON (InvalidInputError for other keys, or a range whose two names
        disagree)."""
        old, new = {"elbow_from", "elbow_to", "speed"}, {"sweep_joint", "sweep_from", "sweep_to"}
        if set(values) not in (old, old | new):
            raise InvalidInputError(
                "a scan's params are elbow_from, elbow_to, speed (and sweep_joint, sweep_from, "
                f"sweep_to); got {sorted(values)}"
            )
        if "sweep_joint" not in values:
            return cls(values["elbow_from"], values["elbow_to"], values["speed"])
        for name, alias in (("sweep_from", "elbow_from"), ("sweep_to", "elbow_to")):
            if values[name] != values[alias]:
                raise InvalidInputError(
                    f"a scan's params disagree: {name} = {values[name]}, {alias} = {values[alias]}"
                )
        return cls(values["sweep_from"], values["sweep_to"], values["speed"], values["sweep_joint"])


class StorageError(SeagraspError):
    """The data directory cannot be written (full disk, permissions)."""

    code = "storage_error"
    http_status = 507


@dataclass
class ScanRecord:
    """What the console knows of one scan (the JSON of `GET /api/scans/{id}`)."""

    id: str
    created_utc: str
    status: ScanStatus = "running"
    progress: float = 0.0
    frames: int = 0
    frames_received: int = 0
    points: int = 0
    error: str | None = None
    # WMC0: the camera's OpenCV optical frame at scan start, in the world (4x4).
    T_world_camera: Matrix4x4 | None = None
    # Estimated camera displacement 0Mt: t [s of robot time since start], x y z [m], yaw [rad].
    trajectory: list[TrajectorySample] = field(default_factory=list)
    # The sweep (None until the scan has one; `{}` in the JSON).
    params: SweepParams | None = None
    roi: list[int] | None = None
    started_robot_s: float | None = None
    # The laser calibration the scan used (`GET /api/calibration/laser`'s body), or None for
    # the kinematic model alone.
    laser_calibration: dict[str, Any] | None = None
    # "single" or "auto" (the console chose the later sweeps), and one entry per sweep run so
    # far: {frames, points (in the fused cloud), residual_mm, reason, vehicle_offset}.
    coverage: str = "single"
    sweeps: list[dict[str, Any]] = field(default_factory=list)
    # The object's box [x, y, w, h] the operator marked (pixels of K), or None; the sweeps
    # planned at the start and since (`PlannedSweep.as_dict`: vehicle_offset, sweep_from,
    # sweep_to, speed, reason).
    roi_object: list[int] | None = None
    planned_sweeps: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The record as JSON types, keys in field order (the API's and the files' shape)."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out |= {
            "T_world_camera": (
                [list(row) for row in self.T_world_camera]
                if self.T_world_camera is not None
                else None
            ),
            "trajectory": [s.as_dict() for s in self.trajectory],
            "params": self.params.as_dict() if self.params is not None else {},
            "roi": list(self.roi) if self.roi is not None else None,
            "roi_object": list(self.roi_object) if self.roi_object is not None else None,
            "planned_sweeps": [dict(p) for p in self.planned_sweeps],
        }
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ScanRecord:
        """The record from `as_dict`'s JSON. Raises InvalidInputError, KeyError or TypeError
        for another shape."""
        T = values.get("T_world_camera")
        typed: dict[str, Any] = {
            "T_world_camera": matrix4x4(T) if T is not None else None,
            "trajectory": [TrajectorySample.from_dict(s) for s in values.get("trajectory", ())],
            "params": SweepParams.from_dict(values["params"]) if values.get("params") else None,
        }
        return cls(**{**values, **typed})


def new_scan_id() -> str:
    """Unique across restarts; in creation order only to the second (two made in the same
    second order by their random suffix), so stores order records by `created_utc`."""
    return f"{datetime.now(UTC):%Y%m%dT%H%M%S}-{secrets.token_hex(2)}"


def _atomic_write(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise StorageError(f"cannot write {path}: {exc.strerror or exc}") from None


def ply_bytes(points_world: npt.NDArray[np.float64], colors_rgb: npt.NDArray[np.uint8]) -> bytes:
    """Binary little-endian PLY: x y z float32 [m, world frame] and red green blue uint8."""
    vertex = np.empty(
        len(points_world),
        dtype=[
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ],
    )
    if len(points_world):
        vertex["x"], vertex["y"], vertex["z"] = np.asarray(points_world, dtype=np.float32).T
        vertex["red"], vertex["green"], vertex["blue"] = np.asarray(colors_rgb, dtype=np.uint8).T
    ply = PlyData(
        [PlyElement.describe(vertex, "vertex")],
        byte_order="<",
        comments=["seagrasp scan cloud, world frame, metres"],
    )
    buf = io.BytesIO()
    ply.write(buf)
    return buf.getvalue()


def read_ply(data: bytes | Path) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8]]:
    """Points (N, 3) [m] and colours (N, 3) of a PLY written by `ply_bytes`."""
    ply = PlyData.read(io.BytesIO(data) if isinstance(data, bytes) else str(data))
    v = ply["vertex"].data
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    colors = np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.uint8)
    return points, colors


class ScanStore:
    """All scans of this console, in memory and under `<data_dir>/scans`. Thread-safe."""

    def __init__(self, data_dir: str | Path, *, load: bool = True) -> None:
        """`load`: list the scans already there, marking those left running as failed. False
        for a store that only adds its own scans to a folder a console may be using."""
        self.root = Path(data_dir) / "scans"
        self._lock = threading.Lock()
        self._records: dict[str, ScanRecord] = {}
        if load:
            self._load()

    def _load(self) -> None:
        if not self.root.is_dir():
            return
        for meta in sorted(self.root.glob("*/meta.json")):
            try:
                record = ScanRecord.from_dict(json.loads(meta.read_text()))
            except (OSError, ValueError, TypeError, KeyError, InvalidInputError) as exc:
                log.warning("skipping unreadable scan %s: %s", meta.parent.name, exc)
                continue
            if record.status == "running":
                record.status = "failed"
                record.error = (
                    "interrupted: the console stopped while this scan ran (points so far kept)"
                )
                try:
                    self.save_meta(record)
                except StorageError as exc:
                    log.warning("%s", exc)
            self._records[record.id] = record

    def create(self, record: ScanRecord) -> None:
        with self._lock:
            self._records[record.id] = record
        self.save_meta(record)

    def list(self) -> list[ScanRecord]:
        with self._lock:
            return sorted(self._records.values(), key=lambda r: (r.created_utc, r.id))

    def get(self, scan_id: str) -> ScanRecord:
        with self._lock:
            record = self._records.get(scan_id)
        if record is None:
            raise NotFoundError(f"no scan '{scan_id}'")
        return record

    def latest(self) -> ScanRecord | None:
        records = self.list()
        return records[-1] if records else None

    def dir(self, scan_id: str) -> Path:
        return self.root / scan_id

    def save_meta(self, record: ScanRecord) -> None:
        _atomic_write(
            self.dir(record.id) / "meta.json", json.dumps(record.as_dict(), indent=1).encode()
        )

    def save_cloud(
        self, scan_id: str, points_world: npt.NDArray[np.float64], colors: npt.NDArray[np.uint8]
    ) -> None:
        _atomic_write(self.dir(scan_id) / "cloud.ply", ply_bytes(points_world, colors))

    def save_view(self, scan_id: str, rgb: npt.NDArray[np.uint8]) -> None:
        ok, buf = cv2.imencode(
            ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
        )
        if not ok:
            raise StorageError("could not encode the scan's 2D view as JPEG")
        _atomic_write(self.dir(scan_id) / "view.jpg", buf.tobytes())
        # The lossless copy the grasp planner's overlays and tests read.
        ok, png = cv2.imencode(
            ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
        )
        if ok:
            _atomic_write(self.dir(scan_id) / "view.png", png.tobytes())

    def cloud_path(self, scan_id: str) -> Path:
        self.get(scan_id)
        path = self.dir(scan_id) / "cloud.ply"
        if not path.exists():
            raise NotFoundError(f"scan '{scan_id}' has no cloud yet")
        return path

    def view_path(self, scan_id: str) -> Path:
        self.get(scan_id)
        path = self.dir(scan_id) / "view.jpg"
        if not path.exists():
            raise NotFoundError(f"scan '{scan_id}' has no 2D view yet")
        return path

    def load_cloud(self, scan_id: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8]]:
        return read_ply(self.cloud_path(scan_id))

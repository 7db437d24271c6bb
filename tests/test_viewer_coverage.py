"""The 3D view's coverage layer, checked through viser's server API: once a scan has ended,
its shadow cells lie on its floor exactly where their corners' rays from the scan's camera
meet it; a running scan shows none (the last scan's goes), and each scan's coverage is
asked for once."""

from __future__ import annotations

from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from server.config import load_config
from server.drivers.base import CameraInfo, RobotState
from server.pipeline.coverage import LIT, SHADOW, UNSWEPT, CoverageMap
from server.pipeline.floor_model import FloorModel
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.pose import Pose
from server.scans.store import ScanRecord, matrix4x4
from server.viewer import COVERAGE_NODE, SceneViewer, project

CAMERA = CameraInfo(width=320, height=240, fx=277.0, fy=277.0, cx=159.5, cy=119.5)
# A floor that is neither level nor at z = 0: the cells must lie on it, not on the grid.
FLOOR = FloorModel(np.array([0.03, -0.02, 0.05]), 0.001, 0.004, np.zeros(2), 0.02, np.zeros((0, 0)))


@pytest.fixture(scope="module")
def viewer() -> Iterator[SceneViewer]:
    v = SceneViewer("127.0.0.1", 0, robot=load_config().robot)
    v._camera = CAMERA
    yield v
    v.close()


def _coverage() -> CoverageMap:
    """A 6 x 10 map of 8 px cells over [100, 60, 80, 46]: a block of shadow (3 x 4 cells)
    and one lone shadow cell in the last, cut-short row (6 px high)."""
    cells = np.full((6, 10), LIT, np.uint8)
    cells[1:4, 2:6] = SHADOW
    cells[5, 9] = SHADOW
    cells[0, 0] = UNSWEPT
    return CoverageMap((100, 60, 80, 46), "object", 8, cells)


class FakeConsole:
    def __init__(self) -> None:
        self.records: list[ScanRecord] = []
        self.asked: list[str] = []
        self.scans = SimpleNamespace(load_cloud=self._cloud)
        self.grasps = SimpleNamespace(list=lambda: [])
        self.phase = "scanned"

    def _cloud(self, scan_id: str) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((5, 3)), np.zeros((5, 3), np.uint8)

    def current_scan(self) -> ScanRecord | None:
        return self.records[-1] if self.records else None

    def scan_coverage(self, scan_id: str) -> tuple[CoverageMap, ScanRecord, Any]:
        self.asked.append(scan_id)
        record = next(r for r in self.records if r.id == scan_id)
        return _coverage(), record, FLOOR


def _scan(scan_id: str, T: np.ndarray, status: str) -> ScanRecord:
    return ScanRecord(
        id=scan_id,
        created_utc="2026-01-01T00:00:00+00:00",
        status=status,
        points=5,
        T_world_camera=matrix4x4(T),
    )


STATE = RobotState(stamp_s=1.0, vehicle=Pose(0.0, 0.0, 1.35, 0.0), joints={})


def test_the_shadow_cells_lie_on_the_floor_where_the_scans_camera_saw_them(
    viewer: SceneViewer,
) -> None:
    T = RobotKinematics.from_robot(load_config().robot).T_world_camera((0.0, 0.0, 1.35, 0.3))
    console = FakeConsole()
    console.records.append(_scan("c1", T, "running"))
    viewer.update(console, STATE)
    assert viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is None
    assert console.asked == []  # nothing while the scan runs
    console.records[-1].status = "done"
    viewer.update(console, STATE)
    viewer.update(console, STATE)
    assert console.asked == ["c1"]  # once per scan
    node = viewer.server.scene.get_handle_by_name(COVERAGE_NODE)
    assert node is not None and node.visible
    v = np.asarray(node.vertices, dtype=np.float64)
    f = np.asarray(node.faces)
    assert viewer.coverage_cells == 13 and len(f) == 2 * 13
    # By hand: the shadow cells' corners [px]; the last row stops at the box's edge (v = 106).
    corners = set()
    for r, c in [(r, c) for r in range(1, 4) for c in range(2, 6)] + [(5, 9)]:
        u0, v0 = 100 + 8 * c, 60 + 8 * r
        u1, v1 = min(u0 + 8, 180), min(v0 + 8, 106)
        corners |= {(u0, v0), (u1, v0), (u1, v1), (u0, v1)}
    uv = project(v, T, CAMERA.K)
    got = {(round(a, 2), round(b, 2)) for a, b in uv[np.unique(f)]}
    assert got == {(float(a), float(b)) for a, b in corners}
    # Each vertex is 2 mm over the floor's plane, along its normal.
    a, b, c = FLOOR.plane
    height = (v[:, 2] - a * v[:, 0] - b * v[:, 1] - c) / np.sqrt(1 + a * a + b * b)
    np.testing.assert_allclose(height, 0.002, atol=2e-6)
    # A new scan hides it until it ends; a reset scene takes it away.
    console.records.append(_scan("c2", T, "running"))
    viewer.update(console, STATE)
    assert viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is None
    console.records[-1].status = "aborted"
    viewer.update(console, STATE)
    assert console.asked == ["c1", "c2"]
    assert viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is not None
    console.records.clear()
    viewer.update(console, STATE)
    assert viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is None


def test_a_console_without_coverage_or_a_scan_without_points_draws_none(
    viewer: SceneViewer,
) -> None:
    T = RobotKinematics.from_robot(load_config().robot).T_world_camera((0.0, 0.0, 1.35, 0.0))
    console = FakeConsole()
    empty = _scan("e1", T, "failed")
    empty.points = 0
    console.records.append(empty)
    viewer.update(console, STATE)
    assert console.asked == [] and viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is None
    old = SimpleNamespace(
        current_scan=lambda: _scan("o1", T, "done"),
        scans=console.scans,
        grasps=console.grasps,
        phase="scanned",
    )
    viewer.update(old, STATE)  # a console without scan_coverage
    assert viewer.server.scene.get_handle_by_name(COVERAGE_NODE) is None

"""Grasp records on disk: poses as `{x, y, z, yaw}` JSON, `Pose` in memory, across a restart."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from server.grasps.store import GraspRecord, GraspStore
from server.pipeline.pose import Pose


def _record(**poses: Pose | None) -> GraspRecord:
    return GraspRecord(
        id="g1",
        scan_id="s1",
        created_utc="2026-01-01T00:00:00+00:00",
        p1=[1.0, 2.0],
        p2=[3.0, 4.0],
        width_m=0.03,
        **poses,
    )


def test_poses_are_written_as_the_api_shape_and_read_back_as_poses(tmp_path: Path) -> None:
    planned, pre, nav = (
        Pose(1.0, -2.0, 1.3, 0.5),
        Pose(1.0, -2.0, 1.45, 0.5),
        Pose(0.9, -2.1, 1.4, 0.4),
    )
    GraspStore(tmp_path).add(
        _record(vehicle_pose=planned, pregrasp_vehicle_pose=pre, planned_from_vehicle=nav)
    )
    on_disk = json.loads((tmp_path / "grasps" / "g1.json").read_text())
    assert on_disk["vehicle_pose"] == {"x": 1.0, "y": -2.0, "z": 1.3, "yaw": 0.5}
    assert on_disk["planned_from_vehicle"] == {"x": 0.9, "y": -2.1, "z": 1.4, "yaw": 0.4}
    again = GraspStore(tmp_path).get("g1")  # a restarted console
    assert (again.vehicle_pose, again.pregrasp_vehicle_pose, again.planned_from_vehicle) == (
        planned,
        pre,
        nav,
    )


def test_a_record_without_poses_loads_with_none(tmp_path: Path) -> None:
    GraspStore(tmp_path).add(_record())
    on_disk = json.loads((tmp_path / "grasps" / "g1.json").read_text())
    assert on_disk["vehicle_pose"] == {} and on_disk["pregrasp_vehicle_pose"] == {}
    assert GraspStore(tmp_path).get("g1").vehicle_pose is None


def test_an_unreadable_pose_skips_that_record_only(tmp_path: Path) -> None:
    store = GraspStore(tmp_path)
    store.add(_record(vehicle_pose=Pose(0.0, 0.0, 1.0, 0.0)))
    bad = json.loads((tmp_path / "grasps" / "g1.json").read_text()) | {
        "id": "g2",
        "vehicle_pose": {"x": 1.0},
    }
    (tmp_path / "grasps" / "g2.json").write_text(json.dumps(bad))
    assert [r.id for r in GraspStore(tmp_path).list()] == ["g1"]


def test_plans_made_in_the_same_second_list_in_the_order_they_were_made(tmp_path: Path) -> None:
    # Ids carry the second and a random suffix: by id alone this pair would list backwards.
    store = GraspStore(tmp_path)
    first, second = "g20260101T000000-ffff", "g20260101T000000-0000"
    store.add(replace(_record(), id=first, created_utc="2026-01-01T00:00:00.100000+00:00"))
    store.add(replace(_record(), id=second, created_utc="2026-01-01T00:00:00.900000+00:00"))
    assert [r.id for r in store.list()] == [first, second]
    assert [r.id for r in GraspStore(tmp_path).list()] == [first, second]  # after a restart

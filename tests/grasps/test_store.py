"""Grasp records on disk: today's JSON (poses as `{x, y, z, yaw}`) read into typed values
(`Pose`, `GraspPose`, `IKSummary`, `ExecutionStep`) and written back byte for byte, across a
restart."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from server.api.routes.grasps import GraspStatus
from server.grasps.store import ExecutionStep, GraspRecord, GraspStore
from server.pipeline.planning import GraspPose, IKSummary
from server.pipeline.pose import Pose


def _record(**poses: Pose | None) -> GraspRecord:
    return GraspRecord(
        id="g1",
        scan_id="s1",
        created_utc="2026-01-01T00:00:00+00:00",
        p1=(1.0, 2.0),
        p2=(3.0, 4.0),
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


# A plan that was executed and then put down, as `GET /api/grasps/{id}` and its file show it.
GRASP_JSON = """{
 "id": "g20260101T000000-ab12", "scan_id": "20260101T000000-cd34",
 "created_utc": "2026-01-01T00:00:00.500000+00:00",
 "p1": [120.0, 100.5], "p2": [200.0, 140.25], "width_m": 0.03, "status": "succeeded",
 "grasp": {"position": [0.8, 0.05, 0.1], "quaternion_wxyz": [0.0, 1.0, 0.0, 0.0]},
 "depth_m": 0.021, "points_used": 250, "object_width_m": 0.062,
 "vehicle_pose": {"x": 0.2, "y": 0.4, "z": 1.3, "yaw": -0.5},
 "arm_joints": {"Slew": 0.5, "Shoulder": 0.8, "Elbow": 0.3, "JawRotate": 0.0},
 "ik": {"converged": true, "position_error_m": 1.5e-05, "orientation_error_rad": 0.0002,
        "iterations": 12},
 "pregrasp_vehicle_pose": {"x": 0.2, "y": 0.4, "z": 1.45, "yaw": -0.5},
 "staging_vehicle_pose": {"x": 0.2, "y": 0.4, "z": 1.51, "yaw": -0.5},
 "jaw_open_rad": 0.55, "floor_z_m": -0.01,
 "planned_from_vehicle": {"x": 0.1, "y": 0.3, "z": 1.5, "yaw": -0.4},
 "cropped_points": [[0.8, 0.0, 0.1], [0.81, 0.01, 0.105]],
 "step": "placed back", "error": null,
 "steps": [
  {"step": "start", "robot_time_s": 10.0},
  {"step": "pre_grasp", "robot_time_s": 10.1},
  {"step": "correction", "robot_time_s": 14.0, "residual_m": 0.001},
  {"step": "lift", "robot_time_s": 15.0, "hand_world_m": [0.8, 0.05, 0.12]},
  {"step": "lifted", "robot_time_s": 19.0, "rise_m": 0.2, "slow": false},
  {"step": "put_down", "robot_time_s": 20.0, "mode": "place"},
  {"step": "lowered", "robot_time_s": 22.0, "lowered_m": 0.19, "of_m": 0.2, "arrived": true},
  {"step": "open", "robot_time_s": null}
 ]
}"""


def _full_record() -> GraspRecord:
    return GraspRecord(
        id="g20260101T000000-ab12",
        scan_id="20260101T000000-cd34",
        created_utc="2026-01-01T00:00:00.500000+00:00",
        p1=(120.0, 100.5),
        p2=(200.0, 140.25),
        width_m=0.03,
        status="succeeded",
        grasp=GraspPose((0.8, 0.05, 0.1), (0.0, 1.0, 0.0, 0.0)),
        depth_m=0.021,
        points_used=250,
        object_width_m=0.062,
        vehicle_pose=Pose(0.2, 0.4, 1.3, -0.5),
        arm_joints={"Slew": 0.5, "Shoulder": 0.8, "Elbow": 0.3, "JawRotate": 0.0},
        ik=IKSummary(True, 1.5e-05, 0.0002, 12),
        pregrasp_vehicle_pose=Pose(0.2, 0.4, 1.45, -0.5),
        staging_vehicle_pose=Pose(0.2, 0.4, 1.51, -0.5),
        jaw_open_rad=0.55,
        floor_z_m=-0.01,
        planned_from_vehicle=Pose(0.1, 0.3, 1.5, -0.4),
        cropped_points=((0.8, 0.0, 0.1), (0.81, 0.01, 0.105)),
        step="placed back",
        steps=[
            ExecutionStep("start", 10.0),
            ExecutionStep("pre_grasp", 10.1),
            ExecutionStep("correction", 14.0, residual_m=0.001),
            ExecutionStep("lift", 15.0, hand_world_m=(0.8, 0.05, 0.12)),
            ExecutionStep("lifted", 19.0, rise_m=0.2, slow=False),
            ExecutionStep("put_down", 20.0, mode="place"),
            ExecutionStep("lowered", 22.0, lowered_m=0.19, of_m=0.2, arrived=True),
            ExecutionStep("open", None),
        ],
    )


def test_a_record_with_every_field_set_survives_its_json() -> None:
    record = _full_record()
    assert GraspRecord.from_dict(json.loads(json.dumps(record.as_dict()))) == record


def test_todays_json_loads_as_typed_values_and_is_written_back_unchanged(tmp_path: Path) -> None:
    record = GraspRecord.from_dict(json.loads(GRASP_JSON))
    assert record == _full_record()
    assert record.grasp is not None and record.grasp.position_m == (0.8, 0.05, 0.1)
    np.testing.assert_allclose(record.grasp.as_matrix()[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    assert record.ik is not None and record.ik.iterations == 12
    assert record.steps[3].hand_world_m == (0.8, 0.05, 0.12)
    # The file a console writes is byte for byte the one it read (keys, order and values).
    text = json.dumps(json.loads(GRASP_JSON))
    (tmp_path / "grasps").mkdir()
    path = tmp_path / "grasps" / f"{record.id}.json"
    path.write_text(text)
    store = GraspStore(tmp_path)
    store.save(store.get(record.id))
    assert path.read_text() == text
    # And the API shows the same JSON (the model keeps a subset of the keys, in its own order).
    shown = GraspStatus.of(store.get(record.id)).model_dump(mode="json")
    assert shown == {k: v for k, v in json.loads(GRASP_JSON).items() if k in shown}
    assert set(shown) == set(GraspStatus.model_fields)


def test_a_plan_without_grasp_and_ik_writes_them_empty_and_reads_them_as_none(
    tmp_path: Path,
) -> None:
    GraspStore(tmp_path).add(_record())
    on_disk = json.loads((tmp_path / "grasps" / "g1.json").read_text())
    assert on_disk["grasp"] == {} and on_disk["ik"] == {} and on_disk["steps"] == []
    assert on_disk["p1"] == [1.0, 2.0] and on_disk["cropped_points"] == []
    again = GraspStore(tmp_path).get("g1")
    assert (again.grasp, again.ik, again.p1) == (None, None, (1.0, 2.0))


def test_a_step_with_a_detail_no_step_has_skips_that_record_only(tmp_path: Path) -> None:
    store = GraspStore(tmp_path)
    store.add(_record())
    bad = json.loads(GRASP_JSON) | {
        "id": "g2",
        "steps": [{"step": "start", "robot_time_s": 1.0, "speed": 3}],
    }
    (tmp_path / "grasps" / "g2.json").write_text(json.dumps(bad))
    assert [r.id for r in GraspStore(tmp_path).list()] == ["g1"]

"""Scan records on disk: today's `meta.json` read into typed values (WMC0, the sweep's
parameters, the trajectory) and written back byte for byte, across a restart."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from server.api.routes.scans import ScanStatus
from server.pipeline.motion import TrajectorySample
from server.scans.store import ScanRecord, ScanStore, SweepParams

# A finished scan, as `GET /api/scans/{id}` and its meta.json show it.
SCAN_JSON = """{
 "id": "20260101T000000-cd34", "created_utc": "2026-01-01T00:00:00.250000+00:00",
 "status": "done", "progress": 1.0, "frames": 120, "frames_received": 121, "points": 4000,
 "error": null,
 "T_world_camera": [[1.0, 0.0, 0.0, 0.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.15],
                    [0.0, 0.0, 0.0, 1.0]],
 "trajectory": [{"t": 0.0, "x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0},
                {"t": 0.033, "x": 0.0012, "y": -0.0004, "z": 1e-05, "yaw": -0.002}],
 "params": {"elbow_from": 1.2, "elbow_to": 0.4, "speed": 0.3},
 "roi": [140, 100, 40, 40], "started_robot_s": 12.5
}"""


def _full_record() -> ScanRecord:
    return ScanRecord(
        id="20260101T000000-cd34",
        created_utc="2026-01-01T00:00:00.250000+00:00",
        status="done",
        progress=1.0,
        frames=120,
        frames_received=121,
        points=4000,
        T_world_camera=(
            (1.0, 0.0, 0.0, 0.5),
            (0.0, -1.0, 0.0, 0.0),
            (0.0, 0.0, -1.0, 1.15),
            (0.0, 0.0, 0.0, 1.0),
        ),
        trajectory=[
            TrajectorySample(0.0, 0.0, 0.0, 0.0, 0.0),
            TrajectorySample(0.033, 0.0012, -0.0004, 1e-05, -0.002),
        ],
        params=SweepParams(sweep_from=1.2, sweep_to=0.4, speed=0.3),
        roi=[140, 100, 40, 40],
        started_robot_s=12.5,
    )


def test_a_record_with_every_field_set_survives_its_json() -> None:
    record = _full_record()
    assert ScanRecord.from_dict(json.loads(json.dumps(record.as_dict()))) == record


def test_a_marked_box_and_its_planned_sweeps_survive_the_json_and_the_api(tmp_path: Path) -> None:
    record = _full_record()
    record.roi_object = [100, 80, 100, 80]
    record.planned_sweeps = [
        {
            "vehicle_offset": {"x": 0.0, "y": 0.0, "yaw": 0.0},
            "sweep_from": 1.27,
            "sweep_to": 2.12,
            "speed": 0.15,
            "reason": "the stripe starts and ends 12 px outside the box",
        }
    ]
    store = ScanStore(tmp_path)
    store.create(record)
    again = ScanStore(tmp_path).get(record.id)
    assert again == record
    shown = ScanStatus(**again.as_dict()).model_dump(mode="json")
    assert shown["roi_object"] == [100, 80, 100, 80]
    assert shown["planned_sweeps"] == record.planned_sweeps


def _with_tilt(scan: dict) -> dict:
    """The scan's JSON as written today: each trajectory entry with roll and pitch 0, no
    laser calibration (the kinematic model, all there was before it), one sweep's coverage
    with no sweeps recorded, and no marked object nor planned sweeps."""
    return scan | {
        "trajectory": [
            {k: e[k] for k in ("t", "x", "y", "z")} | {"roll": 0.0, "pitch": 0.0, "yaw": e["yaw"]}
            for e in scan["trajectory"]
        ],
        "laser_calibration": None,
        "coverage": "single",
        "sweeps": [],
        "roi_object": None,
        "planned_sweeps": [],
    }


def test_a_meta_json_from_before_the_tilt_loads_and_is_written_back_with_roll_and_pitch_0(
    tmp_path: Path,
) -> None:
    text = json.dumps(json.loads(SCAN_JSON), indent=1)
    meta = tmp_path / "scans" / "20260101T000000-cd34" / "meta.json"
    meta.parent.mkdir(parents=True)
    meta.write_text(text)
    store = ScanStore(tmp_path)  # a restarted console
    record = store.get("20260101T000000-cd34")
    assert record == _full_record()
    assert record.params is not None and record.params.speed == 0.3
    assert record.trajectory[1].t_s == 0.033
    assert (record.trajectory[1].roll, record.trajectory[1].pitch) == (0.0, 0.0)
    np.testing.assert_array_equal(np.asarray(record.T_world_camera)[:3, 3], [0.5, 0.0, 1.15])
    store.save_meta(record)
    # Every key it had, with its value, the trajectory's roll and pitch, and no calibration.
    today = _with_tilt(json.loads(SCAN_JSON))
    assert meta.read_text() == json.dumps(today, indent=1)
    # And the API shows the same JSON.
    shown = ScanStatus(**record.as_dict()).model_dump(mode="json")
    assert {k: shown[k] for k in today} == today


def test_a_tilted_trajectory_survives_its_json_and_the_api(tmp_path: Path) -> None:
    record = _full_record()
    record.trajectory[1] = TrajectorySample(
        0.033, 0.0012, -0.0004, 1e-05, -0.002, roll=0.01, pitch=-0.02
    )
    store = ScanStore(tmp_path)
    store.create(record)
    again = ScanStore(tmp_path).get(record.id)
    assert again == record
    shown = ScanStatus(**again.as_dict()).model_dump(mode="json")
    assert shown["trajectory"][1] == {
        "t": 0.033,
        "x": 0.0012,
        "y": -0.0004,
        "z": 1e-05,
        "roll": 0.01,
        "pitch": -0.02,
        "yaw": -0.002,
    }


def test_a_scan_before_its_first_frame_writes_empty_params_and_no_camera(tmp_path: Path) -> None:
    store = ScanStore(tmp_path)
    store.create(ScanRecord(id="s1", created_utc="2026-01-01T00:00:00+00:00", status="done"))
    on_disk = json.loads((tmp_path / "scans" / "s1" / "meta.json").read_text())
    assert on_disk["params"] == {} and on_disk["trajectory"] == []
    assert on_disk["T_world_camera"] is None
    again = ScanStore(tmp_path).get("s1")
    assert (again.params, again.T_world_camera, again.trajectory) == (None, None, [])


def test_an_unreadable_trajectory_skips_that_scan_only(tmp_path: Path) -> None:
    store = ScanStore(tmp_path)
    store.create(ScanRecord(id="s1", created_utc="2026-01-01T00:00:00+00:00", status="done"))
    bad = json.loads(SCAN_JSON) | {"id": "s2", "trajectory": [{"t": 0.0, "x": 0.0}]}
    (tmp_path / "scans" / "s2").mkdir()
    (tmp_path / "scans" / "s2" / "meta.json").write_text(json.dumps(bad))
    assert [r.id for r in ScanStore(tmp_path).list()] == ["s1"]

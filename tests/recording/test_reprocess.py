"""Offline reprocessing of a recorded sim scan: the recording's own config gives the live cloud
back, runs are deterministic, other parameters give another cloud, a file cut short still
reprocesses, and `seagrasp reprocess` writes the PLY."""

from __future__ import annotations

import numpy as np
import pytest

from server.cli import main
from server.pipeline.scan import clean_cloud
from server.recording import Recording
from server.recording import _messages as msg
from server.recording.reprocess import read_meta, reprocess, scan_config
from server.scans.store import read_ply


@pytest.fixture(scope="module")
def again(recorded):
    return reprocess(recorded.path)


def test_the_recordings_own_config_gives_the_live_cloud_back(recorded, again) -> None:
    assert again.status == "done" and again.error is None and not again.truncated
    assert again.frames == again.recorded_frames == recorded.record.frames
    assert list(again.roi) == recorded.record.roi
    assert again.points_world.shape == recorded.points_world.shape
    # Altitude is a float32 in sensor_msgs/Range: the only rounding between live and offline.
    np.testing.assert_allclose(again.points_world, recorded.points_world, rtol=0, atol=1e-6)


def test_reprocessing_is_deterministic(recorded, again) -> None:
    once_more = reprocess(recorded.path)
    np.testing.assert_array_equal(once_more.points_world, again.points_world)
    np.testing.assert_array_equal(once_more.colors, again.colors)


def test_other_parameters_give_another_cloud(recorded, again, tmp_path) -> None:
    toml = tmp_path / "other.toml"
    toml.write_text("[scan]\nmotion_compensation = false\ntemplate_px = 160\n")
    config = scan_config(read_meta(recorded.path), toml)
    assert config.scan.template_px == 160 and not config.scan.motion_compensation
    assert config.camera.width == 320  # the rest is the recording's own
    other = reprocess(recorded.path, config)
    assert other.status == "done" and other.frames == again.frames
    assert other.roi[2] == round(160 * 320 / 640) != again.roi[2]
    n = min(len(other.points_world), len(again.points_world))
    assert n > 1000
    assert len(other.points_world) != len(again.points_world) or not np.allclose(
        other.points_world[:n], again.points_world[:n], atol=1e-4
    )


def test_a_recording_cut_short_reprocesses_what_it_holds(recorded, again, tmp_path) -> None:
    data = recorded.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    part = reprocess(cut)
    assert part.truncated and 5 < part.frames < again.frames
    # The same frames give the same points: the live scan's own points of those frames, with
    # the finished cloud's cleaning.
    live = [
        msg.decode_point_cloud(m.data)
        for m in Recording(recorded.path).messages(["/seagrasp/scan/points"])
    ]
    stamps = [m.stamp_s for m in Recording(cut).messages(["/seagrasp/scan/joints"])][: part.frames]
    first = np.concatenate(
        [np.stack([c["x"], c["y"], c["z"]], axis=1) for t, _, c in live if t <= stamps[-1]]
    )
    np.testing.assert_allclose(part.points_world, first[clean_cloud(first)], atol=1e-6)


def test_the_command_writes_the_cloud(recorded, again, tmp_path, capsys) -> None:
    out = tmp_path / "cloud.ply"
    assert main(["reprocess", str(recorded.path), "--out", str(out)]) == 0
    points, _ = read_ply(out)
    np.testing.assert_allclose(points, again.points_world, atol=1e-6)  # PLY holds float32
    assert (
        f"{len(again.points_world)} points from {again.frames} of {again.frames} frames"
        in capsys.readouterr().out
    )
    assert main(["reprocess", str(tmp_path / "none.mcap"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_recording_made_before_the_laser_moved_to_its_own_table_gives_the_live_cloud(
    recorded, again
) -> None:
    # Recordings embed the whole config; before [laser] they held color_rgb and fan_deg in [sim.laser].
    meta = read_meta(recorded.path)
    old = dict(meta["config"])
    old["sim"] = dict(old["sim"], laser=dict(old["sim"]["laser"], **old.pop("laser")))
    assert "laser" not in old and "color_rgb" in old["sim"]["laser"]
    config = scan_config(dict(meta, config=old))
    assert config == recorded.config
    from_old = reprocess(recorded.path, config)
    np.testing.assert_array_equal(from_old.points_world, again.points_world)

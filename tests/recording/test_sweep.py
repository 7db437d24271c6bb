"""A live scan and its reprocessing end their sweep by the same rules: one `SweepMonitor`."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline import sweep
from server.recording.reprocess import reprocess

from .scans import record_scan


def test_the_live_scan_and_its_reprocessing_end_at_the_same_frame_for_the_same_reason(
    recorded,
) -> None:
    live = recorded.sweep_end
    assert live is not None and live.status == "done" and live.reason in ("swept", "stripe_gone")
    assert live.frame + 1 == recorded.record.frames  # the first frame comes before the sweep
    again = reprocess(recorded.path)
    assert again.sweep_end == live
    assert again.frames == recorded.record.frames


def test_a_change_of_the_rules_changes_both_alike(
    config, sim, tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rules that end the sweep as lost once 60 % of it is swept (whatever the track does) end
    the live scan and its reprocessing at the same frame, both failed with the same message."""
    update = sweep.SweepMonitor.update

    def early(
        self: sweep.SweepMonitor, elbow_rad: float, converged: bool, n_peaks: int
    ) -> sweep.SweepEnd | None:
        end = update(self, elbow_rad, converged, n_peaks)
        if end is None and self.progress > 0.6:
            return sweep.SweepEnd("lost_track", "failed", self.frames, "the rules say so")
        return end

    monkeypatch.setattr(sweep.SweepMonitor, "update", early)
    task, recorder = record_scan(config, sim, tmp_path, seed=4)
    assert task.record.status == "failed" and task.record.error == "the rules say so"
    end = task.sweep_end
    assert end is not None and (end.reason, end.status, end.message) == (
        "lost_track",
        "failed",
        "the rules say so",
    )
    # The frame that failed it leaves the progress as the frame before had it.
    assert task.record.frames == end.frame + 1 and 0.5 < task.record.progress <= 0.6
    again = reprocess(recorder.path)
    assert again.sweep_end == end
    assert (again.status, again.error, again.frames) == (
        "failed",
        "the rules say so",
        task.record.frames,
    )
    live_points, _ = task.cloud()
    assert len(again.points_world) == len(live_points) > 0
    np.testing.assert_allclose(again.points_world, live_points, atol=1e-4)

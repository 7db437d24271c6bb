"""`seagrasp scan`: one headless sim scan to a PLY file, and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from server.scans.store import read_ply


def test_scan_command_writes_a_cloud(tmp_path: Path) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text("[camera]\nwidth = 320\nheight = 240\n[scan]\nspeed_rad_s = 0.3\n")
    out = tmp_path / "cloud.ply"
    run = subprocess.run([sys.executable, "-m", "server", "scan", "--config", str(cfg), "--scene", "amphora",
                          "--seed", "3", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "scan done" in run.stdout
    points, colors = read_ply(out.read_bytes())
    assert len(points) > 3000 and colors.shape == points.shape
    # From the floor to the amphora's top (a few noisy points aside).
    assert -0.005 < float(np.percentile(points[:, 2], 0.5)) and float(np.percentile(points[:, 2], 99.5)) < 0.25


def test_scan_command_reports_a_bad_config_in_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[scan]\nspeed_rad_s = 5.0\n")
    run = subprocess.run([sys.executable, "-m", "server", "scan", "--config", str(cfg), "--out",
                          str(tmp_path / "x.ply")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "scan.speed_rad_s" in run.stderr and "Traceback" not in run.stderr

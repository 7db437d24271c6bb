"""`seagrasp scan`: one headless sim scan to a PLY file, kept with its recording in the data dir,
the same cloud for the same seed, and one-line errors (checked before anything runs)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from server.recording.reprocess import read_meta
from server.scans.store import read_ply

# Low resolution and a fast sweep keep a scan to a few seconds.
# The method's exact world ("ideal"): the tests check known answers. [sim] comes last, so a
# test may add its keys.
SMALL = "[camera]\nwidth = 320\nheight = 240\n[scan]\nspeed = 0.3\n[sim]\nrealism = 'ideal'\n"


def _seagrasp(
    *args: str, cwd: Path, timeout_s: float = 300, **env: str
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=cwd,
        env={**os.environ, **env},
    )


def _kept(stdout: str) -> tuple[Path, Path]:
    """The scan folder and the recording a successful `seagrasp scan` says it kept."""
    found = re.search(r"seagrasp: scan \S+ kept in (\S+) \(recording: (\S+)\)", stdout)
    assert found, stdout
    return Path(found[1]), Path(found[2])


def test_scan_command_writes_a_cloud_and_keeps_the_scan_with_its_recording(tmp_path: Path) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL + f"[server]\ndata_dir = '{tmp_path / 'store'}'\n")
    out = tmp_path / "cloud.ply"
    run = _seagrasp(
        "scan",
        "--config",
        str(cfg),
        "--scene",
        "amphora",
        "--seed",
        "3",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    assert "scan done" in run.stdout
    points, colors = read_ply(out.read_bytes())
    assert len(points) > 3000 and colors.shape == points.shape
    # From the floor to the amphora's top (a few noisy points aside).
    assert (
        -0.005 < float(np.percentile(points[:, 2], 0.5))
        and float(np.percentile(points[:, 2], 99.5)) < 0.25
    )
    # Kept in the config's data dir, as the console keeps a scan.
    scan_dir, recording = _kept(run.stdout)
    assert (
        scan_dir.parent == tmp_path / "store" / "scans" and recording == scan_dir / "recording.mcap"
    )
    assert (scan_dir / "cloud.ply").read_bytes() == out.read_bytes()
    assert json.loads((scan_dir / "meta.json").read_text())["status"] == "done"
    # The recording reprocesses to the same cloud (to the float32 rounding of the altitude).
    again = tmp_path / "again.ply"
    run = _seagrasp("reprocess", str(recording), "--out", str(again), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    points_again, _ = read_ply(again.read_bytes())
    assert points_again.shape == points.shape
    np.testing.assert_allclose(points_again, points, rtol=0, atol=1e-6)


def test_the_same_seed_gives_the_same_cloud_and_the_config_sets_scene_and_seed(
    tmp_path: Path,
) -> None:
    by_config = tmp_path / "urchin5.toml"
    by_config.write_text(SMALL + "scene = 'urchin'\nseed = 5\n")
    overridden = tmp_path / "amphora1.toml"
    overridden.write_text(SMALL + "scene = 'amphora'\nseed = 1\n")
    one, two = tmp_path / "one.ply", tmp_path / "two.ply"
    run = _seagrasp(
        "scan", "--config", str(by_config), "--out", str(one), "--data-dir", "d1", cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    assert "scan urchin seed 5" in run.stderr  # the progress bar's label
    # Flags win over the config file.
    run = _seagrasp(
        "scan",
        "--config",
        str(overridden),
        "--scene",
        "urchin",
        "--seed",
        "5",
        "--out",
        str(two),
        "--data-dir",
        "d2",
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    points, _ = read_ply(one.read_bytes())
    assert len(points) > 3000
    # The small urchin, not the amphora (whose top is 0.2 m over the floor).
    assert float(np.percentile(points[:, 2], 99)) < 0.05
    assert one.read_bytes() == two.read_bytes(), (
        "two scans with the same scene, seed and config differ"
    )
    (rec_one,) = (tmp_path / "d1" / "scans").glob("*/recording.mcap")
    assert read_meta(rec_one)["config"]["sim"]["scene"] == "urchin"


def test_scan_command_reports_a_bad_config_in_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[scan]\nspeed = 5.0\n")
    run = _seagrasp(
        "scan", "--config", str(cfg), "--out", str(tmp_path / "x.ply"), cwd=tmp_path, timeout_s=60
    )
    assert run.returncode == 2
    assert "config key 'scan.speed' = 5.0" in run.stderr and "Traceback" not in run.stderr


def test_an_unwritable_out_is_refused_before_the_scan(tmp_path: Path) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "missing" / "x.ply"
    run = _seagrasp("scan", "--out", str(out), cwd=tmp_path, timeout_s=60, TMPDIR=str(tmp))
    assert run.returncode == 2
    assert (
        run.stderr
        == f"seagrasp: error: cannot write --out {out}: the folder {out.parent} does not exist\n"
    )
    # Refused before anything ran: no data dir made, nothing left in the temp folder.
    assert not (tmp_path / "data").exists() and not any(tmp.iterdir())
    run = _seagrasp("scan", "--out", str(tmp_path), cwd=tmp_path, timeout_s=60)
    assert run.returncode == 2 and run.stderr.startswith(
        f"seagrasp: error: --out {tmp_path} is a folder"
    )


def test_scan_is_sim_only(tmp_path: Path) -> None:
    run = _seagrasp(
        "scan", "--driver", "zenoh", "--out", str(tmp_path / "x.ply"), cwd=tmp_path, timeout_s=60
    )
    assert run.returncode == 2
    assert "unrecognized arguments: --driver zenoh" in run.stderr and "Traceback" not in run.stderr


def test_ctrl_c_aborts_the_scan_keeps_it_and_stops_the_sim(tmp_path: Path) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "x.ply"
    # A slow sweep, so that it is still running when interrupted.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server",
            "scan",
            "--config",
            str(cfg),
            "--speed",
            "0.02",
            "--out",
            str(out),
        ],
        cwd=tmp_path,
        env={**os.environ, "TMPDIR": str(tmp)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # As from a terminal: a test run started in the background (`make test &`) ignores
        # SIGINT, and a Python started with it ignored keeps ignoring it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        meta = None
        while meta is None or json.loads(meta.read_text() or "{}").get("frames", 0) < 1:
            assert proc.poll() is None and time.monotonic() < deadline, "the sweep did not start"
            meta = next((tmp_path / "data" / "scans").glob("*/meta.json"), None)
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    last = stderr.replace("\r", "\n").strip().splitlines()[-1]
    scan_dir = meta.parent
    assert re.fullmatch(
        rf"seagrasp: interrupted: scan {scan_dir.name} aborted after \d+ frames, the sim stopped; "
        rf"kept in data/scans/{scan_dir.name} with its \d+ points so far \(recording: "
        rf"data/scans/{scan_dir.name}/recording.mcap\); nothing written to {out}",
        last,
    ), last
    assert "Traceback" not in stderr and stdout == ""
    record = json.loads(meta.read_text())
    assert (
        record["status"] == "aborted"
        and "interrupted" in record["error"]
        and record["progress"] < 0.9
    )
    assert (scan_dir / "recording.mcap").stat().st_size > 0
    assert not out.exists() and not any(tmp.iterdir())


def test_the_sweep_flags_set_the_sweep_joints_range_and_the_elbow_ones_are_aliases(
    tmp_path: Path,
) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL + f"[server]\ndata_dir = '{tmp_path / 'store'}'\n")
    out = tmp_path / "cloud.ply"
    sweep = ("--sweep-from", "1.2", "--sweep-to", "1.6", "--speed", "0.4")
    run = _seagrasp("scan", "--config", str(cfg), *sweep, "--out", str(out), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    scan_dir, _ = _kept(run.stdout)
    params = json.loads((scan_dir / "meta.json").read_text())["params"]
    assert params == {
        "elbow_from": 1.2,
        "elbow_to": 1.6,
        "speed": 0.4,
        "sweep_joint": "Elbow",
        "sweep_from": 1.2,
        "sweep_to": 1.6,
    }
    # The old flags, hidden from --help, still set the same sweep; disagreeing, one line.
    help_text = _seagrasp("scan", "--help", cwd=tmp_path, timeout_s=60).stdout
    assert "--sweep-from" in help_text and "--elbow-from" not in help_text
    bad = ("--sweep-from", "1.2", "--elbow-from", "1.3")
    run = _seagrasp("scan", *bad, "--out", str(out), cwd=tmp_path, timeout_s=60)
    assert run.returncode == 2 and run.stderr.count("\n") == 1, run.stderr
    assert run.stderr == (
        "seagrasp: error: sweep_from = 1.2 and elbow_from = 1.3 disagree: elbow_from is another "
        "name for sweep_from, give one of them\n"
    )
    run = _seagrasp("scan", "--elbow-to", "2.5", "--out", str(out), cwd=tmp_path, timeout_s=60)
    assert run.returncode == 2
    assert "elbow_to = 2.5 rad is outside the range of the sweep joint 'Elbow'" in run.stderr


def test_roi_object_plans_the_sweep_over_the_box_and_a_box_off_the_image_is_refused(
    tmp_path: Path,
) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL + f"[server]\ndata_dir = '{tmp_path / 'store'}'\n")
    out = tmp_path / "cloud.ply"
    box = ("--roi-object", "120", "80", "80", "60")
    run = _seagrasp("scan", "--config", str(cfg), *box, "--out", str(out), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    scan_dir, _ = _kept(run.stdout)
    meta = json.loads((scan_dir / "meta.json").read_text())
    assert meta["roi_object"] == [120, 80, 80, 60]
    (planned,) = meta["planned_sweeps"]
    # The planned range is what the scan swept: a box 60 px high takes less of the sweep joint
    # than the default sweep (0.95..2.0 rad) over the whole view.
    params = meta["params"]
    assert (params["sweep_from"], params["sweep_to"]) == (
        planned["sweep_from"],
        planned["sweep_to"],
    )
    assert 0.1 < abs(planned["sweep_to"] - planned["sweep_from"]) < 0.8 * (2.0 - 0.95)
    # Off the 320x240 image: one line naming it, before the sim starts.
    off = ("--roi-object", "300", "80", "80", "60")
    run = _seagrasp(
        "scan", "--config", str(cfg), *off, "--out", str(out), cwd=tmp_path, timeout_s=60
    )
    assert run.returncode == 2 and run.stderr.count("\n") == 1, run.stderr
    assert (
        "roi_object [300, 80, 80, 60] must be at least 16x16 px inside the 320x240 image"
        in run.stderr
    )
    help_text = _seagrasp("scan", "--help", cwd=tmp_path, timeout_s=60).stdout
    assert "--roi-object" in help_text and "--coverage" in help_text

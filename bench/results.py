"""What every benchmark shares: the machine it ran on and its own section of bench/RESULTS.md."""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    """CPU model (lscpu), core count and Python version, for the figures' heading."""
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = re.search(r"Model name:\s*(.+)", lscpu)
        cpu = model.group(1).strip() if model else platform.processor()
    except (OSError, subprocess.CalledProcessError):
        cpu = platform.processor() or "unknown CPU"
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def code_version() -> str:
    """The commit the bench runs (short hash), with "+dirty" when the work tree's code differs
    from it (the benches' outputs aside): every trial line of a resumable bench carries it, so a report says what code its
    trials measured."""
    try:
        git = ["git", "-C", str(ROOT)]
        head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()  # fmt: skip
        # The benches' own outputs (this file's RESULTS.md, their logs and figures) change as
        # they run: they are not the code measured.
        outputs = [":!bench/RESULTS.md", ":!bench/*.jsonl", ":!bench/figures"]
        dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no", "--",
                                ".", *outputs],
                               capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def code_versions(rows: list[dict[str, object]]) -> str:
    """The code versions a report's trials ran on, "a1b2c3d (12 trials), ..." (lines
    written before the stamp existed count as "unrecorded")."""
    counts: dict[str, int] = {}
    for r in rows:
        version = str(r.get("code", "unrecorded"))
        counts[version] = counts.get(version, 0) + 1
    return ", ".join(f"{v} ({n} trials)" for v, n in counts.items()) or "none"


def write_section(section: str, text: str) -> None:
    """Replace (or append) the section headed `section` of bench/RESULTS.md with `text`,
    leaving the others; the file is read right before it is written (others run too)."""
    old = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
    pattern = re.compile(rf"^{re.escape(section)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(old):
        new = pattern.sub(lambda _: text.rstrip("\n") + "\n\n", old, count=1)
    else:
        new = old.rstrip("\n") + "\n\n" + text
    RESULTS.write_text(new.rstrip("\n") + "\n")


def _drain(stream: IO[str], path: Path) -> None:
    with path.open("w") as f:
        for line in stream:
            f.write(line)


def start_console(token: str, log: Path, *args: str) -> tuple[subprocess.Popen[str], str]:
    """`seagrasp serve` on free ports (console and 3D view) with its data next to `log` (its
    stderr), plus `args`; returns the process and its base URL once /api/health answers."""
    import httpx

    env = {**os.environ, "SEAGRASP_TOKEN": token}
    env.setdefault("MUJOCO_GL", "egl")
    command = [
        sys.executable,
        "-m",
        "server",
        "serve",
        "--port",
        "0",
        "--viser-port",
        "0",
        "--data-dir",
        str(log.parent / "data"),
        *args,
    ]
    proc = subprocess.Popen(
        command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=log.open("w"), text=True
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    match = re.search(r"(http://[^/\s]+)/\?token=", line)
    if match is None:
        proc.kill()
        raise SystemExit(f"the console did not start:\n{line}{log.read_text()}")
    base = match.group(1)
    # The rest of its stdout (uvicorn's access log) must be read: a full pipe would block the
    # server's event loop on its next log line.
    out = log.with_suffix(".stdout")
    threading.Thread(target=_drain, args=(proc.stdout, out), daemon=True).start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                return proc, base
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise SystemExit(f"the console never answered /api/health:\n{log.read_text()}")

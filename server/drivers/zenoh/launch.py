"""`seagrasp robot-sim` and a console on it as child processes, for tests and benchmarks.

Both are started as `python -m server ...` with this interpreter, so that the remote path is
exercised across real process (and Zenoh session) boundaries on one machine.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from server.errors import SeagraspError

REPO_DIR = Path(__file__).resolve().parents[3]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on `host`."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


class ChildProcess:
    """A `python -m server <args>` child; `start` returns once its stdout printed `ready`.

    stderr (the log) goes to `log_path` when given, so a failing test can show it.
    """

    def __init__(
        self,
        args: Sequence[str],
        ready: str,
        *,
        log_path: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.args = [sys.executable, "-m", "server", *args]
        self.ready = re.compile(ready)
        self.log_path = log_path
        self.env = {**os.environ, **(env or {})}
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []
        self.match: re.Match[str] | None = None
        self._ready = threading.Event()

    def start(self, timeout_s: float = 120.0) -> re.Match[str]:
        self._ready.clear()
        self.match = None
        stderr = self.log_path.open("a") if self.log_path is not None else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(
                self.args,
                cwd=REPO_DIR,
                env=self.env,
                stdout=subprocess.PIPE,
                stderr=stderr,
                text=True,
                bufsize=1,
            )
        finally:
            if not isinstance(stderr, int):  # the log file (DEVNULL is an int)
                stderr.close()
        threading.Thread(target=self._read, args=(self.proc,), daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not self._ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise SeagraspError(f"`{' '.join(self.args[2:])}` did not start: {self.log_tail()}")
        assert self.match is not None
        return self.match

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))
            m = self.ready.search(line)
            if m and not self._ready.is_set():
                self.match = m
                self._ready.set()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: the process vanishes without closing anything (a crash, a cut cable)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self, timeout_s: float = 15.0) -> None:
        """SIGTERM, then SIGKILL if it has not ended after `timeout_s`."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()

    def log_tail(self, n: int = 30) -> str:
        text = (
            self.log_path.read_text()
            if self.log_path is not None and self.log_path.exists()
            else ""
        )
        return "\n".join([*self.lines[-n:], *text.splitlines()[-n:]])


def robot_sim(
    config_path: Path,
    endpoint: str,
    *,
    scene: str | None = None,
    seed: int | None = None,
    log_path: Path | None = None,
) -> ChildProcess:
    """`seagrasp robot-sim --listen <endpoint>` (not started yet)."""
    args = ["robot-sim", "--config", str(config_path), "--listen", endpoint]
    if scene is not None:
        args += ["--scene", scene]
    if seed is not None:
        args += ["--seed", str(seed)]
    return ChildProcess(args, r"robot-sim .* listening on", log_path=log_path)


def console(
    config_path: Path, endpoint: str, *, token: str, data_dir: Path, log_path: Path | None = None
) -> ChildProcess:
    """`seagrasp serve --driver zenoh --connect <endpoint> --port 0` (not started yet); its
    ready match's group `url` is the console's base URL."""
    args = [
        "serve",
        "--config",
        str(config_path),
        "--driver",
        "zenoh",
        "--connect",
        endpoint,
        "--port",
        "0",
        "--data-dir",
        str(data_dir),
    ]
    return ChildProcess(
        args,
        r"console at (?P<url>http://[^/\s]+)/",
        log_path=log_path,
        env={"SEAGRASP_TOKEN": token},
    )

"""Start-up repair of the recordings a crash cut short, off the request path.

A recording cut short (kill -9, power loss) reads up to its last flush with seagrasp's own
reader, but not with the `mcap` library's standard reader, which meets a record with a
garbage length at the tear. At start-up the console lists such files (`is_complete`: no
footer) and rewrites each one whole (`repair`) on a thread of its own, then applies the
data disk's retention rule on that thread, so that it never removes a file being rewritten.
Until a file is repaired its download is refused (`RecordingRepairingError`, 503 with
`Retry-After`): nobody is handed a file the standard readers cannot read.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections.abc import Callable, Iterable
from pathlib import Path

from server.errors import UnavailableError
from server.recording.disk import RECORDING_AREAS, RECORDING_SUFFIX, DataDisk
from server.recording.reader import is_complete, repair

log = logging.getLogger(__name__)

# How fast a repair rewrites a recording, for the Retry-After estimate [bytes/s] (a 100 MB
# scan takes about a second on the console's disk).
REPAIR_BYTES_PER_S = 100e6
# The Retry-After range [s].
RETRY_AFTER_MIN_S, RETRY_AFTER_MAX_S = 1, 60


class RecordingRepairingError(UnavailableError):
    """A recording is being repaired after a crash: not served until it is whole again."""

    code = "recording_repairing"


def cut_recordings(data_dir: str | Path) -> list[Path]:
    """The recordings (MCAP files in a scan's or a grasp's folder) without an MCAP footer,
    oldest first by the time they were last written."""
    root = Path(os.path.abspath(data_dir))
    found: list[tuple[float, Path]] = []
    for area in RECORDING_AREAS:
        for path in root.glob(f"{area}/*/*{RECORDING_SUFFIX}"):
            try:
                if path.is_file() and not is_complete(path):
                    found.append((path.stat().st_mtime, path))
            except OSError:
                continue  # gone meanwhile (retention, a removed scan): nothing to repair
    return [path for _, path in sorted(found)]


class RecordingRepairs:
    """The cut recordings of a data dir, repaired one after another on a thread; thread-safe.

    Args:
        data_dir: the console's data dir (`server.data_dir`).
        repair_one: rewrites one file whole (`server.recording.repair`; tests hold it).
    """

    def __init__(
        self, data_dir: str | Path, *, repair_one: Callable[[Path], int | None] = repair
    ) -> None:
        self.root = Path(os.path.abspath(data_dir))
        self._disk: DataDisk | None = None
        self._repair_one = repair_one
        self._lock = threading.Lock()
        self._pending: dict[Path, int] = {}  # path -> size [bytes], in repair order
        self._failed: set[Path] = set()
        self._done = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, *, disk: DataDisk | None = None) -> list[Path]:
        """List the cut recordings now (they are refused from this moment) and start repairing
        them in the background; returns them in repair order.

        Args:
            disk: the data disk; its retention rule runs once the repairs are done, and it
                keeps its hands off the files still waiting (they count as being written).
        """
        if self._thread is not None:
            raise RuntimeError("the recording repairs were started already")
        self._disk = disk
        paths = cut_recordings(self.root)
        with self._lock:
            for path in paths:
                self._pending[path] = _size(path)
                if self._disk is not None:
                    self._disk.opened(path)
        if paths:
            log.info(
                "%d recording(s) cut short by a crash: repairing them in the background", len(paths)
            )
        self._thread = threading.Thread(
            target=self._run, args=(paths,), name="recording-repair", daemon=True
        )
        self._thread.start()
        return paths

    def stop(self, timeout_s: float = 5.0) -> None:
        """Start no more repairs (one under way finishes: each is atomic) and wait up to `timeout_s`."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until every repair and the retention rule have run; False on timeout."""
        return self._done.wait(timeout_s)

    @property
    def pending(self) -> tuple[Path, ...]:
        """The recordings still waiting for their repair, in repair order."""
        with self._lock:
            return tuple(self._pending)

    def is_pending(self, path: str | Path) -> bool:
        with self._lock:
            return Path(os.path.abspath(path)) in self._pending

    def check(self, path: str | Path) -> None:
        """RecordingRepairingError (503, `retry_after_s`) while `path` waits for its repair;
        UnavailableError (503) if its repair failed, as the file still cannot be read whole."""
        path = Path(os.path.abspath(path))
        with self._lock:
            if path in self._failed:
                raise UnavailableError(
                    f"recording {self._name(path)} was cut short by a crash and could not be "
                    "repaired (see the console's log); it is not served",
                    code="recording_unreadable",
                )
            if path not in self._pending:
                return
            ahead = 0
            for other, size in self._pending.items():  # the files repaired before it, and itself
                ahead += size
                if other == path:
                    break
        retry_s = min(
            max(math.ceil(ahead / REPAIR_BYTES_PER_S), RETRY_AFTER_MIN_S), RETRY_AFTER_MAX_S
        )
        raise RecordingRepairingError(
            f"recording {self._name(path)} is being repaired (a crash cut it short; it is rewritten whole "
            f"at start-up): retry in {retry_s} s",
            retry_after_s=retry_s,
        )

    def _name(self, path: Path) -> str:
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)

    def _run(self, paths: Iterable[Path]) -> None:
        try:
            for path in paths:
                if self._stop.is_set():
                    return
                try:
                    kept = self._repair_one(path)
                    log.info(
                        "recording %s was cut short: rewritten with its %s messages", path, kept
                    )
                except Exception:  # one bad file must not keep the others broken
                    log.exception("could not repair recording %s", path)
                    with self._lock:
                        self._failed.add(path)
                finally:
                    self._finished(path)
            if self._disk is not None and not self._stop.is_set():
                try:
                    self._disk.apply_retention()
                    self._disk.measure()
                except Exception:
                    log.exception("could not apply the recordings' retention rule")
        finally:
            self._done.set()

    def _finished(self, path: Path) -> None:
        with self._lock:
            self._pending.pop(path, None)
            if self._disk is not None:
                self._disk.closed(path)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0

"""One robot task's life: start, stop with a reason, join, hold the robot, finish the recording.

A scan (`ScanTask`) and a grasp's execution or put-down (`GraspTask`, `PutDownTask`) run in a
thread of their own on this base. Whatever ends a task (its own end, a stop request, a lost
link, an error, a bug), it ends the same way, in this order: the robot is told to hold, the
task's outcome is settled through the one end callback (which the console uses to enter its
next phase in the same critical section, so no one sees the outcome without the phase), the
recording is finished, and only then is the task `finished`.
"""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar, Literal

from server.drivers.base import RobotDriver
from server.errors import SeagraspError

log = logging.getLogger(__name__)

TaskKind = Literal["scan", "grasp", "calibration"]
# (task, status, settle): the task has ended with `status`; `settle()` writes that outcome into
# its record. The callee calls `settle()` exactly once (under its own lock, with whatever it
# changes because of the end).
EndCallback = Callable[["RobotTask", str, Callable[[], None]], None]


class TaskStopped(Exception):
    """Ends a task early with a status ("failed" | "aborted") and a reason."""

    def __init__(self, status: str, reason: str) -> None:
        super().__init__(reason)
        self.status = status


class RobotTask(ABC):
    """A robot task in its own thread. Subclasses give `_body` (the work, returning the
    success status), `_settle` (the outcome into the record), `_hold` and `_wrap_up`.

    Args:
        driver: the robot.
        on_end: called once, on the task's thread (or the caller's, if `start` fails), when the
            task has ended and before it counts as finished; see `EndCallback`.
    """

    kind: ClassVar[TaskKind]

    def __init__(self, driver: RobotDriver, *, on_end: EndCallback | None = None) -> None:
        self.driver = driver
        self.on_end = on_end
        self._stop_request: tuple[str, str] | None = None
        self._thread: threading.Thread | None = None
        self.finished = threading.Event()

    @property
    @abstractmethod
    def id(self) -> str:
        """The id of the record this task runs on (a scan's, or a grasp's)."""

    # -- control ---------------------------------------------------------------------------

    def start(self) -> None:
        """Prepare (on the caller's thread) and run the task in its thread. A failing
        preparation ends the task as failed before anything moved, and raises."""
        try:
            self._prepare()
        except SeagraspError as exc:
            self._abandon(exc.message)
            raise
        self._thread = threading.Thread(
            target=self._run, name=f"{self.kind}-{self.id}", daemon=True
        )
        self._thread.start()

    def stop(self, status: str = "aborted", reason: str = "aborted by the operator") -> None:
        """Ask the task to end as `status` with `reason` (thread-safe); it ends at its next check."""
        self._stop_request = (status, reason)

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait until the task has finished [s, wall]; False on timeout."""
        return self.finished.wait(timeout_s)

    @property
    def running(self) -> bool:
        return not self.finished.is_set()

    # -- for subclasses --------------------------------------------------------------------

    def _prepare(self) -> None:  # noqa: B027 (an optional hook: nothing by default)
        """Work before the thread starts (raise SeagraspError to refuse the start)."""

    @abstractmethod
    def _body(self) -> str:
        """The task's work; returns the status it ends with when nothing stopped it."""

    @abstractmethod
    def _settle(self, status: str, error: str | None) -> None:
        """Write the outcome into the record (called inside the end callback)."""

    @abstractmethod
    def _hold(self, status: str) -> None:
        """Command the robot to hold where it is, the task having ended with `status`."""

    @abstractmethod
    def _wrap_up(self) -> None:
        """After the outcome is settled: finish the recording, persist and publish the end."""

    def _release(self) -> None:  # noqa: B027 (an optional hook: nothing by default)
        """Before the hold: let go of what the task listens to."""

    def _check_stop(self) -> None:
        """Raise TaskStopped on a stop request or when the robot's link is lost."""
        if self._stop_request is not None:
            raise TaskStopped(*self._stop_request)
        if not self.driver.is_connected:
            raise TaskStopped("failed", "lost the robot driver")

    # -- the life --------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            status, error = self._body(), None
        except TaskStopped as stop:
            status, error = stop.status, str(stop)
        except SeagraspError as exc:
            status, error = "failed", exc.message
        except Exception as exc:  # a bug must not leave the robot moving or the task running
            log.exception("%s %s failed", self.kind, self.id)
            status, error = "failed", f"internal error: {exc}"
        try:
            self._release()
            self._hold(status)
            self._before_settle()
            self._conclude(status, error)
            self._wrap_up()
        finally:
            self.finished.set()

    def _before_settle(self) -> None:  # noqa: B027 (an optional hook: nothing by default)
        """After the hold, before the outcome: e.g. the final cloud on disk."""

    def _abandon(self, error: str) -> None:
        """End as failed before the thread started (nothing moved)."""
        try:
            self._conclude("failed", error)
            self._wrap_up()
        finally:
            self.finished.set()

    def _conclude(self, status: str, error: str | None) -> None:
        def settle() -> None:
            self._settle(status, error)

        if self.on_end is None:
            settle()
        else:
            self.on_end(self, status, settle)

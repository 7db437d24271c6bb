"""The console's phases as a state machine: the transition table, every transition it forbids
refused, the commands refused by phase, and a task's end entering its outcome with its record;
the manual commands on the robot package's joints, postures and jaw (the ARM 5E's and a robot
with a prismatic jaw).

A fake driver (no sim): nothing here needs the robot to move.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from pathlib import Path

import pytest

from server.api.routes.control import JogCommand, _jog_delta
from server.config import Config, load_config
from server.console import TRANSITIONS, Console
from server.drivers.base import CameraInfo, RobotState
from server.errors import ConflictError, DriverError, InvalidInputError
from server.events import Event, PhaseEvent, StopEvent
from server.pipeline.pose import Pose
from server.tasks import RobotTask, ScanParams, grip_effort

ARM5E_JOINTS = ("Slew", "Shoulder", "Elbow", "JawRotate", "JawOpening")

PHASES = (
    "idle",
    "scanning",
    "scanned",
    "planned",
    "executing",
    "succeeded",
    "failed",
    "aborted",
    "stopped",
    "calibrating",
)
SETTLED = ("idle", "scanned", "planned", "succeeded", "failed", "aborted")
# Today's behaviour, written down by hand (see the console's docstring).
EXPECTED = {
    **{p: {"scanning", "calibrating", "planned", "executing", "stopped", "idle"} for p in SETTLED},
    "scanning": {"scanned", "failed", "aborted", "stopped"},
    # A laser calibration ends in the phase it left, or stopped.
    "calibrating": {*SETTLED, "stopped"},
    "executing": {"succeeded", "failed", "aborted", "stopped", "idle"},
    "stopped": {"idle", "stopped"},
}


class FakeDriver:
    """A robot that holds still (its joints at `joints`, default all 0) and records what it
    was sent."""

    kind = "fake"

    def __init__(self, joints: Mapping[str, float] | None = None) -> None:
        self.is_connected = True
        self.camera_info = CameraInfo(160, 120, 100.0, 100.0, 80.0, 60.0)
        self.joints = dict(joints) if joints is not None else dict.fromkeys(ARM5E_JOINTS, 0.0)
        self.sent: list[Mapping[str, float]] = []
        self.efforts: list[Mapping[str, float] | None] = []
        self.setpoints: list[Pose] = []

    def read_state(self) -> RobotState:
        return RobotState(1.0, Pose(0.0, 0.0, 1.3, 0.0), dict(self.joints))

    def send_joint_targets(
        self,
        targets: Mapping[str, float],
        speeds: object = None,
        efforts: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        self.sent.append(dict(targets))
        self.efforts.append(dict(efforts) if efforts is not None else None)
        return dict(targets)

    def send_vehicle_setpoint(self, pose: Pose) -> Pose:
        self.setpoints.append(pose)
        return pose


@pytest.fixture(scope="module")
def config(tmp_path_factory: pytest.TempPathFactory) -> Config:
    return load_config().replace(**{"server.data_dir": str(tmp_path_factory.mktemp("console"))})


@pytest.fixture
def console(config: Config, tmp_path: Path) -> tuple[Console, list[Event]]:
    events: list[Event] = []
    c = Console(
        config.replace(**{"server.data_dir": str(tmp_path)}),
        FakeDriver(),  # type: ignore[arg-type]
        events=events.append,
    )
    return c, events


def _force(console: Console, phase: str) -> None:
    console._phase = phase  # type: ignore[assignment]


def test_the_table_is_todays_behaviour_written_down() -> None:
    assert set(TRANSITIONS) == set(PHASES)
    assert {p: set(to) for p, to in TRANSITIONS.items()} == EXPECTED


@pytest.mark.parametrize(("start", "to"), list(itertools.product(PHASES, PHASES)))
def test_every_transition_is_allowed_or_refused_by_the_table(console, start: str, to: str) -> None:
    c, events = console
    _force(c, start)
    with c._lock:
        if to in EXPECTED[start]:
            c._enter(to)  # type: ignore[arg-type]
            assert c.phase == to and events == [PhaseEvent(to)]
        else:
            with pytest.raises(ConflictError, match=f"from {start} to {to}"):
                c._enter(to)  # type: ignore[arg-type]
            assert c.phase == start and events == []


@pytest.mark.parametrize("phase", ["scanning", "executing", "stopped"])
def test_commands_that_move_the_robot_are_refused_while_busy_or_stopped(
    console, phase: str
) -> None:
    c, _ = console
    _force(c, phase)
    for command in (
        lambda: c.start_scan(ScanParams()),
        lambda: c.jaw(True, "t"),
        lambda: c.stow("t"),
        lambda: c.jog("Elbow", 0.1, "t"),
        lambda: c.reset_scene(lambda s, n: None, 0, "amphora", "t"),
    ):
        with pytest.raises(ConflictError, match=f"while the console is {phase}"):
            command()
        assert c.phase == phase
    assert c.driver.sent == []  # type: ignore[attr-defined]


def test_a_lost_link_refuses_commands_at_once(console) -> None:
    c, _ = console
    c.driver.is_connected = False  # type: ignore[misc]
    for command in (
        lambda: c.start_scan(ScanParams()),
        lambda: c.jaw(True, "t"),
        lambda: c.stow("t"),
    ):
        with pytest.raises(DriverError, match="link to the robot is lost"):
            command()
    assert c.phase == "idle"


def test_stop_from_every_phase_then_clear(console) -> None:
    c, events = console
    for phase in PHASES:
        _force(c, phase)
        events.clear()
        c.stop("t")
        assert c.phase == "stopped"
        assert events == [PhaseEvent("stopped"), StopEvent(True)]
    with pytest.raises(ConflictError, match="clear the stop first"):
        c.jaw(True, "t")
    c.clear_stop("t")
    assert c.phase == "idle"
    with pytest.raises(ConflictError, match="not stopped"):
        c.clear_stop("t")
    assert [e["result"] for e in c.audit.entries() if e["command"] == "stop_clear"] == [
        "idle",
        "refused: idle",
    ]


def test_a_sim_reset_returns_to_idle_from_every_settled_phase(console) -> None:
    c, events = console
    for phase in SETTLED:
        _force(c, phase)
        assert c.reset_scene(lambda seed, scene: None, 1, "amphora", "t") == "idle"
        assert c.phase == "idle"
    assert events[-1]["type"] == "sim_reset"


def test_abort_with_nothing_running_is_refused(console) -> None:
    c, _ = console
    with pytest.raises(ConflictError, match="nothing to abort"):
        c.abort("t")
    assert c.audit.entries()[-1]["result"] == "refused: nothing runs"


class _Task(RobotTask):
    """A task that does nothing, to end by hand."""

    kind = "scan"

    def __init__(self, driver: FakeDriver, on_end: Callable) -> None:
        super().__init__(driver, on_end=on_end)  # type: ignore[arg-type]
        self.status: str | None = None
        self.seen_phase: str | None = None

    @property
    def id(self) -> str:
        return "t1"

    def _body(self) -> str:
        return "done"

    def _settle(self, status: str, error: str | None) -> None:
        self.status = status

    def _hold(self, status: str) -> None:
        pass

    def _wrap_up(self) -> None:
        pass


def test_a_tasks_end_enters_its_outcome_before_its_record_says_so(console) -> None:
    c, events = console
    seen: list[str] = []

    def settle_and_look(task: RobotTask, status: str, settle: Callable[[], None]) -> None:
        def look() -> None:
            seen.append(c._phase)  # what a reader of the record sees as the phase
            settle()

        c._task_ended(task, status, look)

    task = _Task(c.driver, settle_and_look)  # type: ignore[arg-type]
    c._scan = task  # type: ignore[assignment]
    _force(c, "scanning")
    task.start()
    assert task.join(10)
    assert task.status == "done" and seen == ["scanned"] and c.phase == "scanned"
    assert events == [PhaseEvent("scanned")]


def test_a_tasks_end_after_an_e_stop_leaves_the_console_stopped(console) -> None:
    c, _ = console
    task = _Task(c.driver, c._task_ended)  # type: ignore[arg-type]
    c._scan = task  # type: ignore[assignment]
    _force(c, "stopped")
    task.start()
    assert task.join(10)
    assert task.status == "done" and c.phase == "stopped"


# -- the robot package's joints, postures and jaw ----------------------------------------


@pytest.fixture(scope="module")
def alpha5(tmp_path_factory: pytest.TempPathFactory) -> Config:
    """A robot whose jaw is prismatic (axis_a, [m]) and linear."""
    return load_config(robot="bluerov2-alpha5").replace(
        **{"server.data_dir": str(tmp_path_factory.mktemp("alpha5"))}
    )


def _console_on(config: Config) -> Console:
    driver = FakeDriver(dict.fromkeys(config.robot.joint_names, 0.01))
    return Console(config, driver)  # type: ignore[arg-type]


def test_stow_and_the_jaw_send_the_packages_postures_and_jaw_values(console) -> None:
    c, _ = console
    driver: FakeDriver = c.driver  # type: ignore[assignment]
    c.stow("t")
    assert driver.sent[-1] == {"Slew": 0.0, "Shoulder": 0.1, "Elbow": 2.1, "JawRotate": 0.0}
    c.jaw(True, "t")
    assert driver.sent[-1] == {"JawOpening": 0.75} and driver.efforts[-1] is None
    c.jaw(False, "t")
    # Two hinged fingers, each pressing grip_force_N 40 N at its 0.08 m lever: 6.4 N m.
    assert driver.sent[-1] == {"JawOpening": -0.35}
    assert driver.efforts[-1] == {"JawOpening": pytest.approx(6.4)}


def test_a_linear_jaw_grips_with_its_packages_effort_per_newton(alpha5: Config) -> None:
    c = _console_on(alpha5)
    driver: FakeDriver = c.driver  # type: ignore[assignment]
    c.jaw(False, "t")
    # The package's 2 N of slide force per newton of grip at each finger: 16 N for its 8 N.
    assert alpha5.execution.grip_force_N == 8.0
    assert grip_effort(alpha5.robot, alpha5.execution) == pytest.approx(16.0)
    assert driver.sent[-1] == {"axis_a": 0.0} and driver.efforts[-1] == {"axis_a": 16.0}
    c.jaw(True, "t")
    assert driver.sent[-1] == {"axis_a": 0.025}
    c.stow("t")
    assert driver.sent[-1] == dict(alpha5.robot.postures.stow)


def test_a_jog_moves_one_of_the_robots_joints_in_its_unit(alpha5: Config) -> None:
    c = _console_on(alpha5)
    assert c.jog("axis_c", 0.2, "t") == {"axis_c": pytest.approx(0.21)}
    assert c.jog("axis_a", -0.005, "t") == {"axis_a": pytest.approx(0.005)}
    with pytest.raises(InvalidInputError, match=r"delta must be within \+/-0.05 m .*'axis_a'"):
        c.jog("axis_a", 0.06, "t")
    with pytest.raises(InvalidInputError, match=r"within \+/-0.2 rad .*'axis_c'"):
        c.jog("axis_c", 0.21, "t")
    with pytest.raises(InvalidInputError, match="allowed axis_e, axis_d, axis_c, axis_b, axis_a"):
        c.jog("Elbow", 0.1, "t")


def test_a_jogs_delta_rad_is_taken_for_revolute_joints_only(alpha5: Config) -> None:
    c = _console_on(alpha5)
    assert _jog_delta(JogCommand(joint="axis_c", delta_rad=0.1), c) == ("delta_rad", 0.1)
    assert _jog_delta(JogCommand(joint="axis_c", delta=0.1, delta_rad=0.1), c) == ("delta_rad", 0.1)
    assert _jog_delta(JogCommand(joint="axis_a", delta=0.01), c) == ("delta", 0.01)
    with pytest.raises(InvalidInputError, match="body.delta_rad: 'axis_a' is a prismatic joint"):
        _jog_delta(JogCommand(joint="axis_a", delta_rad=0.01), c)
    with pytest.raises(
        InvalidInputError, match="body.delta = 0.1 and body.delta_rad = 0.2 disagree"
    ):
        _jog_delta(JogCommand(joint="axis_c", delta=0.1, delta_rad=0.2), c)
    with pytest.raises(InvalidInputError, match="body.delta: Field required"):
        _jog_delta(JogCommand(joint="axis_c"), c)


def test_a_hold_commands_the_packages_arm_joints(alpha5: Config) -> None:
    c = _console_on(alpha5)
    c.stop("t")
    driver: FakeDriver = c.driver  # type: ignore[assignment]
    assert driver.sent[-1] == dict.fromkeys(alpha5.robot.arm_joints, 0.01)

"""Each driver satisfies exactly the capability protocols it should (`server.drivers.base`).

The drivers are built but not connected: the protocols are structural, and asking them must
not need a running sim, a link or an open recording.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from server.config import load_config
from server.drivers.base import (
    KeepsEncodedFrame,
    Playback,
    PlaybackState,
    RemoteLink,
    RobotDriver,
    SimControl,
    Steppable,
    WaitsForConsumers,
)
from server.drivers.replay import ReplayDriver
from server.drivers.sim import SimDriver

CAPABILITIES = {
    "RobotDriver": RobotDriver,
    "Playback": Playback,
    "RemoteLink": RemoteLink,
    "KeepsEncodedFrame": KeepsEncodedFrame,
    "WaitsForConsumers": WaitsForConsumers,
    "Steppable": Steppable,
    "SimControl": SimControl,
}
EXPECTED = {
    "sim": {"RobotDriver", "SimControl", "WaitsForConsumers", "Steppable"},
    "replay": {"RobotDriver", "Playback", "KeepsEncodedFrame", "WaitsForConsumers"},
    "zenoh": {"RobotDriver", "RemoteLink"},
}


def _driver(kind: str, tmp_path: Path, **overrides: object) -> RobotDriver:
    config = load_config().replace(**{"sim.realism": "ideal", **overrides})
    if kind == "sim":
        return SimDriver(config)
    if kind == "replay":
        return ReplayDriver(config, tmp_path / "none.mcap")  # opened only at connect()
    zenoh_driver = pytest.importorskip("server.drivers.zenoh")
    return zenoh_driver.ZenohDriver(config)


@pytest.mark.parametrize("kind", sorted(EXPECTED))
def test_each_driver_has_exactly_its_capabilities(kind: str, tmp_path: Path) -> None:
    driver = _driver(kind, tmp_path)
    assert driver.kind == kind
    has = {name for name, protocol in CAPABILITIES.items() if isinstance(driver, protocol)}
    assert has == EXPECTED[kind]


def test_a_sim_waits_for_its_consumers_unless_paced_to_the_wall_clock(tmp_path: Path) -> None:
    paced = _driver("sim", tmp_path, **{"sim.realtime": True})
    assert isinstance(paced, WaitsForConsumers) and isinstance(paced, Steppable)
    assert not paced.waits_for_consumers
    paced.set_stepped(True)  # headless scans: frame by frame, so it waits again
    assert paced.waits_for_consumers
    unpaced = _driver("sim", tmp_path, **{"sim.realtime": False})
    assert isinstance(unpaced, WaitsForConsumers)
    assert unpaced.waits_for_consumers


def test_a_replay_always_waits_and_says_where_it_is(tmp_path: Path) -> None:
    replay = _driver("replay", tmp_path)
    assert isinstance(replay, WaitsForConsumers) and replay.waits_for_consumers
    assert isinstance(replay, Playback)
    assert replay.playback == PlaybackState(
        recording="none.mcap", ended=False, paused=False, position_s=0.0, duration_s=None
    )
    assert isinstance(replay, KeepsEncodedFrame) and replay.encoded_frame(1) is None


def test_a_remote_link_reports_a_lost_link_before_connecting(tmp_path: Path) -> None:
    remote = _driver("zenoh", tmp_path)
    assert isinstance(remote, RemoteLink)
    status = remote.link_status
    assert not status.alive and status.last_message_age_s is None

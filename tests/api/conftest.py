"""A real console for the API tests: `create_app` with the sim driver at 160x120, served by
uvicorn in-process on a free loopback port (shared by the whole session: one sim start)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

from collections.abc import Iterator

import httpx
import pytest

from server.config import Config, load_config

from .live import AUTH, Console, running_console


@pytest.fixture(scope="session")
def config(tmp_path_factory: pytest.TempPathFactory) -> Config:
    return load_config().replace(
        **{
            "camera.width": 160,
            "camera.height": 120,
            # The world the method's model describes: these tests check exact answers.
            "sim.realism": "ideal",
            "server.viser_port": 0,
            "server.data_dir": str(tmp_path_factory.mktemp("data")),
        }
    )


@pytest.fixture(scope="session")
def console(config: Config) -> Iterator[Console]:
    with running_console(config) as console:
        yield console


@pytest.fixture
def api(console: Console) -> Iterator[httpx.Client]:
    """A client that sends the operator token."""
    with httpx.Client(base_url=console.base_url, headers=AUTH, timeout=30.0) as client:
        yield client


@pytest.fixture
def anon(console: Console) -> Iterator[httpx.Client]:
    """A client without a token."""
    with httpx.Client(base_url=console.base_url, timeout=30.0) as client:
        yield client

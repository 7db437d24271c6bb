"""The app factory: `create_app(config, driver=None, token=None)`, served by uvicorn.

Nothing here lives at module level: the config, driver, token and live stream hang off
`app.state` and reach the routes through `server.api.deps`.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from server import __version__
from server.api.auth import Operators, resolve_token
from server.api.deps import require_token
from server.api.errors import install_error_handlers
from server.api.lease import ControlLease
from server.api.models import ERROR_RESPONSES
from server.api.routes import (
    calibration,
    camera,
    control,
    grasps,
    health,
    lease,
    me,
    robot,
    scans,
    sim,
    state,
    ui,
    ws,
)
from server.api.streaming import LiveStream
from server.api.viser_proxy import ViserUpstream, remember_token
from server.api.viser_proxy import router as viser_router
from server.config import Config
from server.console import Console
from server.drivers import make_driver
from server.drivers.base import RobotDriver
from server.events import ControlEvent
from server.operators import operators_path
from server.recording.repair_service import RecordingRepairs
from server.viewer import SceneViewer

WEB_DIR = Path(__file__).resolve().parents[2] / "web"


def create_app(
    config: Config, driver: RobotDriver | None = None, token: str | None = None
) -> FastAPI:
    """The console's FastAPI app.

    Args:
        config: the whole console configuration.
        driver: the robot; None makes the one `config.driver` names when the app starts.
            The app connects it if it is not connected yet, and then also disconnects it.
        token: the operator token; None takes `$SEAGRASP_TOKEN`, else a random one
            (read it back from `app.state.token`). It is the operator named `default`, beside
            the people of `<data_dir>/operators.toml` (`app.state.operators`).

    Raises:
        OperatorsFileError: the operators file cannot be read or does not parse.
    """
    # FastAPI's own /docs loads Swagger UI from a CDN, and a ship has none. FastAPIOffline is
    # a plain FastAPI whose /docs serves the Swagger UI 5 files its package ships (Swagger UI 4
    # cannot read the OpenAPI 3.1 schema FastAPI writes).
    app = FastAPIOffline(
        title="seagrasp",
        version=__version__,
        lifespan=_lifespan,
        docs_url="/docs",
        redoc_url=None,
        static_url="/docs-assets",
    )
    app.state.config = config
    app.state.driver = driver
    app.state.token = resolve_token(token)
    app.state.operators = Operators(operators_path(config.server.data_dir), app.state.token)
    app.state.lease = ControlLease()
    # The start-up repair of recordings a crash cut short; made by the lifespan unless a
    # caller set its own first (tests hold the repairs with it).
    app.state.recording_repairs = None
    install_error_handlers(app)

    api = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
    api.include_router(health.router)
    for area in (
        me.router,
        state.router,
        robot.router,
        camera.router,
        scans.router,
        grasps.router,
        calibration.router,
        control.router,
        lease.router,
        sim.router,
        ui.router,
    ):
        api.include_router(area, dependencies=[Depends(require_token)])
    app.include_router(api)
    app.include_router(ws.router)
    app.include_router(viser_router)

    @app.get("/", include_in_schema=False)
    async def index(request: Request) -> FileResponse:
        # The page needs no token to load; it reads ?token= from its own URL. A valid one also
        # sets the cookie its embedded 3D view (under /viser only) authenticates with.
        page = FileResponse(WEB_DIR / "index.html", headers={"Cache-Control": "no-cache"})
        remember_token(request, page)
        return page

    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")
    return app


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    config: Config = app.state.config
    driver: RobotDriver = app.state.driver or make_driver(config)
    app.state.driver = driver
    # Whoever connects the driver disconnects it (the CLI connects first, to report errors).
    owns_link = not driver.is_connected
    if owns_link:
        await asyncio.to_thread(driver.connect)
    console = Console(config, driver)
    app.state.console = console
    # Recordings a crash cut short are listed now, refused (503) from this moment, and
    # rewritten whole in the background, then the disk's retention rule runs: the console
    # answers at once however big they are.
    repairs: RecordingRepairs = app.state.recording_repairs or RecordingRepairs(
        config.server.data_dir
    )
    app.state.recording_repairs = repairs
    repairs.start(disk=console.disk)
    stream = LiveStream(
        driver,
        telemetry_hz=config.server.telemetry_hz,
        jpeg_quality=config.camera.jpeg_quality,
        joint_names=config.robot.joint_names,
        phase=lambda: console.phase,
        holder=lambda: app.state.lease.holder,
        holder_name=lambda: app.state.lease.holder_name,
        disk=console.disk.usage,
        holding=lambda: console.holding,
        relocalisation=console.relocalisation_state,
    )
    app.state.stream = stream
    lease: ControlLease = app.state.lease
    lease.on_change = lambda holder: stream.publish_event(
        ControlEvent(holder, lease.holder_name if holder is not None else None)
    )
    viewer = await asyncio.to_thread(
        SceneViewer,
        config.server.viser_host,
        config.server.viser_port,
        robot=config.robot,
        laser_fan_deg=config.laser.fan_deg,
    )
    app.state.viewer = viewer
    app.state.viser_upstream = ViserUpstream.at(viewer.host, viewer.port)
    console.set_sinks(stream.publish_event, viewer.set_cloud)
    viewer.follow(console, driver, stream.publish_event)
    stream.start(asyncio.get_running_loop())
    # People added to or revoked from the operators file count within a second; a revoked
    # person's sockets close and their lease ends.
    operators: Operators = app.state.operators
    watcher = asyncio.create_task(operators.watch(on_revoked=lease.release_operators))
    try:
        yield
    finally:
        watcher.cancel()
        await asyncio.to_thread(console.stop_all, "aborted: the console is shutting down")
        await asyncio.to_thread(console.close)
        await asyncio.to_thread(repairs.stop)
        await asyncio.to_thread(stream.stop)
        await app.state.viser_upstream.aclose()
        await asyncio.to_thread(viewer.close)
        if owns_link:
            await asyncio.to_thread(driver.disconnect)

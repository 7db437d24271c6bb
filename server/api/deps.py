"""Dependencies of the routes, as `Annotated` aliases: what lives on `app.state`, and the token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from server.api.auth import check_token
from server.api.lease import ControlLease
from server.api.streaming import LiveStream
from server.console import Console
from server.drivers.base import RobotDriver, SimControl
from server.errors import NotFoundError
from server.recording.repair_service import RecordingRepairs


def get_driver(conn: HTTPConnection) -> RobotDriver:
    return conn.app.state.driver


DriverDep = Annotated[RobotDriver, Depends(get_driver)]


def get_sim(driver: DriverDep) -> SimControl:
    if not isinstance(driver, SimControl):
        raise NotFoundError(
            f"/api/sim/* needs the sim driver; this console runs the '{driver.kind}' driver"
        )
    return driver


def get_console(conn: HTTPConnection) -> Console:
    return conn.app.state.console


def get_client(request: Request) -> str | None:
    """The page's random client id (`X-Seagrasp-Client`), None for scripts that send none."""
    return request.headers.get("x-seagrasp-client")


def get_lease(conn: HTTPConnection) -> ControlLease:
    return conn.app.state.lease


def require_control(request: Request) -> None:
    """Refuse (409, naming the holder) a robot command while another client holds control."""
    request.app.state.lease.check(get_client(request))


def get_recording_repairs(conn: HTTPConnection) -> RecordingRepairs:
    return conn.app.state.recording_repairs


def get_stream(conn: HTTPConnection) -> LiveStream:
    return conn.app.state.stream


# Declared as a dependency so that the OpenAPI schema has the scheme and each protected
# operation lists it (the /docs page's Authorize then sends the token). It only parses the
# header: without `auto_error` a missing or non-Bearer one is None, which `check_token` refuses
# with the console's own 401.
BEARER = HTTPBearer(
    scheme_name="OperatorToken",
    auto_error=False,
    description="The operator token that `seagrasp serve` prints (or $SEAGRASP_TOKEN).",
)


def require_token(
    request: Request, bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
) -> None:
    """Refuse (401) a request without `Authorization: Bearer <the operator token>`."""
    check_token(bearer.credentials if bearer else None, request.app.state.token)


SimDep = Annotated[SimControl, Depends(get_sim)]
StreamDep = Annotated[LiveStream, Depends(get_stream)]
ConsoleDep = Annotated[Console, Depends(get_console)]
ClientDep = Annotated[str | None, Depends(get_client)]
LeaseDep = Annotated[ControlLease, Depends(get_lease)]
RepairsDep = Annotated[RecordingRepairs, Depends(get_recording_repairs)]
# For the `dependencies=[...]` of every route that commands the robot (never of stop).
CONTROL = Depends(require_control)

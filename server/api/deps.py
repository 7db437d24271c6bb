"""Dependencies of the routes, as `Annotated` aliases: what lives on `app.state`, and the token check."""

from __future__ import annotations

from typing import Annotated, Any, Protocol

from fastapi import Depends, Request
from starlette.requests import HTTPConnection

from server.api.auth import bearer_token, check_token
from server.api.streaming import LiveStream
from server.config import Config
from server.drivers.base import RobotDriver
from server.errors import NotFoundError


class SimControl(RobotDriver, Protocol):
    """The sim driver's extra controls (structural, so the API never imports the sim backend)."""

    def reset(self, seed: int, scene: str) -> None:
        """Rebuild the scene deterministically from `seed` (blocks until the first new frame)."""

    def truth(self) -> Any:
        """The true scene; `.as_dict()` gives vehicle, floor_z and objects with meshes."""

    def disturb(self, force_world_N: tuple[float, float, float], torque_z_Nm: float,
                duration_s: float) -> None:
        """Push the vehicle: force [N] in the world frame and yaw torque [N m] for `duration_s`."""

    def set_station_keeping(self, enabled: bool) -> None: ...


def get_config(conn: HTTPConnection) -> Config:
    return conn.app.state.config


def get_driver(conn: HTTPConnection) -> RobotDriver:
    return conn.app.state.driver


def get_sim(driver: Annotated[RobotDriver, Depends(get_driver)]) -> SimControl:
    if getattr(driver, "kind", "") != "sim":
        raise NotFoundError(f"/api/sim/* needs the sim driver; this console runs the "
                            f"'{getattr(driver, 'kind', '?')}' driver")
    return driver  # type: ignore[return-value]


def get_stream(conn: HTTPConnection) -> LiveStream:
    return conn.app.state.stream


def require_token(request: Request) -> None:
    """Refuse (401) a request without `Authorization: Bearer <the operator token>`."""
    check_token(bearer_token(request.headers.get("authorization")), request.app.state.token)


ConfigDep = Annotated[Config, Depends(get_config)]
DriverDep = Annotated[RobotDriver, Depends(get_driver)]
SimDep = Annotated[SimControl, Depends(get_sim)]
StreamDep = Annotated[LiveStream, Depends(get_stream)]

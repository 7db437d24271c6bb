"""Every error the API returns, in one JSON shape: `{"error": {"code": ..., "message": ...}}`.

`SeagraspError` subclasses map to their `http_status`; invalid input is a 422 naming the
field; unknown routes and methods keep their 404 / 405; anything else is a logged 500 with
a generic message (never a traceback to the client).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from server.errors import AuthError, SeagraspError, UnavailableError

logger = logging.getLogger(__name__)

_HTTP_CODES = {401: "unauthorized", 404: "not_found", 405: "method_not_allowed"}


def error_response(
    status: int, code: str, message: str, headers: Mapping[str, str] | None = None
) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message}}, status, headers=headers)


def seagrasp_error_response(exc: SeagraspError) -> JSONResponse:
    """The response for one of the console's own errors."""
    headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, AuthError) else None
    if isinstance(exc, UnavailableError) and exc.retry_after_s is not None:
        headers = {"Retry-After": str(exc.retry_after_s)}
    return error_response(exc.http_status, exc.code, exc.message, headers)


async def _on_seagrasp_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, SeagraspError)
    return seagrasp_error_response(exc)


def describe_validation_error(exc: RequestValidationError) -> str:
    """'body.seed: Input should be a valid integer; ...' (location dotted, then pydantic's words)."""
    parts = []
    for err in exc.errors():
        loc = tuple(err.get("loc", ()))
        if err.get("type") == "json_invalid":  # loc is ("body", character offset)
            reason = err.get("ctx", {}).get("error", "")
            parts.append(f"body: invalid JSON at character {loc[-1]}: {reason}")
            continue
        where = ".".join(str(p) for p in loc)
        parts.append(f"{where}: {err.get('msg', 'invalid')}" if where else str(err.get("msg")))
    return "; ".join(parts) or "invalid request"


async def _on_validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return error_response(422, "invalid_input", describe_validation_error(exc))


async def _on_http_exception(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, HTTPException)
    status = exc.status_code
    message = str(exc.detail)
    # Starlette's own 404/405 say only "Not Found"; say which route was asked for.
    if message == HTTPStatus(status).phrase:
        if status == 404:
            message = f"no route {request.method} {request.url.path}"
        elif status == 405:
            allowed = (exc.headers or {}).get("Allow", "")
            message = (
                f"method {request.method} is not allowed on {request.url.path}: allowed {allowed}"
            )
    return error_response(status, _HTTP_CODES.get(status, f"http_{status}"), message, exc.headers)


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    logger.error("unhandled error in %s %s", request.method, request.url.path, exc_info=exc)
    return error_response(500, "internal_error", "internal server error (logged on the server)")


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(SeagraspError, _on_seagrasp_error)
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(HTTPException, _on_http_exception)
    app.add_exception_handler(Exception, _on_unexpected)

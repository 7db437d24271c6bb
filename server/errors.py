"""One error hierarchy for the whole console; the API maps each class to one HTTP status."""

from __future__ import annotations


class SeagraspError(Exception):
    """Base of every error the console raises on purpose.

    `code` is a stable machine-readable name; the message says what was wrong and what
    would be right.
    """

    code = "error"
    http_status = 400

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else self.code


class ConfigError(SeagraspError):
    """A configuration value is missing, of the wrong type or out of range."""

    code = "config_error"
    http_status = 422


class InvalidInputError(SeagraspError):
    """A request or function argument is invalid (names the field)."""

    code = "invalid_input"
    http_status = 422


class NotFoundError(SeagraspError):
    """An addressed resource (scan, grasp, ...) does not exist."""

    code = "not_found"
    http_status = 404


class PayloadTooLargeError(SeagraspError):
    """A request's body is larger than its route takes."""

    code = "payload_too_large"
    http_status = 413


class ConflictError(SeagraspError):
    """The request is valid but not now (a scan is running, the robot is stopped, ...)."""

    code = "conflict"
    http_status = 409


class AuthError(SeagraspError):
    """Missing or wrong operator token."""

    code = "unauthorized"
    http_status = 401


class ForbiddenError(SeagraspError):
    """The person is known, but their role does not allow this (a viewer's command)."""

    code = "forbidden"
    http_status = 403


class DriverError(SeagraspError):
    """The robot driver failed or lost its link."""

    code = "driver_error"
    http_status = 503


class UnavailableError(SeagraspError):
    """A resource exists but cannot be served now (it is being prepared); `retry_after_s`, when
    known, says when to ask again (the response's `Retry-After`)."""

    code = "unavailable"
    http_status = 503

    def __init__(
        self, message: str, *, retry_after_s: int | None = None, code: str | None = None
    ) -> None:
        super().__init__(message, code=code)
        self.retry_after_s = retry_after_s


class RenderBackendError(DriverError):
    """No usable OpenGL backend for headless rendering."""

    code = "render_backend"


class PortBusyError(SeagraspError):
    """A port the console would listen on is taken; the message names the flag that moves it."""

    code = "port_busy"
    http_status = 503

    def __init__(self, host: str, port: int, *, flag: str, what: str = "") -> None:
        super().__init__(
            f"port {port} on {host}{what} is busy (another console?): stop it or pass "
            f"{flag} N (0 picks a free one; make run ARGS='{flag} N')"
        )


class PipelineError(SeagraspError):
    """A perception or planning step could not produce a result (reason in the message)."""

    code = "pipeline_error"
    http_status = 422

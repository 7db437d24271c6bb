"""A cap on the size of request bodies, enforced before a body is parsed.

`limited_body_route(max_bytes)` is a route class for an `APIRouter`: each of its routes reads
the body itself, at most `max_bytes` of it (a `Content-Length` above that is refused before
any of it is read, a chunked body once it grows past it), and answers 413 in the API's error
shape (`PayloadTooLargeError`) instead of parsing it.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.routing import APIRoute

from server.errors import PayloadTooLargeError


def _too_large(max_bytes: int) -> PayloadTooLargeError:
    return PayloadTooLargeError(
        f"the request body is over {max_bytes / 2**20:g} MiB ({max_bytes} bytes), the most "
        "this route takes"
    )


class _LimitedRequest(Request):
    """A request whose body is read at most `max_bytes` far (then kept, as Starlette does)."""

    max_bytes = 0
    _limited_body: bytes | None = None

    async def body(self) -> bytes:
        if self._limited_body is None:
            declared = self.headers.get("content-length")
            if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
                raise _too_large(self.max_bytes)
            chunks: list[bytes] = []
            size = 0
            async for chunk in self.stream():
                size += len(chunk)
                if size > self.max_bytes:
                    raise _too_large(self.max_bytes)
                chunks.append(chunk)
            self._limited_body = b"".join(chunks)
        return self._limited_body


def limited_body_route(max_bytes: int) -> type[APIRoute]:
    """A route class whose routes take bodies of at most `max_bytes` (413 beyond)."""

    class LimitedBodyRoute(APIRoute):
        def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
            handler = super().get_route_handler()

            async def limited(request: Request) -> Response:
                capped = _LimitedRequest(request.scope, request.receive)
                capped.max_bytes = max_bytes
                # Read here, outside FastAPI's body parsing (which would make any error of
                # the read a 400), so that the 413 goes through the API's error handlers.
                await capped.body()
                return await handler(capped)

            return limited

    return LimitedBodyRoute

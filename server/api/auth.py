"""The operator token: one shared secret, sent as `Authorization: Bearer <token>` or `?token=`."""

from __future__ import annotations

import os
import secrets

from server.errors import AuthError

TOKEN_ENV = "SEAGRASP_TOKEN"


def resolve_token(token: str | None = None) -> str:
    """The token to require: `token` if given, else `$SEAGRASP_TOKEN` if set, else a random one."""
    return token or os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(24)


def check_token(presented: str | None, expected: str) -> None:
    """Raise `AuthError` unless `presented` is the operator token (constant-time comparison)."""
    if not presented:
        raise AuthError(
            "missing operator token: send 'Authorization: Bearer <token>' "
            "(the websocket takes '?token=<token>'); `seagrasp serve` prints it"
        )
    if not secrets.compare_digest(presented.encode(), expected.encode()):
        raise AuthError(
            f"wrong operator token: use the one `seagrasp serve` printed (or ${TOKEN_ENV} if set)"
        )

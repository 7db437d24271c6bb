"""The control lease: any number of clients may watch, at most one holds control at a time.

A client is a page's random id (header `X-Seagrasp-Client`; `?client=` on the websocket,
whose headers a browser cannot set). While a client holds control, robot commands from any
other client, or from a request without the header, are refused (409, naming the holder);
while nobody holds it, any authenticated client may command. The lease ends on release, or
once the holder has had no websocket open for `grace_s` (a page closed, crashed or cut off);
a holder that never opens one (a script) keeps it for `grace_s` after taking it. Stop is
not subject to the lease (its route never checks it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from server.errors import ConflictError, InvalidInputError

CLIENT_HEADER = "X-Seagrasp-Client"
# Longest a client id may be; a page sends 16 hex digits.
MAX_CLIENT_ID = 64
# How long a holder may be without a websocket before its lease ends [s, wall time].
GRACE_S = 5.0


class ControlLease:
    """Who holds control, and which clients have a websocket open. Thread-safe.

    Expiry is checked whenever the holder is read, so no timer runs; `on_change(holder)` is
    called (outside the lock) each time the holder changes, expiry included.
    """

    def __init__(
        self,
        grace_s: float = GRACE_S,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_change: Callable[[str | None], None] | None = None,
    ) -> None:
        self.grace_s = grace_s
        self.on_change = on_change
        self._clock = clock
        self._lock = threading.Lock()
        self._holder: str | None = None
        # Since when the holder has had no websocket open [s, clock]; None while it has one.
        self._gone_since: float | None = None
        self._sockets: dict[str, int] = {}

    # -- reading -----------------------------------------------------------------------------

    @property
    def holder(self) -> str | None:
        """The client holding control, or None when nobody does."""
        with self._lock:
            expired = self._expire_locked()
            holder = self._holder
        if expired:
            self._changed(None)
        return holder

    def check(self, client: str | None) -> None:
        """Raise `ConflictError` (409) unless `client` may command the robot now."""
        holder = self.holder
        if holder is not None and client != holder:
            who = f"client '{client}'" if client else "a request without a client id"
            raise ConflictError(
                f"client '{holder}' has control of the robot, so {who} may only watch: "
                "ask its operator to release control, or take it once that page has been closed "
                f"for {self.grace_s:.0f} s (Stop is always accepted)",
                code="control_held",
            )

    # -- taking and releasing ----------------------------------------------------------------

    def take(self, client: str | None) -> str:
        """Give control to `client` (no change if it already holds it); 409 if another does."""
        client = require_client(client)
        with self._lock:
            self._expire_locked()
            holder = self._holder
            if holder is None:
                self._holder = client
                self._gone_since = None if self._sockets.get(client) else self._clock()
        if holder is None:  # (an expired lease is replaced at once: one change only)
            self._changed(client)
        elif holder != client:
            self.check(client)
        return client

    def release(self, client: str | None) -> None:
        """End `client`'s lease (nothing to do if nobody holds control); 409 if another holds it."""
        client = require_client(client)
        with self._lock:
            expired = self._expire_locked()
            mine = self._holder == client
            if mine:
                self._holder, self._gone_since = None, None
        if expired or mine:
            self._changed(None)
        elif self.holder is not None:
            self.check(client)

    # -- websocket presence ------------------------------------------------------------------

    def connected(self, client: str | None) -> None:
        """A websocket of `client` opened (None: a viewer without an id; not tracked)."""
        if not client:
            return
        with self._lock:
            self._sockets[client] = self._sockets.get(client, 0) + 1
            if client == self._holder and not self._expire_locked():
                self._gone_since = None

    def disconnected(self, client: str | None) -> None:
        """A websocket of `client` closed; the holder's last one starts the grace period."""
        if not client:
            return
        with self._lock:
            left = self._sockets.get(client, 0) - 1
            if left > 0:
                self._sockets[client] = left
                return
            self._sockets.pop(client, None)
            if client == self._holder:
                self._gone_since = self._clock()

    def watching(self, client: str) -> bool:
        """Whether `client` has a websocket open."""
        with self._lock:
            return self._sockets.get(client, 0) > 0

    # -- internals ---------------------------------------------------------------------------

    def _expire_locked(self) -> bool:
        if self._holder is None or self._gone_since is None:
            return False
        if self._clock() - self._gone_since < self.grace_s:
            return False
        self._holder, self._gone_since = None, None
        return True

    def _changed(self, holder: str | None) -> None:
        if self.on_change is not None:
            self.on_change(holder)


def require_client(client: str | None) -> str:
    """The client id, checked: present, at most `MAX_CLIENT_ID` printable characters."""
    if not client:
        raise InvalidInputError(
            f"header {CLIENT_HEADER} is required: send this page's or script's "
            "client id (any random string)",
            code="client_required",
        )
    if len(client) > MAX_CLIENT_ID or not client.isprintable():
        raise InvalidInputError(
            f"header {CLIENT_HEADER} must be at most {MAX_CLIENT_ID} printable characters",
            code="invalid_client",
        )
    return client

"""`WS /ws?token=...[&client=<id>][&ack=1]`: the live camera (JPEG binary messages, each after
its `frame` event) and JSON events (`telemetry` at `server.telemetry_hz`, and the console's).

A wrong or missing token is refused before the upgrade with the same HTTP 401 and JSON
error as the REST API (the websocket never opens). `client` is the page's id for the control
lease. With `ack=1` the client sends the text `ack` once it has shown a frame, and gets the
next (the newest) frame only then: a slow client (a busy browser) sees fewer but fresh
frames, and events never queue up behind frames it cannot draw.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, WebSocket

from server.api.auth import check_token
from server.api.deps import LeaseDep, StreamDep
from server.api.errors import seagrasp_error_response
from server.api.streaming import Outbox
from server.errors import AuthError

router = APIRouter(tags=["stream"])


@router.websocket("/ws")
async def stream(websocket: WebSocket, live: StreamDep, lease: LeaseDep) -> None:
    try:
        check_token(websocket.query_params.get("token"), websocket.app.state.token)
    except AuthError as exc:
        await websocket.send_denial_response(seagrasp_error_response(exc))
        return
    await websocket.accept()
    # A page's client id: while its socket is open, its control lease (if any) holds.
    client = websocket.query_params.get("client") or None
    lease.connected(client)
    outbox = live.subscribe()
    # Set while the client may take a frame (always, unless it asked to acknowledge frames).
    credit = asyncio.Event()
    credit.set()
    acks = websocket.query_params.get("ack") == "1"
    tasks = [
        asyncio.create_task(_send(websocket, outbox, credit if acks else None)),
        asyncio.create_task(_drain(websocket, credit)),
    ]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        lease.disconnected(client)
        live.unsubscribe(outbox)
        for task in tasks:
            task.cancel()
        # A send to a client that has just gone away fails; that ends this client only.
        await asyncio.gather(*tasks, return_exceptions=True)


async def _send(websocket: WebSocket, outbox: Outbox, credit: asyncio.Event | None) -> None:
    """Forward the client's outbox; while a send waits on a slow client, newer frames replace
    older ones in the outbox instead of queueing. With `credit`, a frame goes only once the
    client has acknowledged the previous one; meanwhile the newest frame is held (replaced by
    any newer) and events still go."""
    held: tuple[str, bytes] | None = None  # only frames (with their binary part) are held
    while True:
        if held is None or credit is None:
            messages = await outbox.take()
        else:
            take = asyncio.ensure_future(outbox.take())
            ack = asyncio.ensure_future(credit.wait())
            await asyncio.wait((take, ack), return_when=asyncio.FIRST_COMPLETED)
            ack.cancel()
            if take.done():
                messages = take.result()
            else:  # cancelled before it took anything: nothing is lost
                take.cancel()
                messages = []
        for text, binary in messages:
            if binary is None:
                await websocket.send_text(text)
            else:
                held = (text, binary)
        if held is not None and (credit is None or credit.is_set()):
            if credit is not None:
                credit.clear()
            await websocket.send_text(held[0])
            await websocket.send_bytes(held[1])
            held = None


async def _drain(websocket: WebSocket, credit: asyncio.Event) -> None:
    """Read until the client leaves; an `ack` text lets the next frame go."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        if message.get("text") == "ack":
            credit.set()

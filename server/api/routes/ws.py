"""`WS /ws?token=...[&client=<id>]`: the live camera (JPEG binary messages, each after its `frame` event) and
JSON events (`telemetry` at `server.telemetry_hz`).

A wrong or missing token is refused before the upgrade with the same HTTP 401 and JSON
error as the REST API (the websocket never opens).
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
    tasks = [asyncio.create_task(_send(websocket, outbox)), asyncio.create_task(_drain(websocket))]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        lease.disconnected(client)
        live.unsubscribe(outbox)
        for task in tasks:
            task.cancel()
        # A send to a client that has just gone away fails; that ends this client only.
        await asyncio.gather(*tasks, return_exceptions=True)


async def _send(websocket: WebSocket, outbox: Outbox) -> None:
    """Forward the client's outbox; while a send waits on a slow client, newer frames replace
    older ones in the outbox instead of queueing."""
    while True:
        for text, binary in await outbox.take():
            await websocket.send_text(text)
            if binary is not None:
                await websocket.send_bytes(binary)


async def _drain(websocket: WebSocket) -> None:
    """Read until the client leaves (clients send nothing the console acts on yet)."""
    while (await websocket.receive())["type"] != "websocket.disconnect":
        pass

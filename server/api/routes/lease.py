"""The control lease: `POST /api/control/take` and `POST /api/control/release`.

Both need the `X-Seagrasp-Client` header (422 without it). Taking control that another
client holds is a 409 naming the holder; so is releasing it. `GET /api/state` says who holds
it (`control: {holder}`), and every change is also sent to the websocket as a
`{"type": "control", "holder"}` event.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ClientDep, LeaseDep
from server.api.models import Control

router = APIRouter(prefix="/control", tags=["control"])


@router.post("/take")
def take(lease: LeaseDep, client: ClientDep) -> Control:
    """Hold control: the robot then takes commands from this client only (and Stop from all)."""
    return Control(holder=lease.take(client))


@router.post("/release")
def release(lease: LeaseDep, client: ClientDep) -> Control:
    """Give control back: any authenticated client may command again."""
    lease.release(client)
    return Control(holder=lease.holder)

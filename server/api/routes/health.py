"""`GET /api/health`: liveness, the one API route that needs no token."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.models import Health

router = APIRouter(prefix="/health", tags=["health"])


@router.get("")
async def health() -> Health:
    return Health()

"""Scans kept on disk: their records, clouds and 2D views (the sweep itself is `server.tasks.scan`)."""

from server.scans.store import ScanRecord, ScanStore

__all__ = ["ScanRecord", "ScanStore"]

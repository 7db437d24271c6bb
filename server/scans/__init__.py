"""Scans: the laser sweep run against a robot driver, and scans kept on disk."""

from server.scans.runner import ScanParams, ScanRunner
from server.scans.store import ScanRecord, ScanStore

__all__ = ["ScanParams", "ScanRecord", "ScanRunner", "ScanStore"]

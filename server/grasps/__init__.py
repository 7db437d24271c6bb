"""Grasps: plans from two clicks on a scan's 2D view, their approval and execution."""

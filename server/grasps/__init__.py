"""Grasps kept on disk: plans and their outcome, and the audit log (planning is
`server.pipeline.planning`, execution `server.tasks.grasp`)."""

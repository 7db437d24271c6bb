"""The 3D view (viser): world frame, seafloor cloud growing live, scan camera.

viser has no authentication of its own, so it binds to 127.0.0.1 unless the config says
otherwise. Scene node names are stable (tests and later features address them):
`/world`, `/floor_grid`, `/scan/cloud`, `/scan/camera`.
"""

from __future__ import annotations

import logging
import math
import threading

import numpy as np
import numpy.typing as npt
import viser

from server.pipeline.transforms import matrix_to_quat_wxyz

log = logging.getLogger(__name__)

CLOUD_NODE = "/scan/cloud"
SCAN_CAMERA_NODE = "/scan/camera"
# Most points sent to the browser per update; a scan has ~10^5 (a uniform subset beyond).
MAX_VIEW_POINTS = 200_000


class SceneViewer:
    """A viser server and the nodes the console keeps up to date. Thread-safe."""

    def __init__(self, host: str, port: int) -> None:
        self.server = viser.ViserServer(host=host, port=port, label="seagrasp", verbose=False)
        self.host, self.port = host, self.server.get_port()
        self._lock = threading.Lock()
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_frame("/world", axes_length=0.3, axes_radius=0.008)
        scene.add_grid("/floor_grid", width=4.0, height=4.0, cell_size=0.1, section_size=1.0)
        self.cloud_points = 0
        self.cloud_scan_id: str | None = None

    def close(self) -> None:
        self.server.stop()

    def set_cloud(self, scan_id: str, points_world: npt.NDArray[np.float64], colors: npt.NDArray[np.uint8]) -> None:
        """Show a scan's cloud (world frame [m], RGB colours), replacing the previous one."""
        pts = np.asarray(points_world, dtype=np.float32).reshape(-1, 3)
        cols = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(pts) > MAX_VIEW_POINTS:
            keep = np.linspace(0, len(pts) - 1, MAX_VIEW_POINTS).astype(int)
            pts, cols = pts[keep], cols[keep]
        with self._lock:
            self.server.scene.add_point_cloud(CLOUD_NODE, points=pts, colors=cols, point_size=0.003,
                                              point_shape="circle", precision="float32")
            self.cloud_points, self.cloud_scan_id = len(pts), scan_id

    def set_scan_camera(self, T_world_camera: npt.NDArray[np.float64], fx: float, width: int, height: int) -> None:
        """The camera at scan start, as a frustum (its optical frame: z along the view)."""
        fov = 2.0 * math.atan(0.5 * height / fx)
        with self._lock:
            self.server.scene.add_camera_frustum(
                SCAN_CAMERA_NODE, fov=fov, aspect=width / height, scale=0.15, color=(240, 200, 40),
                wxyz=matrix_to_quat_wxyz(T_world_camera[:3, :3]), position=T_world_camera[:3, 3])

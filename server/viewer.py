"""The 3D view (viser): world, seafloor cloud growing live, the robot posed from its joint
states, laser plane, scan camera, and the grasp plan (slab, frame, cropped points and the
planned pose of vehicle and arm as a ghost).

viser has no authentication of its own, so it binds to 127.0.0.1 unless the config says
otherwise. The robot's shapes come from the MJCF (`config/robot.xml`), posed by the same
pinocchio kinematics the pipeline plans with (`server.pipeline.kinematics`), its geoms read
from the same file into a pinocchio `GeometryModel`. Scene node names are stable (tests and
the page address them):

    /world, /floor_grid                    the world frame and the floor grid (z = 0)
    /scan/cloud, /scan/camera              the newest scan's cloud and its camera at start
    /robot/<geom>, /robot/camera           the robot as it is now (with the vehicle's roll and
                                           pitch from its IMU), and its live camera
    /laser/plane                           the laser's fan of light, cut at the floor
    /grasp/slab, /grasp/frame, /grasp/points, /grasp/ghost/<geom>
                                           the newest plan on the newest scan
    /scan/picks                            points picked in 3D (the "Pick grasp in 3D" button)
    /scan/coverage                         the newest finished scan's shadow: the cells of its
                                           box the stripe swept but left no point in
                                           (`server.pipeline.coverage`), on its floor

Picking two points in 3D is an alternative to clicking the page's grasp view: each pick is
projected into the scan's 2D view and sent to the pages as a `pick_3d` event, which fills in
p1 and p2 there; planning stays with the page (and its control lease).
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin
import viser

from server.drivers.base import CameraInfo, RobotDriver, RobotState
from server.errors import PortBusyError
from server.events import Event, Pick3DEvent
from server.pipeline.coverage import CoverageMap, shadow_cells_world
from server.pipeline.floor_model import FloorModel
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.pose import Pose
from server.pipeline.transforms import matrix_to_quat_wxyz
from server.robot.package import RobotConfig

log = logging.getLogger(__name__)

CLOUD_NODE = "/scan/cloud"
SCAN_CAMERA_NODE = "/scan/camera"
PICKS_NODE = "/scan/picks"
COVERAGE_NODE = "/scan/coverage"
# The shadow cells' colour (magenta: apart from the cloud's height colours, the laser's
# green, the slab's orange) and opacity.
COVERAGE_RGB = (235, 40, 200)
COVERAGE_OPACITY = 0.55
ROBOT_PREFIX = "/robot"
LIVE_CAMERA_NODE = "/robot/camera"
LASER_NODE = "/laser/plane"
SLAB_NODE = "/grasp/slab"
GRASP_FRAME_NODE = "/grasp/frame"
GRASP_POINTS_NODE = "/grasp/points"
GHOST_PREFIX = "/grasp/ghost"
# Most points sent to the browser per update; a scan has ~10^5 (a uniform subset beyond).
MAX_VIEW_POINTS = 200_000
# The floor grid's height, where the laser fan and the slab end [m, world z].
FLOOR_Z_M = 0.0
# Longest the laser fan is drawn where it does not reach the floor [m].
LASER_REACH_M = 1.6
# A robot pose change smaller than this is not sent [m or rad].
POSE_EPS = 1e-4
# A 3D pick takes the cloud point nearest the ray within this [m].
PICK_RADIUS_M = 0.01

Mesh = tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]  # vertices (V, 3) [m], faces (F, 3)
EventSink = Callable[[Event], None]


class ConsoleView(Protocol):
    """What the viewer reads from the console (structural, to keep the import one-way)."""

    @property
    def phase(self) -> str: ...

    scans: Any
    grasps: Any

    def current_scan(self) -> Any | None:
        """The newest scan of the scene as it is now (None after a sim reset)."""


# -- primitive meshes (geom frame: z along a capsule's or cylinder's axis) ---------------------


def _rgb255(rgba: npt.ArrayLike) -> tuple[int, int, int]:
    """An RGB(A) colour in 0..1 as RGB 0..255."""
    r, g, b = (int(round(255 * c)) for c in np.asarray(rgba)[:3])
    return r, g, b


def box_mesh(half: npt.ArrayLike) -> Mesh:
    hx, hy, hz = (float(v) for v in np.asarray(half, dtype=np.float64))
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], np.float32)
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        np.uint32,
    )
    return v, f


def _revolved(profile: list[tuple[float, float]], around: int = 20) -> Mesh:
    """A closed surface of revolution about z from (r, z) knots, first and last on the axis."""
    phi = 2.0 * np.pi * np.arange(around) / around
    verts: list[list[float]] = []
    index: list[list[int] | int] = []
    for r, z in profile:
        if r < 1e-9:  # a pole
            index.append(len(verts))
            verts.append([0.0, 0.0, z])
        else:
            index.append(list(range(len(verts), len(verts) + around)))
            verts.extend([[r * math.cos(p), r * math.sin(p), z] for p in phi])
    faces: list[list[int]] = []
    for a, b in zip(index[:-1], index[1:], strict=True):
        for k in range(around):
            k1 = (k + 1) % around
            if isinstance(a, int) and isinstance(b, list):
                faces.append([a, b[k1], b[k]])
            elif isinstance(a, list) and isinstance(b, int):
                faces.append([a[k], a[k1], b])
            elif isinstance(a, list) and isinstance(b, list):
                faces += [[a[k], a[k1], b[k1]], [a[k], b[k1], b[k]]]
    return np.asarray(verts, np.float32), np.asarray(faces, np.uint32)


def capsule_mesh(radius: float, half_length: float, rings: int = 5) -> Mesh:
    cap = [
        (radius * math.sin(a), radius * math.cos(a)) for a in np.linspace(0.0, math.pi / 2, rings)
    ]
    profile = [(r, -half_length - z) for r, z in cap] + [
        (r, half_length + z) for r, z in reversed(cap)
    ]
    return _revolved(profile)


def cylinder_mesh(radius: float, half_length: float) -> Mesh:
    return _revolved(
        [(0.0, -half_length), (radius, -half_length), (radius, half_length), (0.0, half_length)]
    )


def sphere_mesh(radius: float, rings: int = 9) -> Mesh:
    return _revolved(
        [(radius * math.sin(a), -radius * math.cos(a)) for a in np.linspace(0.0, math.pi, rings)]
    )


def geom_mesh(
    geometry: coal.CollisionGeometry, scale: npt.ArrayLike = (1.0, 1.0, 1.0)
) -> Mesh | None:
    """The mesh of one geom's shape (a coal shape, as pinocchio reads an MJCF geom) in its own
    frame [m], or None for a shape not drawn."""
    if isinstance(geometry, coal.Box):
        return box_mesh(geometry.halfSide)
    if isinstance(geometry, coal.Capsule):
        return capsule_mesh(float(geometry.radius), float(geometry.halfLength))
    if isinstance(geometry, coal.Cylinder):
        return cylinder_mesh(float(geometry.radius), float(geometry.halfLength))
    if isinstance(geometry, coal.Sphere):
        return sphere_mesh(float(geometry.radius))
    if isinstance(geometry, coal.Ellipsoid):
        v, f = sphere_mesh(1.0)
        return (v * np.asarray(geometry.radii, np.float32)), f
    if isinstance(geometry, coal.BVHModelBase):
        verts = np.asarray(geometry.vertices(), np.float64).reshape(-1, 3) * np.asarray(
            scale, np.float64
        )
        tris = [geometry.tri_indices(i) for i in range(geometry.num_tris)]
        return verts.astype(np.float32), np.array(
            [[t[0], t[1], t[2]] for t in tris], np.uint32
        ).reshape(-1, 3)
    return None


# -- the robot's pose from its joint states ------------------------------------------------


def vehicle_tilt(
    vehicle_xyz_yaw: npt.ArrayLike, roll_rad: float, pitch_rad: float
) -> npt.NDArray[np.float64]:
    """(4, 4) world-frame transform that tilts a level robot's poses by the vehicle's roll and
    pitch [rad] about the vehicle's origin: Pose(x, y, z, yaw, roll, pitch) @ Pose(x, y, z,
    yaw)^-1. The robot's model carries only x, y, z and yaw, so a pose from its forward
    kinematics T_world_geom (level vehicle at x, y, z [m], yaw [rad]) becomes the tilted
    vehicle's `vehicle_tilt(...) @ T_world_geom`: the console's convention for the camera
    (`server.pipeline.attitude.camera_in_world`, REP 103 R = Rz(yaw) Ry(pitch) Rx(roll))."""
    x, y, z, yaw = (float(v) for v in np.asarray(vehicle_xyz_yaw, dtype=np.float64).ravel())
    if roll_rad == 0.0 and pitch_rad == 0.0:
        return np.eye(4)  # level: the kinematics' own poses, exactly
    tilted = Pose(x, y, z, yaw, roll=float(roll_rad), pitch=float(pitch_rad)).as_matrix()
    level = Pose(x, y, z, yaw).as_matrix()
    return tilted @ np.linalg.inv(level)


class RobotPoser:
    """The robot MJCF's geoms and sites posed by the pipeline's kinematics: a private
    `RobotKinematics` (pinocchio model and scratch data) and the geoms of the same file as a
    pinocchio `GeometryModel`. Not thread-safe (one scratch data).

    Geom `g` is the MJCF's g-th geom, as MuJoCo numbers them; `geom_names[g]` is its name, or
    `<body>_<g>` for an unnamed one.
    """

    def __init__(self, robot: RobotConfig) -> None:
        mjcf = robot.description_path
        self.kinematics = kin = RobotKinematics.from_robot(robot)
        self.geometry = pin.buildGeomFromMJCF(kin.model, str(mjcf), pin.GeometryType.VISUAL)
        self._geometry_data = pin.GeometryData(self.geometry)
        objects = list(self.geometry.geometryObjects)
        self.geom_names = [
            _geom_name(kin.model.frames[o.parentFrame].name, o.name, g)
            for g, o in enumerate(objects)
        ]
        self.meshes = {g: geom_mesh(o.geometry, o.meshScale) for g, o in enumerate(objects)}
        self.colors = [_rgb255(o.meshColor) for o in objects]
        self._tilt = np.eye(4)

    def pose(
        self,
        vehicle_xyz_yaw: npt.ArrayLike,
        joints_rad: Mapping[str, float],
        attitude_rad: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Forward kinematics for a vehicle pose (x, y, z [m], yaw [rad]), its (roll, pitch)
        [rad] and arm joints [rad]: `geom_T`, `geom_pose` and `site_T` follow (mimic fingers
        follow the jaw, as in the sim; roll and pitch tilt it all by `vehicle_tilt`)."""
        kin = self.kinematics
        q = kin.configuration(vehicle_xyz_yaw, joints_rad)
        pin.framesForwardKinematics(kin.model, kin.data, q)
        pin.updateGeometryPlacements(kin.model, kin.data, self.geometry, self._geometry_data)
        self._tilt = vehicle_tilt(vehicle_xyz_yaw, *attitude_rad)

    def geom_T(self, geom: int) -> npt.NDArray[np.float64]:
        """4x4 world pose T_world_geom of a geom, after `pose`."""
        return self._tilt @ self._geometry_data.oMg[geom].homogeneous

    def geom_pose(self, geom: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(position (3,) [m], wxyz (4,)) of a geom in the world, after `pose`."""
        T = self.geom_T(geom)
        return T[:3, 3].copy(), matrix_to_quat_wxyz(T[:3, :3])

    def site_T(self, name: str) -> npt.NDArray[np.float64]:
        """4x4 world pose of a site (a pinocchio frame), after `pose`."""
        kin = self.kinematics
        return self._tilt @ kin.data.oMf[kin.model.getFrameId(name)].homogeneous


def _geom_name(body: str, name: str, index: int) -> str:
    """The scene name of a geom: its MJCF name; pinocchio names an unnamed one
    `<body>Geom_<k>`, which becomes `<body>_<index>` (the node names the page knows)."""
    if re.fullmatch(re.escape(body) + r"Geom_\d+", name):
        return f"{body}_{index}"
    return name


# -- geometry of the laser fan and the grasp slab ------------------------------------------


def laser_fan(
    T_world_laser: npt.NDArray[np.float64],
    fan_deg: float,
    floor_z: float = FLOOR_Z_M,
    rays: int = 17,
) -> Mesh:
    """The laser's fan of light (its plane has the laser frame's x as normal, z the beam
    centre), each ray cut where it meets the floor or at `LASER_REACH_M`."""
    half = math.radians(fan_deg) / 2.0
    a = np.linspace(-half, half, rays)
    d_world = np.column_stack([np.zeros(rays), np.sin(a), np.cos(a)]) @ T_world_laser[:3, :3].T
    origin = T_world_laser[:3, 3]
    reach = np.full(rays, LASER_REACH_M)
    down = d_world[:, 2] < -1e-6
    reach[down] = np.minimum(reach[down], (floor_z - origin[2]) / d_world[down, 2])
    reach = np.clip(reach, 0.0, LASER_REACH_M)
    verts = np.vstack([origin, origin + d_world * reach[:, None]]).astype(np.float32)
    faces = np.array([[0, i, i + 1] for i in range(1, rays)], np.uint32)
    return verts, faces


def slab_mesh(
    T_world_camera: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    p1_uv: npt.ArrayLike,
    p2_uv: npt.ArrayLike,
    width_m: float,
    floor_z: float = FLOOR_Z_M,
    rays: int = 9,
) -> Mesh:
    """The grasp slab (server.pipeline.grasp.crop_slab): within width_m / 2 of the plane of the
    two click rays and between them, drawn from half way down to where the rays meet the floor."""
    K_inv = np.linalg.inv(K)
    R, c = T_world_camera[:3, :3], T_world_camera[:3, 3]
    r1 = R @ (K_inv @ np.append(np.asarray(p1_uv, float), 1.0))
    r2 = R @ (K_inv @ np.append(np.asarray(p2_uv, float), 1.0))
    r1, r2 = r1 / np.linalg.norm(r1), r2 / np.linalg.norm(r2)
    n = np.cross(r1, r2)
    n = n / max(np.linalg.norm(n), 1e-12)
    s = np.linspace(0.0, 1.0, rays)[:, None]
    d = (1 - s) * r1 + s * r2
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    far = np.where(d[:, 2] < -1e-6, (floor_z - c[2]) / np.minimum(d[:, 2], -1e-6), LASER_REACH_M)
    far = np.clip(far, 0.05, 3.0)
    verts = []
    for side in (-0.5 * width_m, 0.5 * width_m):
        for rng in (0.5, 1.0):
            verts.append(c + side * n + d * (rng * far)[:, None])
    v = np.vstack(verts).astype(
        np.float32
    )  # blocks of `rays`: (-, near), (-, far), (+, near), (+, far)

    def idx(side: int, far_: int, k: int) -> int:
        return (2 * side + far_) * rays + k

    faces = []
    for k in range(rays - 1):
        for side in (0, 1):  # the two faces of the slab
            faces += [
                [idx(side, 0, k), idx(side, 1, k), idx(side, 1, k + 1)],
                [idx(side, 0, k), idx(side, 1, k + 1), idx(side, 0, k + 1)],
            ]
        for far_ in (0, 1):  # its near and far ends
            faces += [
                [idx(0, far_, k), idx(1, far_, k), idx(1, far_, k + 1)],
                [idx(0, far_, k), idx(1, far_, k + 1), idx(0, far_, k + 1)],
            ]
    for k in (0, rays - 1):  # the sides along the two click rays
        faces += [
            [idx(0, 0, k), idx(1, 0, k), idx(1, 1, k)],
            [idx(0, 0, k), idx(1, 1, k), idx(0, 1, k)],
        ]
    return v, np.asarray(faces, np.uint32)


def project(
    points_world: npt.NDArray[np.float64],
    T_world_camera: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Pixels [u, v] (N, 2) of world points (N, 3) in a camera with pose T_world_camera."""
    T_cw = np.linalg.inv(T_world_camera)
    p_cam = points_world @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = p_cam @ K.T
    return uv[:, :2] / uv[:, 2:3]


# -- the viewer ----------------------------------------------------------------------------


class SceneViewer:
    """A viser server and the nodes the console keeps up to date. Thread-safe."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        robot: RobotConfig,
        laser_fan_deg: float = 64.0,
    ) -> None:
        self.server = viser.ViserServer(host=host, port=port, label="seagrasp", verbose=False)
        self.host, self.port = host, self.server.get_port()
        if port and self.port != port:
            # viser moves on to the next free port by itself; the address the page embeds and
            # the operator was told would then be wrong, so a busy port is an error, as for the
            # console's own port.
            self.server.stop()
            raise PortBusyError(host, port, flag="--viser-port", what=" (the 3D view)")
        self._lock = threading.Lock()
        self.robot = robot
        self.laser_fan_deg = laser_fan_deg
        # Dark like the page, its few controls small (it is often embedded in a small pane).
        self.server.gui.configure_theme(
            control_width="small",
            dark_mode=True,
            show_logo=False,
            show_share_button=False,
            brand_color=(63, 193, 201),
        )
        scene = self.server.scene
        scene.set_up_direction("+z")
        # Looking at the work area under the arm, from in front, low enough to see under the hull.
        self.server.initial_camera.position = (2.6, -2.1, 1.2)
        self.server.initial_camera.look_at = (0.8, 0.0, 0.2)
        scene.add_frame("/world", axes_length=0.3, axes_radius=0.008)
        scene.add_grid(
            "/floor_grid",
            width=4.0,
            height=4.0,
            cell_size=0.1,
            section_size=1.0,
            cell_color=(45, 60, 72),
            section_color=(90, 115, 135),
            position=(0.0, 0.0, FLOOR_Z_M),
        )
        self.cloud_points = 0
        self.cloud_scan_id: str | None = None
        self._cloud_world = np.empty((0, 3), np.float32)
        self.poser = RobotPoser(robot)
        self._ghost_poser = RobotPoser(robot)  # the plan's pose, with its own scratch data
        self._robot: dict[int, viser.MeshHandle] = {}
        self._ghost: dict[int, viser.MeshHandle] = {}
        self._add_robot()
        self._pose: tuple[float, ...] | None = None
        self.scan_camera_id: str | None = None
        self._scan_T: npt.NDArray[np.float64] | None = None
        self.plan_key: tuple[str, str] | None = None
        self._camera: CameraInfo | None = None
        self._live_camera: viser.CameraFrustumHandle | None = None
        self._events: EventSink | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._picks: list[npt.NDArray[np.float64]] = []
        self._picking = False
        # The scan whose coverage is drawn (or was tried: a failure is not retried), and how
        # many shadow cells it has.
        self.coverage_scan_id: str | None = None
        self.coverage_cells = 0
        self._add_gui()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.server.stop()

    # -- building the scene ----------------------------------------------------------------

    def _add_robot(self) -> None:
        p, scene = self.poser, self.server.scene
        for g, mesh in p.meshes.items():
            if mesh is None:
                continue
            v, f = mesh
            name = p.geom_names[g]
            self._robot[g] = scene.add_mesh_simple(
                f"{ROBOT_PREFIX}/{name}",
                vertices=v,
                faces=f,
                color=p.colors[g],
                cast_shadow=False,
                receive_shadow=False,
            )
            self._ghost[g] = scene.add_mesh_simple(
                f"{GHOST_PREFIX}/{name}",
                vertices=v,
                faces=f,
                color=(90, 220, 255),
                opacity=0.35,
                visible=False,
                cast_shadow=False,
                receive_shadow=False,
            )
        empty = (np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32))
        self._laser = scene.add_mesh_simple(
            LASER_NODE,
            vertices=empty[0],
            faces=empty[1],
            color=(60, 255, 90),
            opacity=0.28,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
        )
        self._slab = scene.add_mesh_simple(
            SLAB_NODE,
            vertices=empty[0],
            faces=empty[1],
            color=(255, 170, 40),
            opacity=0.25,
            side="double",
            visible=False,
            cast_shadow=False,
            receive_shadow=False,
        )
        self._grasp_frame = scene.add_frame(
            GRASP_FRAME_NODE, axes_length=0.08, axes_radius=0.005, visible=False
        )
        self._grasp_points = scene.add_point_cloud(
            GRASP_POINTS_NODE,
            points=np.zeros((1, 3), np.float32),
            colors=(255, 150, 30),
            point_size=0.005,
            point_shape="circle",
            visible=False,
        )

    def _add_gui(self) -> None:
        gui = self.server.gui
        self._pick_button = gui.add_button(
            "Pick grasp in 3D",
            hint="Click two points of the cloud, one on "
            "each side of the object: they become p1 and p2 on the page",
        )
        self._pick_note = gui.add_markdown("")
        self._pick_button.on_click(lambda _: self.start_picking())

    # -- the cloud and the scan camera -----------------------------------------------------

    def set_cloud(
        self, scan_id: str, points_world: npt.NDArray[np.float64], colors: npt.NDArray[np.uint8]
    ) -> None:
        """Show a scan's cloud (world frame [m], RGB colours), replacing the previous one."""
        pts = np.asarray(points_world, dtype=np.float32).reshape(-1, 3)
        cols = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(pts) > MAX_VIEW_POINTS:
            keep = np.linspace(0, len(pts) - 1, MAX_VIEW_POINTS).astype(int)
            pts, cols = pts[keep], cols[keep]
        with self._lock:
            self.server.scene.add_point_cloud(
                CLOUD_NODE,
                points=pts,
                colors=cols,
                point_size=0.003,
                point_shape="circle",
                precision="float32",
            )
            self.cloud_points, self.cloud_scan_id, self._cloud_world = len(pts), scan_id, pts

    def set_scan_camera(
        self, T_world_camera: npt.NDArray[np.float64], fx: float, width: int, height: int
    ) -> None:
        """The camera at scan start, as a frustum (its optical frame: z along the view)."""
        fov = 2.0 * math.atan(0.5 * height / fx)
        with self._lock:
            self.server.scene.add_camera_frustum(
                SCAN_CAMERA_NODE,
                fov=fov,
                aspect=width / height,
                scale=0.15,
                color=(240, 200, 40),
                wxyz=matrix_to_quat_wxyz(T_world_camera[:3, :3]),
                position=T_world_camera[:3, 3],
            )

    def set_coverage(
        self,
        scan_id: str,
        coverage: CoverageMap | None,
        K: npt.NDArray[np.float64] | None = None,
        T_world_camera: npt.NDArray[np.float64] | None = None,
        floor: FloorModel | None = None,
    ) -> None:
        """Show a scan's shadow cells (`coverage`, made in the view of the camera at
        `T_world_camera` with K) on its `floor` (`shadow_cells_world`); None hides them."""
        with self._lock:
            self.coverage_scan_id = scan_id
            handle = self.server.scene.get_handle_by_name(COVERAGE_NODE)
            if handle is not None:
                handle.remove()
            self.coverage_cells = 0
            if coverage is None or K is None or T_world_camera is None or floor is None:
                return
            vertices, faces = shadow_cells_world(coverage, K, T_world_camera, floor)
            if not len(faces):
                return
            self.server.scene.add_mesh_simple(
                COVERAGE_NODE,
                vertices=vertices,
                faces=faces,
                color=COVERAGE_RGB,
                opacity=COVERAGE_OPACITY,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            )
            self.coverage_cells = len(faces) // 2

    def clear_scan(self) -> None:
        """Remove the scan's cloud, camera and plan from the view (a reset scene has none)."""
        self.set_plan(None)
        self.set_coverage("", None)
        with self._lock:
            self.coverage_scan_id = None
            for name in (CLOUD_NODE, SCAN_CAMERA_NODE):
                handle = self.server.scene.get_handle_by_name(name)
                if handle is not None:
                    handle.remove()
            self.cloud_points, self.cloud_scan_id, self._cloud_world = (
                0,
                None,
                np.empty((0, 3), np.float32),
            )
            self.scan_camera_id, self._scan_T = None, None

    # -- the robot -------------------------------------------------------------------------

    def set_robot(
        self,
        vehicle_xyz_yaw: npt.ArrayLike,
        joints_rad: Mapping[str, float],
        attitude_rad: tuple[float, float] = (0.0, 0.0),
    ) -> bool:
        """Pose the robot, its live camera and the laser fan at a vehicle pose (x, y, z [m],
        yaw [rad]) with (roll, pitch) [rad]; False if nothing moved enough to send."""
        v = [float(x) for x in np.asarray(vehicle_xyz_yaw, dtype=np.float64)]
        tilt = (float(attitude_rad[0]), float(attitude_rad[1]))
        key = (*v, *tilt, *(float(joints_rad.get(n, 0.0)) for n in self.robot.joint_names))
        if (
            self._pose is not None
            and max(abs(a - b) for a, b in zip(key, self._pose, strict=True)) < POSE_EPS
        ):
            return False
        with self._lock:
            self._pose = key
            p = self.poser
            p.pose(v, joints_rad, tilt)
            for g, handle in self._robot.items():
                pos, wxyz = p.geom_pose(g)
                handle.position, handle.wxyz = pos, wxyz
            laser = laser_fan(p.site_T(self.robot.sites.laser), self.laser_fan_deg)
            self._laser.vertices, self._laser.faces = laser
            if self._live_camera is not None:
                T = p.site_T(self.robot.sites.camera)
                self._live_camera.position, self._live_camera.wxyz = (
                    T[:3, 3],
                    matrix_to_quat_wxyz(T[:3, :3]),
                )
        return True

    def robot_geom_pose(self, name: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(position, wxyz) of the robot node `/robot/<name>` as sent to viewers."""
        handle = self.server.scene.get_handle_by_name(f"{ROBOT_PREFIX}/{name}")
        assert handle is not None, name
        return np.array(handle.position, dtype=float), np.array(handle.wxyz, dtype=float)

    # -- the grasp plan ---------------------------------------------------------------------

    def set_plan(
        self,
        plan: Any | None,
        T_world_camera: npt.NDArray[np.float64] | None = None,
        K: npt.NDArray[np.float64] | None = None,
    ) -> None:
        """Show a grasp plan (a `GraspRecord`): slab, grasp frame G, cropped points and, while it
        is planned or executing, the ghost of vehicle and arm at the planned pose. None hides it."""
        with self._lock:
            if plan is None:
                self.plan_key = None
                for h in (self._slab, self._grasp_frame, self._grasp_points, *self._ghost.values()):
                    h.visible = False
                return
            self.plan_key = (plan.id, plan.status)
            if T_world_camera is not None and K is not None:
                self._slab.vertices, self._slab.faces = slab_mesh(
                    T_world_camera, K, plan.p1, plan.p2, plan.width_m, floor_z=plan.floor_z_m
                )
                self._slab.visible = True
            g = plan.grasp
            if g is not None:
                self._grasp_frame.position = np.asarray(g.position_m, float)
                self._grasp_frame.wxyz = np.asarray(g.quaternion_wxyz, float)
            self._grasp_frame.visible = g is not None
            pts = np.asarray(plan.cropped_points, np.float32).reshape(-1, 3)
            if len(pts):
                self._grasp_points.points = pts
                self._grasp_points.visible = True
            else:
                self._grasp_points.visible = False
            ghost = plan.status in ("planned", "executing") and plan.vehicle_pose is not None
            if ghost:
                vp = plan.vehicle_pose
                joints = {**plan.arm_joints, self.robot.jaw_joint: plan.jaw_open_rad}
                self._ghost_poser.pose((vp.x, vp.y, vp.z, vp.yaw), joints)
                for gid, handle in self._ghost.items():
                    pos, wxyz = self._ghost_poser.geom_pose(gid)
                    handle.position, handle.wxyz = pos, wxyz
            for handle in self._ghost.values():
                handle.visible = ghost

    # -- picking in 3D ---------------------------------------------------------------------

    def start_picking(self) -> None:
        """Take the next two clicks in the 3D view as grasp points p1, p2."""
        with self._lock:
            if self._scan_T is None or self._camera is None or not len(self._cloud_world):
                self._pick_note.content = "No scan to pick on yet."
                return
            self._picks, self._picking = [], True
            self._pick_note.content = "Click **p1** on the cloud."
        self.server.scene.on_click()(self._on_click)

    def pick(
        self, ray_origin: npt.ArrayLike, ray_direction: npt.ArrayLike
    ) -> npt.NDArray[np.float64] | None:
        """The cloud point nearest the ray (within `PICK_RADIUS_M`, the first along it), or None."""
        o, d = np.asarray(ray_origin, float), np.asarray(ray_direction, float)
        d = d / np.linalg.norm(d)
        pts = self._cloud_world.astype(np.float64)
        if not len(pts):
            return None
        t = (pts - o) @ d
        dist = np.linalg.norm(pts - o - t[:, None] * d, axis=1)
        near = (dist < PICK_RADIUS_M) & (t > 0)
        if not near.any():
            return None
        i = np.flatnonzero(near)[np.argmin(t[near])]
        return pts[i]

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        point = (
            self.pick(event.ray_origin, event.ray_direction)
            if event.ray_origin is not None
            else None
        )
        if point is None:
            self._pick_note.content = (
                f"No cloud point there: click p{len(self._picks) + 1} on the cloud."
            )
            return
        self._picks.append(point)
        self.server.scene.add_point_cloud(
            PICKS_NODE,
            points=np.asarray(self._picks, np.float32),
            colors=(255, 60, 200),
            point_size=0.012,
            point_shape="circle",
        )
        if len(self._picks) < 2:
            self._pick_note.content = "Click **p2** on the other side of the object."
            return
        self.server.scene.remove_click_callback(self._on_click)
        self._picking = False
        self.finish_picking()

    def finish_picking(self) -> dict[str, Any] | None:
        """Send the two picks, projected into the scan's 2D view, to the pages (`pick_3d`)."""
        if len(self._picks) < 2 or self._scan_T is None or self._camera is None:
            return None
        uv = project(np.asarray(self._picks[:2]), self._scan_T, self._camera.K)
        event = Pick3DEvent(self.scan_camera_id, uv[0].tolist(), uv[1].tolist())
        self._pick_note.content = "Sent to the page: check p1 and p2 there, then plan."
        if self._events is not None:
            self._events(event)
        return event.as_dict()

    # -- following the console -------------------------------------------------------------

    def follow(
        self,
        console: ConsoleView,
        driver: RobotDriver,
        events: EventSink | None = None,
        rate_hz: float = 10.0,
    ) -> None:
        """Keep the scene up to date with the robot and the console's newest scan and plan, in a
        thread of its own at `rate_hz` (it only reads: it never holds up the robot loop)."""
        info = self._camera = driver.camera_info
        self._events = events
        with self._lock:
            self._live_camera = self.server.scene.add_camera_frustum(
                LIVE_CAMERA_NODE,
                fov=2.0 * math.atan(0.5 * info.height / info.fy),
                aspect=info.width / info.height,
                scale=0.1,
                color=(120, 200, 255),
            )
        self._pose = None  # send the first pose in full
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._follow,
            args=(console, driver, 1.0 / rate_hz),
            name="seagrasp-viewer",
            daemon=True,
        )
        self._thread.start()

    def _follow(self, console: ConsoleView, driver: RobotDriver, period_s: float) -> None:
        while not self._stop.wait(period_s):
            try:
                self.update(console, driver.read_state())
            except Exception:  # a glitch in the view must not end it for good
                log.exception("3D view: update failed; retrying")
                self._stop.wait(1.0)

    def _update_coverage(self, console: ConsoleView, scan: Any | None, info: CameraInfo) -> None:
        """A new scan hides the last one's coverage; a scan that has ended shows its own
        (`console.scan_coverage`, once: a failure is logged, not retried)."""
        if scan is None or scan.id == self.coverage_scan_id:
            return
        if scan.status == "running":
            if self.coverage_scan_id is not None:
                self.set_coverage("", None)
                self.coverage_scan_id = None  # drawn once the scan has ended
            return
        compute = getattr(console, "scan_coverage", None)
        if compute is None or not scan.points or scan.T_world_camera is None:
            self.set_coverage(scan.id, None)
            return
        try:
            coverage, record, floor = compute(scan.id)
        except Exception:  # the view goes on without it
            log.exception("3D view: no coverage for scan %s", scan.id)
            self.set_coverage(scan.id, None)
            return
        T = np.asarray(record.T_world_camera, dtype=np.float64)
        self.set_coverage(scan.id, coverage, info.K, T, floor)

    def update(self, console: ConsoleView, state: RobotState) -> None:
        """One refresh: robot pose, scan camera (and cloud after a restart), plan."""
        v = state.vehicle
        self.set_robot((v.x, v.y, v.z, v.yaw), state.joints, (v.roll, v.pitch))
        scan = console.current_scan()
        info = self._camera
        if info is None:
            return
        if scan is None and self.scan_camera_id is not None:
            self.clear_scan()  # the scene was reset: its old cloud and plan are not there
        if scan is not None and scan.T_world_camera is not None and scan.id != self.scan_camera_id:
            self._scan_T = np.asarray(scan.T_world_camera, float)
            self.scan_camera_id = scan.id
            self.set_scan_camera(self._scan_T, info.fx, info.width, info.height)
            if scan.status != "running" and self.cloud_scan_id != scan.id and scan.points:
                self.set_cloud(scan.id, *console.scans.load_cloud(scan.id))
        self._update_coverage(console, scan, info)
        # Only a plan on the newest scan is shown (a new scan hides the old plan at once).
        plans = [g for g in console.grasps.list() if scan is not None and g.scan_id == scan.id]
        plan = plans[-1] if plans else None
        key = (plan.id, plan.status) if plan is not None else None
        if key != self.plan_key:
            on_view = plan is not None and plan.scan_id == self.scan_camera_id
            self.set_plan(plan, self._scan_T if on_view else None, info.K)

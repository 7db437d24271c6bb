"""Coverage maps and the next viewpoint, on synthetic scans with known answers.

The scene: a level floor 1 m under the camera (looking straight down, as the robot's does)
and an upright box on it, axis-aligned in the body frame. A simulated sweep lights a surface
point where the laser plane passes through it (the robot's own CML at the sweep joint's
values), when the segment to the emitter and the segment to the camera miss the box (and
the point's face is turned to both): the laser's shadow behind the box and the box's own
far faces are what a real sweep leaves out.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from server.config import load_config
from server.errors import InvalidInputError
from server.pipeline.coverage import (
    LIT,
    SHADOW,
    UNSWEPT,
    LaterSweep,
    box_seen_from,
    choose_viewpoint,
    coverage_map,
    default_cell_px,
    later_sweeps_of,
    level_floor_in_camera,
    plan_viewpoint,
    scan_coverage,
    shadow_cells_world,
    swept_rows,
)
from server.pipeline.floor_model import FloorModel
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.sweep_plan import VehicleOffset

Array = npt.NDArray[np.float64]

W, H = 320, 240
F = 277.0
K = np.array([[F, 0.0, 159.5], [0.0, F, 119.5], [0.0, 0.0, 1.0]])
RANGE_M = 1.0
# The camera looking straight down 1 m over the world's floor z = 0 (x along the world's x).
T_WORLD_CAM0 = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, RANGE_M], [0, 0, 0, 1.0]])
# The synthetic scenes' shadows are sized around a 10 % threshold for another sweep (the
# default is lower, for real scans whose steep faces leave few shadowed cells).
CONFIG = load_config().replace(**{"scan.coverage_min_shadow": 0.1})


@pytest.fixture(scope="module")
def kinematics() -> RobotKinematics:
    return RobotKinematics.from_robot(CONFIG.robot)


def _T_vehicle_camera(camera_xy_m: tuple[float, float]) -> Array:
    """The robot's camera mount (optical axis down, x forward) at body (x, y) [m]: near the
    body's origin a yaw about an object under the camera stays within the offset limits."""
    T = np.array(RobotKinematics.from_robot(CONFIG.robot).T_world_camera(np.zeros(4)))
    T[:2, 3] = camera_xy_m
    return T


class Box:
    """An upright box on the floor, axis-aligned in cam0: x0..x1, y0..y1 [m, cam0], its top
    `height_m` over the floor (cam0 z = RANGE_M - height)."""

    def __init__(self, x0: float, x1: float, y0: float, y1: float, height_m: float) -> None:
        self.lo = np.array([x0, y0, RANGE_M - height_m])
        self.hi = np.array([x1, y1, RANGE_M])

    def surface(self, step_m: float) -> tuple[Array, Array, list[str]]:
        """Points (N, 3) of its top and four sides [cam0], their outward normals, face names."""
        (x0, y0, z0), (x1, y1, _) = self.lo, self.hi
        pts, nrm, names = [], [], []

        def face(name: str, a: Array, b: Array, fixed: tuple[int, float], n: list[float]) -> None:
            g = np.stack(np.meshgrid(a, b, indexing="ij"), -1).reshape(-1, 2)
            free = [i for i in range(3) if i != fixed[0]]
            p = np.zeros((len(g), 3))
            p[:, free[0]], p[:, free[1]], p[:, fixed[0]] = g[:, 0], g[:, 1], fixed[1]
            pts.append(p)
            nrm.append(np.tile(n, (len(p), 1)))
            names.extend([name] * len(p))

        xs, ys, zs = (
            np.arange(lo, hi + 1e-9, step_m) for lo, hi in zip(self.lo, self.hi, strict=True)
        )
        face("top", xs, ys, (2, z0), [0, 0, -1.0])
        face("-x", ys, zs, (0, x0), [-1.0, 0, 0])
        face("+x", ys, zs, (0, x1), [1.0, 0, 0])
        face("-y", xs, zs, (1, y0), [0, -1.0, 0])
        face("+y", xs, zs, (1, y1), [0, 1.0, 0])
        return np.concatenate(pts), np.concatenate(nrm), names

    def blocks(self, a: Array, b: Array) -> npt.NDArray[np.bool_]:
        """Whether each segment a -> b (N, 3) passes through the box (shrunk by 1 mm, so that
        a point on its surface does not hide itself)."""
        lo, hi = self.lo + 1e-3, self.hi - 1e-3
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - a) / d, (hi - a) / d
        tmin = np.nanmax(np.where(np.isfinite(t1), np.minimum(t1, t2), -np.inf), axis=1)
        tmax = np.nanmin(np.where(np.isfinite(t1), np.maximum(t1, t2), np.inf), axis=1)
        # A coordinate that does not change must already be inside the slab.
        flat = d == 0
        outside = flat & ((a < lo) | (a > hi))
        return (tmax >= tmin) & (tmax > 0.0) & (tmin < 1.0) & ~outside.any(axis=1)


def _floor(step_m: float, half_m: tuple[float, float] = (0.7, 0.55)) -> tuple[Array, Array]:
    xs = np.arange(-half_m[0], half_m[0], step_m)
    ys = np.arange(-half_m[1], half_m[1], step_m)
    g = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    p = np.column_stack((g, np.full(len(g), RANGE_M)))
    return p, np.tile([0.0, 0.0, -1.0], (len(p), 1))


def _scene(box: Box, step_m: float = 0.003) -> tuple[Array, Array]:
    fp, fn = _floor(step_m)
    under = (fp[:, :2] > box.lo[:2] - 1e-9).all(axis=1) & (fp[:, :2] < box.hi[:2] + 1e-9).all(
        axis=1
    )
    bp, bn, _ = box.surface(step_m)
    return np.concatenate((fp[~under], bp)), np.concatenate((fn[~under], bn))


def _sweep(
    kinematics: RobotKinematics,
    box: Box,
    points: Array,
    normals: Array,
    T_cam0_cam: Array,
    sweep: tuple[float, float],
) -> Array:
    """The points [cam0] a sweep of the robot's sweep joint over `sweep` lights and sees,
    from a camera at `T_cam0_cam` (laser planes in that camera's frame)."""
    robot = kinematics.robot
    values = np.linspace(*sweep, 400)
    Ts = [
        kinematics.T_camera_laser({**robot.postures.scan, robot.sweep_joint: float(v)})
        for v in values
    ]
    n = np.array([T[:3, 0] for T in Ts])
    p0 = np.array([T[:3, 3] for T in Ts])
    R, t = T_cam0_cam[:3, :3], T_cam0_cam[:3, 3]
    X = (points - t) @ R  # the camera's frame
    dist = X @ n.T - np.sum(n * p0, axis=1)
    k = np.argmin(np.abs(dist), axis=1)
    crossed = (dist.min(axis=1) <= 0) & (dist.max(axis=1) >= 0)
    half = math.radians(CONFIG.laser.fan_deg / 2)
    local = np.einsum("nij,ni->nj", np.array([T[:3, :3] for T in Ts])[k], X - p0[k])
    in_fan = (local[:, 2] > 0) & (np.abs(local[:, 1]) <= math.tan(half) * local[:, 2])
    emitter = p0[k] @ R.T + t  # cam0
    camera = np.tile(t, (len(points), 1))
    facing = (np.sum(normals * (emitter - points), axis=1) > 0) & (
        np.sum(normals * (camera - points), axis=1) > 0
    )
    seen = crossed & in_fan & facing
    seen[seen] &= ~box.blocks(emitter[seen], points[seen])
    seen[seen] &= ~box.blocks(camera[seen], points[seen])
    return points[seen]


def _project(p: Array) -> Array:
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:3]


# -- the map --------------------------------------------------------------------------------


def test_a_box_with_one_face_missing_is_in_shadow_exactly_there() -> None:
    # The box right of the camera: its -x face is turned to the camera and seen in a band
    # between its top's edge (u = cx + f 0.1 / 0.7) and its foot (u = cx + f 0.1 / 1.0).
    box = Box(0.10, 0.30, -0.10, 0.10, 0.30)
    bp, _, names = box.surface(0.002)
    fp, _ = _floor(0.002)
    under = (fp[:, :2] > box.lo[:2]).all(axis=1) & (fp[:, :2] < box.hi[:2]).all(axis=1)
    kept = np.array([n not in ("-x", "+x", "-y", "+y") for n in names])
    # Every surface the camera sees has points but the -x face; the hidden faces have none.
    cloud = np.concatenate((fp[~under], bp[kept]))
    cmap = coverage_map(cloud, K, (W, H), (0, 0, W, H), cell_px=4)
    assert cmap.cell_px == 4 and (cmap.rows, cmap.cols) == (60, 80)
    # The -x face's image: the quadrilateral of its corners.
    y0, y1, z_top = box.lo[1], box.hi[1], box.lo[2]
    x0 = box.lo[0]
    corners = _project(
        np.array([[x0, y0, z_top], [x0, y1, z_top], [x0, y1, RANGE_M], [x0, y0, RANGE_M]])
    )
    u_top, u_foot = corners[0, 0], corners[3, 0]
    assert u_top - u_foot > 2 * 4  # the band is more than two cells wide
    centres = cmap.cell_centres_px()
    uc, vc = centres[..., 0], centres[..., 1]
    # The face's band: u from its foot to its top's edge, v within its top's rows (the
    # face narrows toward its foot, whose rows lie within the top's).
    v_foot = np.sort(corners[2:, 1])
    v_top = np.sort(corners[:2, 1])
    inside = (uc - 2 >= u_foot) & (uc + 2 <= u_top) & (vc - 2 >= v_foot[0]) & (vc + 2 <= v_foot[1])
    touches = (uc + 2 >= u_foot) & (uc - 2 <= u_top) & (vc + 2 >= v_top[0]) & (vc - 2 <= v_top[1])
    shadow = cmap.cells == SHADOW
    assert inside.sum() >= 10
    assert shadow[inside].all(), "a cell wholly on the missing face is lit"
    assert not shadow[~touches].any(), "a cell off the missing face is in shadow"
    assert cmap.fraction(UNSWEPT) == 0.0  # no swept region given: all of it counts as swept
    body = cmap.as_dict()
    assert (
        body["rows"] == 60 and len(body["cells"]) == 60 and all(len(r) == 80 for r in body["cells"])
    )
    assert sum(r.count("S") for r in body["cells"]) == int(shadow.sum())
    assert body["lit_fraction"] + body["shadow_fraction"] + body[
        "unswept_fraction"
    ] == pytest.approx(1.0)


def _reached(kinematics: RobotKinematics, sweep: tuple[float, float]) -> npt.NDArray[np.bool_]:
    """(H, W) whether a laser plane of the sweep passed through the floor point under each
    pixel within the fan (by brute force: the sign of its distance to the sampled planes)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack((u.ravel(), v.ravel(), np.ones(u.size)), -1) @ np.linalg.inv(K).T
    floor = rays * (RANGE_M / rays[:, 2:3])
    seen = _sweep(
        kinematics,
        Box(5, 5.1, 5, 5.1, 0.01),
        floor,
        np.tile([0, 0, -1.0], (len(floor), 1)),
        np.eye(4),
        sweep,
    )
    hit = np.zeros(u.size, bool)
    uv = np.rint(_project(seen)).astype(int)
    hit[uv[:, 1] * W + uv[:, 0]] = True
    return hit.reshape(H, W)


def test_cells_the_stripe_never_reached_are_unswept(kinematics: RobotKinematics) -> None:
    # The sweep's first half only: the floor beyond the stripe's last line has no points
    # because the stripe never got there, not because anything hid it.
    robot = kinematics.robot
    floor = level_floor_in_camera(np.eye(4), RANGE_M)
    half = (CONFIG.scan.sweep_from, 0.5 * (CONFIG.scan.sweep_from + CONFIG.scan.sweep_to))
    rows = swept_rows(
        kinematics,
        K,
        (W, H),
        robot.postures.scan,
        robot.sweep_joint,
        *half,
        floor,
        fan_deg=CONFIG.laser.fan_deg,
    )
    fp, fn = _floor(0.004)
    cloud = _sweep(kinematics, Box(5, 5.1, 5, 5.1, 0.01), fp, fn, np.eye(4), half)
    cmap = coverage_map(cloud, K, (W, H), None, swept_rows_px=rows)
    assert cmap.box_source == "view" and cmap.box == (0, 0, W, H)
    assert cmap.cell_px == default_cell_px(W) == 4
    # By brute force, per pixel: a cell none of whose pixel centres the stripe reached is
    # unswept; one it reached all over is lit (a bare floor hides nothing).
    reached = _reached(kinematics, half).reshape(60, 4, 80, 4).swapaxes(1, 2).reshape(60, 80, 16)
    none, full = ~reached.any(axis=2), reached.all(axis=2)
    assert none.sum() > 0.3 * none.size and full.sum() > 0.2 * full.size
    # (A floor point between a cell's pixel centres at the stripe's reach may light it.)
    assert (cmap.cells[none] != SHADOW).all()
    assert np.mean(cmap.cells[none] == UNSWEPT) > 0.995
    assert (cmap.cells[full] == LIT).all()
    # Only cells the stripe's first or last line or the fan's edge cuts are in between,
    # and those without a point are unswept too: there is no shadow on a bare floor.
    assert cmap.fraction(SHADOW) == 0.0


def test_a_later_sweeps_stripe_is_mapped_into_the_first_view(kinematics: RobotKinematics) -> None:
    robot = kinematics.robot
    floor = level_floor_in_camera(np.eye(4), RANGE_M)
    sweep = (CONFIG.scan.sweep_from, CONFIG.scan.sweep_to)
    args = (kinematics, K, (W, H), robot.postures.scan, robot.sweep_joint, *sweep, floor)
    first = swept_rows(*args, fan_deg=CONFIG.laser.fan_deg)
    # The same sweep from a camera 0.1 m along cam0's x (over the level floor RANGE_M away):
    # by hand its stripe lies F 0.1 / RANGE_M = 27.7 px further along every row, and it
    # only counts where that camera saw it (from column 27.7 of the first view on).
    T = np.eye(4)
    T[0, 3] = 0.1
    later = swept_rows(*args, fan_deg=CONFIG.laser.fan_deg, T_cam0_camk=T)
    shift = F * 0.1 / RANGE_M
    both = np.isfinite(first).all(axis=1) & np.isfinite(later).all(axis=1)
    assert both.sum() > H // 2
    inner = both & (first[:, 1] + shift < W - 2) & (first[:, 0] + shift > shift + 1)
    assert inner.sum() > H // 4
    assert np.allclose(later[inner] - first[inner], shift, atol=1.0)
    assert np.nanmin(later[:, 0]) >= shift - 1.0


def test_a_multi_sweep_scans_map_counts_every_sweeps_swept_region(
    kinematics: RobotKinematics,
) -> None:
    # No cloud (the level floor at the camera's range): every cell is SHADOW where a sweep
    # swept all of it, else UNSWEPT. The first half of the range and, from the same place,
    # the second half as a later sweep cover what the whole range does, but for the cells
    # the seam between them cuts.
    lo, hi = CONFIG.scan.sweep_from, CONFIG.scan.sweep_to
    mid = 0.5 * (lo + hi)
    kw = {"roi_object": (0, 0, W, H), "fan_deg": CONFIG.laser.fan_deg, "camera_range_m": RANGE_M}
    empty = np.empty((0, 3))

    def shadow(sweep: tuple[float, float], later: list[LaterSweep]) -> npt.NDArray[np.bool_]:
        cmap, _ = scan_coverage(
            empty, T_WORLD_CAM0, K, (W, H), kinematics, sweep, later_sweeps=later, **kw
        )
        return cmap.cells == SHADOW

    whole = shadow((lo, hi), [])
    one = shadow((lo, mid), [])
    two = shadow((lo, mid), [LaterSweep(np.eye(4), mid, hi)])
    second = shadow((mid, mid), [LaterSweep(np.eye(4), mid, hi)])
    assert one.sum() < two.sum() and second.sum() < two.sum()
    # (The stripe is sampled at 240 joint values a sweep: the halves' edges, sampled twice
    # as finely, may reach a cell or two further where the fan's edge cuts a row.)
    assert (two & ~whole).sum() <= 0.002 * whole.sum()
    assert ((one | second) == two).all()
    assert two.sum() >= whole.sum() - 2 * whole.shape[0]  # the seam: a column of cells


def test_a_records_registered_later_sweeps_are_read_from_its_entries() -> None:
    T = np.eye(4)
    T[:3, 3] = 0.01, 0.02, 0.03
    entries = [
        {"frames": 50, "points": 10, "vehicle_offset": {"x": 0, "y": 0, "yaw": 0}},
        {"frames": 40, "T_cam0_camk": T.tolist(), "swept": [1.4, 2.0]},
        {"frames": 30, "T_cam0_camk": None, "swept": [1.4, 1.9]},  # not registered
        {"frames": 20},  # an older record's entry
    ]
    [later] = later_sweeps_of(entries)
    assert np.array_equal(later.T_cam0_camk, T)
    assert (later.sweep_from, later.sweep_to, later.frames) == (1.4, 2.0, 40)


def test_a_box_that_is_not_in_the_image_is_refused() -> None:
    with pytest.raises(InvalidInputError, match="inside the 320x240 image"):
        coverage_map(np.zeros((0, 3)), K, (W, H), (300, 0, 40, 40))


# -- the laser's shadow and the next viewpoint ------------------------------------------------


BOX = Box(-0.02, 0.16, -0.09, 0.09, 0.25)
# The camera 0.1 m ahead of the body's origin: the box's centre is then 0.17 m ahead of it.
CAMERA_XY = (0.1, 0.0)


@pytest.fixture(scope="module")
def first_sweep(kinematics: RobotKinematics) -> tuple[Array, Array, Array]:
    """The box scanned once from the start: the cloud [cam0], the scene's points, the
    swept rows."""
    pts, nrm = _scene(BOX)
    sweep = (CONFIG.scan.sweep_from, CONFIG.scan.sweep_to)
    cloud = _sweep(kinematics, BOX, pts, nrm, np.eye(4), sweep)
    robot = kinematics.robot
    rows = swept_rows(
        kinematics,
        K,
        (W, H),
        robot.postures.scan,
        robot.sweep_joint,
        *sweep,
        level_floor_in_camera(np.eye(4), RANGE_M),
        fan_deg=CONFIG.laser.fan_deg,
    )
    return cloud, pts, rows


def test_the_laser_shadow_behind_the_box_is_found_and_the_box_grown_by_it(
    first_sweep: tuple[Array, Array, Array],
) -> None:
    cloud, _, rows = first_sweep
    cmap = coverage_map(
        cloud,
        K,
        (W, H),
        None,
        swept_rows_px=rows,
        floor=FloorModel.level(0.0),
        T_world_cam0=T_WORLD_CAM0,
    )
    assert cmap.box_source == "object"
    # The box holds the box's top (its image) and reaches past it on the shadow's side.
    top = _project(np.array([[BOX.lo[0], BOX.lo[1], BOX.lo[2]], [BOX.hi[0], BOX.hi[1], BOX.lo[2]]]))
    x, y, w, h = cmap.box
    assert x <= top[0, 0] and x + w >= top[1, 0] and y <= top[0, 1] and y + h >= top[1, 1]
    # The laser is ahead of the camera (+x) and to its side (+y in cam0): the shadow lies
    # at -x, -y of the box, where the box is grown (the lit side is not).
    assert x < top[0, 0] - 8 and x + w <= top[1, 0] + 3 * cmap.cell_px
    shadow_uv = cmap.cell_centres_px()[cmap.cells == SHADOW]
    centre = top.mean(axis=0)
    assert cmap.fraction(SHADOW) > 0.2
    assert np.mean(shadow_uv[:, 0] < centre[0]) > 0.9
    # Drawn on the floor of the world: every shadow cell is two triangles at z = 2 mm.
    v, f = shadow_cells_world(cmap, K, T_WORLD_CAM0, FloorModel.level(0.0))
    assert len(f) == 2 * int((cmap.cells == SHADOW).sum())
    assert np.allclose(v[:, 2], 0.002, atol=1e-6)


def test_the_next_viewpoint_yaws_the_laser_round_to_the_shadow_and_lights_it(
    kinematics: RobotKinematics, first_sweep: tuple[Array, Array, Array]
) -> None:
    cloud, _, rows = first_sweep
    floor = FloorModel.level(0.0)
    cmap = coverage_map(
        cloud, K, (W, H), None, swept_rows_px=rows, floor=floor, T_world_cam0=T_WORLD_CAM0
    )
    T_vc = _T_vehicle_camera(CAMERA_XY)
    got = choose_viewpoint(
        cloud,
        cmap,
        kinematics,
        K,
        RANGE_M,
        T_vc,
        [],
        cfg=CONFIG.scan,
        image_size=(W, H),
        fan_deg=CONFIG.laser.fan_deg,
    )
    assert got is not None
    offset, reason = got
    # By hand: the laser lights the box from ahead and from its right (body -y); its shadow
    # lies behind and to its left, so the laser must come round about 180 deg; a yaw about
    # the box's vertical axis o (body x = 0.1 + 0.07, y = 0) is p = o - R(yaw) o.
    assert abs(math.remainder(offset.yaw_rad - math.pi, 2 * math.pi)) <= math.radians(15)
    # (cam0's x is the body's x; the box is centred on cam0's y = 0, the camera's body y.)
    o = np.array([CAMERA_XY[0] + 0.5 * (BOX.lo[0] + BOX.hi[0]), CAMERA_XY[1]])
    c, s = math.cos(offset.yaw_rad), math.sin(offset.yaw_rad)
    expected = o - np.array([[c, -s], [s, c]]) @ o
    assert np.allclose([offset.x_m, offset.y_m], expected, atol=0.01), (offset, expected)
    assert abs(offset.x_m) <= 0.5 and abs(offset.y_m) <= 0.5
    assert "behind the object from the laser" in reason and "yawed" in reason, reason
    assert reason.startswith(f"{100 * cmap.fraction(SHADOW):.0f} % of the box in shadow")

    # The second sweep from there (its range planned over the box: here the joint's whole
    # range). Fused, the box's far side and the floor behind it are lit.
    fused = np.concatenate((cloud, _second_sweep(kinematics, offset, T_vc)))
    after = coverage_map(fused, K, (W, H), cmap.box, swept_rows_px=rows, box_source="object")
    assert after.fraction(SHADOW) < 0.5 * cmap.fraction(SHADOW)
    assert after.fraction(SHADOW) < CONFIG.scan.coverage_min_shadow
    # Nothing left to add: no third viewpoint, and the reason says why.
    taken = [VehicleOffset(), offset]
    assert (
        choose_viewpoint(
            fused, after, kinematics, K, RANGE_M, T_vc, taken, cfg=CONFIG.scan, image_size=(W, H)
        )
        is None
    )
    why = plan_viewpoint(
        fused, after, kinematics, K, RANGE_M, T_vc, taken, cfg=CONFIG.scan, image_size=(W, H)
    )
    assert why.offset is None and "another viewpoint would add little" in why.reason


def _second_sweep(kinematics: RobotKinematics, offset: VehicleOffset, T_vc: Array) -> Array:
    """The box swept over the sweep joint's whole range from the vehicle at `offset` (from
    the start's body frame), its points in cam0 through the mount `T_vc`."""
    c, s = math.cos(offset.yaw_rad), math.sin(offset.yaw_rad)
    T_b0_b1 = np.eye(4)
    T_b0_b1[:2, :2] = [[c, -s], [s, c]]
    T_b0_b1[:2, 3] = offset.x_m, offset.y_m
    pts, nrm = _scene(BOX)
    lo, hi = kinematics.joint_limits(kinematics.robot.sweep_joint)
    return _sweep(kinematics, BOX, pts, nrm, np.linalg.inv(T_vc) @ T_b0_b1 @ T_vc, (lo, hi))


def test_with_the_robots_own_mount_a_move_lights_the_shadow(
    kinematics: RobotKinematics, first_sweep: tuple[Array, Array, Array]
) -> None:
    # The robot's camera is 0.75 m ahead of the body's origin: a yaw about the box that
    # brings the laser round is a move of about 1.5 m, over a limit of 0.5 m. The move
    # chosen instead (x, y and yaw on the grid) must still light the shadow.
    cfg = CONFIG.replace(**{"scan.max_vehicle_offset_m": 0.5}).scan
    cloud, _, rows = first_sweep
    floor = FloorModel.level(0.0)
    cmap = coverage_map(
        cloud, K, (W, H), None, swept_rows_px=rows, floor=floor, T_world_cam0=T_WORLD_CAM0
    )
    T_vc = kinematics.T_world_camera(np.zeros(4))
    got = choose_viewpoint(
        cloud,
        cmap,
        kinematics,
        K,
        RANGE_M,
        T_vc,
        [],
        cfg=cfg,
        image_size=(W, H),
        fan_deg=CONFIG.laser.fan_deg,
    )
    assert got is not None
    offset, reason = got
    assert "moved x" in reason, reason
    assert abs(offset.x_m) <= 0.5 and abs(offset.y_m) <= 0.5 and abs(offset.yaw_rad) <= math.pi
    fused = np.concatenate((cloud, _second_sweep(kinematics, offset, T_vc)))
    after = coverage_map(fused, K, (W, H), cmap.box, swept_rows_px=rows, box_source="object")
    assert after.fraction(SHADOW) < CONFIG.scan.coverage_min_shadow < cmap.fraction(SHADOW)


def test_with_the_robots_own_mount_and_room_to_move_it_yaws_about_the_box(
    kinematics: RobotKinematics, first_sweep: tuple[Array, Array, Array]
) -> None:
    # With the default limit (1.6 m) a yaw about the box brings the laser round to the
    # shadowed side: the box's centre o is about 0.82 m ahead of the body's origin, the
    # offset p = o - R(yaw) o keeps it at its pixels, |p_x| = o_x (1 - cos yaw): 135 and
    # 150 deg (1.40, 1.53 m) are within the limit, 165 and 180 deg (1.61, 1.64 m) are not.
    cloud, _, rows = first_sweep
    cmap = coverage_map(
        cloud,
        K,
        (W, H),
        None,
        swept_rows_px=rows,
        floor=FloorModel.level(0.0),
        T_world_cam0=T_WORLD_CAM0,
    )
    assert CONFIG.scan.max_vehicle_offset_m == 1.6
    T_vc = kinematics.T_world_camera(np.zeros(4))
    choice = plan_viewpoint(
        cloud,
        cmap,
        kinematics,
        K,
        RANGE_M,
        T_vc,
        [],
        cfg=CONFIG.scan,
        image_size=(W, H),
        fan_deg=CONFIG.laser.fan_deg,
    )
    offset = choice.offset
    assert offset is not None and choice.keeps_box, choice
    assert "about the object" in choice.reason and "of the shadow in its light" in choice.reason
    assert abs(offset.x_m) <= 1.6 and abs(offset.y_m) <= 1.6
    assert 120.0 <= abs(math.degrees(offset.yaw_rad)) <= 180.0, offset
    # The box's centre [body]: cam0's x is the body's x from the camera's mount.
    o = np.array(T_vc)[:2, 3] + [0.5 * (BOX.lo[0] + BOX.hi[0]), 0.5 * (BOX.lo[1] + BOX.hi[1])]
    c, s = math.cos(offset.yaw_rad), math.sin(offset.yaw_rad)
    assert np.allclose([offset.x_m, offset.y_m], o - np.array([[c, -s], [s, c]]) @ o, atol=0.02)
    # The second sweep from there lights the shadow behind the box.
    fused = np.concatenate((cloud, _second_sweep(kinematics, offset, T_vc)))
    after = coverage_map(fused, K, (W, H), cmap.box, swept_rows_px=rows, box_source="object")
    assert after.fraction(SHADOW) < CONFIG.scan.coverage_min_shadow < cmap.fraction(SHADOW)


def test_the_box_seen_from_a_viewpoint_is_the_objects_extent_projected(
    kinematics: RobotKinematics, first_sweep: tuple[Array, Array, Array]
) -> None:
    cloud, _, _ = first_sweep
    T_vc = kinematics.T_world_camera(np.zeros(4))
    # By hand: the box's eight corners [cam0] through K (its top is all lit, so the cloud's
    # object points span it; the floor is RANGE_M along the axis).
    corners = np.array(
        [
            [x, y, z]
            for x in (BOX.lo[0], BOX.hi[0])
            for y in (BOX.lo[1], BOX.hi[1])
            for z in (BOX.lo[2], BOX.hi[2])
        ]
    )
    uv = _project(corners)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    expected = np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])
    here = box_seen_from(cloud, (0, 0, W, H), K, (W, H), RANGE_M, T_vc, VehicleOffset())
    assert here is not None and np.allclose(here, expected, atol=3.0), (here, expected)
    # Yawed 180 deg about the box's centre: its footprint is symmetric, the same box.
    o = np.array(T_vc)[:2, 3] + [0.5 * (BOX.lo[0] + BOX.hi[0]), 0.5 * (BOX.lo[1] + BOX.hi[1])]
    turned = VehicleOffset(2.0 * o[0], 2.0 * o[1], math.pi)
    there = box_seen_from(cloud, (0, 0, W, H), K, (W, H), RANGE_M, T_vc, turned)
    assert there is not None and np.allclose(there, expected, atol=3.0), (there, expected)
    # Moved 0.1 m forward: the box moves back in the view (cam0's x is the body's x), its
    # top's corners by F 0.1 / 0.75 px, its foot's by F 0.1 / 1.0: the box's left edge (the
    # top's) by 36.9 px, its right edge (the foot's, farther out) by 27.7 px.
    moved = box_seen_from(
        cloud, (0, 0, W, H), K, (W, H), RANGE_M, T_vc, VehicleOffset(0.1, 0.0, 0.0)
    )
    assert moved is not None
    assert abs((expected[0] - moved[0]) - F * 0.1 / 0.75) <= 3.0, (moved, expected)


def test_an_offset_already_taken_is_not_proposed_again(
    kinematics: RobotKinematics, first_sweep: tuple[Array, Array, Array]
) -> None:
    cloud, _, rows = first_sweep
    cmap = coverage_map(
        cloud,
        K,
        (W, H),
        None,
        swept_rows_px=rows,
        floor=FloorModel.level(0.0),
        T_world_cam0=T_WORLD_CAM0,
    )
    T_vc = _T_vehicle_camera(CAMERA_XY)
    kw = {"cfg": CONFIG.scan, "image_size": (W, H), "fan_deg": CONFIG.laser.fan_deg}
    first = choose_viewpoint(cloud, cmap, kinematics, K, RANGE_M, T_vc, [], **kw)
    assert first is not None
    # The shadow still there (the first offset's sweep not fused): another offset that
    # lights the same side, 0.1 m or 20 deg away from the one taken, within the limits.
    again = choose_viewpoint(cloud, cmap, kinematics, K, RANGE_M, T_vc, [first[0]], **kw)
    assert again is not None
    o, p = first[0], again[0]
    assert math.hypot(o.x_m - p.x_m, o.y_m - p.y_m) >= 0.1 or abs(
        math.remainder(o.yaw_rad - p.yaw_rad, 2 * math.pi)
    ) >= math.radians(20)
    assert abs(p.x_m) <= 0.5 and abs(p.y_m) <= 0.5 and abs(p.yaw_rad) <= math.pi
    assert abs(math.remainder(p.yaw_rad - math.pi, 2 * math.pi)) <= math.radians(60)


def test_a_fully_lit_box_needs_no_other_viewpoint(kinematics: RobotKinematics) -> None:
    fp, _ = _floor(0.003)
    cmap = coverage_map(fp, K, (W, H), (100, 80, 120, 80))
    assert cmap.fraction(LIT) == 1.0
    why = plan_viewpoint(
        fp, cmap, kinematics, K, RANGE_M, _T_vehicle_camera(CAMERA_XY), [], cfg=CONFIG.scan
    )
    assert why.offset is None and why.reason.startswith("0 % of the box in shadow"), why.reason

"""Grasp planning (paper section V-A, V-B): the operator's two clicks to a grasp frame G on the scan.

Frames: the scan camera C is OpenCV's optical frame (x right, y down, z along the optical
axis) at the moment the scan started, `T_world_camera` (the paper's WMC0); the world is z up.
Pixels are `[u, v]` (u = column, v = row, integer = pixel centre) of the scan's 2D view,
which is the undistorted image of that camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from server.errors import InvalidInputError, PipelineError
from server.pipeline.floor_model import FloorModel, fit_floor
from server.pipeline.transforms import checked_camera_matrix, make_transform, matrix_to_quat_wxyz
from server.settings import Settings, setting

__all__ = [
    "GraspConfig",
    "GraspPlan",
    "PreparedCloud",
    "crop_slab",
    "estimate_floor_z",
    "floor_under_jaw",
    "plan_grasp",
    "remove_outliers",
    "surface_clusters",
    "voxel_downsample",
]

DepthLimit = Literal["height", "envelope", "floor"]


@dataclass(frozen=True)
class GraspConfig(Settings):
    """Settings of the grasp planner (the `[grasp]` TOML table).

    Attributes:
        slab_width_m: total thickness of the slab around the plane of the two click rays [m].
        envelope_m: e, how far the hand may envelop the object (paper: 0.05) [m].
        max_opening_m: widest object the jaw takes: 0.16 m between the fingertips at
            the jaw's `open` value, less a margin for the approach (the package's) [m].
        min_points: fewest slab points, after filtering, to plan on.
        outlier_radius_m: a point needs `outlier_min_neighbours` others within this [m].
        outlier_min_neighbours: see above.
        cluster_link_m: points closer than this belong to one surface patch [m].
        cluster_min_points: a patch of the slab with fewer points than this, or than
            `cluster_min_fraction` of the slab's, does not count: a speck, a piece of the
            robot's own arm or a clump of stray points must not set the grasp depth.
        cluster_min_fraction: see above.
        voxel_m: edge of the downsampling voxels [m].
        top_band_m: c is the centroid of the points within this depth of the closest one,
            so flat tops and sensor noise give a stable grasp centre (0: the paper's single
            closest point) [m].
        fingertip_reach_m: how far the fingertips reach past H along its Z. In the MJCF the
            0.11 m fingers hinge 0.07 m behind H, so the tips are 0.04 m past it with the
            fingers parallel (jaw at 0) and less when open [m].
        floor_clearance_m: lowest the fingertips may go over the floor under them [m].
        floor_percentile: the floor model (`floor_model.fit_floor`) starts from this
            percentile of the whole cloud's world z (the scan sees mostly floor; a low
            percentile ignores the few points below it) [%].
        limit_depth_by_floor: True: the grasp depth is also limited to keep the fingertips
            `floor_clearance_m` over the floor, and the plan fails only when that leaves
            less than `min_depth_m`; False: the paper's gd = min(h, e), and the plan fails
            when it puts the fingertips too low.
        min_depth_m: shallowest useful grasp depth [m]. Negative lets the floor limit stop H
            above the object's top, down to this, for objects lower than `fingertip_reach_m +
            floor_clearance_m`: the fingertips still take the lowest `fingertip_reach_m +
            min_depth_m` of it; it must stay above `-fingertip_reach_m`.
    """

    SECTION = "grasp"
    # Built by the pipeline's callers too: errors name the class's field and are invalid
    # input (the config loader prefixes them with the table).
    KEY_FORMAT = "GraspConfig.{name}"
    ERROR = InvalidInputError

    slab_width_m: float = setting(0.03, unit="m", gt=0.0, le=0.5)
    envelope_m: float = setting(0.05, unit="m", gt=0.0, le=0.5)
    max_opening_m: float = setting(0.14, unit="m", gt=0.0, le=1.0)
    min_points: int = setting(20, ge=1, le=100_000, integer=True)
    outlier_radius_m: float = setting(0.01, unit="m", gt=0.0, le=0.5)
    outlier_min_neighbours: int = setting(3, ge=0, le=100, integer=True)
    cluster_link_m: float = setting(0.015, unit="m", gt=0.0, le=0.2)
    cluster_min_points: int = setting(12, ge=1, le=100_000, integer=True)
    cluster_min_fraction: float = setting(0.05, ge=0.0, lt=1.0)
    voxel_m: float = setting(0.004, unit="m", gt=0.0, le=0.1)
    top_band_m: float = setting(0.004, unit="m", ge=0.0, le=0.1)
    fingertip_reach_m: float = setting(0.04, unit="m", ge=0.0, le=0.5)
    floor_clearance_m: float = setting(0.01, unit="m", ge=0.0, le=0.5)
    floor_percentile: float = setting(5.0, unit="%", ge=0.0, le=50.0)
    limit_depth_by_floor: bool = True
    min_depth_m: float = setting(0.01, unit="m", ge=-0.5, le=0.5)

    def check(self) -> None:
        if self.min_depth_m <= -self.fingertip_reach_m:
            self.invalid(
                "min_depth_m",
                f"must be above -fingertip_reach_m ({-self.fingertip_reach_m}): the fingertips "
                "must reach below the object's top",
            )


@dataclass(frozen=True)
class GraspPlan:
    """A grasp frame G and what it was computed from (section V-B)."""

    T_world_grasp: npt.NDArray[np.float64]  # (4, 4) WMG = WMC0 CMG
    T_camera_grasp: npt.NDArray[np.float64]  # (4, 4) CMG, scan camera frame
    depth_m: float  # gd = min(h, e[, floor limit]) [m]
    depth_limit: DepthLimit  # which term set gd
    height_m: float  # h = fz - cz, local object height [m]
    width_m: float  # object extent along G's Y between the click rays, top to fingertips [m]
    points_used: int  # points after crop, outlier removal and downsampling
    points_world: npt.NDArray[np.float64]  # (points_used, 3) those points, world [m]
    closest_world: npt.NDArray[np.float64]  # (3,) c, world [m]
    farthest_world: npt.NDArray[np.float64]  # (3,) f, world [m]
    floor_z_m: float  # the floor model's highest z under the jaw at G (`floor_under_jaw`) [m]
    fingertip_clearance_m: float  # G's fingertip height over that floor [m]
    floor: FloorModel  # the floor model the plan used (the approach check's too)

    @property
    def position(self) -> npt.NDArray[np.float64]:
        """(3,) origin of G in the world [m]."""
        return self.T_world_grasp[:3, 3].copy()

    @property
    def quaternion_wxyz(self) -> npt.NDArray[np.float64]:
        """(4,) orientation of G in the world, (w, x, y, z)."""
        return matrix_to_quat_wxyz(self.T_world_grasp[:3, :3])


def _points(points: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"{name} must have shape (N, 3), got {p.shape}")
    return p


def _transform(T: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
    t = np.asarray(T, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise InvalidInputError(f"{name} must be a finite (4, 4) transform, got shape {t.shape}")
    R = t[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0.0:
        raise InvalidInputError(f"{name}'s rotation part must be a rotation matrix")
    return t


def _pixels(
    image_size: tuple[int, int], p1_uv: npt.ArrayLike, p2_uv: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    if len(image_size) != 2 or not all(int(s) == s and s > 0 for s in image_size):
        raise InvalidInputError(f"image_size must be (width, height) in pixels, got {image_size}")
    width, height = int(image_size[0]), int(image_size[1])
    out = []
    for name, p in (("p1", p1_uv), ("p2", p2_uv)):
        uv = np.asarray(p, dtype=np.float64).reshape(-1)
        if uv.shape != (2,) or not np.all(np.isfinite(uv)):
            raise InvalidInputError(f"{name} must be a pixel [u, v], got {np.asarray(p).tolist()}")
        # Integer coordinates are pixel centres, so the image spans -0.5 .. size - 0.5.
        if not (-0.5 <= uv[0] <= width - 0.5 and -0.5 <= uv[1] <= height - 0.5):
            raise InvalidInputError(
                f"{name} = {uv.tolist()} is outside the {width}x{height} image: "
                f"u must be in 0..{width - 1}, v in 0..{height - 1}"
            )
        out.append(uv)
    if np.linalg.norm(out[1] - out[0]) < 1.0:
        raise InvalidInputError(
            f"p1 = {out[0].tolist()} and p2 = {out[1].tolist()} must be at least "
            "1 px apart: they are the two sides of the grasp"
        )
    return out[0], out[1]


def _to_camera(
    T_world_camera: npt.NDArray[np.float64], points_world: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """p_cam = R_wc^T (p_world - t_wc) for each row [m]."""
    return (points_world - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]


def _slab_mask(
    p_cam: npt.NDArray[np.float64],
    r1: npt.NDArray[np.float64],
    r2: npt.NDArray[np.float64],
    width_m: float,
) -> npt.NDArray[np.bool_]:
    """Points within width_m / 2 of the plane of rays r1, r2 (through the origin) and between them."""
    normal = np.cross(r1, r2)
    normal /= np.linalg.norm(normal)
    # Comparisons with nan are False, so non-finite points drop out.
    mask = np.abs(p_cam @ normal) <= 0.5 * width_m
    # Inside the wedge of the two rays: on r1's positive side towards r2 and on r2's towards r1;
    # the point's offset along the normal does not change these (it is crossed away). Tested
    # on the points near the plane only (a few percent of a scan): the same values, row by row.
    near = p_cam[mask]
    side1 = np.cross(r1, near) @ normal
    side2 = np.cross(near, r2) @ normal
    mask[mask] = (side1 >= 0.0) & (side2 >= 0.0)
    return mask


def crop_slab(
    points_world: npt.ArrayLike,
    T_world_camera: npt.ArrayLike,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    p1_uv: npt.ArrayLike,
    p2_uv: npt.ArrayLike,
    width_m: float,
    *,
    points_camera: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.intp]:
    """Indices of the points in the slab the two clicks define (section V-A).

    The rays through p1 and p2 from the camera centre span a plane; the slab is the part of
    space within width_m / 2 of it (measured along its normal) and between the two rays
    (the angle from one ray to the other in that plane, in front of the camera).

    Args:
        points_world: (N, 3) cloud, world [m].
        T_world_camera: (4, 4) camera optical frame in the world when the scan started.
        K: (3, 3) camera matrix of the undistorted image.
        image_size: (width, height) of that image [px].
        p1_uv, p2_uv: the clicks [u, v] [px].
        width_m: total slab thickness [m].
        points_camera: the cloud in the camera frame, if already computed
            (`PreparedCloud.points_camera`) [m].

    Returns:
        (M,) indices into points_world, ascending.

    Raises:
        InvalidInputError: p1 == p2, a click outside the image, or malformed arguments.
    """
    p = _points(points_world, "points_world")
    T = _transform(T_world_camera, "T_world_camera")
    k = checked_camera_matrix(K)
    uv1, uv2 = _pixels(image_size, p1_uv, p2_uv)
    if not (math.isfinite(width_m) and width_m > 0.0):
        raise InvalidInputError(f"width_m must be a positive slab thickness [m], got {width_m}")
    K_inv = np.linalg.inv(k)
    r1, r2 = K_inv @ np.append(uv1, 1.0), K_inv @ np.append(uv2, 1.0)
    if points_camera is None:
        points_camera = _to_camera(T, p)
    elif points_camera.shape != p.shape:
        raise InvalidInputError(
            f"points_camera must have the cloud's shape {p.shape}, got {points_camera.shape}"
        )
    return np.flatnonzero(_slab_mask(points_camera, r1, r2, width_m))


def remove_outliers(
    points: npt.ArrayLike, radius_m: float, min_neighbours: int
) -> npt.NDArray[np.intp]:
    """Indices of the points with at least `min_neighbours` other points within `radius_m`.

    A radius filter rather than a statistical one: laser stripes are dense along the stripe
    and sparse across, and a statistical filter on a regular pattern removes its edges.

    Args:
        points: (N, 3) [m].
        radius_m: neighbourhood radius [m].
        min_neighbours: neighbours needed, the point itself not counted.

    Returns:
        (M,) indices into points, ascending.
    """
    p = _points(points, "points")
    if len(p) == 0 or min_neighbours <= 0:
        return np.arange(len(p))
    counts = cKDTree(p).query_ball_point(p, r=radius_m, return_length=True) - 1
    return np.flatnonzero(counts >= min_neighbours)


def surface_clusters(
    points: npt.ArrayLike, link_m: float, min_points: int, min_fraction: float = 0.0
) -> npt.NDArray[np.intp]:
    """Indices of the points on surface patches big enough to count.

    Patches are the connected components of the graph linking points closer than `link_m`;
    a patch counts with at least `min_points` points and `min_fraction` of all of them. A
    radius filter keeps a clump of strays whose members are each other's neighbours; this
    drops it whole.

    Args:
        points: (N, 3) [m].
        link_m: linking distance [m].
        min_points: fewest points of a patch that counts.
        min_fraction: fewest points of a patch that counts, as a fraction of N.

    Returns:
        (M,) indices into points, ascending.
    """
    p = _points(points, "points")
    if len(p) == 0:
        return np.arange(0)
    pairs = cKDTree(p).query_pairs(r=link_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p), len(p)))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    big = sizes >= max(min_points, math.ceil(min_fraction * len(p)))
    return np.flatnonzero(big[labels])


def voxel_downsample(points: npt.ArrayLike, voxel_m: float) -> npt.NDArray[np.float64]:
    """The mean of the points in each occupied voxel of a grid aligned with the origin.

    Args:
        points: (N, 3) [m].
        voxel_m: voxel edge [m].

    Returns:
        (M, 3) float64, one point per occupied voxel, in the voxels' lexicographic order.
    """
    p = _points(points, "points")
    if len(p) == 0:
        return p.copy()
    keys = np.floor(p / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = np.ravel_multi_index(keys.T, dims)
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, p)
    return sums / counts[:, None]


def estimate_floor_z(points_world: npt.ArrayLike, percentile: float = 5.0) -> float:
    """Floor height [m, world z] from a cloud that sees mostly floor: a low percentile of z."""
    p = _points(points_world, "points_world")
    z = p[np.isfinite(p).all(axis=1), 2]
    if len(z) == 0:
        raise PipelineError(
            "the cloud has no finite points to estimate the floor from", code="grasp_no_floor"
        )
    return float(np.percentile(z, percentile))


def floor_under_jaw(
    floor: FloorModel, centre_xy: npt.ArrayLike, closing_xy: npt.ArrayLike, opening_m: float
) -> npt.NDArray[np.float64]:
    """The floor's z [m] under a jaw at world `centre_xy` (..., 2) [m] closing along the
    horizontal world direction `closing_xy` (..., 2): the highest of the floor model at the
    centre and `opening_m` / 2 either side along it (the planner's `max_opening_m`: where the
    fingertips close on the widest object the jaw takes)."""
    centre = np.asarray(centre_xy, dtype=np.float64)
    u = np.asarray(closing_xy, dtype=np.float64)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
    half = 0.5 * opening_m * u
    return np.asarray(
        np.maximum(
            floor.height_at(centre),
            np.maximum(floor.height_at(centre - half), floor.height_at(centre + half)),
        ),
        np.float64,
    )


@dataclass(frozen=True)
class PreparedCloud:
    """A scan's cloud with what every plan on it computes from the whole cloud, computed once:
    for many plans on one scan (suggestions). A plan given it gives the same numbers as one
    computing them itself (the same functions on the same arrays)."""

    points_world: npt.NDArray[np.float64]  # (N, 3) the cloud, world [m]
    T_world_camera: npt.NDArray[np.float64]  # (4, 4) WMC0
    points_camera: npt.NDArray[np.float64]  # (N, 3) the cloud in the scan camera frame [m]
    floor_z_m: float  # estimate_floor_z at `floor_percentile`, world z [m]
    floor_percentile: float  # [%]
    floor: FloorModel  # fit_floor from floor_z_m

    @classmethod
    def of(
        cls, points_world: npt.ArrayLike, T_world_camera: npt.ArrayLike, floor_percentile: float
    ) -> PreparedCloud:
        """Prepare (N, 3) world points seen by the scan camera WMC0 (4, 4)."""
        p = _points(points_world, "points_world")
        T = _transform(T_world_camera, "T_world_camera")
        floor_z = estimate_floor_z(p, floor_percentile)
        return cls(p, T, _to_camera(T, p), floor_z, floor_percentile, fit_floor(p, floor_z))

    def check(
        self,
        points_world: npt.NDArray[np.float64],
        T_world_camera: npt.NDArray[np.float64],
        floor_percentile: float,
    ) -> None:
        """InvalidInputError unless this was prepared from these very points, camera and percentile."""
        same = (
            (points_world is self.points_world or np.array_equal(points_world, self.points_world))
            and np.array_equal(T_world_camera, self.T_world_camera)
            and floor_percentile == self.floor_percentile
        )
        if not same:
            raise InvalidInputError(
                "the prepared cloud was made from other points, another camera pose or another "
                "floor percentile than the plan's"
            )


def plan_grasp(
    points_world: npt.ArrayLike,
    T_world_camera: npt.ArrayLike,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    p1_uv: npt.ArrayLike,
    p2_uv: npt.ArrayLike,
    config: GraspConfig | None = None,
    *,
    width_m: float | None = None,
    prepared: PreparedCloud | None = None,
) -> GraspPlan:
    """The grasp frame G for two clicked antipodal points (section V-B).

    The cloud is cropped to the clicks' slab, filtered (radius outliers), downsampled and
    kept to the surface patches big enough to count (`surface_clusters`). In
    the scan camera frame: c is the closest point by depth z (the centroid of those within
    `top_band_m` of it), f the farthest, h = fz - cz, gd = min(h, e) (and the floor limit,
    see GraspConfig), CtG = (cx, cy, cz + gd); G's Z is the camera's Z, its Y the image
    direction p1 -> p2 lifted to the camera's XY plane, K^-1 (du, dv, 0) normalised, which
    is (du/fx, dv/fy, 0) without skew, and X = Y x Z. Then WMG = WMC0 CMG.

    Args:
        points_world: (N, 3) scan cloud, world [m]; also the source of the floor estimate.
        T_world_camera: (4, 4) WMC0, the camera optical frame when the scan started.
        K: (3, 3) camera matrix of the undistorted scan view.
        image_size: (width, height) of that view [px].
        p1_uv, p2_uv: the two clicks [u, v] [px]; the jaw closes along p1 -> p2.
        config: planner settings (GraspConfig() when None).
        width_m: slab thickness overriding `config.slab_width_m` [m].
        prepared: these points and WMC0 prepared for many plans (`PreparedCloud.of`): the
            same plan, faster.

    Returns:
        GraspPlan.

    Raises:
        InvalidInputError: bad clicks (equal, outside the image) or malformed arguments.
        PipelineError: too few points in the slab, object wider than the jaw opens, the
            fingertips would go below the floor, or a camera that does not look down.
    """
    cfg = config if config is not None else GraspConfig()
    slab_width = cfg.slab_width_m if width_m is None else width_m
    if not (math.isfinite(slab_width) and 0.0 < slab_width <= 0.5):
        raise InvalidInputError(
            f"width_m must be a slab thickness in 0 (exclusive)..0.5 m, got {slab_width}"
        )
    p_world = _points(points_world, "points_world")
    T_wc = _transform(T_world_camera, "T_world_camera")
    k = checked_camera_matrix(K)
    uv1, uv2 = _pixels(image_size, p1_uv, p2_uv)
    down = -float(T_wc[2, 2])  # how much one metre along the camera's Z descends in the world
    if down < 0.5:
        raise PipelineError(
            f"the scan camera must look down (its optical axis descends {down:.2f} m "
            "per metre, at least 0.5 needed) for a grasp from above",
            code="grasp_camera_not_down",
        )

    if prepared is not None:
        prepared.check(p_world, T_wc, cfg.floor_percentile)
    idx = crop_slab(
        p_world,
        T_wc,
        k,
        image_size,
        uv1,
        uv2,
        slab_width,
        points_camera=prepared.points_camera if prepared is not None else None,
    )
    in_slab = p_world[idx]
    kept = in_slab[remove_outliers(in_slab, cfg.outlier_radius_m, cfg.outlier_min_neighbours)]
    downsampled = voxel_downsample(kept, cfg.voxel_m)
    filtered = downsampled[
        surface_clusters(
            downsampled, cfg.cluster_link_m, cfg.cluster_min_points, cfg.cluster_min_fraction
        )
    ]
    if len(filtered) < cfg.min_points:
        raise PipelineError(
            f"too few points in the slab: {len(idx)} cropped, {len(filtered)} after outlier removal "
            f"and downsampling, {cfg.min_points} needed; click the two sides of a scanned part of "
            "the object, widen the slab, or scan again",
            code="grasp_too_few_points",
        )

    p_cam = _to_camera(T_wc, filtered)
    z = p_cam[:, 2]
    i_f = int(np.argmax(z))
    top = z <= z.min() + cfg.top_band_m
    c = p_cam[top].mean(axis=0)
    f = p_cam[i_f]
    height = float(f[2] - c[2])

    # Orientation: Z along the camera's Z, Y along p1 -> p2 in the camera's XY plane.
    y_axis = np.linalg.solve(k, np.array([uv2[0] - uv1[0], uv2[1] - uv1[1], 0.0]))
    y_axis[2] = 0.0
    y_axis /= np.linalg.norm(y_axis)

    # Depth along the camera's Z from c down to where the fingertips would touch the floor,
    # the floor's local height under the jaw (a sloping, rippled seabed is not one height).
    floor = (
        prepared.floor
        if prepared is not None
        else fit_floor(p_world, estimate_floor_z(p_world, cfg.floor_percentile))
    )
    c_world = T_wc[:3, :3] @ c + T_wc[:3, 3]
    floor_z = float(floor_under_jaw(floor, c_world[:2], T_wc[:2, :3] @ y_axis, cfg.max_opening_m))
    c_world_z = float(c_world[2])
    to_floor = (c_world_z - floor_z - cfg.floor_clearance_m) / down - cfg.fingertip_reach_m
    if height < cfg.min_depth_m:
        raise PipelineError(
            f"the slab is flat: the local object height h = {height:.3f} m is under the "
            f"{cfg.min_depth_m:.3f} m minimum grasp depth; click the two sides of the object itself",
            code="grasp_too_flat",
        )
    terms: list[tuple[float, DepthLimit]] = [(height, "height"), (cfg.envelope_m, "envelope")]
    if cfg.limit_depth_by_floor:
        # H stays at or below the top unless min_depth_m allows it above (a low object).
        terms.append((max(to_floor, min(cfg.min_depth_m, 0.0)), "floor"))
    depth, limit = min(terms, key=lambda t: t[0])
    if to_floor < (cfg.min_depth_m if cfg.limit_depth_by_floor else depth):
        shortfall = (
            f"a grasp {depth:.3f} m deep puts them {(depth - to_floor) * down:.3f} m too low"
            if not cfg.limit_depth_by_floor
            else f"the deepest grasp that keeps them clear is {to_floor:.3f} m, under the {cfg.min_depth_m:.3f} m minimum"
        )
        raise PipelineError(
            f"the jaw's fingertips would go below the floor: the object top is {c_world_z - floor_z:.3f} m "
            f"over the floor under the jaw (z = {floor_z:.3f} m, modelled from the cloud), the fingertips reach "
            f"{cfg.fingertip_reach_m:.3f} m past the grasp point and must stay {cfg.floor_clearance_m:.3f} m "
            f"over the floor; {shortfall}; choose a higher part of the object",
            code="grasp_fingertips_below_floor",
        )

    z_axis = np.array([0.0, 0.0, 1.0])
    x_axis = np.cross(y_axis, z_axis)
    t_cg = np.array([c[0], c[1], c[2] + depth])
    T_cg = make_transform(np.column_stack((x_axis, y_axis, z_axis)), t_cg)
    T_wg = T_wc @ T_cg

    # Width along Y of everything the fingers pass on the way down, from the top to the tips.
    along_y = (p_cam[p_cam[:, 2] <= t_cg[2] + cfg.fingertip_reach_m] - t_cg) @ y_axis
    width = float(along_y.max() - along_y.min())
    if width > cfg.max_opening_m:
        raise PipelineError(
            f"the object is {width:.3f} m wide between the two points at the grasp depth, more than the "
            f"jaw's {cfg.max_opening_m:.3f} m opening; choose a narrower part",
            code="grasp_too_wide",
        )

    tip_z = float(T_wg[2, 3] + cfg.fingertip_reach_m * T_wg[2, 2])
    to_world = T_wc[:3, :3]
    return GraspPlan(
        T_world_grasp=T_wg,
        T_camera_grasp=T_cg,
        depth_m=float(depth),
        depth_limit=limit,
        height_m=height,
        width_m=width,
        points_used=len(filtered),
        points_world=filtered,
        closest_world=to_world @ c + T_wc[:3, 3],
        farthest_world=to_world @ f + T_wc[:3, 3],
        floor_z_m=floor_z,
        fingertip_clearance_m=tip_z - floor_z,
        floor=floor,
    )

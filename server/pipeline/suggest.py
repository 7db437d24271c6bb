"""Suggested grasps: ranked antipodal pairs of clicks on a scan's 2D view.

The operator's interface stays two clicks (`server.pipeline.grasp.plan_grasp`); this module
proposes the two clicks. A suggestion is a pair of pixels [u, v] on the scan's 2D view (the
undistorted image of the scan camera WMC0, pinhole pixels of K) with the slab width to plan
it with, and it is checked by the very plan `POST /api/grasps` makes
(`server.pipeline.planning.plan_grasp_motion`: G, jaw, IK, approach path): its grasp frame G
is that plan's.

How, in two stages:

1. A model of the planner on the whole scan at once (cheap, vectorised). The object points
   (over the floor model, downsampled) are cut by slabs: for each of
   `DIRECTIONS` closing directions, a family of parallel slabs `LINE_SPACING_M` apart, the
   very slabs the planner cuts for a pair of clicks on that image line (the plane through
   the camera centre). Along each slab the object splits into runs where the camera sees the
   floor through a gap (a gap with no floor seen in it, a laser shadow, may hide more of the
   object); a run whose ends are not both seen to end (floor beyond them) is no candidate,
   since its clicks could cut the object. Each run is a candidate grasp: the planner's G (top
   band, depth, floor limit), its width at the fingertips, the two contacts (its extreme
   points along the closing direction) and the ranking terms below, for every run together.
2. The best candidates by that score (their IK's term counted 1; none on a patch without
   `prominence`), once their fingers pass the planner's approach check on the model's G
   (`_Fingers`), are planned for real
   (`plan_grasp_motion`, the route's function, on a `PreparedCloud`: the same numbers,
   faster), one per distinct grasp, until `k` of them plan; those are scored again with what
   the plan found (its width, G and IK) and returned best first.

The ranking terms, each in [0, 1] (1 best), are named functions below: `antipodality`,
`jaw_fit`, `approach_clearance`, `reachability`, `landing_robustness`, `bulk_proximity`,
`prominence`.
The score is their weighted mean (`WEIGHTS`), so it is in [0, 1] too.

Frames: camera = the scan camera's OpenCV optical frame (x right, y down, z along the axis)
at the scan's start; world z up. The camera looks down (the planner refuses otherwise), so
the camera's XY plane is near horizontal: G's Y (the closing direction) lies in it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from server.errors import InvalidInputError, SeagraspError
from server.pipeline.floor_model import FloorModel
from server.pipeline.grasp import GraspConfig, PreparedCloud, floor_under_jaw, voxel_downsample
from server.pipeline.ik import IKResult, VehicleArmIK
from server.pipeline.kinematics import HAND_FRAME, RobotKinematics
from server.pipeline.planning import (
    ApproachSettings,
    GraspPose,
    PlannedGrasp,
    jaw_opening_for,
    link_points,
    plan_grasp_motion,
)
from server.pipeline.transforms import checked_camera_matrix

__all__ = [
    "DIRECTIONS",
    "MAX_SUGGESTIONS",
    "TERMS",
    "WEIGHTS",
    "Candidates",
    "Suggestion",
    "Suggestions",
    "antipodality",
    "approach_clearance",
    "bulk_proximity",
    "prominence",
    "find_candidates",
    "jaw_fit",
    "landing_robustness",
    "reachability",
    "suggest_grasps",
]

Array = npt.NDArray[np.float64]

MAX_SUGGESTIONS = 20
# Closing directions tried, evenly over 180 deg (the jaw is symmetric): 15 deg apart.
DIRECTIONS = 12
# Spacing of the parallel slabs of one direction, at the objects' median depth [m]: also the
# landing error that `landing_robustness` tries, one slab to each side.
LINE_SPACING_M = 0.01
# The clicks go this far beyond the contacts along the closing line (less when another
# surface is nearer): the slab takes the whole cross-section and the floor seen beyond it
# (`END_SEEN_M` + `FLOOR_SEEN_M`), so that its height h is measured down to the floor, as
# an operator's clicks on the floor either side of the object measure it [m].
CLICK_MARGIN_M = 0.025
# A run of fewer object points than this is not a candidate (the planner needs
# `min_points` in the slab, floor included).
MIN_RUN_POINTS = 8
# Points more than this over the floor are the objects' (at least; more on a rough floor,
# see `_floor_height`) [m].
OBJECT_MIN_HEIGHT_M = 0.01
# The model's object points are downsampled to this (or the planner's `voxel_m`, if coarser) [m].
MODEL_VOXEL_M = 0.005
# Floor points kept to tell a gap in an object (the camera sees the floor through it) from a
# shadow, about; and how near the gap's middle one must be seen [m].
FLOOR_RAYS = 10000
FLOOR_SEEN_M = 0.01
# An object's end along a slab is seen when the floor is seen this far beyond it [m].
END_SEEN_M = 0.015
# A click the image's edge cuts short keeps at least this share of its margin: down to the
# floor seen `END_SEEN_M` beyond the object's end.
EDGE_MARGIN_FRACTION = END_SEEN_M / CLICK_MARGIN_M
# A patch of object points whose lowest is higher than this over the floor, and with fewer
# points than `FLOATING_MAX_POINTS`, floats: it is no object [m].
FLOATING_M = 0.12
FLOATING_MAX_POINTS = 200
# Neighbours for the normals (PCA of the k nearest), and the radius of the outline normal's
# neighbourhood in the horizontal plane [m].
NORMAL_NEIGHBOURS = 10
OUTLINE_RADIUS_M = 0.015
# The closing direction's angle from a contact's normal beyond which it is no grip [deg].
ANTIPODAL_LIMIT_DEG = 60.0
# The jaw takes widths up to this fraction of `max_opening_m` with full marks.
COMFORTABLE_OPENING = 0.75
# Side clearance of the open fingers beyond the object with full marks [m].
SIDE_CLEARANCE_M = 0.02
# The approach with full marks: nothing within this of the fingers beyond the link clearance,
# and the fingertips this high over the floor [m].
CLEAR_APPROACH_M = 0.03
CLEAR_FLOOR_M = 0.02
# Joint margin (fraction of the joint's range from its nearer limit) with full marks: the
# IK's own limit zone (`ik.limit_zone_fraction`, 0.1).
JOINT_MARGIN_FRACTION = 0.1
# Objects: the object points' cells of `PATCH_CELL_M`, in patches of cells linked within
# `PATCH_LINK_M` (a laser shadow's gap on one object is narrower, the floor between two
# objects wider) [m].
PATCH_CELL_M = 0.02
PATCH_LINK_M = 0.06
# The object's bulk is its patch's centroid; a grasp `BULK_SCALE_M` from it gets no marks [m].
BULK_SCALE_M = 0.3
# A patch this fraction of the scan's most salient one gets full marks for prominence, none
# at the lower fraction or less (see `prominence`).
PROMINENT_FRACTION = 0.8
LOW_FRACTION = 0.4
# Why a candidate without prominence is not suggested (`suggest_grasps`).
BESIDE = "they are on something lower and off-centre beside the scan's main object"
# What the reason asks for when the main object was seen too thinly (`main_object_story`).
ASKS_RESCAN = (
    'scan it again, marked on the live view (`roi_object`) and from more sides (`coverage: "auto"`)'
)
# Landing error tried, and the width and top-height changes that lose all marks [m].
LANDING_ERROR_M = LINE_SPACING_M
LANDING_TOLERANCE_M = 0.02
# A part that much wider 1 cm off still holds the object (half the jaw's 8 cm margin) [m].
LANDING_WIDER_M = 0.04
# Candidates planned for real, at most: 2 k + this.
EXTRA_PLANS = 6
# Suggestions within these of each other are one (the better kept): one direction step apart
# at one spot is the same grasp [m, deg].
DISTINCT_M = 0.015
DISTINCT_DEG = 15.0

# The ranking terms and their weights (sum 1). Antipodal contacts and a grasp near the
# object's bulk decide whether a lift holds (a grasp far from the bulk pivots the object out
# of the fingers); fit, clearance and robustness decide whether the execution gets there;
# prominence whether it is the object the vehicle hovers over rather than a stone beside it
# (which may be part of the seabed); the IK's joint margins least (a converged IK reaches,
# margins only ease the corrections).
TERMS = ("antipodal", "fit", "clearance", "reach", "robust", "bulk", "prominence")
WEIGHTS: Mapping[str, float] = {
    "antipodal": 0.18,
    "fit": 0.12,
    "clearance": 0.12,
    "reach": 0.08,
    "robust": 0.12,
    "bulk": 0.23,
    "prominence": 0.15,
}


# ----------------------------------------------------------------------------- terms


def antipodality(normal_cos: Array, outline_cos: Array, ray_tilt_rad: Array) -> Array:
    """How squarely the jaw closes on one contact, from the cloud's normals there.

    Where the wall at the contact is seen, its normal (PCA of the nearest points, towards the
    camera) gives `normal_cos`, the cosine between it and the outward closing direction.
    Where only the top edge is seen (its normal points up), the wall below it is hidden: the
    outline's normal in the horizontal plane (`outline_cos`, from the shift of the
    neighbours' centroid) gives its direction, and its slope is bounded by the camera ray
    grazing the edge: a wall facing the camera would have been seen, so the hidden one slopes
    outward by at most the ray's tilt beyond the vertical (`ray_tilt_rad`, positive when the
    ray leans outward: the far side from the camera), or is vertical or undercut (a grip at
    its rim) when the ray leans inward. That holds unless the wall lay in the laser's shadow.
    The better of the two readings counts. 1 for a wall square to the closing line, 0
    beyond `ANTIPODAL_LIMIT_DEG`.

    Args:
        normal_cos, outline_cos: (N,) cosines with the outward closing direction.
        ray_tilt_rad: (N,) signed angle of the camera ray to the contact from the vertical,
            towards the outward direction [rad].

    Returns:
        (N,) in [0, 1].
    """
    steep = np.cos(np.maximum(ray_tilt_rad, 0.0))
    cos = np.maximum(np.maximum(normal_cos, 0.0), np.maximum(outline_cos, 0.0) * steep)
    floor = math.cos(math.radians(ANTIPODAL_LIMIT_DEG))
    return np.clip((cos - floor) / (1.0 - floor), 0.0, 1.0)


def jaw_fit(width_m: Array, side_m: Array, opening_m: Array, max_opening_m: float) -> Array:
    """How well the object fits the jaw, with margin.

    Full marks up to `COMFORTABLE_OPENING` of the jaw's `max_opening_m`, none at it (the
    hinged fingers then meet the object at their tips only); times how far the open fingers
    clear the object's sides around G (`side_m`: the object's farther extent from G along
    the closing line; the fingers open symmetrically to `opening_m`), full marks at
    `SIDE_CLEARANCE_M`; times a small penalty for objects under 1 cm.

    Args:
        width_m: (N,) the object's width between the contacts [m].
        side_m: (N,) its farther extent from G along the closing line [m].
        opening_m: (N,) the fingertips' opening for the approach [m].
        max_opening_m: the widest object the jaw takes [m].

    Returns:
        (N,) in [0, 1].
    """
    comfortable = COMFORTABLE_OPENING * max_opening_m
    wide = np.clip((max_opening_m - width_m) / (max_opening_m - comfortable), 0.0, 1.0)
    clear = np.clip((0.5 * opening_m - side_m) / SIDE_CLEARANCE_M, 0.0, 1.0)
    thin = np.clip(width_m / 0.01, 0.0, 1.0)
    return wide * clear * thin


def approach_clearance(
    nearest_m: Array, fingertip_floor_m: Array, link_clearance_m: float
) -> Array:
    """How clear the way down is, from the rest of the cloud and from the floor.

    `nearest_m`: the horizontal distance from the open fingers' path (from the pre-grasp
    down to the fingertips' depth) to the nearest object point outside the grasp's slab
    (what the planner's approach check counts); none within `link_clearance_m` of it is
    what the check needs, `CLEAR_APPROACH_M` more gives full marks. `fingertip_floor_m`:
    the fingertips' height over the floor at G, full marks at `CLEAR_FLOOR_M`. The worse of
    the two counts.

    Returns:
        (N,) in [0, 1].
    """
    cloud = np.clip((nearest_m - link_clearance_m) / CLEAR_APPROACH_M, 0.0, 1.0)
    floor = np.clip(fingertip_floor_m / CLEAR_FLOOR_M, 0.0, 1.0)
    return np.minimum(cloud, floor)


def reachability(result: IKResult, limits: Mapping[str, tuple[float, float]]) -> float:
    """The IK's answer at G: 0 if it did not converge, else the arm's smallest joint margin
    (distance to the nearer limit as a fraction of the joint's range) over
    `JOINT_MARGIN_FRACTION`, at most 1: a grasp at a joint limit leaves the execution's
    corrections for the vehicle's drift no room."""
    if not result.converged:
        return 0.0
    margins = []
    for name, q in result.arm_joints.items():
        lo, hi = limits[name]
        if math.isfinite(lo) and math.isfinite(hi) and hi > lo:
            margins.append(min(q - lo, hi - q) / (hi - lo))
    if not margins:
        return 1.0
    return float(np.clip(min(margins) / JOINT_MARGIN_FRACTION, 0.0, 1.0))


def landing_robustness(
    shifted_width_change_m: Array, shifted_top_change_m: Array, side_spare_m: Array
) -> Array:
    """Whether the grasp still holds if the hand lands `LANDING_ERROR_M` off.

    Across the closing line: the planner's model re-planned one slab to each side
    (`shifted_*`, (N, 2): the width and the top's depth there less the grasp's; nan where
    nothing is there to take). A narrower part there is where the object slides out of the
    fingers (the tip of a cone): no marks at `LANDING_TOLERANCE_M` narrower; a wider one
    holds it (a lip beyond a neck), up to half the jaw's margin (`LANDING_WIDER_M`), beyond
    which a finger lands on it: no marks at twice that; the top moving by
    `LANDING_TOLERANCE_M` loses them too. The mean of the two sides. Along the closing
    line: the open fingers must still clear the object with the hand 1 cm off
    (`side_spare_m`: their side clearance less the error), full marks at 1 cm to spare.

    Returns:
        (N,) in [0, 1].
    """
    dw = np.nan_to_num(shifted_width_change_m, nan=-np.inf)
    dz = np.nan_to_num(np.abs(shifted_top_change_m), nan=np.inf)
    narrower = np.clip(1.0 + dw / LANDING_TOLERANCE_M, 0.0, 1.0)
    wider = np.clip(2.0 - dw / LANDING_WIDER_M, 0.0, 1.0)
    height = np.clip(1.0 - dz / LANDING_TOLERANCE_M, 0.0, 1.0)
    each = np.where(dw < 0.0, narrower, wider) * height
    along = np.clip(side_spare_m / LANDING_ERROR_M, 0.0, 1.0)
    return each.mean(axis=1) * along


def bulk_proximity(distance_m: Array) -> Array:
    """How near the grasp is to the object's bulk: `distance_m`, in the horizontal plane, from
    G to the centroid of the object patch it is on (its parts split by a laser shadow count
    together: `PATCH_LINK_M`). An object lifted far from its bulk
    pivots in the fingers (the amphora by its lip on its belly). 1 at the centroid, 0 at
    `BULK_SCALE_M`.

    Returns:
        (N,) in [0, 1].
    """
    return np.clip(1.0 - distance_m / BULK_SCALE_M, 0.0, 1.0)


def prominence(peak_m: Array, off_axis: Array) -> Array:
    """Whether an object patch is the object the vehicle hovers over, per patch.

    The operator parks the vehicle over the object they came for, so it stands in the middle
    of the view and out of the seabed; a stone, a shell or a ripple crest beside it also
    stands out of the floor model, fits the jaw and may grip squarely (and a stone may be part
    of the seabed), but lower and nearer the edge. A patch's salience is its highest point over
    the floor times (1 - r)^2, r its centroid's angle off the camera axis against the scanned
    field's (tangents); the term is its salience against the most salient patch's: full marks
    from `PROMINENT_FRACTION` of it, none at `LOW_FRACTION` or less, linear between. The
    ranking offers no candidate on a patch without marks (`suggest_grasps`): when the main
    object's own candidates all fail, the list is empty and says so, rather than topped by a
    stone beside it.

    Args:
        peak_m: (P,) each patch's highest point over the floor [m].
        off_axis: (P,) r, in [0, 1].

    Returns:
        (P,) in [0, 1].
    """
    salience = np.asarray(peak_m, np.float64) * (1.0 - np.clip(off_axis, 0.0, 1.0)) ** 2
    top = float(salience.max(initial=0.0))
    if not top > 0.0:
        return np.ones(salience.shape)
    ratio = salience / top
    return np.clip((ratio - LOW_FRACTION) / (PROMINENT_FRACTION - LOW_FRACTION), 0.0, 1.0)


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Suggestion:
    """One suggested grasp: the clicks, the slab to plan them with, and what the plan gave."""

    p1_uv: tuple[float, float]  # [u, v] on the scan's 2D view [px]
    p2_uv: tuple[float, float]  # the jaw closes along p1 -> p2
    slab_width_m: float  # plan with this `width_m` [m]
    object_width_m: float  # the plan's width [m]
    score: float  # in [0, 1]
    terms: dict[str, float]  # each ranking term, in [0, 1]
    why: str  # the dominant terms, for an operator
    grasp: GraspPose  # G as the plan gives it
    planned: PlannedGrasp = field(repr=False, compare=False)

    def as_dict(self) -> dict[str, object]:
        """The API's JSON of it (`POST /api/scans/{id}/suggestions`)."""
        return {
            "p1": list(self.p1_uv),
            "p2": list(self.p2_uv),
            "slab_width_m": self.slab_width_m,
            "object_width_m": self.object_width_m,
            "score": self.score,
            "grasp": self.grasp.as_dict(),
            "why": self.why,
        }


@dataclass(frozen=True)
class Suggestions:
    """The suggestions, best first, and when there are none the reason."""

    suggestions: list[Suggestion]
    reason: str | None
    candidates: int  # candidate grasps the model found feasible (the antipodal pool)
    plans: int  # of which planned for real
    refusals: dict[str, int] = field(default_factory=dict)  # the planner's reasons, counted


# ----------------------------------------------------------------------------- the model


@dataclass
class _Objects:
    """The object points, downsampled, in the camera frame, with what the terms need."""

    p: Array  # (M, 3) camera frame [m]
    floor_q: cKDTree  # the floor points' normalised image coordinates (x / z, y / z)
    tree: cKDTree  # on p
    tree_xy: cKDTree  # on p[:, :2]
    cells_tree: cKDTree  # on the centroids of the points in `PATCH_CELL_M` cells, camera XY
    cell_patch: npt.NDArray[np.intp]  # (C,) each cell's patch
    patch_xy: Array  # (P, 2) each patch's centroid, camera XY [m]
    patch_prominence: Array  # (P,) `prominence` of each patch

    def normals(self, i: npt.NDArray[np.intp]) -> tuple[Array, Array]:
        """The normals at points `i` (K,): (K, 3) unit, the smallest principal axis of the
        `NORMAL_NEIGHBOURS` nearest points turned towards the camera; and (K, 2) the outline
        normal in the camera's XY plane, from the centroid of the neighbours within
        `OUTLINE_RADIUS_M` in that plane to the point (a half disc at a straight edge shifts it
        by 0.42 r; 0 inside a face, where it shifts little)."""
        p = self.p
        k = min(NORMAL_NEIGHBOURS, len(p))
        _, nn = self.tree.query(p[i], k=k)
        nn = nn.reshape(len(i), k)
        local = p[nn] - p[nn].mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", local, local)
        normal = np.linalg.eigh(cov)[1][:, :, 0]
        normal *= np.where(np.einsum("ni,ni->n", normal, p[i]) > 0.0, -1.0, 1.0)[:, None]
        near = self.tree_xy.query_ball_point(p[i, :2], OUTLINE_RADIUS_M)
        sizes = np.fromiter((len(n) for n in near), np.intp, len(near))
        flat = np.concatenate([np.asarray(n, np.intp) for n in near])
        owner = np.repeat(np.arange(len(i)), sizes)
        mean_xy = (
            np.column_stack(
                [np.bincount(owner, weights=p[flat, a], minlength=len(i)) for a in (0, 1)]
            )
            / sizes[:, None]
        )
        shift = p[i, :2] - mean_xy
        norm = np.linalg.norm(shift, axis=1)
        outline = np.where(
            (norm > 0.1 * OUTLINE_RADIUS_M)[:, None],
            shift / np.maximum(norm, 1e-12)[:, None],
            0.0,
        )
        return normal, outline

    def patch_under(self, g_xy: Array) -> npt.NDArray[np.intp]:
        """(N,) the patch nearest each (N, 2) point of the camera's XY plane (the one G is on)."""
        _, cell = self.cells_tree.query(g_xy)
        return np.asarray(self.cell_patch[cell], dtype=np.intp)

    def bulk_distance(self, g_xy: Array) -> Array:
        """(N,) distance [m] from each (N, 2) point of the camera's XY plane to the centroid of
        the object patch under it."""
        return np.linalg.norm(g_xy - self.patch_xy[self.patch_under(g_xy)], axis=1)

    def prominence(self, g_xy: Array) -> Array:
        """(N,) `prominence` of the patch under each (N, 2) point of the camera's XY plane."""
        return np.asarray(self.patch_prominence[self.patch_under(g_xy)], dtype=np.float64)


def _floor_height(points_world: Array, floor: FloorModel) -> tuple[Array, float]:
    """Height of each point over the floor model (its plane and relief, `FloorModel.over`),
    and the object threshold.

    The floor model is the prepared cloud's (`floor_model.fit_floor`). Returns the heights
    (N,) [m] and the object threshold: at least `OBJECT_MIN_HEIGHT_M`, and three robust
    deviations of the floor points from the plane (ripples) [m].
    """
    return floor.over(points_world), max(OBJECT_MIN_HEIGHT_M, 3.0 * floor.sigma_m)


def _objects(prepared: PreparedCloud, grasp: GraspConfig) -> _Objects | None:
    """The object points of the scan (over the floor, on patches big enough to count)."""
    finite = np.isfinite(prepared.points_world).all(axis=1)
    world = prepared.points_world[finite]
    height, threshold = _floor_height(world, prepared.floor)
    camera = prepared.points_camera[finite]
    above = camera[height > threshold]
    if len(above) < MIN_RUN_POINTS:
        return None
    floor = camera[height <= threshold][:: max(1, int(np.sum(height <= threshold)) // FLOOR_RAYS)]
    floor_q = cKDTree(floor[:, :2] / floor[:, 2:] if len(floor) else np.zeros((1, 2)) + np.inf)
    p = voxel_downsample(above, max(grasp.voxel_m, MODEL_VOXEL_M))
    pairs = cKDTree(p).query_pairs(r=grasp.cluster_link_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p),) * 2)
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    # Objects rest on the floor: a small patch floating higher than `FLOATING_M` over it,
    # nothing under it, is something in the water (marine snow lit by the laser) or the robot.
    T = prepared.T_world_camera
    over = prepared.floor.over(p @ T[:3, :3].T + T[:3, 3])
    lowest = np.full(len(sizes), np.inf)
    np.minimum.at(lowest, labels, over)
    resting = (lowest <= FLOATING_M) | (sizes >= FLOATING_MAX_POINTS)
    keep = (sizes[labels] >= grasp.cluster_min_points) & resting[labels]
    if keep.sum() < MIN_RUN_POINTS:
        return None
    p, over = p[keep], over[keep]
    tree_xy = cKDTree(p[:, :2])
    cells = np.floor(p[:, :2] / PATCH_CELL_M).astype(np.int64)
    _, cell, cells_n = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cell = cell.reshape(-1)
    cells_xy = (
        np.column_stack([np.bincount(cell, weights=p[:, a]) for a in (0, 1)]) / cells_n[:, None]
    )
    cells_tree = cKDTree(cells_xy)
    links = cells_tree.query_pairs(PATCH_LINK_M, output_type="ndarray")
    n_cells = len(cells_xy)
    n_patches, cell_patch = connected_components(
        coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n_cells, n_cells)),
        directed=False,
    )
    patch = cell_patch[cell]
    count = np.bincount(patch, minlength=n_patches)
    patch_xy = (
        np.column_stack([np.bincount(patch, weights=p[:, a], minlength=n_patches) for a in (0, 1)])
        / count[:, None]
    )
    patch_z = np.bincount(patch, weights=p[:, 2], minlength=n_patches) / count
    peak = np.zeros(n_patches)
    np.maximum.at(peak, patch, over)
    # The scanned field's reach off the camera axis (tangents): the patches' r against it.
    q = prepared.points_camera[finite]
    field_r = float(np.percentile(np.hypot(q[:, 0], q[:, 1]) / q[:, 2], 98.0))
    off_axis = np.hypot(patch_xy[:, 0], patch_xy[:, 1]) / patch_z / max(field_r, 1e-6)
    return _Objects(
        p,
        floor_q,
        cKDTree(p),
        tree_xy,
        cells_tree,
        cell_patch.astype(np.intp),
        patch_xy,
        prominence(peak, off_axis),
    )


@dataclass
class _Runs:
    """Candidate grasps of the model, one per run of object points along a slab (arrays
    over the runs; camera frame, metres)."""

    direction: npt.NDArray[np.intp]  # index into the directions
    line: npt.NDArray[np.intp]  # slab index across the direction
    u: Array  # (R, 2) closing direction (G's Y) in the camera's XY plane
    normal: Array  # (R, 3) the slab plane's unit normal
    t_line: Array  # the slab's image line q . v = t_line (normalised image coordinates)
    s_lo: Array  # the run's extent along the image line (normalised image coordinates)
    s_hi: Array
    margin_lo: Array  # room for the clicks beyond it, same units
    margin_hi: Array
    g: Array  # (R, 3) the planner's G origin (model)
    top_z: Array  # the top band's depth [m]
    depth: Array  # gd [m]
    width: Array  # extent along u at the fingertips' band [m]
    side: Array  # farther extent from G along u [m]
    contact: npt.NDArray[np.intp]  # (R, 2) object point at the -u and the +u end
    valid: npt.NDArray[np.bool_]
    why_not: npt.NDArray[np.int8]  # 0 valid, else the first failing rule (`_RULES`)


# What the model refuses, in the planner's words (index = `_Runs.why_not`).
_RULES = (
    "",
    "too few points",
    "wider than the jaw opens",
    "the fingertips would reach the floor",
    "not seen to end (the scan missed the floor beyond)",
)


def _runs(
    obj: _Objects,
    prepared: PreparedCloud,
    grasp: GraspConfig,
    slab_width_m: float,
    max_opening_m: float,
) -> _Runs:
    """Cut the object points by every slab of every direction and model the plan of each run."""
    p = obj.p
    z = p[:, 2]
    q = p[:, :2] / z[:, None]
    z_ref = float(np.median(z))
    dt = LINE_SPACING_M / z_ref
    phi = np.arange(DIRECTIONS) * (math.pi / DIRECTIONS)
    us = np.column_stack((np.cos(phi), np.sin(phi)))
    vs = np.column_stack((-us[:, 1], us[:, 0]))
    # Each point in every slab it falls in: |p . n| = z |q . v - t_j| / sqrt(1 + t_j^2) <= w / 2.
    t_all = q @ vs.T  # (M, D)
    s_all = q @ us.T
    half = 0.5 * slab_width_m * np.sqrt(1.0 + t_all**2) / z[:, None]
    j_lo = np.ceil((t_all - half) / dt).astype(np.intp)
    j_hi = np.floor((t_all + half) / dt).astype(np.intp)
    n_lines = np.maximum(j_hi - j_lo + 1, 0)
    reps = n_lines.ravel()  # point-major: entry (m, d)
    point = np.repeat(np.repeat(np.arange(len(p)), DIRECTIONS), reps)
    direction = np.repeat(np.tile(np.arange(DIRECTIONS), len(p)), reps)
    first = np.repeat(j_lo.ravel(), reps)
    offset = np.arange(len(point)) - np.repeat(np.cumsum(reps) - reps, reps)
    line = first + offset
    s = s_all[point, direction]
    # Sort by (direction, line, position along the line).
    line_key = direction * (2 * int(np.abs(line).max(initial=0)) + 3) + line
    # One sort on (slab, s): |s| < 2, the tangent of a ray's angle from the axis (< 63 deg).
    order = np.argsort(4.0 * line_key + s)
    point, direction, line, s, line_key = (a[order] for a in (point, direction, line, s, line_key))
    # Runs: a new one where the slab changes, or where the object has a gap along it through
    # which the camera sees the floor. A gap without floor seen in it (a laser shadow, or
    # stripes sparser than the link) may hide more of the object: the run goes on over it.
    new_line = np.diff(line_key) != 0
    gap = (np.diff(s) * z_ref > grasp.cluster_link_m) & ~new_line
    at = np.flatnonzero(gap)
    if len(at):
        mid = 0.5 * (s[at] + s[at + 1])
        u_gap, v_gap = us[direction[at]], vs[direction[at]]
        q_mid = (line[at] * dt)[:, None] * v_gap + mid[:, None] * u_gap
        r_seen = np.maximum(FLOOR_SEEN_M, 0.25 * np.diff(s)[at] * z_ref) / z_ref
        seen = np.array(
            [len(x) > 0 for x in obj.floor_q.query_ball_point(q_mid, r_seen)], dtype=bool
        )
        gap[at] = seen
    start = np.flatnonzero(np.concatenate(([True], new_line | gap)))
    n_runs = len(start)
    run = np.repeat(np.arange(n_runs), np.diff(np.append(start, len(point))))
    end = np.append(start[1:], len(point)) - 1
    count = np.diff(np.append(start, len(point)))
    pz = z[point]
    # The planner's G: c = centroid of the top band, gd = min(h, e, floor limit).
    top = np.minimum.reduceat(pz, start)
    band = pz <= top[run] + grasp.top_band_m
    n_band = np.bincount(run, weights=band, minlength=n_runs)
    c = (
        np.column_stack(
            [np.bincount(run, weights=band * p[point, a], minlength=n_runs) for a in range(3)]
        )
        / n_band[:, None]
    )
    T = prepared.T_world_camera
    down = -float(T[2, 2])
    c_world_z = c @ T[2, :3] + T[2, 3]
    # The planner's floor under the jaw: the floor model at c and at the open fingertips
    # along the closing line (`grasp.floor_under_jaw`).
    u_start = us[direction[start]]
    floor_z = floor_under_jaw(
        prepared.floor,
        c @ T[:2, :3].T + T[:2, 3],
        u_start @ T[:2, :2].T,
        grasp.max_opening_m,
    )
    # h: down to the run's lowest point, or to the floor the clicks take in beyond its ends.
    height = np.maximum(np.maximum.reduceat(pz, start) - top, (c_world_z - floor_z) / down)
    to_floor = (c_world_z - floor_z - grasp.floor_clearance_m) / down - grasp.fingertip_reach_m
    depth = np.minimum(height, grasp.envelope_m)
    if grasp.limit_depth_by_floor:
        depth = np.minimum(depth, np.maximum(to_floor, min(grasp.min_depth_m, 0.0)))
        floor_ok = to_floor >= grasp.min_depth_m
    else:
        floor_ok = to_floor >= depth
    g = c.copy()
    g[:, 2] += depth
    # Width along the closing line of everything from the top down to the fingertips.
    u_run = u_start
    a = (p[:, :2] @ us.T)[point, direction]
    reach = pz <= (g[:, 2] + grasp.fingertip_reach_m)[run]
    a_lo = np.minimum.reduceat(np.where(reach, a, np.inf), start)
    a_hi = np.maximum.reduceat(np.where(reach, a, -np.inf), start)
    width = a_hi - a_lo
    a_g = np.einsum("ni,ni->n", g[:, :2], u_run)
    side = np.maximum(a_g - a_lo, a_hi - a_g)
    # The contacts: the reached points at the two ends.
    idx = np.arange(len(point))
    big = len(point)
    lo_at = np.minimum.reduceat(np.where(reach & (a == a_lo[run]), idx, big), start)
    hi_at = np.minimum.reduceat(np.where(reach & (a == a_hi[run]), idx, big), start)
    ok_idx = (lo_at < big) & (hi_at < big)
    contact = np.column_stack(
        (point[np.minimum(lo_at, big - 1)], point[np.minimum(hi_at, big - 1)])
    )
    # Room for the clicks: half the gap to the neighbouring runs on the same slab.
    s_lo, s_hi = s[start].astype(np.float64), s[end].astype(np.float64)
    same_prev = np.concatenate(([False], line_key[start[1:]] == line_key[end[:-1]]))
    same_next = np.append(same_prev[1:], False)
    gap_prev = np.where(same_prev, s_lo - np.concatenate(([0.0], s_hi[:-1])), np.inf)
    gap_next = np.where(same_next, np.append(s_lo[1:], 0.0) - s_hi, np.inf)
    m0 = CLICK_MARGIN_M / z_ref
    line_run = line[start]
    t_line = (line_run * dt).astype(np.float64)
    v_run = vs[direction[start]]
    normal = np.column_stack((v_run, -t_line)) / np.sqrt(1.0 + t_line**2)[:, None]
    # Both ends must be seen to end: the floor seen just beyond each (else the object may go
    # on where the scan did not reach, and the clicks would cut it).
    beyond = np.concatenate((s_lo - END_SEEN_M / z_ref, s_hi + END_SEEN_M / z_ref))
    q_end = np.tile(t_line, 2)[:, None] * np.tile(v_run, (2, 1)) + beyond[:, None] * np.tile(
        u_run, (2, 1)
    )
    ends = obj.floor_q.query_ball_point(q_end, FLOOR_SEEN_M / z_ref, return_length=True) > 0
    closed = ends[:n_runs] & ends[n_runs:]
    why_not = np.zeros(n_runs, np.int8)
    why_not[(count < max(MIN_RUN_POINTS, (3 * grasp.min_points) // 4)) | ~ok_idx] = 1
    why_not[(why_not == 0) & (width > max_opening_m)] = 2
    why_not[(why_not == 0) & ~floor_ok] = 3
    why_not[(why_not == 0) & ~closed] = 4
    return _Runs(
        direction=direction[start],
        line=line_run,
        u=u_run,
        normal=normal,
        t_line=t_line,
        s_lo=s_lo,
        s_hi=s_hi,
        margin_lo=np.minimum(0.5 * gap_prev, m0),
        margin_hi=np.minimum(0.5 * gap_next, m0),
        g=g,
        top_z=top,
        depth=depth,
        width=width,
        side=side,
        contact=contact,
        valid=why_not == 0,
        why_not=why_not,
    )


def _contact_terms(obj: _Objects, runs: _Runs, sel: npt.NDArray[np.intp]) -> Array:
    """`antipodality` of the worse of the two contacts of each selected run."""
    u3 = np.column_stack((runs.u[sel], np.zeros(len(sel))))
    points, at = np.unique(runs.contact[sel], return_inverse=True)
    normal, outline = obj.normals(points)
    at = at.reshape(len(sel), 2)
    out = np.empty((len(sel), 2))
    for end, sign in ((0, -1.0), (1, 1.0)):
        i = runs.contact[sel, end]
        outward = sign * runs.u[sel]
        normal_cos = sign * np.einsum("ni,ni->n", normal[at[:, end]], u3)
        outline_cos = np.einsum("ni,ni->n", outline[at[:, end]], outward)
        p = obj.p[i]
        lateral = np.einsum("ni,ni->n", p[:, :2], outward)
        out[:, end] = antipodality(normal_cos, outline_cos, np.arctan2(lateral, p[:, 2]))
    return out.min(axis=1)


def _nearest_to_fingers(
    obj: _Objects,
    runs: _Runs,
    sel: npt.NDArray[np.intp],
    opening: Array,
    slab_width_m: float,
    grasp: GraspConfig,
    approach: ApproachSettings,
) -> Array:
    """Horizontal distance [m] from the open fingers' vertical path to the nearest object point
    outside the run's slab, from the pre-grasp down to the fingertips (inf when none near)."""
    reach = approach.link_clearance_m + CLEAR_APPROACH_M
    n = len(sel)
    fingers = np.concatenate(
        (
            runs.g[sel, :2] - 0.5 * opening[:, None] * runs.u[sel],
            runs.g[sel, :2] + 0.5 * opening[:, None] * runs.u[sel],
        )
    )
    near = obj.tree_xy.query_ball_point(fingers, reach)
    sizes = np.fromiter((len(x) for x in near), np.intp, len(near))
    out = np.full(n, np.inf)
    if not sizes.any():
        return out
    flat = np.concatenate([np.asarray(x, np.intp) for x in near])
    finger = np.repeat(np.arange(2 * n), sizes)
    r = sel[finger % n]
    cand = obj.p[flat]
    g_z = runs.g[r, 2]
    in_depth = (cand[:, 2] >= g_z - approach.pregrasp_offset_m) & (
        cand[:, 2] <= g_z + grasp.fingertip_reach_m + grasp.floor_clearance_m
    )
    # Outside the slab: off its plane, or beyond the clicks along the line.
    s = np.einsum("ni,ni->n", cand[:, :2] / cand[:, 2:], runs.u[r])
    in_slab = (
        (np.abs(np.einsum("ni,ni->n", cand, runs.normal[r])) <= 0.5 * slab_width_m)
        & (s >= runs.s_lo[r] - runs.margin_lo[r])
        & (s <= runs.s_hi[r] + runs.margin_hi[r])
    )
    hit = in_depth & ~in_slab
    d = np.linalg.norm(cand[hit, :2] - fingers[finger[hit]], axis=1)
    np.minimum.at(out, finger[hit] % n, d)
    return out


def _shifted(runs: _Runs, sel: npt.NDArray[np.intp]) -> tuple[Array, Array]:
    """For each selected run, the width and top-height changes (R, 2) of the run on the
    neighbouring slab to each side (the one overlapping it most along the line; wider than
    the jaw or over the floor limit counts), nan if none."""
    key = runs.direction.astype(np.int64) * 1_000_003 + runs.line
    index: dict[int, list[int]] = {}
    for r in np.flatnonzero(runs.why_not != 1):
        index.setdefault(int(key[r]), []).append(int(r))
    dw = np.full((len(sel), 2), np.nan)
    dz = np.full((len(sel), 2), np.nan)
    for k, r in enumerate(sel):
        for side, step in enumerate((-1, 1)):
            best, overlap = -1, 0.0
            for o in index.get(int(key[r]) + step, ()):
                ov = min(runs.s_hi[r], runs.s_hi[o]) - max(runs.s_lo[r], runs.s_lo[o])
                if ov > overlap:
                    best, overlap = o, ov
            if best >= 0:
                dw[k, side] = runs.width[best] - runs.width[r]
                dz[k, side] = runs.top_z[best] - runs.top_z[r]
    return dw, dz


# ----------------------------------------------------------------------------- suggest


def _weights(weights: Mapping[str, float] | None) -> dict[str, float]:
    w = dict(WEIGHTS if weights is None else weights)
    unknown = set(w) - set(TERMS)
    if unknown or any(not (v >= 0.0) for v in w.values()) or sum(w.values()) <= 0.0:
        raise InvalidInputError(
            f"weights must be non-negative numbers for {', '.join(TERMS)} with a positive sum, "
            f"got {dict(w)}"
        )
    total = sum(w.values())
    return {t: w.get(t, 0.0) / total for t in TERMS}


def _score(terms: Mapping[str, Array | float], weights: Mapping[str, float]) -> Array:
    return np.asarray(sum(weights[t] * np.asarray(terms[t]) for t in TERMS), dtype=np.float64)


def _why(
    terms: Mapping[str, float], facts: Mapping[str, float], weights: Mapping[str, float]
) -> str:
    """The dominant terms in words: the two that add most to the score, and the weakest if it
    is poor."""
    said = {
        "antipodal": f"the jaw closes square on both sides (within {facts['contact_deg']:.0f} deg)",
        "fit": f"{100 * facts['width_m']:.0f} cm wide: fits the jaw with "
        f"{100 * facts['spare_m']:.0f} cm to spare",
        "clearance": "a clear way down for the fingers",
        "reach": "the arm reaches it well inside its joint limits",
        "robust": "still holds if the hand lands 1 cm off",
        "bulk": f"{100 * facts['bulk_m']:.0f} cm from the object's bulk: lifts without pivoting",
        "prominence": "on the object the vehicle hovers over",
    }
    weak = {
        "antipodal": "the sides slope away from the closing line",
        "fit": f"{100 * facts['width_m']:.0f} cm wide: close to the jaw's opening",
        "clearance": (
            f"the fingertips go down to {100 * facts['tips_m']:.0f} cm over the floor"
            if facts["tips_m"] < CLEAR_FLOOR_M
            else f"the fingers pass {100 * facts['nearest_m']:.0f} cm from another surface on "
            "the way down"
        ),
        "reach": "the arm works near a joint limit",
        "robust": "a 1 cm landing error changes the grip",
        "bulk": f"{100 * facts['bulk_m']:.0f} cm from the object's bulk: it may pivot when lifted",
        "prominence": "on something lower and off-centre beside the scan's main object",
    }
    active = [t for t in TERMS if weights[t] > 0.0]
    best = sorted(active, key=lambda t: -weights[t] * terms[t])[:2]
    text = "; ".join(said[t] for t in best if terms[t] >= 0.5)
    worst = min(active, key=lambda t: terms[t])
    if terms[worst] < 0.5:
        text = f"{text}; but {weak[worst]}" if text else f"but {weak[worst]}"
    return (text[:1].upper() + text[1:]) if text else "A feasible grasp"


def _clicks(
    runs: _Runs, r: int, K: Array, image_size: tuple[int, int]
) -> tuple[list[float], list[float]] | None:
    """The two clicks [u, v] of run `r`, p1 on its -u side: on the slab's image line, the run's
    ends plus the margin. A click beyond the image's edge comes in to the edge, as an
    operator's would, while it keeps `EDGE_MARGIN_FRACTION` of its margin (the floor seen just
    beyond the object's end stays in the slab); None when it cannot."""
    u = runs.u[r]
    # The image line in normalised coordinates, q = t v + s u (v the normal of u), and in
    # pixels, a + s b.
    foot = runs.t_line[r] * np.array([-u[1], u[0]])
    a = K[:2, :2] @ foot + K[:2, 2]
    b = K[:2, :2] @ u
    s_min, s_max = -np.inf, np.inf
    for axis, size in enumerate(image_size):
        if abs(b[axis]) < 1e-12:
            if not -0.5 <= a[axis] <= size - 0.5:
                return None
            continue
        ends = sorted(((-0.5 - a[axis]) / b[axis], (size - 0.5 - a[axis]) / b[axis]))
        s_min, s_max = max(s_min, ends[0]), min(s_max, ends[1])
    # The edge itself, less a rounding's worth, is in the image.
    s_min, s_max = s_min + 1e-9, s_max - 1e-9
    lo = max(runs.s_lo[r] - runs.margin_lo[r], s_min)
    hi = min(runs.s_hi[r] + runs.margin_hi[r], s_max)
    if (
        runs.s_lo[r] - lo < EDGE_MARGIN_FRACTION * runs.margin_lo[r]
        or hi - runs.s_hi[r] < EDGE_MARGIN_FRACTION * runs.margin_hi[r]
    ):
        return None
    return [float(v) for v in a + lo * b], [float(v) for v in a + hi * b]


@dataclass
class Candidates:
    """The model's candidate grasps on one scan, with their terms (all but `reach`, which comes
    with the plans): what `suggest_grasps` ranks and plans. They depend on the scan's cloud
    and the settings only, so a console computes them once per scan (`find_candidates`)."""

    obj: _Objects | None
    runs: _Runs | None
    sel: npt.NDArray[np.intp]  # the runs the model finds feasible
    terms: dict[str, Array]  # each term over `sel`
    pool: npt.NDArray[np.intp]  # indices into `sel`: the antipodal candidates
    reason: str | None  # why there are none
    nearest_m: Array | None = None  # over `sel`: the fingers' way down to the nearest other point
    tips_m: Array | None = None  # over `sel`: the fingertips' height over the floor at G


def find_candidates(
    prepared: PreparedCloud,
    *,
    kinematics: RobotKinematics,
    grasp: GraspConfig,
    approach: ApproachSettings,
) -> Candidates:
    """The model's candidate grasps on a scan (stage 1 of `suggest_grasps`), with their terms.

    Args:
        prepared: the scan's cloud and WMC0 (`PreparedCloud.of`, at `grasp.floor_percentile`).
        kinematics: the robot's kinematics (its jaw's opening).
        grasp, approach: the planner's settings (`[grasp]`, `[execution]`).
    """
    empty = np.zeros(0, np.intp)

    def none(reason: str) -> Candidates:
        return Candidates(None, None, empty, {}, empty, reason)

    slab_m = grasp.slab_width_m
    if -float(prepared.T_world_camera[2, 2]) < 0.5:
        return none("the scan camera does not look down: no grasp from above")
    obj = _objects(prepared, grasp)
    if obj is None:
        return none(
            "nothing stands out of the floor: no scanned surface is more than "
            f"{100 * OBJECT_MIN_HEIGHT_M:.0f} cm over it"
        )
    max_open = grasp.max_opening_m
    runs = _runs(obj, prepared, grasp, slab_m, max_open)
    sel = np.flatnonzero(runs.valid)
    if len(sel) == 0:
        rules = np.bincount(runs.why_not, minlength=len(_RULES))
        main = int(np.argmax(rules[1:])) + 1
        return none(
            f"nothing on the scan fits the jaw: of {len(runs.valid)} cuts across the objects, "
            f"most are {_RULES[main]}"
        )
    o_max = kinematics.jaw_opening_m(kinematics.robot.jaw.open)
    opening = np.minimum(runs.width[sel] + approach.jaw_margin_m, o_max)
    nearest = _nearest_to_fingers(obj, runs, sel, opening, slab_m, grasp, approach)
    T = prepared.T_world_camera
    tip_z = (runs.g[sel] + np.array([0.0, 0.0, grasp.fingertip_reach_m])) @ T[2, :3] + T[2, 3]
    # The fingertips' height over the floor under the jaw, as the planner measures it.
    tip_floor_m = tip_z - floor_under_jaw(
        prepared.floor,
        runs.g[sel] @ T[:2, :3].T + T[:2, 3],
        runs.u[sel] @ T[:2, :2].T,
        grasp.max_opening_m,
    )
    dw, dz = _shifted(runs, sel)
    terms: dict[str, Array] = {
        "antipodal": _contact_terms(obj, runs, sel),
        "fit": jaw_fit(runs.width[sel], runs.side[sel], opening, max_open),
        "clearance": approach_clearance(nearest, tip_floor_m, approach.link_clearance_m),
        "reach": np.ones(len(sel)),
        "robust": landing_robustness(dw, dz, 0.5 * opening - runs.side[sel] - LANDING_ERROR_M),
        "bulk": bulk_proximity(obj.bulk_distance(runs.g[sel, :2])),
        "prominence": obj.prominence(runs.g[sel, :2]),
    }
    # The antipodal pool: contacts that grip, nothing in the fingers' way.
    pool = np.flatnonzero((terms["antipodal"] > 0.0) & (nearest > approach.link_clearance_m))
    reason = (
        None
        if len(pool)
        else f"no antipodal grasp on the scan: of {len(sel)} cuts that fit the jaw, none has "
        "two contacts facing the closing line with a clear way down for the fingers"
    )
    return Candidates(obj, runs, sel, terms, pool, reason, nearest, tip_floor_m)


def suggest_grasps(
    prepared: PreparedCloud,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    vehicle_seed: Sequence[float],
    *,
    k: int,
    ik: VehicleArmIK,
    kinematics: RobotKinematics,
    grasp: GraspConfig,
    approach: ApproachSettings,
    weights: Mapping[str, float] | None = None,
    shuffle: np.random.Generator | None = None,
    candidates: Candidates | None = None,
) -> Suggestions:
    """Up to `k` grasps on a scan, best first, each one that `plan_grasp_motion` plans.

    Args:
        prepared: the scan's cloud and WMC0 (`PreparedCloud.of`, at `grasp.floor_percentile`).
        K: (3, 3) camera matrix of the scan's 2D view; image_size: its (width, height) [px].
        vehicle_seed: the vehicle's pose now (x, y, z [m], yaw [rad]), the IK's seed (as for
            `POST /api/grasps`).
        k: how many, 1..`MAX_SUGGESTIONS`.
        ik, kinematics: the robot's solver and kinematics (scratch data: one per thread).
        grasp, approach: the planner's settings (`[grasp]`, `[execution]`).
        weights: the ranking terms' weights (default `WEIGHTS`; a term left out weighs 0).
        shuffle: a generator to take the feasible candidates in a random order instead of by
            score (the benchmark's baseline: a random antipodal pair of the same candidates).
        candidates: `find_candidates` of this very cloud and these settings, if already made.

    Returns:
        Suggestions; an empty list with the reason when nothing on the scan is graspable.

    Raises:
        InvalidInputError: k out of range, bad weights, K or image_size malformed.
    """
    if not (isinstance(k, int) and 1 <= k <= MAX_SUGGESTIONS):
        raise InvalidInputError(f"k must be an integer in 1..{MAX_SUGGESTIONS}, got {k!r}")
    w = _weights(weights)
    Km = checked_camera_matrix(K)
    slab_m = grasp.slab_width_m
    max_open = grasp.max_opening_m
    T = prepared.T_world_camera
    found = candidates or find_candidates(
        prepared, kinematics=kinematics, grasp=grasp, approach=approach
    )
    if found.obj is None or found.runs is None or len(found.pool) == 0:
        return Suggestions([], found.reason, 0, 0)
    obj, runs, sel, idx = found.obj, found.runs, found.sel, found.pool
    terms = {t: v.copy() for t, v in found.terms.items()}
    n_plans = 2 * k + EXTRA_PLANS
    limits = {name: kinematics.joint_limits(name) for name in kinematics.robot.arm_joints}
    # Best first by the model (its `reach` is 1: the IK's joint margins come with the plans),
    # or at random for the baseline.
    if shuffle is None:
        order = idx[np.argsort(-_score({t: v[idx] for t, v in terms.items()}, w), kind="stable")]
    else:
        order = shuffle.permutation(idx)
    fingers = _Fingers(kinematics, grasp, approach)
    # A candidate without any prominence is not offered at all (the ranking's gate, not the
    # baseline's): a stone or a ripple crest beside the object the vehicle hovers over, once
    # the object's own candidates fail, would otherwise top the list however it grips.
    gated = shuffle is None and w.get("prominence", 0.0) > 0.0
    skipped = {
        BESIDE: 0,
        "their clicks fall outside the image": 0,
        "the fingers would come down on another surface": 0,
    }
    accepted: list[Suggestion] = []
    refusals: dict[str, int] = {}
    plans = 0
    tried: list[int] = []
    for i in order:
        if plans >= n_plans or len(accepted) >= (k if shuffle is None else 1):
            break
        r = int(sel[i])
        # One plan per grasp: the model's near-duplicates of one tried already are skipped.
        if tried and _near(runs, r, np.asarray(tried)):
            continue
        if gated and terms["prominence"][i] <= 0.0:
            skipped[BESIDE] += 1
            continue
        clicks = _clicks(runs, r, Km, image_size)
        if clicks is None:
            skipped["their clicks fall outside the image"] += 1
            continue
        if not fingers.clear(obj, runs, r):
            skipped["the fingers would come down on another surface"] += 1
            continue
        p1, p2 = clicks
        tried.append(r)
        plans += 1
        try:
            planned = plan_grasp_motion(
                prepared.points_world,
                T,
                Km,
                image_size,
                p1,
                p2,
                slab_m,
                vehicle_seed,
                ik=ik,
                kinematics=kinematics,
                grasp=grasp,
                approach=approach,
                prepared=prepared,
            )
        except SeagraspError as exc:
            # Counted by what was refused, not by its figures.
            reason = re.split(r"[\d(:;]", exc.message)[0].strip(" ,")
            refusals[reason] = refusals.get(reason, 0) + 1
            continue
        if planned.ik.flipped:
            # The IK turned G by pi (the jaw is symmetric): the same clicks swapped give that G
            # directly, so the plan of the suggestion is the one the route makes of them.
            p1, p2 = p2, p1
        final = _final_terms(planned, terms, int(i), prepared, grasp, kinematics, limits, obj)
        score = float(_score(final, w))
        G = GraspPose.from_matrix(planned.T_world_grasp)
        if any(_same(G, s.grasp) for s in accepted):
            continue
        cos_limit = math.cos(math.radians(ANTIPODAL_LIMIT_DEG))
        facts = {
            "contact_deg": math.degrees(
                math.acos(min(1.0, cos_limit + (1.0 - cos_limit) * final["antipodal"]))
            ),
            "width_m": planned.plan.width_m,
            "spare_m": max(0.0, max_open - planned.plan.width_m),
            "bulk_m": float(obj.bulk_distance(planned.plan.T_camera_grasp[None, :2, 3])[0]),
            "tips_m": planned.plan.fingertip_clearance_m,
            "nearest_m": float(found.nearest_m[i]) if found.nearest_m is not None else np.inf,
        }
        accepted.append(
            Suggestion(
                p1_uv=(p1[0], p1[1]),
                p2_uv=(p2[0], p2[1]),
                slab_width_m=slab_m,
                object_width_m=planned.plan.width_m,
                score=score,
                terms={t: float(v) for t, v in final.items()},
                why=_why(final, facts, w),
                grasp=G,
                planned=planned,
            )
        )
    if shuffle is None:
        accepted.sort(key=lambda s: -s.score)
    reason = None
    if not accepted:
        said = ", ".join(f"{n} {why}" for why, n in sorted(refusals.items(), key=lambda x: -x[1]))
        parts = [f"{plans} planned and refused ({said})"] if plans else []
        parts += [f"{n} not planned: {why}" for why, n in skipped.items() if n]
        reason = (
            f"no candidate grasp plans: of the {len(idx)} candidates, " + "; ".join(parts)
            if parts
            else f"no candidate grasp plans: of the {len(idx)} candidates, none was distinct"
        )
        if gated and skipped[BESIDE]:
            reason += main_object_story(found)
    return Suggestions(accepted[:k], reason, len(idx), plans, refusals)


def main_object_story(found: Candidates) -> str:
    """Why the scan's main object (its most prominent patch, `prominence`) has no candidate in
    the antipodal pool, for a reason that tells the operator what to do: its cuts counted by
    the rule each failed (`_RULES`), and those that fit the jaw but grip badly or have no
    clear way down. "" when it has a candidate (its failures are the planner's, said apart).
    When more of its cuts were seen too thinly, or had their far side in shadow, than fit the
    jaw, the story asks for another scan of the object, marked and from more sides."""
    obj, runs = found.obj, found.runs
    if obj is None or runs is None or not len(obj.patch_prominence):
        return ""
    top = int(np.argmax(obj.patch_prominence))
    on = obj.patch_under(runs.g[:, :2]) == top
    if np.isin(found.sel[found.pool], np.flatnonzero(on)).any():
        return ""
    if not on.any():
        return "; the scan's main object itself has no cut the jaw could close across"
    counts = np.bincount(runs.why_not[on], minlength=len(_RULES))
    said = [
        f"{counts[i]} {_RULES[i]}" for i in np.argsort(-counts[1:], kind="stable") + 1 if counts[i]
    ]
    if counts[0]:
        said.append(f"{counts[0]} without two facing contacts and a clear way down for the fingers")
    story = f"; the scan's main object itself has none: of its {int(on.sum())} cuts, " + ", ".join(
        said
    )
    # The cuts the scan left open outnumber those that fit the jaw: more of it must be seen.
    if counts[1] + counts[4] > counts[0]:
        story += ": " + ASKS_RESCAN
    return story


class _Fingers:
    """The planner's approach check on the model's G, for the fingers: the points the check
    samples on them (`planning.link_points`), in the hand frame H, moved down the approach
    (from `pregrasp_offset_m` above G) in G's frame; blocked where an object point outside the
    run's slab is within `link_clearance_m` of one, in both ways round of the symmetric jaw
    (the IK picks one). Cheaper than a plan, it is asked before each."""

    def __init__(
        self, kinematics: RobotKinematics, grasp: GraspConfig, approach: ApproachSettings
    ) -> None:
        self.kinematics, self.grasp, self.approach = kinematics, grasp, approach
        self._by_jaw: dict[float, Array] = {}

    def _points_hand(self, jaw: float) -> Array:
        """(K, 3) the fingers' sample points in H [m] at jaw value `jaw`."""
        if jaw not in self._by_jaw:
            kin = self.kinematics
            arm = dict(kin.robot.postures.equilibrium)
            pts, names = link_points(kin, (0.0, 0.0, 0.0, 0.0), arm, jaw)
            T = kin.frame_poses(
                kin.configuration((0.0, 0.0, 0.0, 0.0), {**arm, kin.robot.jaw_joint: jaw})
            )[HAND_FRAME]
            fingers = np.array([n != "forearm" for n in names])
            self._by_jaw[jaw] = (pts[fingers] - T[:3, 3]) @ T[:3, :3]
        return self._by_jaw[jaw]

    def clear(self, obj: _Objects, runs: _Runs, r: int) -> bool:
        """Whether the fingers come down clear of the object points outside run `r`'s slab."""
        jaw = jaw_opening_for(runs.width[r], self.approach.jaw_margin_m, self.kinematics)
        hand = self._points_hand(jaw)
        steps = np.linspace(1.0, 0.0, self.approach.approach_steps + 1)
        y = np.array([runs.u[r, 0], runs.u[r, 1], 0.0])
        x = np.cross(y, [0.0, 0.0, 1.0])
        for sign in (1.0, -1.0):
            R = np.column_stack((sign * x, sign * y, [0.0, 0.0, 1.0]))
            at = hand @ R.T + runs.g[r]
            pts = (
                at[None, :, :]
                - steps[:, None, None] * np.array([0.0, 0.0, self.approach.pregrasp_offset_m])
            ).reshape(-1, 3)
            near = obj.tree.query_ball_point(pts, self.approach.link_clearance_m)
            hit = np.unique(np.concatenate([np.asarray(n, np.intp) for n in near]))
            if len(hit):
                q = obj.p[hit]
                s = (q[:, :2] / q[:, 2:]) @ runs.u[r]
                in_slab = (
                    (np.abs(q @ runs.normal[r]) <= 0.5 * self.grasp.slab_width_m)
                    & (s >= runs.s_lo[r] - runs.margin_lo[r])
                    & (s <= runs.s_hi[r] + runs.margin_hi[r])
                )
                if not in_slab.all():
                    continue
            return True
        return False


def _near(runs: _Runs, r: int, others: npt.NDArray[np.intp]) -> bool:
    """Run `r`'s model G is within `DISTINCT_M` and `DISTINCT_DEG` of one of `others`'."""
    d = np.linalg.norm(runs.g[others] - runs.g[r], axis=1)
    cos = np.abs(runs.u[others] @ runs.u[r])
    return bool(np.any((d < DISTINCT_M) & (cos >= math.cos(math.radians(DISTINCT_DEG)) - 1e-9)))


def _same(a: GraspPose, b: GraspPose) -> bool:
    """Two grasps within `DISTINCT_M` and `DISTINCT_DEG` of each other (Y up to sign)."""
    d = np.linalg.norm(np.subtract(a.position_m, b.position_m))
    ya, yb = a.as_matrix()[:3, 1], b.as_matrix()[:3, 1]
    angle = math.degrees(math.acos(min(1.0, abs(float(ya @ yb)))))
    return bool(d < DISTINCT_M and angle <= DISTINCT_DEG + 1e-6)


def _final_terms(
    planned: PlannedGrasp,
    terms: Mapping[str, Array],
    j: int,
    prepared: PreparedCloud,
    grasp: GraspConfig,
    kinematics: RobotKinematics,
    limits: Mapping[str, tuple[float, float]],
    obj: _Objects,
) -> dict[str, float]:
    """The terms again with what the plan found: its width and G (fit, bulk) and its IK
    (reach); the contacts, clearance and robustness stay the model's."""
    plan = planned.plan
    T_cg = plan.T_camera_grasp
    y = T_cg[:3, 1]
    p_cam = (plan.points_world - prepared.T_world_camera[:3, 3]) @ prepared.T_world_camera[:3, :3]
    reached = p_cam[p_cam[:, 2] <= T_cg[2, 3] + grasp.fingertip_reach_m]
    along = (reached - T_cg[:3, 3]) @ y
    side = float(np.abs(along).max()) if len(along) else 0.0
    opening = kinematics.jaw_opening_m(planned.jaw_open_rad)
    bulk_d = obj.bulk_distance(T_cg[None, :2, 3])
    return {
        "antipodal": float(terms["antipodal"][j]),
        "fit": float(
            jaw_fit(
                np.array([plan.width_m]), np.array([side]), np.array([opening]), grasp.max_opening_m
            )[0]
        ),
        "clearance": float(terms["clearance"][j]),
        "reach": reachability(planned.ik, limits),
        "robust": float(terms["robust"][j]),
        "bulk": float(bulk_proximity(bulk_d)[0]),
        "prominence": float(obj.prominence(T_cg[None, :2, 3])[0]),
    }

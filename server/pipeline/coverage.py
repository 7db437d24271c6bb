"""Which parts of a scan's box the laser lit, and where the vehicle should go to light the rest.

`coverage_map` divides a box of the scan's view (pinhole pixels of K, the first frame's
geometry) into square cells, `cell_px` from the box's corner, and calls each one:

- LIT: a point of the cloud (in cam0, the first frame's optical frame) projects into it;
- SHADOW: the stripe swept over the whole cell but left no point there: the surface seen
  through it was hidden from the laser (behind something from the emitter) or from the
  camera (behind something from the lens);
- UNSWEPT: the stripe never reached it, or only part of it (a cell the stripe's first or
  last line or the fan's edge cuts, without a point, may lack the stripe's reach).

Where the stripe reached is `swept_rows_px`: for each image row the first and last column the
stripe covered (the stripe of a forearm laser sweeping over a floor crosses the image from
one side to the other, so a row's swept part is one interval). `swept_rows` computes it from
the laser plane at the sweep joint's values over the range swept (the kinematics' CML) cut
with the floor plane: where the stripe lay on the floor, within the laser's fan. That is
where a point on the floor would have been lit; a surface standing over the floor is lit
near that column (the stripe on it is displaced along the row by its height), and every cell
with a point counts as lit whatever the floor says. A cell is `default_cell_px` (8 px at
640 px width, about 1 cm on the floor at 1 m) or, for a scan (`scan_coverage`), as wide as
the stripe's step between frames where that is more: an empty cell between two stripes is
no shadow.

The box is the operator's `roi_object` when there is one, else the box of the object: the
cells of the cloud's points more than `OBJECT_HEIGHT_M` above the floor
(`server.pipeline.floor_model.fit_floor`), the largest connected group, grown by the shadow
joined to it (the part of the object the laser missed has no points to be found by, and the
floor behind it is in its shadow), else the whole view. `box_source` says which
("roi_object", "object", "view").

`choose_viewpoint` proposes the next sweep's vehicle offset from the side of the object the
shadow lies on and the side the laser's light comes from (the emitter's position at the
sweep joint value whose plane passes through the object's centre). The candidates are the
yaws about the object's vertical axis (p = o - R(yaw) o: the object stays at its pixel) and a
grid of x, y and yaw, all within the config's `scan.max_vehicle_offset_m` (the robot's camera
is about 0.77 m ahead of the vehicle's origin: a yaw of 180 deg about an object under it
moves the origin about 1.54 m); the stripe must be able to reach the object, the object and
the shadow's centre must stay in view, and a viewpoint already taken (the object where it
was in the vehicle's frame, the vehicle as turned) is not proposed again. A candidate must
light the shadow's side: the cosine between the light's direction at the object and the
shadow side's outward normal (its direction from the object, tilted
`SHADOW_SIDE_ELEVATION_DEG` up) at least `MIN_LIGHT_COS`, and `MIN_LIGHT_GAIN` over the
start's. Of those, the one predicted to light the most of the shadow is taken: each shadow
cell's ray from the first camera where it passes under the object's points (a height map:
the object's unlit side) or meets the floor, lit when the candidate's laser and camera both
see it over the height map and it is in the candidate's view; within `LIT_TIE` of the most,
a yaw about the object (its box stays at its pixels) with the steepest light, else the least
move. Frames: the body frame at the scan's first frame (x forward, y left, z up, REP 103)
through `T_vehicle_camera` (the camera's optical frame in the body frame), the floor level
at `camera_range_m` along the optical axis.

`box_seen_from` gives the box the object would fill from another viewpoint (its points'
extent projected), for the next sweep's plan over it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from server.errors import InvalidInputError
from server.pipeline.floor_model import FloorModel, fit_floor
from server.pipeline.grasp import estimate_floor_z
from server.pipeline.reconstruction import in_laser_fan
from server.pipeline.sweep_plan import MIN_BOX_PX, VehicleOffset
from server.pipeline.transforms import checked_camera_matrix

if TYPE_CHECKING:
    from server.pipeline.kinematics import RobotKinematics
    from server.tasks.config import ScanConfig

__all__ = [
    "LIT",
    "SHADOW",
    "UNSWEPT",
    "CoverageMap",
    "box_seen_from",
    "LaterSweep",
    "ViewpointChoice",
    "later_sweeps_of",
    "choose_viewpoint",
    "coverage_map",
    "default_cell_px",
    "floor_plane_in_camera",
    "level_floor_in_camera",
    "plan_viewpoint",
    "shadow_cells_world",
    "scan_coverage",
    "stripe_step_px",
    "swept_rows",
]

Array = npt.NDArray[np.float64]

UNSWEPT, SHADOW, LIT = 0, 1, 2
_LETTERS = {LIT: "L", SHADOW: "S", UNSWEPT: "U"}
# Cell edge at 640 px image width [px] (scaled with the width): about 1 cm on the floor at
# the default 1 m camera range, wider than the stripe's step between frames.
CELL_PX_AT_640 = 8
# Points this far over the floor are the object's [m].
OBJECT_HEIGHT_M = 0.01
# The object box needs this many object points (fewer are specks on the floor).
MIN_OBJECT_POINTS = 20
# Sweep joint values the swept region and the light's origin are sampled at.
SWEEP_SAMPLES = 240
# The vehicle offset's yaw limit (the API's) [rad]; |x|, |y| within the config's
# `scan.max_vehicle_offset_m`.
MAX_YAW_RAD = math.pi
# The candidate offsets: x, y on this grid [m], yaws in these steps [deg].
GRID_STEP_M = 0.05
YAW_STEP_DEG = 15.0
# A viewpoint is one already taken when the object is this near where it was in the
# vehicle's frame and the vehicle this near as turned [m, deg].
SAME_OFFSET_M = 0.1
SAME_YAW_DEG = 30.0
# The light must fall on the shadow's side at least this steeply (cosine of its angle to
# the side's outward normal) and this much more steeply than it did, to be worth a sweep.
MIN_LIGHT_COS = 0.25
MIN_LIGHT_GAIN = 0.25
# The shadow's side faces out from the object and this much up [deg].
SHADOW_SIDE_ELEVATION_DEG = 45.0
# On the grid, scores this close to the best are as good; the smallest move of them is taken.
SCORE_TIE = 0.05
# A move's cost, for ties: metres plus this many metres per radian of yaw.
YAW_COST_M_PER_RAD = 0.25
# The grid of offsets has at least this many steps from the centre to each limit.
GRID_STEPS_PER_SIDE = 10
# The predicted lit fraction: of this many shadow cells at most, for this many of the
# candidates best by the light's angle; lit fractions this close to the best are as good.
MAX_SHADOW_SAMPLES = 200
MAX_SCORED_CANDIDATES = 240
LIT_TIE = 0.1
# Lines of sight over the object's height map: its cells [m], the samples along a line, the
# clearance over the top [m], and how near the point the object does not count [m] (the
# point is on the object's side, at the edge of its map).
HEIGHT_CELL_M = 0.01
SIGHT_SAMPLES = 30
# Candidates per batch of the lines of sight (memory).
SIGHT_BATCH = 40
HEIGHT_CLEARANCE_M = 0.003
OWN_SIDE_M = 0.015
# Samples along a shadow cell's ray from the camera to the floor.
HIT_SAMPLES = 200


@dataclass(frozen=True)
class CoverageMap:
    """Cells over `box` [x, y, w, h] (pinhole pixels of K in the scan's view), each
    `cell_px` square from the box's corner (the last row and column stop at the box's edge):
    `cells[r, c]` is LIT (2), SHADOW (1) or UNSWEPT (0) for the pixels u in
    x + c cell_px .. x + (c + 1) cell_px, v in y + r cell_px .. y + (r + 1) cell_px."""

    box: tuple[int, int, int, int]
    box_source: str
    cell_px: int
    cells: npt.NDArray[np.uint8]  # (rows, cols): LIT=2, SHADOW=1, UNSWEPT=0

    @property
    def rows(self) -> int:
        return int(self.cells.shape[0])

    @property
    def cols(self) -> int:
        return int(self.cells.shape[1])

    def fraction(self, kind: int) -> float:
        """The share of the box's cells of one kind (0 for an empty box)."""
        return float(np.mean(self.cells == kind)) if self.cells.size else 0.0

    def cell_centres_px(self) -> Array:
        """(rows, cols, 2) the cells' centres [u, v] [px] (the last ones' cut at the box)."""
        x, y, w, h = self.box
        u0, u1 = _cell_edges(x, w, self.cell_px)
        v0, v1 = _cell_edges(y, h, self.cell_px)
        u, v = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        uu, vv = np.meshgrid(u, v)
        return np.stack((uu, vv), axis=-1)

    def as_dict(self) -> dict[str, object]:
        """The body of `GET /api/scans/{id}/coverage`."""
        return {
            "box": [int(v) for v in self.box],
            "box_source": self.box_source,
            "cell_px": int(self.cell_px),
            "rows": self.rows,
            "cols": self.cols,
            "cells": ["".join(_LETTERS[int(k)] for k in row) for row in self.cells],
            "lit_fraction": self.fraction(LIT),
            "shadow_fraction": self.fraction(SHADOW),
            "unswept_fraction": self.fraction(UNSWEPT),
        }


def default_cell_px(image_width_px: int) -> int:
    """The cell edge for an image this wide [px]: `CELL_PX_AT_640` scaled, at least 2."""
    return max(2, int(round(CELL_PX_AT_640 * image_width_px / 640.0)))


# -- the floor in the camera frame -------------------------------------------------------------


def floor_plane_in_camera(floor: FloorModel, T_world_cam0: npt.ArrayLike) -> tuple[Array, float]:
    """The floor model's plane as (n, d) in cam0: n . X = d for X on it, n (3,) unit
    pointing up (away from the floor, toward the camera), d [m]."""
    T = np.asarray(T_world_cam0, dtype=np.float64)
    a, b, c = (float(v) for v in floor.plane)
    n_w = np.array([-a, -b, 1.0])
    scale = float(np.linalg.norm(n_w))
    n_w, d_w = n_w / scale, c / scale
    n_c = T[:3, :3].T @ n_w
    return n_c, float(d_w - n_w @ T[:3, 3])


def level_floor_in_camera(
    T_world_cam0: npt.ArrayLike, camera_range_m: float
) -> tuple[Array, float]:
    """A level floor (world z up) `camera_range_m` [m] along cam0's optical axis, as (n, d)."""
    T = np.asarray(T_world_cam0, dtype=np.float64)
    n_c = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    return n_c, float(n_c @ np.array([0.0, 0.0, camera_range_m]))


# -- where the stripe swept ---------------------------------------------------------------------


def _stripe_columns(
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    posture: Mapping[str, float],
    sweep_joint: str,
    values: Array,
    floor_cam0: tuple[npt.ArrayLike, float],
    fan_deg: float | None,
    T_cam0_camk: npt.ArrayLike | None = None,
) -> Array:
    """(S, H) the column [px] of the stripe on the floor on each image row at each of the
    sweep joint's `values`; NaN where it is off the image, behind the camera or out of the
    fan. With r(u) = K^-1 (u, v, 1) = a + u b, the floor n_f . X = d_f and the laser plane
    n_L . (X - P0) = 0: u = (c_L n_f.a - d_f n_L.a) / (d_f n_L.b - c_L n_f.b), c_L = n_L . P0.

    `T_cam0_camk`: a later sweep's camera at its first frame in cam0 (None: the first
    sweep's, the identity): its laser's planes are taken into cam0 and the stripe kept where
    that sweep's camera saw the floor too (inside its image, in front of it)."""
    Kc = checked_camera_matrix(K)
    T_k = None if T_cam0_camk is None else np.asarray(T_cam0_camk, dtype=np.float64)
    W, H = int(image_size[0]), int(image_size[1])
    n_f = np.asarray(floor_cam0[0], dtype=np.float64)
    d_f = float(floor_cam0[1])
    Ki = np.linalg.inv(Kc)
    v = np.arange(H, dtype=np.float64)  # the rows' pixel centres
    a = Ki @ np.stack((np.zeros(H), v, np.ones(H)))  # (3, H): r at u = 0
    b = Ki[:, 0]  # dr/du
    half_fan = None if fan_deg is None else math.radians(0.5 * fan_deg)
    out = np.full((len(values), H), np.nan)
    for i, value in enumerate(values):
        T = kinematics.T_camera_laser({**posture, sweep_joint: float(value)})
        if T_k is not None:
            T = T_k @ T
        n_l, p0 = T[:3, 0], T[:3, 3]
        c_l = float(n_l @ p0)
        den = d_f * float(n_l @ b) - c_l * float(n_f @ b)
        if abs(den) < 1e-12:
            continue
        u = (c_l * (n_f @ a) - d_f * (n_l @ a)) / den
        ok = np.isfinite(u) & (u >= 0.0) & (u <= W - 1)
        r = a + np.outer(b, u)  # (3, H)
        with np.errstate(divide="ignore", invalid="ignore"):
            X = (r * (d_f / (n_f @ r))).T  # (H, 3) the floor points on the stripe
        ok &= X[:, 2] > 0.0
        if half_fan is not None and ok.any():
            ok[ok] = in_laser_fan(X[ok], T, half_fan)
        if T_k is not None and ok.any():
            Xk = (X[ok] - T_k[:3, 3]) @ T_k[:3, :3]  # in the later sweep's camera
            with np.errstate(divide="ignore", invalid="ignore"):
                uk = (Xk @ Kc.T)[:, :2] / Xk[:, 2:3]
            seen_k = (Xk[:, 2] > 0.0) & (uk[:, 0] >= 0) & (uk[:, 0] <= W - 1)
            ok[ok] = seen_k & (uk[:, 1] >= 0) & (uk[:, 1] <= H - 1)
        out[i, ok] = u[ok]
    return out


def _sweep_values(sweep_from: float, sweep_to: float, samples: int) -> Array:
    if sweep_to == sweep_from:
        return np.array([sweep_from], dtype=np.float64)
    return np.linspace(sweep_from, sweep_to, max(2, samples))


def swept_rows(
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    posture: Mapping[str, float],
    sweep_joint: str,
    sweep_from: float,
    sweep_to: float,
    floor_cam0: tuple[npt.ArrayLike, float],
    *,
    fan_deg: float | None = None,
    samples: int = SWEEP_SAMPLES,
    T_cam0_camk: npt.ArrayLike | None = None,
) -> Array:
    """(H, 2) for each image row the first and last column [px] the stripe covered on the
    floor `floor_cam0` ((n, d) in cam0, `floor_plane_in_camera`) while the sweep joint went
    from `sweep_from` to `sweep_to` [rad or m] with the arm in `posture` (the other joints
    [rad]); NaN for a row it never crossed. `fan_deg`: the laser's fan (None: unbounded).
    The stripe is sampled at `samples` joint values; the vehicle's drift during the sweep is
    left out (a few pixels). `T_cam0_camk`: a later sweep's first camera in cam0 (4, 4)
    (None: the first sweep's): its stripe, where its own camera saw it, in the first view."""
    u = _stripe_columns(
        kinematics,
        K,
        image_size,
        posture,
        sweep_joint,
        _sweep_values(sweep_from, sweep_to, samples),
        floor_cam0,
        fan_deg,
        T_cam0_camk,
    )
    return _rows_of(u)


def _rows_of(u: Array) -> Array:
    """(H, 2) each row's first and last column of the (S, H) stripe columns `u`."""
    out = np.full((u.shape[1], 2), np.nan)
    seen = np.isfinite(u).any(axis=0)
    out[seen, 0] = np.nanmin(u[:, seen], axis=0)
    out[seen, 1] = np.nanmax(u[:, seen], axis=0)
    return out


def _step_of(u: Array, frames: int) -> float:
    """`stripe_step_px` of the (S, H) stripe columns `u` sampled evenly over the sweep."""
    if frames < 2 or len(u) < 2:
        return 0.0
    step = np.abs(np.diff(u, axis=0))
    step = step[np.isfinite(step)]
    if not len(step):
        return 0.0
    return float(np.percentile(step, 90.0)) * (len(u) - 1) / (frames - 1)


def stripe_step_px(
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    posture: Mapping[str, float],
    sweep_joint: str,
    sweep_from: float,
    sweep_to: float,
    floor_cam0: tuple[npt.ArrayLike, float],
    frames: int,
    *,
    fan_deg: float | None = None,
    samples: int = SWEEP_SAMPLES,
) -> float:
    """How far the stripe moves along a row between two of the sweep's `frames` [px] (the
    frames evenly spaced over the joint's range: a constant speed), the 90th percentile over
    the view; 0 for fewer than two frames or a stripe off the floor. Cells narrower than
    this would show the gaps between stripes as shadow."""
    if frames < 2 or sweep_to == sweep_from:
        return 0.0
    u = _stripe_columns(
        kinematics,
        K,
        image_size,
        posture,
        sweep_joint,
        _sweep_values(sweep_from, sweep_to, samples),
        floor_cam0,
        fan_deg,
    )
    return _step_of(u, frames)


# -- the map -----------------------------------------------------------------------------------


def _project(
    points_cam0: Array, K: Array, image_size: tuple[int, int]
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Pixels (N, 2) of the points and which are in front of the camera inside the image."""
    p = np.asarray(points_cam0, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p @ K.T)[:, :2] / z[:, None]
    W, H = image_size
    ok = np.isfinite(uv).all(axis=1) & (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0)
    ok &= (uv[:, 0] < W) & (uv[:, 1] < H)
    return uv, ok


def _cell_edges(start: int, length: int, cell_px: int) -> tuple[Array, Array]:
    """The cells' first and last+1 pixel along one axis of a box side from `start` [px]
    `length` long: `cell_px` each, the last one stopping at the box's edge."""
    n = max(1, math.ceil(length / cell_px))
    lo = start + np.arange(n, dtype=np.float64) * cell_px
    return lo, np.minimum(lo + cell_px, start + length)


def _classify(
    uv: Array,
    box: tuple[int, int, int, int],
    cell_px: int,
    swept: Sequence[Array] | None,
) -> npt.NDArray[np.uint8]:
    """Cells over `box` [px] from its corner: LIT where one of the pixels `uv` falls, else
    SHADOW where one sweep's stripe swept over the whole cell (every one of its pixels, row
    by row within the row's swept span; `swept`: one (H, 2) region per sweep), else UNSWEPT
    (all SHADOW without `swept`). A cell the stripe's first or last line, or the fan's edge,
    cuts is UNSWEPT without a point: what it lacks may be the stripe's reach, not a shadow."""
    x, y, w, h = box
    u0, u1 = _cell_edges(x, w, cell_px)
    v0, v1 = _cell_edges(y, h, cell_px)
    cells = np.full((len(v0), len(u0)), SHADOW if swept is None else UNSWEPT, np.uint8)
    for region in swept or ():
        # Per cell row, the columns every one of its pixel rows swept: [max lo, min hi].
        lo = np.full(len(v0), np.nan)
        hi = np.full(len(v0), np.nan)
        for i, (a, b) in enumerate(zip(v0.astype(np.intp), v1.astype(np.intp), strict=True)):
            span = region[a:b]
            if len(span) and np.isfinite(span).all():
                lo[i], hi[i] = span[:, 0].max(), span[:, 1].min()
        with np.errstate(invalid="ignore"):
            # Pixel u's centre is at u: the cell's pixels u0 .. u1 - 1.
            hit = (lo[:, None] <= u0[None, :]) & (hi[:, None] >= u1[None, :] - 1.0)
        cells[hit] = SHADOW
    inside = (uv[:, 0] >= x) & (uv[:, 0] < x + w) & (uv[:, 1] >= y) & (uv[:, 1] < y + h)
    c = np.floor((uv[inside, 0] - x) / cell_px).astype(np.intp)
    r = np.floor((uv[inside, 1] - y) / cell_px).astype(np.intp)
    cells[r, c] = LIT
    return cells


def _object_box(
    uv: Array,
    is_object: npt.NDArray[np.bool_],
    view_cells: npt.NDArray[np.uint8],
    cell_px: int,
    image_size: tuple[int, int],
) -> tuple[int, int, int, int] | None:
    """The box of the object's cells (the largest 8-connected group of cells holding object
    points), grown by the shadow cells joined to it (within the object's own size of it),
    one cell of margin; None without `MIN_OBJECT_POINTS` object points."""
    if int(is_object.sum()) < MIN_OBJECT_POINTS:
        return None
    rows, cols = view_cells.shape
    occ = np.zeros((rows, cols), np.int64)
    c = np.clip((uv[is_object, 0] // cell_px).astype(np.intp), 0, cols - 1)
    r = np.clip((uv[is_object, 1] // cell_px).astype(np.intp), 0, rows - 1)
    np.add.at(occ, (r, c), 1)
    eight = np.ones((3, 3), bool)
    labels, n = ndimage.label(occ > 0, structure=eight)
    if n == 0:
        return None
    counts = ndimage.sum(occ, labels, index=np.arange(1, n + 1))
    obj = labels == int(np.argmax(counts)) + 1
    rr, cc = np.nonzero(obj)
    r0, r1, c0, c1 = rr.min(), rr.max(), cc.min(), cc.max()
    # The shadow the object casts, and the part of it the laser missed, join its cells.
    shadow_labels, _ = ndimage.label(view_cells == SHADOW, structure=eight)
    touching = np.unique(shadow_labels[ndimage.binary_dilation(obj, structure=eight)])
    grown = obj | np.isin(shadow_labels, touching[touching > 0])
    h, w = r1 - r0 + 1, c1 - c0 + 1
    window = np.zeros_like(grown)
    window[max(0, r0 - h) : r1 + h + 1, max(0, c0 - w) : c1 + w + 1] = True
    rr, cc = np.nonzero(grown & window)
    r0, r1 = max(0, rr.min() - 1), min(rows - 1, rr.max() + 1)
    c0, c1 = max(0, cc.min() - 1), min(cols - 1, cc.max() + 1)
    W, H = image_size
    x, y = int(c0 * cell_px), int(r0 * cell_px)
    return x, y, min(W, int((c1 + 1) * cell_px)) - x, min(H, int((r1 + 1) * cell_px)) - y


def coverage_map(
    points_cam0: npt.ArrayLike,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    box: tuple[int, int, int, int] | Sequence[int] | None,
    *,
    swept_rows_px: npt.ArrayLike | Sequence[npt.ArrayLike] | None = None,
    floor: FloorModel | None = None,
    box_source: str = "roi_object",
    cell_px: int | None = None,
    T_world_cam0: npt.ArrayLike | None = None,
) -> CoverageMap:
    """The coverage of `box` [x, y, w, h] (pinhole px of K in the scan's view; None: the
    object's box, else the whole view) by the (N, 3) cloud `points_cam0` [m, cam0].

    `swept_rows_px`: (H, 2) each row's first and last swept column [px] (`swept_rows`;
    None: the whole view counts as swept, so nothing is UNSWEPT), or a sequence of them,
    one per sweep (a multi-sweep scan's, each mapped into the first view). `floor`: the floor in the
    world (`fit_floor`) that tells the object's points (over `OBJECT_HEIGHT_M`) for a box of
    None, the points taken to the world by `T_world_cam0` (identity: cam0 is the world).
    `box_source` names a given box; a box of None reports "object" or "view".
    `cell_px`: the cell edge [px] (default `default_cell_px`)."""
    Kc = checked_camera_matrix(K)
    W, H = int(image_size[0]), int(image_size[1])
    cell = int(cell_px) if cell_px is not None else default_cell_px(W)
    if cell < 1:
        raise InvalidInputError(f"cell_px must be at least 1, got {cell}")
    p = np.asarray(points_cam0, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    uv, ok = _project(p, Kc, (W, H))
    swept: list[Array] | None = None
    if swept_rows_px is not None:
        given = np.asarray(swept_rows_px, dtype=np.float64)
        swept = [given] if given.ndim == 2 else list(given)
        for region in swept:
            if region.shape != (H, 2):
                raise InvalidInputError(
                    f"swept_rows_px must have shape ({H}, 2) per sweep, got {region.shape}"
                )
    if box is None:
        box_source, found = "view", None
        if floor is not None and ok.any():
            T = np.eye(4) if T_world_cam0 is None else np.asarray(T_world_cam0, np.float64)
            world = p[ok] @ T[:3, :3].T + T[:3, 3]
            is_object = floor.over(world) > OBJECT_HEIGHT_M
            view = _classify(uv[ok], (0, 0, W, H), cell, swept)
            found = _object_box(uv[ok], is_object, view, cell, (W, H))
        if found is not None:
            box, box_source = found, "object"
        else:
            box = (0, 0, W, H)
    x, y, w, h = (int(v) for v in box)
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise InvalidInputError(f"box {[x, y, w, h]} must lie inside the {W}x{H} image")
    cells = _classify(uv[ok], (x, y, w, h), cell, swept)
    return CoverageMap((x, y, w, h), box_source, cell, cells)


def shadow_cells_world(
    coverage: CoverageMap,
    K: npt.ArrayLike,
    T_world_cam0: npt.ArrayLike,
    floor: FloorModel,
    *,
    lift_m: float = 0.002,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """The SHADOW cells as a triangle mesh on the floor (vertices (V, 3) [m, world], faces
    (F, 3)): each cell's corners' rays from cam0 cut with the floor's plane, `lift_m` over
    it (what is in shadow has no surface of its own to be drawn on)."""
    Kc = checked_camera_matrix(K)
    T = np.asarray(T_world_cam0, dtype=np.float64)
    n_c, d_c = floor_plane_in_camera(floor, T)
    rr, cc = np.nonzero(coverage.cells == SHADOW)
    if not len(rr):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    x, y, w, h = coverage.box
    s = coverage.cell_px
    u0 = x + cc * s
    v0 = y + rr * s
    u1 = np.minimum(u0 + s, x + w)
    v1 = np.minimum(v0 + s, y + h)
    corners = np.stack(
        (
            np.stack((u0, v0), -1),
            np.stack((u1, v0), -1),
            np.stack((u1, v1), -1),
            np.stack((u0, v1), -1),
        ),
        axis=1,
    ).reshape(-1, 2)
    rays = np.column_stack((corners, np.ones(len(corners)))) @ np.linalg.inv(Kc).T
    with np.errstate(divide="ignore", invalid="ignore"):
        X = rays * ((d_c + lift_m) / (rays @ n_c))[:, None]
    world = X @ T[:3, :3].T + T[:3, 3]
    base = np.arange(len(rr), dtype=np.uint32)[:, None] * 4
    faces = np.concatenate((base + [0, 1, 2], base + [0, 2, 3]), axis=0)
    keep = np.isfinite(world).all(axis=1).reshape(-1, 4).all(axis=1)
    faces = faces[np.concatenate((keep, keep))]
    return world.astype(np.float32), faces.astype(np.uint32)


# -- the next viewpoint -------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewpointChoice:
    """The next sweep's vehicle offset (None: no further sweep) and why, in words."""

    offset: VehicleOffset | None
    reason: str
    # The offset yaws the vehicle about the object's vertical axis: the box stays at its
    # pixels in the new view.
    keeps_box: bool = False


def _rot_z(yaw: npt.ArrayLike) -> Array:
    """(..., 2, 2) rotations of the plane by `yaw` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)


def _light_origin(
    X_cam: Array,
    planes: tuple[Array, Array, list[Array]],
    half_fan_rad: float | None,
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """For (M, 3) object centres in the camera frame [m], the laser's origin (M, 3) [cam]
    at the sampled sweep joint value whose plane passes through each (the stripe on it),
    and whether one does (a sign change of the point's distance to the plane within the
    joint's range, inside the fan)."""
    normals, origins, Ts = planes  # (S, 3), (S, 3), S transforms
    dist = X_cam @ normals.T - np.sum(normals * origins, axis=1)[None, :]  # (M, S)
    k = np.argmin(np.abs(dist), axis=1)
    crosses = (dist.min(axis=1) <= 0.0) & (dist.max(axis=1) >= 0.0)
    if half_fan_rad is not None:
        for j in np.unique(k[crosses]):
            sel = crosses & (k == j)
            crosses[sel] = in_laser_fan(X_cam[sel], Ts[j], half_fan_rad)
    return origins[k], crosses


def plan_viewpoint(
    points_cam0: npt.ArrayLike,
    coverage: CoverageMap,
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    camera_range_m: float,
    T_vehicle_camera: npt.ArrayLike,
    taken: Sequence[VehicleOffset],
    *,
    cfg: ScanConfig,
    image_size: tuple[int, int] | None = None,
    fan_deg: float | None = None,
    posture: Mapping[str, float] | None = None,
) -> ViewpointChoice:
    """`choose_viewpoint` with its reason also when it proposes nothing.

    `image_size`: (W, H) [px] (default from K's principal point); `fan_deg`: the laser's
    fan (None: unbounded); `posture`: the arm's joints during the sweep [rad] without the
    sweep joint (default the robot's scan posture). The sweep joint may take any value
    within its limits (the next sweep's range is planned over the box)."""
    Kc = checked_camera_matrix(K)
    if image_size is None:
        image_size = (int(round(2.0 * Kc[0, 2])), int(round(2.0 * Kc[1, 2])))
    W, H = image_size
    shadow = coverage.fraction(SHADOW)
    pct = f"{100.0 * shadow:.0f} %"
    if shadow < cfg.coverage_min_shadow:
        return ViewpointChoice(
            None,
            f"{pct} of the box in shadow (under {100.0 * cfg.coverage_min_shadow:.0f} %): "
            "another viewpoint would add little",
        )
    if not (math.isfinite(camera_range_m) and camera_range_m > 0.0):
        raise InvalidInputError(f"camera_range_m must be positive, got {camera_range_m}")
    limit_m = float(cfg.max_vehicle_offset_m)
    T_bc = np.asarray(T_vehicle_camera, dtype=np.float64)
    R_bc, t_bc = T_bc[:3, :3], T_bc[:3, 3]
    floor_z = float((t_bc + camera_range_m * R_bc[:, 2])[2])
    Ki = np.linalg.inv(Kc)

    def at_height(uv: Array, z_m: float) -> Array:
        """Body x, y (M, 2) of pixels' rays cut with the level plane z = z_m (body)."""
        d = (np.column_stack((uv, np.ones(len(uv)))) @ Ki.T) @ R_bc.T
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z_m - t_bc[2]) / d[:, 2]
        return np.asarray(t_bc[:2] + d[:, :2] * s[:, None], np.float64)

    # The object: the points over the floor that fall in the box, in the body frame.
    p = np.asarray(points_cam0, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    uv, ok = _project(p, Kc, (W, H))
    x, y, w, h = coverage.box
    ok &= (uv[:, 0] >= x) & (uv[:, 0] < x + w) & (uv[:, 1] >= y) & (uv[:, 1] < y + h)
    body = p[ok] @ R_bc.T + t_bc
    body = body[body[:, 2] > floor_z + OBJECT_HEIGHT_M]
    box_centre = np.array([[x + 0.5 * w, y + 0.5 * h]])
    corners_px = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], np.float64)
    if len(body) >= MIN_OBJECT_POINTS:
        top_z = float(np.percentile(body[:, 2], 98.0))
        mid_z = 0.5 * (floor_z + top_z)
        xy_lo, xy_hi = body[:, :2].min(axis=0), body[:, :2].max(axis=0)
        o_xy = 0.5 * (xy_lo + xy_hi)
        keep_xy = np.array([xy_lo, [xy_hi[0], xy_lo[1]], xy_hi, [xy_lo[0], xy_hi[1]]])
    else:
        mid_z = floor_z
        o_xy = at_height(box_centre, mid_z)[0]
        keep_xy = at_height(corners_px, mid_z)
    o = np.array([o_xy[0], o_xy[1], mid_z])
    centres = coverage.cell_centres_px()[coverage.cells == SHADOW]
    s_xy = at_height(centres, mid_z).mean(axis=0)
    d_s = s_xy - o_xy
    if not np.all(np.isfinite(d_s)) or float(np.linalg.norm(d_s)) < 0.01:
        return ViewpointChoice(
            None, f"{pct} of the box in shadow, all around the object: no one side to light"
        )
    # The shadow side's outward normal: its direction from the object tilted up by
    # `SHADOW_SIDE_ELEVATION_DEG` (what lies in the shadow is floor, facing up, and the
    # object's far side, facing out and, on a round object, up).
    elev = math.radians(SHADOW_SIDE_ELEVATION_DEG)
    n_s = np.array([*(math.cos(elev) * d_s / np.linalg.norm(d_s)), math.sin(elev)])

    # The laser's planes over the sweep joint's whole range (the next sweep is planned).
    robot = kinematics.robot
    joint = robot.sweep_joint
    arm = dict(robot.postures.scan if posture is None else posture)
    arm.pop(joint, None)
    lo, hi = kinematics.joint_limits(joint)
    Ts = [
        kinematics.T_camera_laser({**arm, joint: float(v)})
        for v in np.linspace(lo, hi, SWEEP_SAMPLES)
    ]
    planes = (np.array([T[:3, 0] for T in Ts]), np.array([T[:3, 3] for T in Ts]), Ts)
    half_fan = None if fan_deg is None else math.radians(0.5 * fan_deg)
    # What must stay in view: the object (its points' extent) and the shadow's centre.
    keep_b = np.column_stack((np.vstack((keep_xy, s_xy)), np.full(5, mid_z)))

    def evaluate(
        xs: Array, ys: Array, yaws: Array
    ) -> tuple[Array, npt.NDArray[np.bool_], Array, Array]:
        """Each candidate offset's score (the cosine of the light's angle to the shadow
        side's outward normal, in the start body frame), whether it is usable (within the
        limits, not taken, the stripe reaches the object, the object and the shadow's centre
        stay in view), and the laser's and the camera's origins (M, 3) in the start body
        frame [m]."""
        R = _rot_z(yaws)  # (M, 2, 2)
        p_xy = np.stack((xs, ys), -1)
        # The object's centre in each candidate's body frame, and the laser's origin when
        # the stripe is on it.
        o_new = np.einsum("mji,mj->mi", R, o_xy[None, :] - p_xy)
        X_cam = (np.column_stack((o_new, np.full(len(xs), mid_z))) - t_bc) @ R_bc
        L_cam, usable = _light_origin(X_cam, planes, half_fan)
        L_b = L_cam @ R_bc.T + t_bc
        light_new = L_b - np.column_stack((o_new, np.full(len(xs), mid_z)))
        light = np.column_stack((np.einsum("mij,mj->mi", R, light_new[:, :2]), light_new[:, 2]))
        score = (light @ n_s) / np.maximum(np.linalg.norm(light, axis=1), 1e-9)
        for corner in keep_b:
            c_new = np.einsum("mji,mj->mi", R, corner[None, :2] - p_xy)
            C = (np.column_stack((c_new, np.full(len(xs), corner[2]))) - t_bc) @ R_bc
            with np.errstate(divide="ignore", invalid="ignore"):
                u = Kc[0, 0] * C[:, 0] / C[:, 2] + Kc[0, 1] * C[:, 1] / C[:, 2] + Kc[0, 2]
                v = Kc[1, 1] * C[:, 1] / C[:, 2] + Kc[1, 2]
            usable &= (C[:, 2] > 0) & (u >= 0) & (u <= W) & (v >= 0) & (v <= H)
        limits = (np.abs(xs) <= limit_m + 1e-9) & (np.abs(ys) <= limit_m + 1e-9)
        usable &= limits & (np.abs(yaws) <= MAX_YAW_RAD + 1e-9)
        # The same viewpoint as one taken: as far turned, the object as far from where it
        # was in the vehicle's frame (yaws about the object a few degrees apart are one).
        for t in (VehicleOffset(), *taken):
            o_t = _rot_z(t.yaw_rad).T @ (o_xy - [t.x_m, t.y_m])
            same = (np.linalg.norm(o_new - o_t, axis=1) < SAME_OFFSET_M) & (
                np.abs(_wrap(yaws - t.yaw_rad)) < math.radians(SAME_YAW_DEG)
            )
            usable &= ~same
        light_at = np.column_stack((o_xy[None, :] + light[:, :2], L_b[:, 2]))
        cam_at = np.column_stack(
            (p_xy + np.einsum("mij,j->mi", R, t_bc[:2]), np.full(len(xs), t_bc[2]))
        )
        return score, usable, light_at, cam_at

    # How steeply the light falls on the shadow's side from the start (not a candidate).
    light0 = float(evaluate(np.zeros(1), np.zeros(1), np.zeros(1))[0][0])
    # The light's side now, for the words.
    L0_cam, _ = _light_origin(((o - t_bc) @ R_bc)[None, :], planes, half_fan)
    d_l = (L0_cam[0] @ R_bc.T + t_bc)[:2] - o_xy
    behind = float(np.dot(d_s, -d_l)) > math.cos(math.radians(45.0)) * float(
        np.linalg.norm(d_s) * np.linalg.norm(d_l)
    )
    where = (
        "behind the object from the laser" if behind else "on a side of the object the laser misses"
    )
    # What lies in the shadow, for the lit fraction a candidate would give: the shadow
    # cells' rays where they pass under the top of the object's points (its unlit side),
    # else on the floor.
    if len(centres) > MAX_SHADOW_SAMPLES:
        centres = centres[np.linspace(0, len(centres) - 1, MAX_SHADOW_SAMPLES).astype(np.intp)]
    heights = _HeightMap(body if len(body) >= MIN_OBJECT_POINTS else np.empty((0, 3)))
    rays_b = (np.column_stack((centres, np.ones(len(centres)))) @ Ki.T) @ R_bc.T
    shadow_b = heights.first_hit(t_bc, rays_b, floor_z + OBJECT_HEIGHT_M)

    def lit_fraction(xs: Array, ys: Array, yaws: Array, light_at: Array, cam_at: Array) -> Array:
        """The share of the shadow's points (`shadow_b`) each candidate would light and see:
        its laser's and its camera's lines of sight to the point clear of the object's
        height map (outside `OWN_SIDE_M` of the point), the point in the candidate's image."""
        R = _rot_z(yaws)
        rel = shadow_b[None, :, :2] - np.stack((xs, ys), -1)[:, None, :]  # (M, P, 2)
        local = np.einsum("mji,mpj->mpi", R, rel)
        C = (
            np.concatenate(
                (local, np.broadcast_to(shadow_b[None, :, 2:], local.shape[:2] + (1,))), -1
            )
            - t_bc
        ) @ R_bc
        with np.errstate(divide="ignore", invalid="ignore"):
            u = Kc[0, 0] * C[..., 0] / C[..., 2] + Kc[0, 1] * C[..., 1] / C[..., 2] + Kc[0, 2]
            v = Kc[1, 1] * C[..., 1] / C[..., 2] + Kc[1, 2]
        seen = (C[..., 2] > 0) & (u >= 0) & (u <= W) & (v >= 0) & (v <= H)
        for k in range(0, len(xs), SIGHT_BATCH):
            b = slice(k, k + SIGHT_BATCH)
            seen[b] &= heights.clear(shadow_b, light_at[b]) & heights.clear(shadow_b, cam_at[b])
        return np.asarray(seen.mean(axis=1), np.float64)

    # The candidates: the yaws about the object's vertical axis (the object stays at its
    # pixel), then a grid of x, y and yaw within the limits.
    psi_star = math.atan2(d_s[1], d_s[0]) - math.atan2(d_l[1], d_l[0])
    yaws = np.concatenate(
        (
            np.radians(np.arange(-180.0 + YAW_STEP_DEG, 180.0 + 1e-9, YAW_STEP_DEG)),
            [float(_wrap(psi_star))],
        )
    )
    yaws = yaws[np.unique(np.round(yaws, 6), return_index=True)[1]]
    R = _rot_z(yaws)
    p_yaw = o_xy[None, :] - np.einsum("mij,j->mi", R, o_xy)
    step_m = max(GRID_STEP_M, limit_m / GRID_STEPS_PER_SIDE)
    steps = np.arange(-limit_m, limit_m + 1e-9, step_m)
    grid_yaws = np.radians(np.arange(-180.0 + YAW_STEP_DEG, 180.0 + 1e-9, YAW_STEP_DEG))
    gx, gy, gyaw = (a.ravel() for a in np.meshgrid(steps, steps, grid_yaws, indexing="ij"))
    xs = np.concatenate((p_yaw[:, 0], gx))
    ys = np.concatenate((p_yaw[:, 1], gy))
    all_yaws = np.concatenate((yaws, gyaw))
    about_object = np.arange(len(xs)) < len(yaws)
    score, usable, light_at, cam_at = evaluate(xs, ys, all_yaws)
    good = usable & (score >= MIN_LIGHT_COS) & (score >= light0 + MIN_LIGHT_GAIN)
    if good.any():
        # Of the best by the light's angle, those that would light about the most of the
        # shadow (within `LIT_TIE`: the prediction is coarse); of them a yaw about the
        # object (its box stays at its pixels) whose light falls most squarely on the
        # shadow's side, else, of the offsets within `SCORE_TIE` of the best light, the
        # least move.
        idx = np.flatnonzero(good)
        idx = idx[np.argsort(-score[idx], kind="stable")[:MAX_SCORED_CANDIDATES]]
        lit = lit_fraction(xs[idx], ys[idx], all_yaws[idx], light_at[idx], cam_at[idx])
        near = lit >= float(lit.max()) - LIT_TIE
        if (near & about_object[idx]).any():
            sel = np.flatnonzero(near & about_object[idx])
            j = int(sel[np.argmax(score[idx[sel]])])
        else:
            sel = np.flatnonzero(near)
            sel = sel[score[idx[sel]] >= float(score[idx[sel]].max()) - SCORE_TIE]
            cost = np.hypot(xs[idx[sel]], ys[idx[sel]]) + YAW_COST_M_PER_RAD * np.abs(
                all_yaws[idx[sel]]
            )
            j = int(sel[np.argmin(cost)])
        i = int(idx[j])
        lit_i = float(lit[j])
        off = _offset(xs[i], ys[i], all_yaws[i])
        if about_object[i]:
            move = f"yawed {math.degrees(off.yaw_rad):.0f} deg about the object"
        else:
            move = (
                f"moved x {off.x_m:+.2f} m, y {off.y_m:+.2f} m and yawed "
                f"{math.degrees(off.yaw_rad):+.0f} deg"
            )
        return ViewpointChoice(
            off,
            f"{pct} of the box in shadow, {where}: {move} so the laser comes from that side "
            f"(about {100.0 * lit_i:.0f} % of the shadow in its light and in view)",
            keeps_box=bool(about_object[i]),
        )
    return ViewpointChoice(
        None,
        f"{pct} of the box in shadow, {where}: no vehicle offset within "
        f"{limit_m:g} m (not taken yet) lights that side with the box in view",
    )


class _HeightMap:
    """The object's top over the start body frame's x, y: the highest of its points per
    `HEIGHT_CELL_M` cell, grown by one cell (gaps between stripes), for lines of sight."""

    def __init__(self, body_points: Array) -> None:
        self.empty = len(body_points) == 0
        if self.empty:
            return
        c = HEIGHT_CELL_M
        self.lo = body_points[:, :2].min(axis=0) - 2 * c
        idx = np.floor((body_points[:, :2] - self.lo) / c).astype(np.intp)
        shape = tuple(int(v) for v in idx.max(axis=0) + 3)
        top = np.full(shape, -np.inf)
        np.maximum.at(top, (idx[:, 0], idx[:, 1]), body_points[:, 2])
        self.top = ndimage.maximum_filter(top, size=3, mode="constant", cval=-np.inf)

    def first_hit(self, origin: Array, rays: Array, floor_z: float) -> Array:
        """(P, 3) where rays (P, 3) from `origin` (3,) [m, body], going down, first pass
        under the map's top (the last sample over it: on the object's side), else where
        they reach the level `floor_z` [m]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            s_floor = (floor_z - origin[2]) / rays[:, 2]
        floor = origin[None, :] + rays * s_floor[:, None]
        if self.empty or not len(rays):
            return np.asarray(floor, np.float64)
        t = np.linspace(0.0, 1.0, HIT_SAMPLES + 1)
        X = origin[None, None, :] + (t[None, :, None] * s_floor[:, None, None]) * rays[:, None, :]
        under = X[..., 2] < self._top(X) - HEIGHT_CLEARANCE_M  # (P, T)
        hit = under.any(axis=1)
        k = np.maximum(np.argmax(under, axis=1) - 1, 0)
        out = floor.copy()
        out[hit] = X[np.flatnonzero(hit), k[hit]]
        return np.asarray(out, np.float64)

    def _top(self, X: Array) -> Array:
        """The map's top [m] under the points X (..., 3) (-inf off the map)."""
        idx = np.floor((X[..., :2] - self.lo) / HEIGHT_CELL_M).astype(np.intp)
        inside = (idx >= 0).all(-1) & (idx[..., 0] < self.top.shape[0])
        inside &= idx[..., 1] < self.top.shape[1]
        top = np.full(X.shape[:-1], -np.inf)
        top[inside] = self.top[idx[inside][:, 0], idx[inside][:, 1]]
        return top

    def clear(self, points: Array, origins: Array) -> npt.NDArray[np.bool_]:
        """(M, P): whether the segment from each point (P, 3) to each origin (M, 3) [m, body]
        passes over the map's top (by `HEIGHT_CLEARANCE_M`) wherever it is more than
        `OWN_SIDE_M` from the point across the floor."""
        M, P = len(origins), len(points)
        if self.empty or M == 0 or P == 0:
            return np.ones((M, P), dtype=bool)
        t = np.linspace(0.0, 1.0, SIGHT_SAMPLES + 1)[1:]
        d = origins[:, None, :] - points[None, :, :]  # (M, P, 3)
        X = points[None, :, None, :] + t[None, None, :, None] * d[:, :, None, :]  # (M, P, T, 3)
        away = np.linalg.norm(X[..., :2] - points[None, :, None, :2], axis=-1) > OWN_SIDE_M
        blocked = away & (X[..., 2] < self._top(X) - HEIGHT_CLEARANCE_M)
        return np.asarray(~blocked.any(axis=-1))


def box_seen_from(
    points_cam0: npt.ArrayLike,
    box: Sequence[int],
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    camera_range_m: float,
    T_vehicle_camera: npt.ArrayLike,
    offset: VehicleOffset,
) -> tuple[int, int, int, int] | None:
    """The box [x, y, w, h] [px] the object in `box` (the first view's) would fill in the view
    from the vehicle at `offset`: the extent of the cloud's points (N, 3) [m, cam0] in the
    box over the floor (level, `camera_range_m` [m] along the first camera's axis), from
    the floor to their top, in the start's body frame, projected through the camera at the
    offset (`T_vehicle_camera`: the camera's optical frame in the body frame), clipped to
    the image. None with fewer than `MIN_OBJECT_POINTS` such points or a box under 16 px a
    side in view."""
    Kc = checked_camera_matrix(K)
    W, H = int(image_size[0]), int(image_size[1])
    T_bc = np.asarray(T_vehicle_camera, dtype=np.float64)
    R_bc, t_bc = T_bc[:3, :3], T_bc[:3, 3]
    floor_z = float((t_bc + camera_range_m * R_bc[:, 2])[2])
    p = np.asarray(points_cam0, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    uv, ok = _project(p, Kc, (W, H))
    x, y, w, h = (int(v) for v in box)
    ok &= (uv[:, 0] >= x) & (uv[:, 0] < x + w) & (uv[:, 1] >= y) & (uv[:, 1] < y + h)
    body = p[ok] @ R_bc.T + t_bc
    body = body[body[:, 2] > floor_z + OBJECT_HEIGHT_M]
    if len(body) < MIN_OBJECT_POINTS:
        return None
    lo, hi = body.min(axis=0), body.max(axis=0)
    corners = np.array(
        [[cx, cy, cz] for cx in (lo[0], hi[0]) for cy in (lo[1], hi[1]) for cz in (floor_z, hi[2])]
    )
    R = _rot_z(offset.yaw_rad)
    local = (corners[:, :2] - [offset.x_m, offset.y_m]) @ R  # R^T (c - p), row-wise
    C = (np.column_stack((local, corners[:, 2])) - t_bc) @ R_bc
    if not (C[:, 2] > 0).all():
        return None
    q = (C @ Kc.T)[:, :2] / C[:, 2:3]
    u0, v0 = max(0, int(np.floor(q[:, 0].min()))), max(0, int(np.floor(q[:, 1].min())))
    u1, v1 = min(W, int(np.ceil(q[:, 0].max()))), min(H, int(np.ceil(q[:, 1].max())))
    if u1 - u0 < MIN_BOX_PX or v1 - v0 < MIN_BOX_PX:
        return None
    return u0, v0, u1 - u0, v1 - v0


def _offset(x_m: float, y_m: float, yaw_rad: float) -> VehicleOffset:
    """An offset rounded to 0.1 mm and 1 microradian (the grid's sums leave 1e-16 m), its
    yaw within +/-pi (the API's limit, which pi rounded up would pass)."""
    yaw = min(max(round(float(yaw_rad), 6), -math.pi), math.pi)
    return VehicleOffset(round(float(x_m), 4) + 0.0, round(float(y_m), 4) + 0.0, yaw + 0.0)


def _wrap(angle: npt.ArrayLike) -> Array:
    """Angles wrapped to (-pi, pi] [rad]."""
    a = np.asarray(angle, dtype=np.float64)
    return np.asarray(math.pi - np.mod(math.pi - a, 2.0 * math.pi), np.float64)


def choose_viewpoint(
    points_cam0: npt.ArrayLike,
    coverage: CoverageMap,
    kinematics: RobotKinematics,
    K: npt.ArrayLike,
    camera_range_m: float,
    T_vehicle_camera: npt.ArrayLike,
    taken: Sequence[VehicleOffset],
    *,
    cfg: ScanConfig,
    image_size: tuple[int, int] | None = None,
    fan_deg: float | None = None,
    posture: Mapping[str, float] | None = None,
) -> tuple[VehicleOffset, str] | None:
    """The next sweep's vehicle offset (from the pose at the scan's first frame, in that body
    frame) that lights the box's shadowed side, with its reason in words; None when the
    shadow left is under `cfg.coverage_min_shadow` or no offset would light it
    (`plan_viewpoint` gives the reason then). `points_cam0`: the cloud (N, 3) [m, cam0];
    `coverage`: its map; `camera_range_m`: the floor's range along the optical axis at the
    first frame [m]; `taken`: the offsets already swept from (the start's is implied)."""
    choice = plan_viewpoint(
        points_cam0,
        coverage,
        kinematics,
        K,
        camera_range_m,
        T_vehicle_camera,
        taken,
        cfg=cfg,
        image_size=image_size,
        fan_deg=fan_deg,
        posture=posture,
    )
    return None if choice.offset is None else (choice.offset, choice.reason)


# -- a scan's coverage ----------------------------------------------------------------------------

# The cloud needs this many points for its own floor (fewer: the camera's range, level).
MIN_FLOOR_POINTS = 200


@dataclass(frozen=True)
class LaterSweep:
    """A sweep after the first of a multi-sweep scan, for its swept region in the first
    view: its camera at its first frame in cam0 (the registration, (4, 4)), the sweep
    joint's values (from, reached) [rad or m] and its frames."""

    T_cam0_camk: npt.NDArray[np.float64]
    sweep_from: float
    sweep_to: float
    frames: int = 0


def later_sweeps_of(entries: Sequence[Mapping[str, object]]) -> list[LaterSweep]:
    """The registered later sweeps of a scan record's `sweeps` entries (those after the
    first with a `T_cam0_camk` and a `swept` range); the rest left out (they added no
    points)."""
    out = []
    for e in list(entries)[1:]:
        T, swept = e.get("T_cam0_camk"), e.get("swept")
        if T is None or swept is None:
            continue
        a, b = (float(v) for v in swept)  # type: ignore[attr-defined]
        frames = e.get("frames", 0)
        out.append(
            LaterSweep(
                np.asarray(T, dtype=np.float64),
                a,
                b,
                int(frames) if isinstance(frames, int | float) else 0,
            )
        )
    return out


def scan_coverage(
    points_world: npt.ArrayLike,
    T_world_cam0: npt.ArrayLike,
    K: npt.ArrayLike,
    image_size: tuple[int, int],
    kinematics: RobotKinematics,
    sweep: tuple[float, float] | None,
    *,
    frames: int = 0,
    roi_object: Sequence[int] | None = None,
    fan_deg: float | None = None,
    floor_percentile: float = 5.0,
    camera_range_m: float | None = None,
    posture: Mapping[str, float] | None = None,
    later_sweeps: Sequence[LaterSweep] = (),
) -> tuple[CoverageMap, FloorModel | None]:
    """A scan's coverage map over its `roi_object` (else its object's box, else the whole
    view) and the floor it was made with (None without one).

    `points_world`: the cloud (N, 3) [m, world] (a running scan's so far);
    `T_world_cam0`: WMC0; `sweep`: the sweep joint's values (from, reached) [rad or m] of
    the first sweep, the view's (None: the swept region unknown, all of it counts as
    swept), over `frames` frames. The floor is the cloud's (`fit_floor`), else level at
    `camera_range_m` along cam0's axis [m], else unknown (no swept region, no object box).
    `later_sweeps`: a multi-sweep scan's later (registered) sweeps: each one's stripe, taken
    into cam0, adds its swept region (where it lay on the floor, seen by that sweep's camera
    too). The cells are `default_cell_px` wide, or as wide as the stripe's step between
    frames (`stripe_step_px`, the widest of the sweeps') where that is more: an empty cell
    between two stripes is no shadow."""
    T = np.asarray(T_world_cam0, dtype=np.float64)
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    floor: FloorModel | None = None
    plane: tuple[Array, float] | None = None
    if len(p) >= MIN_FLOOR_POINTS:
        floor = fit_floor(p, estimate_floor_z(p, floor_percentile))
        plane = floor_plane_in_camera(floor, T)
    elif camera_range_m is not None and math.isfinite(camera_range_m) and camera_range_m > 0:
        plane = level_floor_in_camera(T, camera_range_m)
        floor = FloorModel.level(float(T[2, 3] - camera_range_m * T[2, 2]))
    rows: list[Array] | None = None
    cell = default_cell_px(int(image_size[0]))
    if sweep is not None and plane is not None:
        robot = kinematics.robot
        arm = dict(robot.postures.scan if posture is None else posture)
        arm.pop(robot.sweep_joint, None)
        rows = []
        runs = [(None, sweep[0], sweep[1], frames)] + [
            (s.T_cam0_camk, s.sweep_from, s.sweep_to, s.frames) for s in later_sweeps
        ]
        for T_k, a, b, n in runs:
            u = _stripe_columns(
                kinematics,
                K,
                image_size,
                arm,
                robot.sweep_joint,
                _sweep_values(a, b, SWEEP_SAMPLES),
                plane,
                fan_deg,
                T_k,
            )
            rows.append(_rows_of(u))
            if b != a:
                cell = max(cell, math.ceil(_step_of(u, n)))
    R, t = T[:3, :3], T[:3, 3]
    points_cam0 = (p - t) @ R
    box = None if roi_object is None else tuple(int(v) for v in roi_object)
    cmap = coverage_map(
        points_cam0,
        K,
        image_size,
        box,
        swept_rows_px=rows,
        floor=floor,
        box_source="roi_object",
        cell_px=cell,
        T_world_cam0=T,
    )
    return cmap, floor

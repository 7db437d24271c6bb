"""The seabed under a scan, from its cloud: a plane and a coarse heightfield over it.

The planner asks it how high the floor is where the fingertips go (the depth limit) and what
stands over the floor (the approach check). A single height is wrong on a sloping, rippled
seabed: the floor's own slope and ripples beside the object would count as obstacles, and the
depth limit would be off where the floor is not at that height.

The plane is a least-squares fit to the points near the cloud's low-percentile height,
refitted twice to those within three robust deviations of it, at least `MIN_BAND_M` (on a
slope the low percentile is the floor's low end), then twice more to the floor points:
those of them farther than `AWAY_M` across from any point standing over the band (the foot
of an object or a stone is not floor). Where the floor points are rough (ripples), the
heightfield holds the median of their heights over the plane in square cells; a cell with
too few floor points (under an object, in a laser shadow) is the plane's. On a floor smooth
within its noise the heightfield is zero: the floor is the plane.
All in world coordinates, z up [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

__all__ = ["FloorModel", "fit_floor"]

Array = npt.NDArray[np.float64]

# Points the plane is fitted to, about (a regular subsample; a few thousand pin a plane).
FIT_POINTS = 4000
# The first fit takes the points this near the low-percentile height [m].
FIRST_BAND_M = 0.03
# The band of the floor points over and under the plane: three robust deviations, at least [m].
MIN_BAND_M = 0.004
# Robust deviations of the floor points under this are noise, not relief: no heightfield [m].
SMOOTH_SIGMA_M = 0.0015
# Heightfield cell edge [m] (a fifth of the shortest sand ripple) and the fewest floor points
# a cell needs to hold a height.
CELL_M = 0.02
CELL_MIN_POINTS = 3
# Points the heightfield is made from and those that tell floor from not, at most (a
# regular subsample, dense enough to see an object's foot `AWAY_M` across).
RELIEF_POINTS = 60_000
# Floor points are farther than this in x, y from any point standing over the band [m].
AWAY_M = 0.015


@dataclass(frozen=True)
class FloorModel:
    """The floor: z = a x + b y + c plus a heightfield of cells (row = y, column = x).

    Attributes:
        plane: (3,) a, b, c of the plane, world [m].
        sigma_m: robust deviation of the floor points from the plane [m].
        band_m: the floor points are within this of the plane [m].
        origin_xy: (2,) world x, y of cell (0, 0)'s lower corner [m].
        cell_m: cell edge [m].
        relief: (rows, cols) floor height over the plane per cell (0 where the cell has too
            few floor points) [m]; shape (0, 0) when the floor is smooth: the plane alone.
    """

    plane: Array
    sigma_m: float
    band_m: float
    origin_xy: Array
    cell_m: float
    relief: Array

    @classmethod
    def level(cls, z_m: float) -> FloorModel:
        """The level floor z = `z_m` [m]."""
        return cls(
            np.array([0.0, 0.0, float(z_m)]), 0.0, MIN_BAND_M, np.zeros(2), CELL_M, np.zeros((0, 0))
        )

    def plane_z(self, xy: npt.ArrayLike) -> Array:
        """(...) the plane's z under (..., 2) world x, y [m]."""
        q = np.asarray(xy, dtype=np.float64)
        return q[..., 0] * self.plane[0] + q[..., 1] * self.plane[1] + self.plane[2]

    def height_at(self, xy: npt.ArrayLike) -> Array:
        """(...) the floor's z under (..., 2) world x, y [m] (outside the cells: the edge's)."""
        q = np.asarray(xy, dtype=np.float64)
        z = self.plane_z(q)
        if self.relief.size == 0:
            return z
        rows, cols = self.relief.shape
        col = np.clip(np.floor((q[..., 0] - self.origin_xy[0]) / self.cell_m), 0, cols - 1)
        row = np.clip(np.floor((q[..., 1] - self.origin_xy[1]) / self.cell_m), 0, rows - 1)
        return np.asarray(z + self.relief[row.astype(np.intp), col.astype(np.intp)], np.float64)

    def over(self, points_world: npt.ArrayLike) -> Array:
        """(N,) each (N, 3) world point's height over the floor under it [m]."""
        p = np.asarray(points_world, dtype=np.float64)
        return np.asarray(p[:, 2] - self.height_at(p[:, :2]), np.float64)


def _floor_points(sample: Array, dense: Array, coef: Array, band_m: float) -> npt.NDArray[np.bool_]:
    """Which of the (M, 3) `sample` points are floor: within `band_m` of the plane `coef` and
    farther than `AWAY_M` in x, y from any of the (D, 3) `dense` points standing higher over
    it (an object's foot, the bottom of a stone, is within the band but is not floor)."""
    resid = sample[:, 2] - sample[:, :2] @ coef[:2] - coef[2]
    near = np.abs(resid) < band_m
    above = dense[:, 2] - dense[:, :2] @ coef[:2] - coef[2] >= band_m
    if above.any() and near.any():
        d, _ = cKDTree(dense[above, :2]).query(sample[near, :2], k=1, distance_upper_bound=AWAY_M)
        near[np.flatnonzero(near)[np.isfinite(d)]] = False
    return near


def _plane(points_world: Array, dense: Array, floor_z_m: float) -> tuple[Array, float]:
    """The plane (a, b, c) and the floor points' robust deviation [m] (see the module)."""
    sample = points_world[:: max(1, len(points_world) // FIT_POINTS)]
    z = sample[:, 2]
    near = np.abs(z - floor_z_m) < FIRST_BAND_M
    coef = np.array([0.0, 0.0, floor_z_m])
    sigma = 0.002
    for _ in range(3):
        if near.sum() < 50:
            break
        A = np.column_stack((sample[near, :2], np.ones(near.sum())))
        coef = np.linalg.lstsq(A, z[near], rcond=None)[0]
        resid = z - sample[:, :2] @ coef[:2] - coef[2]
        sigma = max(1.4826 * float(np.median(np.abs(resid[near]))), 5e-4)
        near = np.abs(resid) < max(3.0 * sigma, MIN_BAND_M)
    for _ in range(2):
        # Again on the floor points away from what stands on the floor: an object's foot
        # (its points a few millimetres up) must neither lift nor tilt the plane.
        floor = _floor_points(sample, dense, coef, max(3.0 * sigma, MIN_BAND_M))
        if floor.sum() < 50:
            break
        A = np.column_stack((sample[floor, :2], np.ones(floor.sum())))
        coef = np.linalg.lstsq(A, z[floor], rcond=None)[0]
        resid = z - sample[:, :2] @ coef[:2] - coef[2]
        sigma = max(1.4826 * float(np.median(np.abs(resid[floor]))), 5e-4)
    return np.asarray(coef, dtype=np.float64), sigma


def fit_floor(points_world: npt.ArrayLike, floor_z_m: float) -> FloorModel:
    """The floor of (N, 3) finite world points [m], starting from its low-percentile height
    `floor_z_m` [m] (`grasp.estimate_floor_z`)."""
    p = np.asarray(points_world, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    dense = p[:: max(1, len(p) // RELIEF_POINTS)]
    plane, sigma = _plane(p, dense, floor_z_m)
    band = max(3.0 * sigma, MIN_BAND_M)
    if sigma < SMOOTH_SIGMA_M or len(p) == 0:
        return FloorModel(plane, sigma, band, np.zeros(2), CELL_M, np.zeros((0, 0)))
    origin = p[:, :2].min(axis=0)
    cols, rows = (np.floor((p[:, :2].max(axis=0) - origin) / CELL_M).astype(np.intp) + 1).tolist()
    floor = _floor_points(dense, dense, plane, band)
    xy = dense[floor, :2]
    r = dense[floor, 2] - xy @ plane[:2] - plane[2]
    cell = np.floor((xy[:, 1] - origin[1]) / CELL_M).astype(np.intp) * cols + np.floor(
        (xy[:, 0] - origin[0]) / CELL_M
    ).astype(np.intp)
    # Per-cell median: sort by cell, then by height within it, and take each run's middle.
    order = np.lexsort((r, cell))
    cell, r = cell[order], r[order]
    start = np.flatnonzero(np.concatenate(([True], cell[1:] != cell[:-1])))
    count = np.diff(np.append(start, len(cell)))
    full = count >= CELL_MIN_POINTS
    mid = start + count // 2
    median = np.where(count % 2 == 1, r[mid], 0.5 * (r[mid] + r[np.maximum(mid - 1, start)]))
    relief = np.zeros(rows * cols)
    relief[cell[start[full]]] = median[full]
    return FloorModel(plane, sigma, band, origin, CELL_M, relief.reshape(rows, cols))

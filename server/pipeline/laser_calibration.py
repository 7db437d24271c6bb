"""Laser self-calibration with no target: the laser mount error's observable part from several
sweeps of one floor patch.

One sweep from a still vehicle lights each floor point once, so over an unknown floor it
constrains nothing. Sweeps of the same patch from configurations that differ (the shoulder
angle, or the height) see the floor through laser planes posed differently in the camera, so
a wrong laser model bends each sweep's cloud differently; the correction that makes them agree
on one surface is the mount error's observable part:

- `ry`, `rz` [deg]: the plane's tilt, rotations about the laser frame's y and z axes;
- `dx` [m]: the plane's offset along its normal (the laser frame's x).

Rotation about x and offsets along y and z move the plane within itself: no stripe sees
them, and they are reported as 0. The correction `C` is the calibrated laser frame in the
modelled one, in the convention of the sim's `mount_error_transform` (R = Rz Ry Rx of extrinsic
x-y-z angles, then the offset in the modelled frame): T_camera_laser = T_model(q) @ C.

The cost: every point's depth along cam0's optical axis against one surface fitted to all the
sweeps' points at once (`_Surface`: a grid in the view's coordinates, where a still camera
keeps each point whatever the correction), only where two sweeps or more light the same cell;
each residual in the noise's scale at the model (a correction that brought the points nearer
would shrink the noise, not the disagreement). The surface, its basis and the inliers
(within `TRIM_SIGMAS` robust standard deviations: an object's flank, a wrong peak fall out)
are held while `scipy.optimize.least_squares` moves the three parameters, then taken again
at the new estimate, until it stops moving. The standard deviations are the larger of the
residuals' own and the spread of the fits that leave each sweep out in turn: a sweep's peaks
carry biases of their own, which the residuals' scatter does not show. Frames: `cam0` is the
camera's optical frame at the first sweep's first frame, `camt` the camera at a frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import PipelineError

# The common surface's grid [m]: fine enough for the floor's ripples and a stone's flank
# between its nodes, coarse enough that each cell holds several points of each sweep that
# lights it (a calibration sweep's stripes lie 2-3 mm apart on the floor, its points 1-2 mm
# apart along a stripe). The smoothing (per unit of a point's weight) only fills the nodes
# between the points.
GRID_CELL_M = 0.005
SMOOTHING = 1e-3
# A cell counts where two sweeps or more light it with at least this many points each.
MIN_CELL_POINTS = 3
# Rounds of holding the surface's basis and the inliers; the estimate has stopped moving when
# a round moves it by less than these [rad, m].
MAX_ROUNDS = 8
STOP_RAD = math.radians(2e-4)
STOP_M = 2e-6
# Inliers: residuals within this many robust standard deviations (an object's flank, a
# stone's edge, a wrong peak fall out).
TRIM_SIGMAS = 2.5
# Fewer points than this leave nothing to fit; of more than MAX_POINTS, an even subset
# gives the residuals (all of them span the surfaces).
MIN_POINTS = 300
MAX_POINTS = 400000


class CalibrationError(PipelineError):
    """The sweeps give no calibration: a parameter is unobservable, the fit did not converge,
    or the correction is implausibly large. The message says which."""


@dataclass(frozen=True)
class SweepFrame:
    """One frame of a calibration sweep.

    `peaks_px`: (N, 2) [row, col] stripe peaks as pinhole pixels of K (undistorted), those
    the scan would triangulate. `T_camera_laser_model`: (4, 4) the modelled laser frame in the
    camera's optical frame at the frame's joints (no correction). `T_cam0_camt`: (4, 4) the
    camera at this frame in cam0 [m] (the floor tracker's, scaled by the altitude)."""

    sweep: int
    peaks_px: npt.NDArray[np.float64]
    T_camera_laser_model: npt.NDArray[np.float64]
    T_cam0_camt: npt.NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationLimits:
    """What the fit may conclude: the largest plausible correction [deg, m] and the largest
    standard deviation that still counts as observed [deg, m]."""

    max_rotation_deg: float = 2.0
    max_offset_m: float = 0.005
    max_sigma_deg: float = 0.05
    max_sigma_m: float = 0.0005
    # The farthest the camera may move over the sweeps (the floor tracker's) [m].
    max_motion_m: float = 0.01


@dataclass(frozen=True)
class LaserCalibration:
    """The observable mount error (see the module): rotations about the laser frame's y and
    z [deg], offset along its x [m], their standard deviations, the RMS of the residuals
    within 3 loss scales [mm], and the number of points that took part."""

    ry_deg: float
    rz_deg: float
    dx_m: float
    sigma_ry_deg: float
    sigma_rz_deg: float
    sigma_dx_m: float
    residual_mm: float
    points: int
    rounds: int

    @property
    def rotation_deg(self) -> tuple[float, float, float]:
        return (0.0, self.ry_deg, self.rz_deg)

    @property
    def offset_m(self) -> tuple[float, float, float]:
        return (self.dx_m, 0.0, 0.0)

    def transform(self) -> npt.NDArray[np.float64]:
        """4x4 C: the calibrated laser frame in the modelled one."""
        return correction_transform(self.rotation_deg, self.offset_m)


def correction_transform(
    rotation_deg: Sequence[float], offset_m: Sequence[float]
) -> npt.NDArray[np.float64]:
    """4x4 pose of the calibrated laser frame in the modelled one: R = Rz(c) Ry(b) Rx(a) for
    extrinsic x-y-z angles (a, b, c) [deg], then the offset [m] in the modelled frame."""
    a, b, c = (math.radians(float(v)) for v in rotation_deg)
    ca, sa, cb, sb, cc, sc = (
        math.cos(a),
        math.sin(a),
        math.cos(b),
        math.sin(b),
        math.cos(c),
        math.sin(c),
    )
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx
    T[:3, 3] = np.asarray(offset_m, dtype=np.float64).reshape(3)
    return T


def _planes(
    x: npt.NDArray[np.float64], T_model: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per frame (F, 4, 4) models and x = (ry, rz [rad], dx [m]): the corrected planes'
    normals (F, 3) and offsets n . P0 (F,) [m], camera frame. The plane's normal is
    R_model Rz Ry e_x and its point P0 + R_model (dx, 0, 0)."""
    ry, rz, dx = float(x[0]), float(x[1]), float(x[2])
    n_local = np.array([math.cos(rz) * math.cos(ry), math.sin(rz) * math.cos(ry), -math.sin(ry)])
    R = T_model[:, :3, :3]
    normals = R @ n_local
    points = T_model[:, :3, 3] + R[:, :, 0] * dx
    return normals, np.einsum("fi,fi->f", normals, points)


class _Problem:
    """The sweeps' rays and frame poses, flattened: point i is ray `rays[i]` of frame
    `frame[i]` of sweep `sweep[i]`."""

    def __init__(self, frames: Sequence[SweepFrame], K: npt.NDArray[np.float64]) -> None:
        Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
        rays, frame_of, sweep_of = [], [], []
        for f, fr in enumerate(frames):
            p = np.asarray(fr.peaks_px, dtype=np.float64).reshape(-1, 2)
            if len(p) == 0:
                continue
            uv1 = np.stack([p[:, 1], p[:, 0], np.ones(len(p))], axis=1)
            rays.append(uv1 @ Kinv.T)
            frame_of.append(np.full(len(p), f))
            sweep_of.append(np.full(len(p), fr.sweep))
        self.rays = np.concatenate(rays) if rays else np.empty((0, 3))
        self.frame = np.concatenate(frame_of) if frame_of else np.empty(0, dtype=int)
        self.sweep = np.concatenate(sweep_of) if sweep_of else np.empty(0, dtype=int)
        self.T_model = np.array([fr.T_camera_laser_model for fr in frames], dtype=np.float64)
        T0t = np.array([fr.T_cam0_camt for fr in frames], dtype=np.float64)
        self.R0t = T0t[:, :3, :3]
        self.t0t = T0t[:, :3, 3]

    def depths(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """(N,) each point's depth in its frame [m] for parameters x (nan where a ray misses
        its plane)."""
        return self.depths_and_gains(x)[0]

    def depths_and_gains(
        self, x: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(N,) each point's depth in its frame [m] for parameters x (nan where a ray misses
        its plane), and (N,) how much its depth moves per unit of a peak's column on the
        normalised image plane, |d depth / d u| = depth |n_x| / |l . n| [m]: the gain the
        peaks' noise has on the point."""
        normals, offsets = _planes(x, self.T_model)
        n = normals[self.frame]
        l_dot_n = np.einsum("ni,ni->n", self.rays, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = offsets[self.frame] / l_dot_n
            gain = np.abs(depth * n[:, 0] / l_dot_n)
        return np.where(depth > 0.0, depth, np.nan), gain

    def points(
        self, x: npt.NDArray[np.float64], depth: npt.NDArray[np.float64] | None = None
    ) -> npt.NDArray[np.float64]:
        """(N, 3) points in cam0 [m] for parameters x (nan where a ray misses its plane)."""
        depth = self.depths(x) if depth is None else depth
        p_camt = self.rays * depth[:, None]
        return np.einsum("nij,nj->ni", self.R0t[self.frame], p_camt) + self.t0t[self.frame]


def view_coordinates(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(N, 2) where cam0 sees each point (x / z, y / z, its normalised image coordinates): for
    a still camera a point stays there whatever the laser's correction, which moves it along
    its ray only."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return points[:, :2] / points[:, 2:3]


class _Surface:
    """The one surface the sweeps must agree on: depths along cam0's z over a grid in the
    view's coordinates (`view_coordinates`) of `cell` (`GRID_CELL_M` at the points' median
    depth), bilinear between the nodes, fitted by weighted least squares to the points (a
    little smoothing fills the nodes no point reaches). The basis (which nodes each point
    falls between) and the weights are held for a round, and the normal equations factorised
    with them, so that the surface fitted to the points at any x is one solve."""

    def __init__(
        self, view: npt.NDArray[np.float64], cell: float, weights: npt.NDArray[np.float64]
    ) -> None:
        import scipy.sparse as sparse
        from scipy.sparse.linalg import factorized

        finite = np.all(np.isfinite(view), axis=1)
        weights = np.where(finite, weights, 0.0)
        lo = view[finite].min(axis=0) - cell
        g = (np.where(finite[:, None], view, lo) - lo) / cell
        nx, ny = (int(v) + 3 for v in g.max(axis=0))
        i = np.clip(np.floor(g).astype(np.int64), 0, [nx - 2, ny - 2])
        f = g - i
        node = i[:, 1] * nx + i[:, 0]
        cols = np.stack([node, node + 1, node + nx, node + nx + 1], axis=1).ravel()
        vals = np.stack(
            [
                (1 - f[:, 0]) * (1 - f[:, 1]),
                f[:, 0] * (1 - f[:, 1]),
                (1 - f[:, 0]) * f[:, 1],
                f[:, 0] * f[:, 1],
            ],
            axis=1,
        ).ravel()
        rows = np.repeat(np.arange(len(view)), 4)
        self.B = sparse.csr_matrix((vals, (rows, cols)), shape=(len(view), nx * ny))
        dx = sparse.diags([-1.0, 1.0], [0, 1], shape=(nx - 1, nx))
        dy = sparse.diags([-1.0, 1.0], [0, 1], shape=(ny - 1, ny))
        gx, gy = sparse.kron(sparse.eye(ny), dx), sparse.kron(dy, sparse.eye(nx))
        self.BtW = (self.B.T @ sparse.diags(weights)).tocsr()
        normal = self.BtW @ self.B + SMOOTHING * (gx.T @ gx + gy.T @ gy)
        self._solve = factorized(normal.tocsc())
        # The nodes the points pin down: the surface's degrees of freedom.
        self.nodes = int(np.count_nonzero(np.asarray(self.BtW.sum(axis=1)).ravel() > 0.5))

    def heights(self, z: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """(N,) the surface fitted to the points' z [m] (in the basis's order), at them."""
        return np.asarray(self.B @ self._solve(self.BtW @ z))


def grid_cell(view: npt.NDArray[np.float64], sweep: npt.NDArray[np.int_], depth_m: float) -> float:
    """The surface grid's cell in the view's coordinates: `GRID_CELL_M` at `depth_m`, or
    wider, by half each time, until each sweep puts a median of MIN_CELL_POINTS points or
    more in the cells it lights (a coarse image or a fast sweep spaces the stripes wider)."""
    cell = GRID_CELL_M / depth_m
    finite = np.all(np.isfinite(view), axis=1)
    for _ in range(8):
        fill = []
        for s in np.unique(sweep):
            ij = np.floor(view[finite & (sweep == s)] / cell).astype(np.int64)
            if len(ij):
                fill.append(float(np.median(np.unique(ij, axis=0, return_counts=True)[1])))
        if not fill or min(fill) >= MIN_CELL_POINTS:
            break
        cell *= 1.5
    return cell


def overlap(
    view: npt.NDArray[np.float64], cell: float, sweep: npt.NDArray[np.int_]
) -> npt.NDArray[np.bool_]:
    """(N,) the points in grid cells (`cell` wide in the view's coordinates) that at least two
    sweeps light with at least MIN_CELL_POINTS points each: where the sweeps can disagree (a
    cell one sweep alone lights fits it exactly, whatever the laser)."""
    finite = np.all(np.isfinite(view), axis=1)
    cell_ij = np.floor(view[finite] / cell).astype(np.int64)
    _, cell_id = np.unique(cell_ij, axis=0, return_inverse=True)
    cell_id = cell_id.ravel()
    sweeps = np.unique(sweep)
    counts = np.zeros((cell_id.max() + 1, len(sweeps)), dtype=np.int64)
    np.add.at(counts, (cell_id, np.searchsorted(sweeps, sweep[finite])), 1)
    shared = (counts >= MIN_CELL_POINTS).sum(axis=1) >= 2
    out = np.zeros(len(view), dtype=bool)
    out[finite] = shared[cell_id]
    return out


class _Residuals:
    """The residuals (P,) [m] at parameters x, the surface held: each probe's z in cam0 minus
    the surface all the probes' points at x give, times its inlier weight's root."""

    def __init__(
        self,
        problem: _Problem,
        probes: npt.NDArray[np.int_],
        weights: npt.NDArray[np.float64],
        x: npt.NDArray[np.float64],
        cell: float,
    ) -> None:
        self.problem, self.probes = problem, probes
        self.root_w = np.sqrt(weights)
        self.surface = _Surface(view_coordinates(problem.points(x)[probes]), cell, weights)
        self.gain0 = problem.depths_and_gains(np.zeros(3))[1][probes]

    def __call__(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        depth, gain = self.problem.depths_and_gains(x)
        z = self.problem.points(x, depth)[self.probes, 2]
        res = self.root_w * (z - self.surface.heights(z))
        # In the model's noise scale: the peaks' noise reaches a point through its gain, and a
        # correction that lowered the gains (brought the points closer, or turned the plane)
        # would shrink the noise and so the cost, whether or not the sweeps agreed better
        # (unscaled, the fit on the dive sim slid 4 mm along dx for a 0.2 % smaller cost).
        res = res * self.gain0 / gain[self.probes]
        return np.where(np.isfinite(res), res, 0.0)


def _sigma(
    jac: npt.NDArray[np.float64], residuals: npt.NDArray[np.float64], dof: int
) -> npt.NDArray[np.float64]:
    """Standard deviations (3,) [rad, rad, m] of the parameters from the Jacobian of the
    inliers' residuals and their variance over `dof` degrees of freedom; inf where the
    Jacobian is singular."""
    s2 = float(residuals @ residuals) / max(dof, 1)
    try:
        sigma = np.sqrt(np.maximum(np.diag(s2 * np.linalg.inv(jac.T @ jac)), 0.0))
    except np.linalg.LinAlgError:
        return np.full(3, np.inf)
    return np.where(np.isfinite(sigma), sigma, np.inf)


def _fit(
    problem: _Problem,
    probes: npt.NDArray[np.int_],
    weights: npt.NDArray[np.float64],
    x: npt.NDArray[np.float64],
    cell: float,
    bound: npt.NDArray[np.float64],
) -> tuple[Any, int]:
    """One round: the parameters that minimise the residuals from x with the surface's basis
    and the weights held; scipy's result and the surface's degrees of freedom."""
    from scipy.optimize import least_squares

    fun = _Residuals(problem, probes, weights, x, cell)
    result = least_squares(
        fun,
        x,
        bounds=(-bound, bound),
        x_scale=np.full(3, 1e-3),
        diff_step=1e-4,
        xtol=1e-10,
        ftol=1e-12,
        max_nfev=200,
    )
    if result.status <= 0:
        raise CalibrationError(f"the calibration fit did not converge: {result.message}")
    return result, fun.surface.nodes


def _jackknife_sigma(
    problem: _Problem,
    inliers: npt.NDArray[np.int_],
    x: npt.NDArray[np.float64],
    cell: float,
    bound: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Standard deviations (3,) [rad, rad, m] from the fits that leave one sweep out in turn
    (from x, on the inliers): what the residuals' own scatter cannot show. Each sweep's peaks
    carry biases of their own (on the dive sim, up to 0.3 mm where the stripe crosses a
    given part of the view), which the fit reads as a correction; the formal standard
    deviations then said 0.1-0.2 mm for dx where the fit was 0.4-2.5 mm off, and the
    leave-one-out spread said 0.4-5.5 mm. Zeros with fewer than three sweeps (none to leave)."""
    sweeps = np.unique(problem.sweep[inliers])
    if len(sweeps) < 3:
        return np.zeros(3)
    view = view_coordinates(problem.points(x))
    estimates = []
    for s in sweeps:
        rest = inliers[problem.sweep[inliers] != s]
        rest = rest[overlap(view[rest], cell, problem.sweep[rest])]
        if len(rest) < MIN_POINTS:
            return np.full(3, np.inf)  # a sweep the others cannot do without: not observed
        estimates.append(_fit(problem, rest, np.ones(len(rest)), x, cell, bound)[0].x)
    e = np.array(estimates)
    k = len(e)
    return np.sqrt((k - 1) / k * ((e - e.mean(axis=0)) ** 2).sum(axis=0))


def _check_observed(
    sigma: npt.NDArray[np.float64], limits: CalibrationLimits, what: str, hint: str
) -> None:
    """CalibrationError naming the first parameter whose standard deviation (3,) [rad, rad,
    m] is over the limits, `what` that deviation is and `hint` what to do."""
    sigma_deg = np.degrees(sigma[:2])
    for k, name in enumerate(("ry", "rz")):
        if not sigma_deg[k] <= limits.max_sigma_deg:
            raise CalibrationError(
                f"the sweeps leave {name} unobservable ({what} {sigma_deg[k]:.3g} deg over "
                f"calibration.max_sigma_deg = {limits.max_sigma_deg} deg): {hint}"
            )
    if not sigma[2] <= limits.max_sigma_m:
        raise CalibrationError(
            f"the sweeps leave dx unobservable ({what} {sigma[2] * 1e3:.3g} mm over "
            f"calibration.max_sigma_m = {limits.max_sigma_m * 1e3:g} mm): {hint}"
        )


def calibrate_laser(
    frames: Sequence[SweepFrame],
    K: npt.ArrayLike,
    limits: CalibrationLimits = CalibrationLimits(),
    *,
    max_points: int = MAX_POINTS,
) -> LaserCalibration:
    """The correction (ry, rz, dx) that makes the sweeps agree on one surface, from the
    residuals of at most `max_points` of the points (all of them span the surfaces).

    Raises:
        CalibrationError: fewer than two sweeps or too few points; a parameter left
            unobservable (its standard deviation over the limits: sweeps from one
            configuration); no convergence; a correction over the limits.
    """
    sweeps = sorted({fr.sweep for fr in frames})
    if len(sweeps) < 2:
        raise CalibrationError(
            f"calibration needs at least 2 sweeps of the same floor, got {len(sweeps)}"
        )
    # The fit is sound from a still camera only: on the dive sim, sweeps whose camera the
    # current moved by centimetres (station keeping) gave fits 4-5.5 mm off along the plane's
    # normal, worse than the kinematic model, with standard deviations that did not say so;
    # registered in 6 DOF and held by the floor tracker, fits over 2-7 cm of motion came out
    # 7.5 mm off or with a tilt left unobservable (a sweep's depth error of the registration
    # comes back about threefold in the offset).
    motion_m = max(float(np.linalg.norm(fr.T_cam0_camt[:3, 3])) for fr in frames)
    if motion_m > limits.max_motion_m:
        raise CalibrationError(
            f"the camera moved {1e3 * motion_m:.0f} mm over the calibration sweeps (the floor "
            f"tracker's), over calibration.max_motion_m = {1e3 * limits.max_motion_m:g} mm: "
            "the fit needs a still camera, as a moving one biases it: calibrate landed "
            '(calibration.vehicle = "landed"), or where station keeping holds the vehicle '
            "within it"
        )
    problem = _Problem(frames, np.asarray(K, dtype=np.float64))
    # The residuals of an even subset of the points (every k-th), all of them spanning the
    # surfaces: the fit's time goes with the residuals.
    probes = np.arange(0, len(problem.rays), max(1, math.ceil(len(problem.rays) / max_points)))
    if len(problem.rays) < MIN_POINTS:
        raise CalibrationError(
            f"calibration needs at least {MIN_POINTS} stripe points, got {len(problem.rays)}"
        )
    max_rot = math.radians(limits.max_rotation_deg)
    # Room beyond the limits so that a correction over them is reported as such.
    bound = np.array([1.5 * max_rot, 1.5 * max_rot, 1.5 * limits.max_offset_m])
    x = np.zeros(3)
    pts = problem.points(x)[probes]
    view = view_coordinates(pts)
    cell = grid_cell(view, problem.sweep[probes], float(np.nanmedian(pts[:, 2])))
    probes = probes[overlap(view, cell, problem.sweep[probes])]
    if len(probes) < MIN_POINTS:
        raise CalibrationError(
            f"the sweeps overlap on {len(probes)} points, fewer than {MIN_POINTS}: "
            "sweep the same patch of floor"
        )
    weights = np.ones(len(probes))
    rounds = 0
    for round_ in range(1, MAX_ROUNDS + 1):
        rounds = round_
        result, nodes = _fit(problem, probes, weights, x, cell, bound)
        step = np.abs(result.x - x)
        x = result.x
        used = weights > 0
        formal = _sigma(result.jac[used], result.fun[used], int(used.sum()) - nodes - 3)
        residuals = result.fun[used]
        # The inliers again, from every probe's residual at the new estimate (a robust
        # standard deviation: the median absolute residual's).
        everyone = _Residuals(problem, probes, np.ones(len(probes)), x, cell)(x)
        spread = 1.4826 * float(np.median(np.abs(everyone)))
        weights = (np.abs(everyone) < TRIM_SIGMAS * spread).astype(np.float64)
        # Settled: the last round moved each parameter by less than the tolerance or a tenth
        # of its standard deviation.
        if np.all(step < np.maximum([STOP_RAD, STOP_RAD, STOP_M], 0.1 * formal)):
            break
    else:
        raise CalibrationError(
            f"the calibration did not settle in {MAX_ROUNDS} rounds of holding the surface"
        )
    # The residuals' own scatter first (a design that cannot see a parameter), then the
    # plausibility of the estimate, then how far leaving a sweep out moves it (a design that
    # leans on one sweep's biases): the first that fails says why.
    _check_observed(
        formal,
        limits,
        "standard deviation",
        "sweep from configurations that differ (the shoulder angle, or the height by 10 cm or "
        "more)",
    )
    rot_deg = np.degrees(x[:2])
    for k, name in enumerate(("ry", "rz")):
        if abs(rot_deg[k]) > limits.max_rotation_deg:
            raise CalibrationError(
                f"the correction's {name} = {rot_deg[k]:.3f} deg is over "
                f"calibration.max_rotation_deg = {limits.max_rotation_deg} deg: implausible"
            )
    if abs(x[2]) > limits.max_offset_m:
        raise CalibrationError(
            f"the correction's dx = {x[2] * 1e3:.2f} mm is over calibration.max_offset_m = "
            f"{limits.max_offset_m * 1e3:g} mm: implausible"
        )
    sigma = np.maximum(formal, _jackknife_sigma(problem, probes[used], x, cell, bound))
    _check_observed(
        sigma,
        limits,
        "standard deviation, leaving each sweep out in turn,",
        "the sweeps disagree with one another beyond their noise (each sweep's peaks carry "
        "biases of their own); sweep more slowly (calibration.speed) or from more "
        "configurations",
    )
    sigma_deg = np.degrees(sigma[:2])
    return LaserCalibration(
        ry_deg=float(rot_deg[0]),
        rz_deg=float(rot_deg[1]),
        dx_m=float(x[2]),
        sigma_ry_deg=float(sigma_deg[0]),
        sigma_rz_deg=float(sigma_deg[1]),
        sigma_dx_m=float(sigma[2]),
        residual_mm=float(np.sqrt(np.mean(residuals**2)) * 1e3) if len(residuals) else 0.0,
        points=int(used.sum()),
        rounds=rounds,
    )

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

The cost: every point of one sweep against the local surface (a weighted plane) that the
other sweeps' points nearest to it span, along the scan-start camera's optical axis, with a
robust loss. The neighbours are chosen at the current estimate and held while
`scipy.optimize.least_squares` moves the three parameters, then chosen again, until the
estimate stops moving. Frames: `cam0` is the camera's optical frame at the first sweep's first
frame, `camt` the camera at a frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.errors import PipelineError

# The local surface around a point: its nearest neighbours among the other sweeps' points,
# at most this many, within this radius [m] (or a sweep's stripe spacing on the floor, if
# wider), at least this many of them.
NEIGHBOURS = 16
NEIGHBOUR_RADIUS_M = 0.008
MIN_NEIGHBOURS = 6
# Rounds of choosing the neighbours again; the estimate has stopped moving when a round moves
# it by less than these [rad, m].
MAX_ROUNDS = 8
STOP_RAD = math.radians(2e-4)
STOP_M = 2e-6
# The robust loss's scale [m]: residuals beyond it (an object's side, a wrong peak) count less.
LOSS_SCALE_M = 0.001
# Fewer points than this leave nothing to fit; of more than MAX_POINTS, an even subset
# gives the residuals (all of them span the surfaces).
MIN_POINTS = 300
MAX_POINTS = 60000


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

    def stripe_spacing_m(self, x: npt.NDArray[np.float64]) -> float:
        """The median distance [m] from a frame's points to the next frame's of the same
        sweep (every 4th pair of frames): how far apart a sweep's stripes lie on the floor."""
        from scipy.spatial import cKDTree

        pts = self.points(x)
        gaps = []
        for s in np.unique(self.sweep):
            frames = np.unique(self.frame[self.sweep == s])
            for f, g in zip(frames[:-1:4], frames[1::4], strict=False):
                a, b = pts[self.frame == f], pts[self.frame == g]
                a, b = a[np.all(np.isfinite(a), axis=1)], b[np.all(np.isfinite(b), axis=1)]
                if len(a) and len(b):
                    gaps.append(cKDTree(b).query(a)[0])
        if not gaps:
            return 0.0
        gap = float(np.median(np.concatenate(gaps)))
        return gap if math.isfinite(gap) else 0.0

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

    def along_spacing_m(self, x: npt.NDArray[np.float64]) -> float:
        """The median distance [m] between consecutive points of one frame (along a stripe)."""
        pts = self.points(x)
        same = self.frame[1:] == self.frame[:-1]
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)[same]
        step = step[np.isfinite(step)]
        return float(np.median(step)) if len(step) else 0.0

    def neighbour_pool(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """(N,) the points the local surfaces are fitted to: every m-th of each frame, m
        such that they lie about half a stripe spacing apart along a stripe, so that a
        point's nearest neighbours span several stripes rather than one (a fine image puts
        many points along each stripe)."""
        along, across = self.along_spacing_m(x), self.stripe_spacing_m(x)
        m = max(1, round(across / (2.0 * along))) if along > 0.0 else 1
        first = np.concatenate([[0], np.flatnonzero(np.diff(self.frame)) + 1])
        index_in_frame = np.arange(len(self.frame)) - np.repeat(
            first, np.diff(np.append(first, len(self.frame)))
        )
        return np.asarray(index_in_frame % m == 0)

    def points(
        self, x: npt.NDArray[np.float64], depth: npt.NDArray[np.float64] | None = None
    ) -> npt.NDArray[np.float64]:
        """(N, 3) points in cam0 [m] for parameters x (nan where a ray misses its plane)."""
        depth = self.depths(x) if depth is None else depth
        p_camt = self.rays * depth[:, None]
        return np.einsum("nij,nj->ni", self.R0t[self.frame], p_camt) + self.t0t[self.frame]


def _neighbours(
    points: npt.NDArray[np.float64],
    sweep: npt.NDArray[np.int_],
    probes: npt.NDArray[np.int_],
    radius_m: float,
    pool: npt.NDArray[np.bool_],
) -> tuple[npt.NDArray[np.int_], npt.NDArray[np.bool_]]:
    """For each probe (an index into `points`), the indices (P, NEIGHBOURS) of its nearest
    points of the other sweeps in `pool` within `radius_m`, and which of them are real."""
    from scipy.spatial import cKDTree

    idx = np.zeros((len(probes), NEIGHBOURS), dtype=np.int64)
    valid = np.zeros((len(probes), NEIGHBOURS), dtype=bool)
    finite = np.all(np.isfinite(points), axis=1)
    for s in np.unique(sweep):
        mine = np.flatnonzero((sweep[probes] == s) & finite[probes])
        others = np.flatnonzero((sweep != s) & finite & pool)
        if len(mine) == 0 or len(others) < NEIGHBOURS:
            continue
        dist, j = cKDTree(points[others]).query(
            points[probes[mine]], k=NEIGHBOURS, distance_upper_bound=radius_m
        )
        ok = np.isfinite(dist)
        idx[mine] = np.where(ok, others[np.minimum(j, len(others) - 1)], 0)
        valid[mine] = ok
    return idx, valid


def _spanned(
    probe_points: npt.NDArray[np.float64],
    points: npt.NDArray[np.float64],
    idx: npt.NDArray[np.int_],
    valid: npt.NDArray[np.bool_],
    radius_m: float,
) -> npt.NDArray[np.bool_]:
    """Which probes have a surface around them: at least MIN_NEIGHBOURS neighbours that spread
    in both directions (the smaller axis of their x, y spread over a quarter of the radius:
    not all on one stripe) and surround it (their centroid within half the radius)."""
    d = points[idx] - probe_points[:, None, :]
    ok = valid & np.all(np.isfinite(d), axis=-1)
    n = ok.sum(axis=1)
    uv = np.where(ok[..., None], d[..., :2], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = uv.sum(axis=1) / n[:, None]
        c = uv - mean[:, None, :]
        c = np.where(ok[..., None], c, 0.0)
        cov = np.einsum("nki,nkj->nij", c, c) / n[:, None, None]
    tr, det = cov[:, 0, 0] + cov[:, 1, 1], cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
    smaller = tr / 2 - np.sqrt(np.maximum(tr * tr / 4 - det, 0.0))
    return (
        (n >= MIN_NEIGHBOURS)
        & (smaller > (0.25 * radius_m) ** 2)
        & (np.hypot(mean[:, 0], mean[:, 1]) < 0.5 * radius_m)
        & np.all(np.isfinite(probe_points), axis=1)
    )


def _surface_residuals(
    probe_points: npt.NDArray[np.float64],
    points: npt.NDArray[np.float64],
    idx: npt.NDArray[np.int_],
    valid: npt.NDArray[np.bool_],
    radius_m: float,
) -> npt.NDArray[np.float64]:
    """Each probe's height [m] along cam0's z over the plane z = a + b u + c v fitted, with
    Gaussian weights of the distance, to its neighbours (u, v: their x, y offsets from it)."""
    d = (points[idx] - probe_points[:, None, :]) * 1e3  # (N, k, 3) [mm], for the conditioning
    ok = valid & np.all(np.isfinite(d), axis=-1)
    d = np.where(ok[..., None], d, 0.0)
    u, v, z = d[..., 0], d[..., 1], d[..., 2]
    w = np.where(ok, np.exp(-(u * u + v * v) / (500.0 * radius_m) ** 2), 0.0)
    # The weighted normal equations of (a, b, c), solved in closed form (Cramer's rule).
    s0, su, sv = w.sum(1), (w * u).sum(1), (w * v).sum(1)
    suu, suv, svv = (w * u * u).sum(1), (w * u * v).sum(1), (w * v * v).sum(1)
    sz, suz, svz = (w * z).sum(1), (w * u * z).sum(1), (w * v * z).sum(1)
    m00, m01, m02 = suu * svv - suv * suv, su * svv - suv * sv, su * suv - suu * sv
    det = s0 * m00 - su * m01 + sv * m02
    num = sz * m00 - su * (suz * svv - suv * svz) + sv * (suz * suv - suu * svz)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = num / det
    return np.where(np.abs(det) > 1e-9, -1e-3 * a, np.nan)  # the point's z minus the plane's [m]


class _Residuals:
    """The residuals (P,) [m] at parameters x, with the probes' neighbours held."""

    def __init__(
        self,
        problem: _Problem,
        probes: npt.NDArray[np.int_],
        idx: npt.NDArray[np.int_],
        valid: npt.NDArray[np.bool_],
        radius_m: float,
    ) -> None:
        self.problem, self.probes, self.idx, self.valid = problem, probes, idx, valid
        self.radius_m = radius_m
        self.gain0 = problem.depths_and_gains(np.zeros(3))[1][probes]

    def __call__(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        depth, gain = self.problem.depths_and_gains(x)
        pts = self.problem.points(x, depth)
        res = _surface_residuals(pts[self.probes], pts, self.idx, self.valid, self.radius_m)
        # In the model's noise scale: the peaks' noise reaches a point through its gain, and a
        # correction that lowered the gains (brought the points closer, or turned the plane)
        # would shrink the noise and so the cost, whether or not the sweeps agreed better.
        res = res * self.gain0 / gain[self.probes]
        return np.where(np.isfinite(res), res, 0.0)


def _sigma(
    jac: npt.NDArray[np.float64], residuals: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Standard deviations (3,) [rad, rad, m] of the parameters from the Jacobian of the
    residuals within 3 loss scales and their variance; inf where the Jacobian is singular."""
    inlier = np.abs(residuals) < 3.0 * LOSS_SCALE_M
    J = jac[inlier]
    dof = max(int(inlier.sum()) - 3, 1)
    s2 = float(residuals[inlier] @ residuals[inlier]) / dof
    try:
        sigma = np.sqrt(np.maximum(np.diag(s2 * np.linalg.inv(J.T @ J)), 0.0))
    except np.linalg.LinAlgError:
        return np.full(3, np.inf)
    return np.where(np.isfinite(sigma), sigma, np.inf)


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
    from scipy.optimize import least_squares

    sweeps = sorted({fr.sweep for fr in frames})
    if len(sweeps) < 2:
        raise CalibrationError(
            f"calibration needs at least 2 sweeps of the same floor, got {len(sweeps)}"
        )
    # The fit is sound from a still vehicle only: on the dive sim, sweeps whose camera the
    # current moved by centimetres (station keeping) gave fits 4-5.5 mm off along the plane's
    # normal, worse than the kinematic model, with standard deviations that did not say so.
    motion_m = max(float(np.linalg.norm(fr.T_cam0_camt[:3, 3])) for fr in frames)
    if motion_m > limits.max_motion_m:
        raise CalibrationError(
            f"the camera moved {1e3 * motion_m:.0f} mm over the calibration sweeps (the floor "
            f"tracker's), over calibration.max_motion_m = {1e3 * limits.max_motion_m:g} mm: "
            "calibrate with the vehicle still (landed, or held), as a drifting one biases the fit"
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
    scale = np.array([1e-3, 1e-3, 1e-3])
    x = np.zeros(3)
    radius_m = max(NEIGHBOUR_RADIUS_M, problem.stripe_spacing_m(x))
    pool = problem.neighbour_pool(x)
    rounds = 0
    result = None
    keep = np.zeros(0, dtype=bool)
    for round_ in range(1, MAX_ROUNDS + 1):
        rounds = round_
        pts = problem.points(x)
        idx, valid = _neighbours(pts, problem.sweep, probes, radius_m, pool)
        keep = _spanned(pts[probes], pts, idx, valid, radius_m)
        if keep.sum() < MIN_POINTS:
            raise CalibrationError(
                f"the sweeps overlap on {int(keep.sum())} points, fewer than {MIN_POINTS}: "
                "sweep the same patch of floor"
            )

        fun = _Residuals(problem, probes[keep], idx[keep], valid[keep], radius_m)
        result = least_squares(
            fun,
            x,
            bounds=(-bound, bound),
            x_scale=scale,
            loss="soft_l1",
            f_scale=LOSS_SCALE_M,
            diff_step=1e-4,
            xtol=1e-10,
            ftol=1e-12,
            max_nfev=200,
        )
        if result.status <= 0:
            raise CalibrationError(f"the calibration fit did not converge: {result.message}")
        step = np.abs(result.x - x)
        x = result.x
        # Settled: the last round moved each parameter by less than the tolerance or a tenth
        # of its standard deviation (choosing the neighbours again jitters by about that).
        tol = np.maximum([STOP_RAD, STOP_RAD, STOP_M], 0.1 * _sigma(result.jac, result.fun))
        if np.all(step < tol):
            break
    else:
        raise CalibrationError(
            f"the calibration did not settle in {MAX_ROUNDS} rounds of choosing neighbours"
        )
    assert result is not None
    residuals = result.fun
    inlier = np.abs(residuals) < 3.0 * LOSS_SCALE_M
    sigma = _sigma(result.jac, residuals)
    names = ("ry", "rz", "dx")
    sigma_deg = np.degrees(sigma[:2])
    for k in range(2):
        if not sigma_deg[k] <= limits.max_sigma_deg:
            raise CalibrationError(
                f"the sweeps leave {names[k]} unobservable (standard deviation "
                f"{sigma_deg[k]:.3g} deg over calibration.max_sigma_deg = "
                f"{limits.max_sigma_deg} deg): sweep from configurations that differ (the "
                "shoulder angle, or the height by 10 cm or more)"
            )
    if not sigma[2] <= limits.max_sigma_m:
        raise CalibrationError(
            f"the sweeps leave dx unobservable (standard deviation {sigma[2] * 1e3:.3g} mm "
            f"over calibration.max_sigma_m = {limits.max_sigma_m * 1e3:g} mm): sweep from "
            "configurations that differ (the shoulder angle, or the height by 10 cm or more)"
        )
    rot_deg = np.degrees(x[:2])
    for k in range(2):
        if abs(rot_deg[k]) > limits.max_rotation_deg:
            raise CalibrationError(
                f"the correction's {names[k]} = {rot_deg[k]:.3f} deg is over "
                f"calibration.max_rotation_deg = {limits.max_rotation_deg} deg: implausible"
            )
    if abs(x[2]) > limits.max_offset_m:
        raise CalibrationError(
            f"the correction's dx = {x[2] * 1e3:.2f} mm is over calibration.max_offset_m = "
            f"{limits.max_offset_m * 1e3:g} mm: implausible"
        )
    return LaserCalibration(
        ry_deg=float(rot_deg[0]),
        rz_deg=float(rot_deg[1]),
        dx_m=float(x[2]),
        sigma_ry_deg=float(sigma_deg[0]),
        sigma_rz_deg=float(sigma_deg[1]),
        sigma_dx_m=float(sigma[2]),
        residual_mm=float(np.sqrt(np.mean(residuals[inlier] ** 2)) * 1e3) if inlier.any() else 0.0,
        points=int(keep.sum()),
        rounds=rounds,
    )

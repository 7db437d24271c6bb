"""The floor's depth under the tracked template, fused from the DVL, the laser stripe and the
template's own scale.

What the camera motion needs is d0, the depth (z along the optical axis, cam0) of the floor
point under the template at the scan start: 0Mt's translation is d0 times a unit-free vector
and its depth at t is zt = d0 rho_t, rho_t the depth ratio the template's scale gives
(`server.pipeline.motion.floor_motion`) to a few 1e-4. So the template's depth is one
constant, and every frame's altitude readings, carried back to the start through rho_t, are
readings of that constant:

- the DVL's (the scan task turns the robot's vertical distance to the floor into the range
  along the camera's axis, taking the floor as level): about 1 cm of noise, held between
  its samples, a reading now and then that is nothing like the floor (a fish, a multipath),
  and a bias of centimetres where its beams meet the object under the vehicle or the floor
  slopes;
- the stripe's (`laser_floor_depth`): where the stripe lies on the floor its points give the
  floor's offset along the stripe to a millimetre; carried across to the template's ray
  along the floor plane, taken as level across the stripe. A floor that slopes across it
  biases the reading by the slope times the stripe's distance from the template; as the
  stripe sweeps past the template that distance changes sign, so the readings give the
  slope too: d0 is the intercept of a straight line through them against that distance.

`TemplateDepthFusion` keeps them all, each source's readings gated about their median (robust
to any minority of wild ones) and averaged (the stripe's: the line's intercept), the two
sources weighted by what they are worth, bias included: the stripe's, once it has crossed
the floor near the template.
The fused depth zt is then the template's depth at t to the precision of the scale ratio and
of the stripe, not to the DVL's noise.
Frames: OpenCV optical frames (x right, y down, z along the optical axis), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError

__all__ = [
    "LaserFloorDepth",
    "TemplateDepthFusion",
    "dvl_template_depth",
    "laser_floor_depth",
]

# One frame's DVL reading of the template's depth [m]: its noise (a sample is held over several
# frames, so each frame is worth a part of one), and the bias all its readings share, from what
# lies in its beams (the object under the vehicle reads several centimetres short, a slope
# tilts the level floor it is taken for).
DVL_NOISE_M = 0.012
DVL_BIAS_M = 0.03
# The stripe's floor: the points within this of the farthest part of the stripe along the
# floor normal [m] (a sloping, rippled floor stays in it; the object mostly does not).
LASER_FLOOR_BAND_M = 0.08
# A stripe with fewer floor points than this says nothing; of more than LASER_MAX_POINTS, an
# even share is fitted.
LASER_MIN_POINTS = 20
LASER_MAX_POINTS = 160
# One frame's stripe reading of the template's depth [m]: the floor's relief, plus
# LASER_RELIEF per metre from the stripe to the template (the floor's shape between them);
# the floor's slope across the stripe, fitted with a prior of LASER_SLOPE_PRIOR (rise per
# run); and the bias all of them share: the laser plane's calibration.
LASER_SIGMA_M = 0.004
LASER_RELIEF = 0.02
LASER_SLOPE_PRIOR = 0.1
LASER_BIAS_M = 0.005
# The floor's slope along the stripe that a fit may take [rise per run].
MAX_SLOPE = 0.3
# Readings farther from the weighted median than this many of their own sigmas are outliers.
GATE_SIGMAS = 3.0
_TUKEY_C = 4.685
_ROBUST_ITERATIONS = 2


@dataclass(frozen=True)
class LaserFloorDepth:
    """The floor's depth under the template's ray at one frame, from the stripe on the floor.

    depth_m: zt [m], z along the optical axis of the floor point on the template's ray;
    lateral_m: the template's floor point's signed distance from the stripe's line, along the
        floor (about the camera's x: positive when the template is right of the stripe);
    points: the stripe's points that were taken for floor; residual_m: their robust spread.
    """

    depth_m: float
    lateral_m: float
    points: int
    residual_m: float

    @property
    def sigma_m(self) -> float:
        """The reading's standard deviation as one of the template's depth [m], but for the
        floor's slope across the stripe (`TemplateDepthFusion` fits it)."""
        return math.hypot(LASER_SIGMA_M, LASER_RELIEF * self.lateral_m)


def laser_floor_depth(
    points_camt: npt.ArrayLike, normal_t: npt.ArrayLike, ray_t: npt.ArrayLike
) -> LaserFloorDepth | None:
    """The floor's depth on the template's ray from one frame's stripe points.

    The floor is the farthest part of the stripe along the floor normal (the object stands
    on it): the points within `LASER_FLOOR_BAND_M` of the stripe's 95th percentile there.
    Their offsets along the normal are fitted as a straight line along the stripe (robust:
    Tukey's biweight), which is the floor's section under the stripe; the floor plane with
    normal `normal_t` through that line meets the template's ray at its depth.

    Args:
        points_camt: (N, 3) the frame's stripe points in the camera at t [m].
        normal_t: (3,) the floor's normal in the camera at t, toward the floor.
        ray_t: (3,) the template's normalised ray at t (z = 1).

    Returns:
        LaserFloorDepth, or None when the stripe has too few floor points.
    """
    p = np.asarray(points_camt, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normal_t, dtype=np.float64)
    n = n / math.sqrt(float(n @ n))
    m = np.asarray(ray_t, dtype=np.float64)
    n_m = float(n @ m)
    if len(p) < LASER_MIN_POINTS or n_m <= 1e-6:
        return None
    # In-plane coordinates: e1, e2 span the floor plane; the third column is along n.
    nx, ny, nz = (float(v) for v in n)
    if abs(ny) < 0.9:  # e1 = n x (0, 1, 0)
        e1 = (-nz, 0.0, nx)
    else:  # n x (1, 0, 0)
        e1 = (0.0, nz, -ny)
    norm = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 = (e1[0] / norm, e1[1] / norm, e1[2] / norm)
    e2 = (ny * e1[2] - nz * e1[1], nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0])  # n x e1
    frame = np.array([[e1[0], e2[0], nx], [e1[1], e2[1], ny], [e1[2], e2[2], nz]])
    local = p @ frame
    q = local[:, 2]
    k = int(0.95 * (len(q) - 1))
    floor = q >= float(np.partition(q, k)[k]) - LASER_FLOOR_BAND_M
    if int(np.count_nonzero(floor)) < LASER_MIN_POINTS:
        return None
    local = local[floor]
    if len(local) > LASER_MAX_POINTS:  # a line needs no more (and the fit costs by the point)
        local = local[:: -(-len(local) // LASER_MAX_POINTS)]
    q = local[:, 2]
    centre = local[:, :2].mean(axis=0)
    du, dv = local[:, 0] - centre[0], local[:, 1] - centre[1]
    # The stripe's direction on the floor: the principal axis of the points' spread...
    angle = 0.5 * math.atan2(2.0 * float(du @ dv), float(du @ du) - float(dv @ dv))
    along = np.array([math.cos(angle), math.sin(angle)])
    if along[1] < 0:  # ...toward the camera's -y (e2 is about -y): the lateral's sign is x's
        along = -along
    s = du * along[0] + dv * along[1]
    if float(s.max() - s.min()) < 1e-3:
        return None
    w = np.ones_like(s)
    offset = slope = sigma = 0.0
    for i in range(_ROBUST_ITERATIONS):
        # Weighted least squares of q = offset + slope s, in closed form.
        s0, s1, s2 = float(w.sum()), float(w @ s), float(w @ (s * s))
        t0, t1 = float(w @ q), float(w @ (s * q))
        det = s0 * s2 - s1 * s1
        if s0 < LASER_MIN_POINTS or det <= 1e-12:
            return None
        slope = (s0 * t1 - s1 * t0) / det
        offset = (t0 - slope * s1) / s0
        r = q - offset - slope * s
        if i == 0:  # the robust scale of the plain fit's residuals
            a = np.abs(r)
            sigma = 1.4826 * float(np.partition(a, len(a) // 2)[len(a) // 2]) + 1e-5
        w = np.clip(1.0 - (r * (1.0 / (_TUKEY_C * sigma))) ** 2, 0.0, None) ** 2
    slope = min(max(slope, -MAX_SLOPE), MAX_SLOPE)
    # On the ray X = z m: n . X = offset + slope * ((X in plane - centre) . along), linear in z.
    m_plane = m @ frame[:, :2]
    m_along = float(m_plane @ along)
    c_along = float(centre @ along)
    denominator = n_m - slope * m_along
    if denominator <= 1e-6:
        return None
    depth = (offset - slope * c_along) / denominator
    if not (math.isfinite(depth) and depth > 0.0):
        return None
    X = depth * m_plane - centre
    lateral = float(X[1] * along[0] - X[0] * along[1])
    return LaserFloorDepth(depth, lateral, int(np.count_nonzero(w > 0)), sigma)


def dvl_template_depth(
    camera_range_m: float,
    down_t: npt.ArrayLike,
    normal_t: npt.ArrayLike,
    ray_t: npt.ArrayLike,
) -> float | None:
    """The floor's depth on the template's ray from the DVL's range along the optical axis.

    The scan task's range takes the floor as level: the camera stands h = range * down_z over
    it (`down_t` the gravity's direction in the camera at t). The floor plane with normal
    `normal_t` through the point h below the camera is n . P = h (n . down), which the
    template's ray meets at depth h (n . down) / (n . m).

    Returns None when the range is missing or the geometry has the camera not over the floor.
    """
    if camera_range_m is None or not math.isfinite(camera_range_m) or camera_range_m <= 0:
        return None
    d = np.asarray(down_t, dtype=np.float64)
    n = np.asarray(normal_t, dtype=np.float64)
    m = np.asarray(ray_t, dtype=np.float64)
    height = float(camera_range_m) * float(d[2])
    n_m = float(n @ m)
    offset = height * float(n @ d)
    if height <= 0 or n_m <= 1e-6 or offset <= 0:
        return None
    return offset / n_m


class TemplateDepthFusion:
    """d0, the template's depth at the scan start [m], from readings of it (module docstring).

    The DVL's readings share a bias (whatever lies in its beams: the object under the vehicle,
    relief, a slope) that no number of them averages away, so they are one group: the
    median, then the mean of the readings within `GATE_SIGMAS` of their noise from it, worth
    a variance of `DVL_BIAS_M`^2 + noise^2 / n. The stripe's are another: d0 + k s, s the
    stripe's signed distance from the template and k the floor's slope across the stripe
    (a prior of `LASER_SLOPE_PRIOR`), fitted by weighted least squares (1 / sigma^2) to the
    readings within `GATE_SIGMAS` of their sigma from it (started from the weighted median),
    worth `LASER_BIAS_M`^2 + the fit's variance of d0. d0 is the groups' weighted mean.
    """

    def __init__(self) -> None:
        # Growing buffers (doubled when full): DVL values, and the stripe's (value, sigma,
        # lateral) rows; the first `_n_dvl`, `_n_laser` are the readings.
        self._dvl = np.empty(256)
        self._laser = np.empty((256, 3))
        self._n_dvl = self._n_laser = 0
        self._dvl_noise_m = DVL_NOISE_M
        self._estimate: float | None = None

    def __len__(self) -> int:
        return self._n_dvl + self._n_laser

    @property
    def estimate_m(self) -> float | None:
        """The fused d0 [m]; None before any reading."""
        if self._estimate is None and len(self):
            self._estimate = self._fuse()
        return self._estimate

    def add_dvl(self, value_m: float, noise_m: float = DVL_NOISE_M) -> None:
        """One frame's DVL reading of d0 [m], of noise `noise_m` (the same for all of them)."""
        self._check(value_m, noise_m)
        if self._n_dvl == len(self._dvl):
            self._dvl = np.concatenate([self._dvl, np.empty(len(self._dvl))])
        self._dvl[self._n_dvl] = value_m
        self._n_dvl += 1
        self._dvl_noise_m = float(noise_m)
        self._estimate = None

    def add_laser(self, value_m: float, sigma_m: float, lateral_m: float = 0.0) -> None:
        """One frame's stripe reading of d0 [m], its standard deviation [m] and the stripe's
        signed distance from the template [m] (`LaserFloorDepth.lateral_m`)."""
        self._check(value_m, sigma_m)
        if not math.isfinite(lateral_m):
            raise InvalidInputError(f"the stripe's distance must be finite, got {lateral_m}")
        if self._n_laser == len(self._laser):
            self._laser = np.concatenate([self._laser, np.empty_like(self._laser)])
        self._laser[self._n_laser] = (value_m, sigma_m, lateral_m)
        self._n_laser += 1
        self._estimate = None

    @staticmethod
    def _check(value_m: float, sigma_m: float) -> None:
        if not (math.isfinite(value_m) and math.isfinite(sigma_m) and sigma_m > 0):
            raise InvalidInputError(
                f"a depth reading needs a finite value and sigma > 0, got {value_m}, {sigma_m}"
            )

    def _fuse(self) -> float:
        groups = []
        if self._n_dvl:
            values = self._dvl[: self._n_dvl]
            sigma = self._dvl_noise_m
            half = (len(values) - 1) // 2
            median = float(np.partition(values, half)[half])
            inliers = values[np.abs(values - median) <= GATE_SIGMAS * sigma]
            if len(inliers) == 0:
                inliers = values
            groups.append((float(inliers.mean()), DVL_BIAS_M**2 + sigma**2 / len(inliers)))
        if self._n_laser:
            groups.append(_laser_intercept(self._laser[: self._n_laser]))
        weights = [1.0 / var for _, var in groups]
        return sum(w * m for w, (m, _) in zip(weights, groups, strict=True)) / sum(weights)


def _weighted_median(values: npt.NDArray[np.float64], sigmas: npt.NDArray[np.float64]) -> float:
    weights = 1.0 / np.square(sigmas)
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    return float(values[order][int(np.searchsorted(cumulative, 0.5 * cumulative[-1]))])


def _laser_intercept(readings: npt.NDArray[np.float64]) -> tuple[float, float]:
    """(d0, its variance) from the stripe's (value, sigma, lateral) readings (N, 3): the
    intercept of value = d0 + k lateral, k with the slope's prior, outliers gated."""
    values, sigmas, lateral = readings[:, 0], readings[:, 1], readings[:, 2]
    weights = 1.0 / np.square(sigmas)
    d0, k = _weighted_median(values, sigmas), 0.0
    prior = 1.0 / LASER_SLOPE_PRIOR**2
    s00 = s01 = s11 = 1.0
    for _ in range(3):
        residual = values - d0 - k * lateral
        inliers = np.abs(residual) <= GATE_SIGMAS * sigmas
        w = np.where(inliers, weights, 0.0) if inliers.any() else weights
        ws, wv = w * lateral, w * values
        s00, s01, s11 = float(w.sum()), float(ws.sum()), float(ws @ lateral) + prior
        b0, b1 = float(wv.sum()), float(wv @ lateral)
        det = s00 * s11 - s01 * s01
        d0, k = (s11 * b0 - s01 * b1) / det, (s00 * b1 - s01 * b0) / det
    return d0, LASER_BIAS_M**2 + s11 / (s00 * s11 - s01 * s01)

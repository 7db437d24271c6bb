"""Laser peak detection (paper section III): one sub-pixel stripe centre per image row.

The paper thresholds the RGB distance to a reference colour and takes the centroid of the
segmented pixels of each row. That moves with the background and invents peaks on anything
greenish. Here each row is searched on a background-free stripe score, the peak is fitted on
the stripe's own intensity profile, and rows whose evidence is weak or whose light has the
wrong colour or shape are dropped:

1. score s = laser channel - max(other two channels) (the reference colour's strongest
   channel is the laser channel; G for a green laser). A blue-green floor scores below 0.
2. a horizontal morphological top-hat removes everything wider than a stripe (floor
   texture, lighting, a greenish blob), so the row's strongest narrow run is its argmax.
   This search runs on column pairs (the larger score of each), half the work; the fit
   below starts at the better column of the pair and re-centres at full resolution.
3. around that column the signed score profile, minus the lower of its two flank levels, is
   fitted with a Gaussian (weighted least squares on its logarithm, over the contiguous,
   unimodal core above `_FIT_FRACTION` of the peak, saturated samples left out); the
   centroid of the core is the fallback when fewer than three samples remain.
4. a row whose laser channel tops out flat under 255 (a sensor's full well below the 8-bit
   range, blooming into the neighbours, on a pale surface) is centred on the middle of that
   channel's profile at half height instead (`_plateau_rows`): the other channels' share of
   the laser's light still rises under the flat top, so the score dips at the centre and the
   fit would take a shoulder.
5. rows are dropped when the top-hat contrast is under `min_contrast`, when the light the
   stripe adds (peak pixel minus flank pixels) is further than `max_distance` from the
   reference colour once scaled to its brightness (where the laser channel clips, the
   laser channel must instead dominate the added light), or when the run is too wide for a
   stripe. A row whose strongest run fails gets one more look at its next strongest run.

The colour distance is taken on the added light rather than on raw pixels, as the paper
does, because over a blue-green floor a dim stripe and a clipped one are both far from pure
green while the floor itself is not much further.

Pixel convention: integer coordinates are pixel centres, as in OpenCV. Peaks closer than
`_HALF_WINDOW` (8) pixels to the left or right image border are not reported.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import NamedTuple, cast

import cv2
import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.settings import Settings, setting

__all__ = [
    "DEFAULT_MAX_DISTANCE",
    "DEFAULT_MIN_CONTRAST",
    "FWHM_PER_SIGMA",
    "StripePeaks",
    "detect_peaks",
    "detect_stripe",
    "laser_mask",
]

# Largest distance [8-bit RGB units] between the reference colour and the stripe's added light
# scaled to the reference's brightness. A green laser over blue water, saturated or dim,
# lands at 70-170 from pure green; white, yellow, cyan or red light lands beyond 190.
DEFAULT_MAX_DISTANCE = 180.0
# Smallest top-hat contrast of the stripe score [8-bit units]; sensor noise (sigma 2) and
# the textured blue-green floors of the tests and benchmarks stay under it.
DEFAULT_MIN_CONTRAST = 18.0

_HALF_WINDOW = 8  # samples each side of a peak used for its profile [px]
_SEARCH = 2  # re-centring range around the search column [px]
_FLANK = 3  # samples at each end of the window that give the background level
_TOPHAT_WIDTH = _HALF_WINDOW + 1  # [columns of the half-width score]: 18 px and wider is background
_FIT_FRACTION = 0.2  # fit samples above this fraction of the peak
_FIT_FRACTION_CLIPPED = 0.05  # ... or of a clipped peak
_FIT_FLOOR = 20.0  # ... but never below this [8-bit units], where floor texture rivals the stripe
_CLIPPED_DOMINANCE = 1.5  # a clipped row's added light: laser channel / largest other channel
_MAX_SIGMA_PX = 6.0  # wider profiles are not a stripe (blobs, glare)
# A Gaussian's full width at half maximum per sigma (`server.pipeline.stripe_filter` too).
FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))
# A stripe brighter than the sensor's full well flattens there, which may lie below 255 (a
# sensor's full well, a camera's highlight knee), and spills into its neighbours (blooming):
# the laser channel's top is flat and wider than the stripe, while the other channels' share
# of the laser's light still rises under it, so the score (laser - others) dips at the centre
# and the fit takes one of its two shoulders, a few pixels off either way from frame to
# frame. Such a row's centre is the middle of the laser channel's profile at half its height
# over the background, in a window of `_PLATEAU_HALF_WINDOW` each side.
_PLATEAU_HALF_WINDOW = 16  # [px]
_PLATEAU_LEVEL = 200.0  # the flat top is at least this bright, and under 255 [8-bit units]
_PLATEAU_TOL = 8.0  # samples within this of the top belong to it (sensor noise, speckle) [8-bit]
_PLATEAU_MIN_PX = 4  # a Gaussian's samples within `_PLATEAU_TOL` of its peak are fewer
_PLATEAU_MAX_PX = 20  # a wider flat top is a lit surface, not a stripe
_PLATEAU_MARGIN = 8.0  # the laser channel over the others on the flat top [8-bit units]
# The score dips in a saturated stripe's middle third to under this share of its highest
# value over the top and 2 px beyond (the sim's stripe on a pale box: 0.3-0.5); it peaks at
# a bright, wide but unsaturated stripe's centre, which is left to the Gaussian fit.
_PLATEAU_DIP = 0.8
# ... or its flat top spans at least this share of its half-height width (the pale box's:
# median 0.68; a Gaussian's samples within `_PLATEAU_TOL` of its peak span 0.85 sqrt(2 tol /
# amplitude) of it, 0.3 for a 128-unit stripe, up to 0.58 on the benchmark's noisy floors).
_PLATEAU_FLATNESS = 0.65
_TOPHAT_KERNEL = np.ones((1, _TOPHAT_WIDTH), np.uint8)
_ROW_NEIGHBOURS = np.ones((3, 1), np.uint8)
# (5, 2hw + 1) powers x^k of the window offsets, for the fit's moment sums.
_POWERS = (
    np.arange(-_HALF_WINDOW, _HALF_WINDOW + 1, dtype=np.float32) ** np.arange(5)[:, None]
).astype(np.float32)


# Per-thread scratch of `_score` (the live scan finds peaks on a thread of its own).
_SCRATCH = threading.local()


def _check_image(image: npt.NDArray[np.uint8]) -> None:
    if (
        not isinstance(image, np.ndarray)
        or image.dtype != np.uint8
        or image.ndim != 3
        or image.shape[2] != 3
    ):
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", None)
        raise InvalidInputError(
            f"image must be an RGB uint8 array (H, W, 3), got shape {shape} dtype {dtype}"
        )
    if image.shape[1] < 2 * (_HALF_WINDOW + _SEARCH) + 1:
        raise InvalidInputError(
            f"image must be at least {2 * (_HALF_WINDOW + _SEARCH) + 1} px wide, got {image.shape[1]}"
        )


def _laser_channel(
    reference_rgb: tuple[float, float, float],
) -> tuple[int, npt.NDArray[np.float64]]:
    ref = np.asarray(reference_rgb, dtype=np.float64).reshape(-1)
    if ref.shape != (3,) or not np.all(np.isfinite(ref)) or ref.max() <= 0.0 or ref.min() < 0.0:
        raise InvalidInputError(
            f"reference_rgb must be 3 values in 0..255 with one above 0, got {reference_rgb}"
        )
    return int(np.argmax(ref)), ref


class _Scene(NamedTuple):
    """Per-image data the row fit reads (all flat views of the interleaved RGB buffer)."""

    rgb: npt.NDArray[np.uint8]  # (H * W * 3,) the image
    other: npt.NDArray[np.uint8]  # (H * W * 3,) max of the two non-laser channels at 3 * pixel
    score: npt.NDArray[np.uint8]  # (H * 6 * ceil(W / 2),) saturated score at 3 * pixel
    width: int
    channel: int  # index of the laser channel
    ref: npt.NDArray[np.float64]  # (3,) reference colour
    max_distance: float


class StripePeaks(NamedTuple):
    """The stripe's peaks of one image and the shape of each row's profile."""

    peaks: npt.NDArray[np.float64]  # (N, 2) [row, col] px, sorted by row
    sigma_px: npt.NDArray[np.float64]  # (N,) Gaussian sigma of the row's profile [px]
    contrast: npt.NDArray[np.float64]  # (N,) peak of the profile over its flank [8-bit units]


def detect_peaks(
    image: npt.NDArray[np.uint8],
    reference_rgb: tuple[float, float, float] = (0, 255, 0),
    max_distance: float = DEFAULT_MAX_DISTANCE,
    *,
    min_contrast: float = DEFAULT_MIN_CONTRAST,
) -> npt.NDArray[np.float64]:
    """Sub-pixel centres of a roughly vertical laser stripe, at most one per image row
    (`detect_stripe`'s peaks).

    Args:
        image: RGB uint8 (H, W, 3).
        reference_rgb: colour of the laser light (0..255 per channel); its strongest channel
            is the one the stripe is measured on.
        max_distance: largest Euclidean RGB distance [8-bit units] between `reference_rgb` and
            the light a row's stripe adds over its local background, scaled so its laser
            channel equals the reference's; rows beyond it are dropped.
        min_contrast: smallest stripe score above the local background [8-bit units].

    Returns:
        float64 (N, 2) of [row, col] [px], sorted by row; rows without a stripe give no entry.
    """
    return detect_stripe(image, reference_rgb, max_distance, min_contrast=min_contrast).peaks


def detect_stripe(
    image: npt.NDArray[np.uint8],
    reference_rgb: tuple[float, float, float] = (0, 255, 0),
    max_distance: float = DEFAULT_MAX_DISTANCE,
    *,
    min_contrast: float = DEFAULT_MIN_CONTRAST,
) -> StripePeaks:
    """`detect_peaks` (same arguments, same peaks) with each peak's profile: the sigma of its
    Gaussian fit [px] (the core's width where the fit fails) and its height over the flank
    [8-bit units], what tells a stripe from a speck or a blob (`server.pipeline.stripe_filter`).
    """
    _check_image(image)
    channel, ref = _laser_channel(reference_rgb)
    if not max_distance > 0.0:
        raise InvalidInputError(f"max_distance must be > 0 (8-bit RGB units), got {max_distance}")
    h = image.shape[0]
    scene, score = _score(np.ascontiguousarray(image), channel, ref, float(max_distance))
    tophat = cv2.morphologyEx(score, cv2.MORPH_TOPHAT, _TOPHAT_KERNEL)

    rows = np.arange(h)
    pairs = tophat.argmax(axis=1)
    strong = tophat[rows, pairs] >= min_contrast
    rows, pairs = rows[strong], pairs[strong]
    if rows.size == 0:
        return StripePeaks(np.empty((0, 2)), np.empty(0), np.empty(0))
    cols = _better_of_pair(rows, pairs, scene)
    centre, ok, sigma, height = _fit_rows(rows, cols, scene)
    flat = _plateau_rows(rows, cols, scene, min_contrast)
    if flat is not None:
        at, centre[at], ok[at], sigma[at], height[at] = flat

    # One more look at rows whose strongest run failed: their next strongest run.
    retry = np.flatnonzero(~ok)
    if retry.size:
        th = tophat[rows[retry]]  # a copy
        span = np.clip(
            cols[retry, None] // 2 + np.arange(-_HALF_WINDOW, _HALF_WINDOW + 1), 0, th.shape[1] - 1
        )
        th[np.arange(retry.size)[:, None], span] = 0
        pairs2 = th.argmax(axis=1)
        good = th[np.arange(retry.size), pairs2] >= min_contrast
        if np.any(good):
            retry = retry[good]
            centre[retry], ok[retry], sigma[retry], height[retry] = _fit_rows(
                rows[retry], _better_of_pair(rows[retry], pairs2[good], scene), scene
            )
    return StripePeaks(
        np.stack((rows[ok].astype(np.float64), centre[ok]), axis=1), sigma[ok], height[ok]
    )


def _score(
    image: npt.NDArray[np.uint8], channel: int, ref: npt.NDArray[np.float64], max_distance: float
) -> tuple[_Scene, npt.NDArray[np.uint8]]:
    """Laser channel minus the larger other channel, saturated at 0, max of column pairs.

    Returns the scene for the fit and the (H, ceil(W / 2)) uint8 score of columns (2i, 2i + 1).

    Works on the interleaved buffer (rows of R G B R G B ...): comparing it with itself
    shifted by a channel offset lines up a pixel's channels, which is about twice as fast
    as splitting the planes first.
    """
    h, w = image.shape[:2]
    flat = image.reshape(h, 3 * w)
    lo, hi = (k for k in range(3) if k != channel)
    n = 3 * w - 2
    pairs_w = (w + 1) // 2
    other, score = _scratch((h, 3 * w), (h, 6 * pairs_w))  # an odd width gets one empty pixel
    other[:, n:] = 0
    score[:, n:] = 0
    cv2.max(flat[:, lo : lo + n], flat[:, hi : hi + n], dst=other[:, :n])  # at 3 * pixel
    cv2.subtract(flat[:, channel : channel + n], other[:, :n], dst=score[:, :n])
    scene = _Scene(
        image.reshape(-1), other.reshape(-1), score.reshape(-1), w, channel, ref, max_distance
    )
    pairs = score.reshape(h, pairs_w, 6)
    # cv2.max of two uint8 channels is uint8 (OpenCV's stubs say only "numeric").
    return scene, cast(
        npt.NDArray[np.uint8], cv2.max(cv2.extractChannel(pairs, 0), cv2.extractChannel(pairs, 3))
    )


def _scratch(
    other_shape: tuple[int, int], score_shape: tuple[int, int]
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """This thread's two image-sized uint8 buffers of `_score`, reused from frame to frame:
    where the allocator hands freed memory back to the system between frames, allocating a
    megabyte twice a frame costs more in page faults than the score itself. Each call of
    `detect_stripe` uses them only until it returns."""
    cached = getattr(_SCRATCH, "arrays", None)
    if cached is None or cached[0].shape != other_shape or cached[1].shape != score_shape:
        cached = (np.empty(other_shape, np.uint8), np.empty(score_shape, np.uint8))
        _SCRATCH.arrays = cached
    return cached


def _better_of_pair(
    rows: npt.NDArray[np.intp], pairs: npt.NDArray[np.intp], scene: _Scene
) -> npt.NDArray[np.intp]:
    """The column of each column pair (2i, 2i + 1) whose score is larger."""
    at = 3 * (rows * (6 * ((scene.width + 1) // 2) // 3) + 2 * pairs)
    return 2 * pairs + (np.take(scene.score, at + 3) > np.take(scene.score, at))


def _fit_rows(
    rows: npt.NDArray[np.intp], cols: npt.NDArray[np.intp], scene: _Scene
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.bool_],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """Sub-pixel column, acceptance, profile sigma [px] and height [8-bit units] of one
    candidate column per row.

    Vectorised over rows with the window offset as the first axis, (2 hw + 1, n), so every
    step is a short loop of long row-wide operations. Candidates closer than the window's
    half-width to the left or right image border are not accepted.
    """
    n = rows.size
    hw = _HALF_WINDOW
    width = scene.width
    offsets = np.arange(-hw, hw + 1)[:, None]
    base = rows * width
    in_frame = (cols >= hw) & (cols < width - hw)
    cols = np.clip(cols, hw, width - 1 - hw)

    def read(
        pixels: npt.NDArray[np.intp],
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        at = 3 * (pixels + offsets)  # (2hw + 1, m) byte offsets of the window's pixels
        laser = np.take(scene.rgb, at + scene.channel)
        return laser.astype(np.float32) - np.take(scene.other, at), laser == 255

    s, sat = read(base + cols)  # (2hw + 1, n) score and clipped laser channel
    # Re-centre on the profile's maximum, or, where the laser channel clips near the centre
    # (the score dips there), on the middle of the clipped samples; re-read rows that moved.
    shift = s[hw - _SEARCH : hw + _SEARCH + 1].argmax(axis=0) - _SEARCH
    row_clipped = sat[hw - _SEARCH - 1 : hw + _SEARCH + 2].any(axis=0)
    clipped = np.flatnonzero(row_clipped)
    if clipped.size:
        run = sat[hw // 2 : hw + hw // 2 + 1, clipped]
        mid = (run * offsets[hw // 2 : hw + hw // 2 + 1]).sum(axis=0) / run.sum(axis=0)
        shift[clipped] = np.rint(mid).astype(np.intp)
    cols = np.clip(cols + shift, hw, width - 1 - hw)
    moved = np.flatnonzero(shift)
    if moved.size:
        s[:, moved], sat[:, moved] = read(base[moved] + cols[moved])

    # Background: the lower flank, so a blob on one side does not lift it.
    left_level = s[:_FLANK].sum(axis=0)
    right_level = s[-_FLANK:].sum(axis=0)
    use_left = left_level <= right_level
    q = s - np.minimum(left_level, right_level) * np.float32(1.0 / _FLANK)
    peak = q[hw - 2 : hw + 3].max(axis=0)

    # The contiguous, unimodal core: walk out from the centre on both sides at once while
    # samples stay above the threshold and do not climb again (a blob, a second line).
    # Clipped samples belong to the core, and the climb test starts after them. A clipped
    # stripe keeps few unclipped samples above that threshold, so its fit reaches further
    # down its flanks, where its high contrast still beats the noise.
    halves = np.concatenate((q[hw:], q[hw::-1]), axis=1)  # (hw + 1, 2n)
    halves_sat = np.concatenate((sat[hw:], sat[hw::-1]), axis=1)
    peak2 = np.concatenate((peak, peak))
    thr = np.float32(_FIT_FRACTION) * peak2
    thr_fit = np.where(
        np.concatenate((row_clipped, row_clipped)),
        np.maximum(np.float32(_FIT_FRACTION_CLIPPED) * peak2, np.float32(_FIT_FLOOR)),
        thr,
    )
    lowest = np.where(halves_sat, np.float32(np.inf), halves)
    for i in range(1, hw + 1):
        np.minimum(lowest[i - 1], lowest[i], out=lowest[i])
    unimodal = halves_sat | (halves <= lowest + (np.float32(0.1) * peak2 + np.float32(6.0)))
    # Core and fit halves side by side, (hw + 1, 4n), so one pass walks out both.
    core_fit = unimodal[:, None] & (
        halves_sat[:, None] | (halves[:, None] > np.stack((thr, thr_fit)))
    )
    core_fit = core_fit.reshape(hw + 1, 4 * n)
    for i in range(1, hw + 1):
        core_fit[i] &= core_fit[i - 1]
    core_halves, fit_halves = core_fit[:, : 2 * n], core_fit[:, 2 * n :]
    too_wide = core_halves[hw, :n] | core_halves[hw, n:]  # the core fills the window on a side
    core = np.concatenate((core_halves[:0:-1, n:], core_halves[:, :n]))
    fit = np.concatenate((fit_halves[:0:-1, n:], fit_halves[:, :n])) & ~sat

    # Weighted least squares of ln q = a0 + a1 x + a2 x^2 over the unclipped core (weights
    # q^2 make it a Gaussian fit under additive noise), and the core's centroid. Weights
    # are scaled by the peak so float32 sums keep their precision.
    q_fit = np.maximum(q, np.float32(1e-3))
    q_rel = q_fit * (np.float32(1.0) / np.maximum(peak, np.float32(1.0)))
    wgt = q_rel * q_rel * fit
    s0, s1, s2, s3, s4 = (_POWERS @ wgt).astype(np.float64)
    t0, t1, t2 = (_POWERS[:3] @ (wgt * np.log(q_rel))).astype(np.float64)
    c0, c1 = (_POWERS[:2] @ (q_rel * core)).astype(np.float64)
    # Cramer's rule for the 3x3 normal equations; det cancels in the vertex -a1 / (2 a2).
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    a1n = s0 * (t1 * s4 - s3 * t2) - t0 * (s1 * s4 - s3 * s2) + s2 * (s1 * t2 - t1 * s2)
    a2n = s0 * (s2 * t2 - t1 * s3) - s1 * (s1 * t2 - t1 * s2) + t0 * (s1 * s3 - s2 * s2)
    with np.errstate(divide="ignore", invalid="ignore"):
        a2 = a2n / det  # = -1 / (2 sigma^2)
        mu_fit = -0.5 * a1n / a2n
        mu_cen = c1 / c0
        sigma = np.sqrt(-0.5 / a2)
    fit_ok = (fit.sum(axis=0) >= 3) & (a2 < 0.0) & (np.abs(mu_fit - mu_cen) < 1.5)
    mu = np.where(fit_ok, mu_fit, mu_cen)
    sigma = np.where(fit_ok, sigma, core.sum(axis=0) / 3.6)  # a core spans about +-1.8 sigma

    # Colour of the added light: centre pixel minus the chosen flank's mean pixel.
    centre = base + cols
    flank = np.where(use_left, centre - hw, centre + hw - _FLANK + 1)
    at = 3 * np.stack((centre, flank, flank + 1, flank + 2))[..., None] + np.arange(3)
    rgb = np.take(scene.rgb, at).astype(np.float64)  # (1 + FLANK, n, 3)
    added = rgb[0] - (rgb[1] + rgb[2] + rgb[3]) * (1.0 / 3.0)  # (n, 3)
    ch, ref = scene.channel, scene.ref
    lo, hi = (k for k in range(3) if k != ch)
    with np.errstate(divide="ignore", invalid="ignore"):
        scaled = added * (ref[ch] / added[:, ch])[:, None]
    distance = np.sqrt(((scaled - ref) ** 2).sum(axis=1))
    # Where the laser channel clips, the added light's true laser part is unknown (larger
    # than measured), so the distance overstates; the laser channel must dominate instead.
    dominant = added[:, ch] >= _CLIPPED_DOMINANCE * np.maximum(added[:, lo], added[:, hi])
    colour_ok = np.where(row_clipped, dominant, distance <= scene.max_distance)

    ok = (
        in_frame
        & (c0 > 0.0)
        & ~too_wide
        & (np.abs(mu) <= hw - _FLANK)
        & (sigma <= _MAX_SIGMA_PX)
        & (added[:, ch] > 0.0)
        & colour_ok
    )
    return cols + mu, ok, sigma.astype(np.float64), peak.astype(np.float64)


def _plateau_rows(
    rows: npt.NDArray[np.intp], cols: npt.NDArray[np.intp], scene: _Scene, min_contrast: float
) -> (
    tuple[
        npt.NDArray[np.intp],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
    ]
    | None
):
    """The rows whose stripe has a flat top under 255 (see `_PLATEAU_LEVEL`), as indices into
    `rows`, with each one's sub-pixel column, acceptance, sigma [px] (the half-height width /
    2.355) and height over the background [8-bit units]; None when no row has one.

    The flat top is the contiguous run, through the brightest laser-channel sample within 4 px
    of the candidate column, of samples within `_PLATEAU_TOL` of it (a single sample under it
    between two on it does not end it). It is taken for one when the score dips in its middle
    (`_PLATEAU_DIP`) or it is flat enough (`_PLATEAU_FLATNESS`); the other rows are left to
    the Gaussian fit. The background is the lower of the window's two end levels (3 samples
    each); the centre is the middle of the two half-height crossings, interpolated. Accepted
    when the top stands `min_contrast` over the background, the crossings and the window lie
    inside the image's row, and the laser channel exceeds the other two by `_PLATEAU_MARGIN`
    on the top (white glare tops out in every channel).
    """
    hw = _PLATEAU_HALF_WINDOW
    width = scene.width
    n = rows.size
    if n == 0 or width < 2 * hw + 1:
        return None
    c = np.clip(cols, hw, width - 1 - hw)
    # The top first, near the candidate: most rows are not bright enough, and are left at once.
    near = np.take(scene.rgb, 3 * (rows * width + c + np.arange(-4, 5)[:, None]) + scene.channel)
    top_near = near.max(axis=0)
    flat_near = (near >= top_near - _PLATEAU_TOL).sum(axis=0) >= _PLATEAU_MIN_PX - 1
    bright = np.flatnonzero((top_near >= _PLATEAU_LEVEL) & (top_near < 255) & flat_near)
    if bright.size == 0:
        return None
    rows, cols, c = rows[bright], cols[bright], c[bright]
    n = bright.size
    at = 3 * (rows * width + c + np.arange(-hw, hw + 1)[:, None])  # (2 hw + 1, n)
    laser = np.take(scene.rgb, at + scene.channel).astype(np.float32)
    k = laser[hw - 4 : hw + 5].argmax(axis=0) + hw - 4
    i = np.arange(n)
    top = laser[k, i]
    on = laser >= top - _PLATEAU_TOL
    # A single sample under it between two on it is the speckle's, not the top's end.
    on[1:-1] |= on[:-2] & on[2:]
    # The run through k: from after the last sample off the top at or before k to before the
    # first one at or after it.
    span = np.arange(2 * hw + 1)[:, None]
    first = _last_at_or_before(~on, span, k) + 1
    last = _first_at_or_after(~on, span, k) - 1
    run = last - first + 1
    flat = (run >= _PLATEAU_MIN_PX) & (run <= _PLATEAU_MAX_PX)
    if not flat.any():
        return None
    sel = np.flatnonzero(flat)
    laser, first, last, top = laser[:, sel], first[sel], last[sel], top[sel]
    m = sel.size
    j = np.arange(m)
    background = np.minimum(laser[:_FLANK].mean(axis=0), laser[-_FLANK:].mean(axis=0))
    half = 0.5 * (top + background)
    # The half-height crossings: the nearest sample under `half` outside the top on each side.
    under = laser < half
    left = _last_at_or_before(under, span, first)
    right = _first_at_or_after(under, span, last)
    found_left, found_right = left >= 0, right <= 2 * hw
    left, right = np.maximum(left, 0), np.minimum(right, 2 * hw)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo_l, hi_l = laser[left, j], laser[np.minimum(left + 1, 2 * hw), j]
        x_left = left + (half - lo_l) / (hi_l - lo_l)
        lo_r, hi_r = laser[right, j], laser[np.maximum(right - 1, 0), j]
        x_right = right - (half - lo_r) / (hi_r - lo_r)
    other = np.take(scene.other, at[:, sel]).astype(np.float32)
    on_top = (span >= first) & (span <= last)
    margin = ((laser - other) * on_top).sum(axis=0) / on_top.sum(axis=0)
    centre = 0.5 * (x_left + x_right) - hw + c[sel]
    sigma = (x_right - x_left) / FWHM_PER_SIGMA
    score = laser - other
    third = (last - first + 1) // 3
    middle = (span >= first + third) & (span <= last - third)
    around = (span >= first - 2) & (span <= last + 2)
    dip = (score * middle).sum(axis=0) / middle.sum(axis=0)
    # Crossings that meet (a top only as wide as the half-height band) are a flat top too.
    with np.errstate(divide="ignore"):
        flatness = (last - first + 1) / (x_right - x_left)
    plateau = (dip < _PLATEAU_DIP * np.where(around, score, -np.inf).max(axis=0)) | (
        flatness >= _PLATEAU_FLATNESS
    )
    ok = (
        found_left
        & found_right
        & np.isfinite(centre)
        & (top - background >= min_contrast)
        & (margin >= _PLATEAU_MARGIN)
        & (c[sel] == cols[sel])  # the window lies inside the image
    )
    if not plateau.any():
        return None
    height = top - background
    return (
        bright[sel[plateau]],
        centre[plateau].astype(np.float64),
        ok[plateau],
        sigma[plateau].astype(np.float64),
        height[plateau].astype(np.float64),
    )


def _last_at_or_before(
    mask: npt.NDArray[np.bool_], span: npt.NDArray[np.intp], at: npt.NDArray[np.intp]
) -> npt.NDArray[np.intp]:
    """Per column of `mask` (L, n): the last index <= `at` (n,) where it holds, -1 if none
    (`span`: arange(L)[:, None])."""
    latest = np.maximum.accumulate(np.where(mask, span, -1), axis=0)
    return cast(npt.NDArray[np.intp], latest[at, np.arange(mask.shape[1])])


def _first_at_or_after(
    mask: npt.NDArray[np.bool_], span: npt.NDArray[np.intp], at: npt.NDArray[np.intp]
) -> npt.NDArray[np.intp]:
    """Per column of `mask` (L, n): the first index >= `at` (n,) where it holds, L if none."""
    length = mask.shape[0]
    soonest = np.minimum.accumulate(np.where(mask, span, length)[::-1], axis=0)[::-1]
    return cast(npt.NDArray[np.intp], soonest[at, np.arange(mask.shape[1])])


def laser_mask(
    shape: tuple[int, ...], peaks: npt.ArrayLike, half_width_px: float = 6.0
) -> npt.NDArray[np.bool_]:
    """Bool mask of the laser pixels around detected peaks (e.g. a tracker's `ignore`).

    Args:
        shape: image shape (H, W) or (H, W, C).
        peaks: (N, 2) [row, col] from `detect_peaks`.
        half_width_px: pixels each side of a peak marked as laser [px]; a stripe of Gaussian
            sigma s has under 1 % of its peak beyond 3 s.

    Returns:
        bool (H, W), True on the stripe. Rows next to a detected row are marked too, so a
        row the detector dropped as weak does not leave a gap.
    """
    h, w = int(shape[0]), int(shape[1])
    rc = np.asarray(peaks, dtype=np.float64).reshape(-1, 2)
    mask = np.zeros((h, w), np.uint8)
    if rc.shape[0] == 0:
        return mask.view(bool)
    r = np.clip(np.rint(rc[:, 0]).astype(np.intp), 0, h - 1)
    lo = np.clip(np.floor(rc[:, 1] - half_width_px).astype(np.intp), 0, w)
    hi = np.clip(np.ceil(rc[:, 1] + half_width_px).astype(np.intp) + 1, 0, w)
    span = int(np.max(hi - lo, initial=0))
    cols = lo[:, None] + np.arange(span)
    inside = cols < hi[:, None]
    mask.reshape(-1)[(r[:, None] * w + cols)[inside]] = 1
    return cv2.dilate(mask, _ROW_NEIGHBOURS).view(bool)


@dataclass(frozen=True)
class LaserConfig(Settings):
    """The stripe emitter on the forearm (a plane of light): what the pipeline looks for."""

    SECTION = "laser"

    fan_deg: float = setting(64.0, unit="deg", ge=1.0, le=170.0)
    color_rgb: tuple[int, int, int] = setting((40, 255, 60), ge=0, le=255, length=3)

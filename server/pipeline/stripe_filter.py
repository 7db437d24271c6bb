"""Which of a frame's peaks are the laser stripe.

`detect_stripe` finds at most one narrow, laser-coloured peak per image row. Most are the
stripe; some are not: marine snow the sheet lights in the water (bright specks a few rows
tall, anywhere along the sheet), green algae and other greenish texture in rows the stripe
does not reach, the edges of a green blob. Each would triangulate to a point where no
surface is. `StripeFilter` keeps the peaks that behave like the stripe:

1. Continuity along the rows, and the profile's width: the stripe is a curve, so a peak of
   it has others near its local line (through it, fitted to the peaks within `SUPPORT_ROWS`
   rows near it), on whose lines it lies too, and whose profile is about as wide as its own
   (within `WIDTH_RATIO`). Each peak is linked to the nearest such peak above it; the
   chains of links are the stripe's pieces, bridging rows where it is dim or broken. A piece is the stripe when it
   has at least `MIN_SUPPORT` peaks and is longer than `ELONGATION` times its light's width
   (FWHM): a lit speck of marine snow is a few rows tall and off the stripe's line, a green
   blob or an algae clump is about as tall as it is wide, and its rows' widths change.
2. Continuity from frame to frame: the sweep moves the stripe little between frames, so a
   peak outside the stripe's pieces is still kept when the previous frame had light in its
   row where the stripe's shift since then puts it (the median column change over the rows
   with a peak in both frames, within `FRAME_TOL_PX`, and nearer there than where that light
   was; within `motion_px` of the previous frame's light when too few rows give that shift).
   A lit speck is in the sheet for one frame and stays where it is while the stripe moves
   on; a stone or the edge of an object stays in the stripe frame after frame (the first
   frame it shows in, its piece is lost).
3. Light that stays put is not the stripe: a peak whose pixel (within `FRAME_TOL_PX`) was
   lit in its row in one of the last `STATIC_FRAMES` frames, when the stripe was at least
   `STATIC_BASELINE_PX` away from where it is now (the median shifts between them added up),
   is a static feature (a patch of green algae, a green sponge) and dropped, whatever rules 1
   and 2 said. The sweep moves the stripe 2-4 px per frame, within `FRAME_TOL_PX` of standing
   still: only over several frames does a fixed patch part from the stripe. Kept, its pixel
   would triangulate on every frame's plane: a column of points along its ray.

The plane's geometry (a point must lie inside the fan, in front of the emitter, within the
depth range) is checked on the triangulated points (`server.pipeline.reconstruction.in_laser_fan`
and the depth limits of `ScanReconstructor`).

Lengths in rows are given for a 480-row image and scaled with its height; columns are given
for a 640-column one and scaled up for wider images only (the stripe's noise in pixels does
not shrink with the image). Peaks are raw pixels [row, col] as `detect_stripe` gives them.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import numpy.typing as npt

from server.pipeline.laser import FWHM_PER_SIGMA, StripePeaks

__all__ = ["StripeFilter"]

REFERENCE_ROWS = 480
REFERENCE_COLS = 640
# A peak's local line: through it, fitted to the peaks within this many rows [rows at 480];
# those within SUPPORT_PX of it [px at 640] (the stripe's noise) and with a
# profile sigma within WIDTH_RATIO of its own are its neighbours on the stripe. Sigmas under
# MIN_SIGMA_PX count as that (narrower is not measured: the fit falls back on the core).
SUPPORT_ROWS = 20
SUPPORT_PX = 4.0
WIDTH_RATIO = 2.5
MIN_SIGMA_PX = 0.5
# A piece of stripe has at least this many peaks [peaks at 480 rows] and spans at least
# ELONGATION times its mean FWHM in rows.
MIN_SUPPORT = 8
MIN_SUPPORT_FLOOR = 4
MIN_SUPPORT_ROWS = 5
ELONGATION = 5.0
# A peak continues the previous frame's light within this of it, after the stripe's shift
# between the frames [px at 640]; the shift needs this many rows with a peak in both
# frames, else the peak needs only to be within `motion_px` of the previous frame's light.
FRAME_TOL_PX = 4.0
MIN_SHIFT_ROWS = 5
# Static light: the frames remembered, and how far the stripe must have moved since one of
# them for its light at a peak's pixel to say the pixel is lit whatever the laser does [px at 640].
STATIC_FRAMES = 12
STATIC_BASELINE_PX = 3.0 * FRAME_TOL_PX
_LOG_WIDTH_RATIO = np.float32(np.log(WIDTH_RATIO))
# Pointer-jumping rounds that find each chain's first peak: 2^k >= any chain's length.
_JUMPS = 10


class StripeFilter:
    """Keeps the peaks of each frame that are the laser stripe (see the module docstring).

    One per scan, fed every frame in order (it remembers the previous frame's light); not
    thread-safe.

    Args:
        image_size: (width, height) of the frames [px].
        motion_px: how far the stripe may move between two frames [px at this image's width]
            when its shift cannot be measured.
    """

    def __init__(self, image_size: tuple[int, int], motion_px: float) -> None:
        w, h = image_size
        col_scale = max(w / REFERENCE_COLS, 1.0)
        row_scale = h / REFERENCE_ROWS
        self.support_rows = max(MIN_SUPPORT_ROWS, round(SUPPORT_ROWS * row_scale))
        self.min_support = max(MIN_SUPPORT_FLOOR, round(MIN_SUPPORT * row_scale))
        self.support_px = SUPPORT_PX * col_scale
        self.frame_tol_px = FRAME_TOL_PX * col_scale
        self.static_baseline_px = STATIC_BASELINE_PX * col_scale
        self.motion_px = float(motion_px)
        self._height = h
        # The last frames' light, newest first: its column per row (NaN: none), and the
        # stripe's shift from each of them to the newest [px] (NaN: not measured).
        self._light = np.full((0, h), np.nan)
        self._moved = np.zeros(0)

    def __call__(self, stripe: StripePeaks) -> npt.NDArray[np.float64]:
        """The stripe's peaks (M, 2) [row, col] among a frame's `stripe` peaks, in order."""
        peaks = stripe.peaks
        rows = peaks[:, 0].astype(np.intp)
        cols = peaks[:, 1]
        shift = self._shift(rows, cols)
        keep = self._pieces(rows, cols, stripe.sigma_px) | self._follows(rows, cols, shift)
        keep &= ~self._static(rows, cols, shift)
        self._remember(rows, cols, shift)
        return peaks[keep]

    # -- internals -------------------------------------------------------------------------

    def _pieces(
        self,
        rows: npt.NDArray[np.intp],
        cols: npt.NDArray[np.float64],
        sigma_px: npt.NDArray[np.float64],
    ) -> npt.NDArray[np.bool_]:
        """Which peaks (sorted by row, at most one per row) lie on pieces of stripe."""
        n = len(rows)
        if n == 0:
            return np.zeros(0, dtype=bool)
        r = self.support_rows
        # Neighbours by list position: at most one peak per row, so those within r rows
        # are within r positions. Windows (n, 2r + 1) of the lists padded with peaks too far
        # to count: r above (nearest last), the peak itself, r below.
        f32 = np.float32
        row32, col32 = rows.astype(f32), cols.astype(f32)
        log_sigma = np.log(np.maximum(sigma_px, MIN_SIGMA_PX)).astype(f32)
        d_row = _windows(row32, r, -1e6) - row32[:, None]
        d_col = _windows(col32, r, 0.0) - col32[:, None]
        near = np.abs(d_row) <= r
        near[:, r] = False
        # The local slope: least squares of the line through the peak over its neighbours,
        # refitted over those near the line (a speck beside a stripe, rows off it above and
        # below alike, gets a steep line through nothing but itself).
        # Both sums of each least-squares fit in one reduction over (column, row) offsets.
        d_col_row = np.stack((d_col, d_row))
        w = near * d_row
        for tol in (3.0 * self.support_px, self.support_px):
            sums = (w * d_col_row).sum(axis=2)
            slope = sums[0] / np.maximum(sums[1], f32(1e-6))
            off_line = np.abs(d_col - slope[:, None] * d_row)
            w = (near & (off_line <= tol)) * d_row
        d_log_sigma = _windows(log_sigma, r, 0.0) - log_sigma[:, None]
        linked = near & (off_line <= self.support_px) & (np.abs(d_log_sigma) <= _LOG_WIDTH_RATIO)
        # Both ways: each lies on the other's line (a line through a speck may pass through
        # a peak of the stripe, the stripe's line not through the speck). Peak i + o holds
        # i's link in its column for the offset -o.
        linked = _both_ways(linked, r)
        # Each peak's link: the nearest linked peak above it (itself when none); the chains
        # of links are the pieces, named by their first peak.
        above = linked[:, r - 1 :: -1]  # nearest first
        first = above.argmax(axis=1)
        parent = np.where(above[np.arange(n), first], np.arange(n) - 1 - first, np.arange(n))
        for _ in range(_JUMPS):
            parent = parent[parent]
        count = np.bincount(parent, minlength=n)
        top = rows  # a chain's first peak is its top row (links go up)
        bottom = np.zeros(n, dtype=np.intp)
        np.maximum.at(bottom, parent, rows)
        sigma = np.maximum(sigma_px, MIN_SIGMA_PX)
        fwhm = np.bincount(parent, weights=sigma, minlength=n) * FWHM_PER_SIGMA
        fwhm /= np.maximum(count, 1)
        piece = (count >= self.min_support) & (bottom - top + 1 >= ELONGATION * fwhm)
        return piece[parent]

    def _shift(self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.float64]) -> float:
        """The stripe's column shift since the previous frame [px]: the median change over
        the rows with light in both (NaN: fewer than `MIN_SHIFT_ROWS` such rows)."""
        if len(self._light) == 0 or len(rows) == 0:
            return math.nan
        before = self._light[0, rows]
        both = np.isfinite(before)
        if int(both.sum()) < MIN_SHIFT_ROWS:
            return math.nan
        return float(np.median(cols[both] - before[both]))

    def _follows(
        self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.float64], shift: float
    ) -> npt.NDArray[np.bool_]:
        """Which peaks have the previous frame's light in their row, moved by the stripe's
        `shift` since then, and are nearer there than where it was (see the module docstring)."""
        if len(self._light) == 0 or len(rows) == 0:
            return np.zeros(len(rows), dtype=bool)
        before = self._light[0, rows]
        if math.isnan(shift):
            return np.abs(cols - before) <= self.motion_px
        off = np.abs(cols - (before + shift))
        # Strictly nearer where the stripe went: a patch that stays put, its peak a pixel or
        # two from where it was, is within the tolerance of a stripe moving 3 px as well.
        return (off <= self.frame_tol_px) & (off < np.abs(cols - before))

    def _static(
        self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.float64], shift: float
    ) -> npt.NDArray[np.bool_]:
        """Which peaks sit where a remembered frame had light while the stripe was at least
        `static_baseline_px` away (see the module docstring)."""
        moved = self._moved + shift
        far = np.abs(moved) >= self.static_baseline_px  # NaN (not measured) is never far
        if len(rows) == 0 or not far.any():
            return np.zeros(len(rows), dtype=bool)
        then = self._light[far][:, rows]
        return cast("npt.NDArray[np.bool_]", (np.abs(then - cols) <= self.frame_tol_px).any(axis=0))

    def _remember(
        self, rows: npt.NDArray[np.intp], cols: npt.NDArray[np.float64], shift: float
    ) -> None:
        """This frame's light (every peak) for the next frames, and the shifts to it."""
        light = np.full((1, self._height), np.nan)
        light[0, rows] = cols
        keep = STATIC_FRAMES - 1
        self._light = np.concatenate((light, self._light[:keep]))
        self._moved = np.concatenate(([0.0], (self._moved + shift)[:keep]))


def _both_ways(linked: npt.NDArray[np.bool_], r: int) -> npt.NDArray[np.bool_]:
    """Links (n, 2r + 1) by offset (column k: peak i to peak i + k - r) kept only where the
    other peak links back: linked[i, k] and linked[i + k - r, 2r - k], False past the ends.

    All offsets at once: a strided view of the padded links whose (i, k) is
    padded[i + k, 2r - k] (flat (i + k)(2r + 1) + 2r - k = i (2r + 1) + 2r k + 2r)."""
    n, width = linked.shape
    pad = np.zeros((r, width), bool)
    padded = np.ascontiguousarray(np.concatenate((pad, linked, pad)))
    back = np.ndarray((n, width), bool, padded, offset=2 * r, strides=(width, 2 * r))
    return linked & back


def _windows(values: npt.NDArray[np.float32], r: int, fill: float) -> npt.NDArray[np.float32]:
    """(n, 2r + 1) read-only view: row i holds values[i - r : i + r + 1], `fill` past the ends."""
    pad = np.full(r, fill, dtype=values.dtype)
    padded = np.concatenate((pad, values, pad))
    step = padded.strides[0]
    # np.ndarray over the buffer: the same view as `as_strided`, without its Python overhead.
    view = np.ndarray((len(values), 2 * r + 1), padded.dtype, padded, strides=(step, step))
    view.flags.writeable = False
    return cast(npt.NDArray[np.float32], view)

"""Floor-patch template tracking (paper section II): ESM on the similarity group, coarse to fine.

Efficient Second-order Minimization (Benhimane & Malis 2004) estimates the warp of a fixed
template taken from the first frame. The warp is a 2D similarity (x, y, theta, scale): a
group, so each step is composed on the right, H <- H exp(sum_k x_k A_k), and the ESM Jacobian
is the mean of the template's and the warped frame's gradients times the constant Jacobian
of the group at identity. The template's part is computed once per pyramid level.

- Pyramid: each frame is cropped around the predicted template, lightly blurred and reduced
  with pyrDown; levels run coarse to fine, each warm-started by the one before, the first by
  the previous frame's pose (or a given start). The finest level of a large template uses
  every second row and column.
- Basin: when the coarsest level does not lock from the warm start, a masked normalised
  correlation search over +-search_px at that level restarts it from the best match.
- Photometric gain and bias are estimated with the pose at the two finest levels, so slow
  lighting changes do not bias it. Per-pixel robust weights (Huber on coarse levels,
  Tukey's biweight on the finest) keep unmasked glints and stripe light from pulling it.
- `ignore` (for example the laser pixels from `laser_mask`) is warped with the pose and left
  out of the error and of the gradients next to it.
- Loss of track: the result is `converged=False` (and the tracker keeps its last good pose)
  when the finest level does not converge, its correlation with the template (over inliers)
  drops under `min_correlation`, too little of the template is visible, or the scale leaves
  its range. A frame lost that way is tried once more, from the warm start with no
  search and three times the finest level's iterations, so that a mask covering most of
  the coarse template (the stripe over green algae) cannot send the search astray; frames
  the first try locks are unchanged.

Pixel convention: integer coordinates are pixel centres (OpenCV). Template coordinates are
centred on the template: p = (u - (w - 1) / 2, v - (h - 1) / 2) for template pixel (u, v).
A pose maps p to the frame pixel q = scale * R(theta) p + (x, y).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError

__all__ = ["TemplateTracker", "TrackResult"]

_SENTINEL = -1.0e6  # value of warped pixels that fall outside the frame crop
# Warped values below this touched the sentinel: bilinear weights are multiples of 1/1024,
# so even the smallest share of it leaves a value under -900, while gray levels are >= 0.
_OUTSIDE = -0.5
_HUBER_K = 2.0  # Huber threshold in robust standard deviations of the residual (coarse levels)
_TUKEY_C = 4.685  # Tukey biweight cut-off in robust standard deviations (finest level)
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_SQUARE3 = np.ones((3, 3), np.uint8)
_BLUR_SIGMA_PX = 0.7
_SCALE_SUBSAMPLE = 5  # every 5th residual gives the median for the robust scale
_MAX_SAMPLES = 12000  # levels with more interior pixels sample every second row and column
# A frame the usual path loses is tried again with this many times the finest level's iterations.
_RETRY_ITERATIONS_FACTOR = 3


@dataclass(frozen=True)
class TrackResult:
    """Pose of the template in one frame.

    Attributes:
        x, y: template centroid in the frame [px, pixel centres as in OpenCV].
        theta: angle of the template's x axis from the image +x axis toward +y [rad].
        scale: template size in the frame / template size in the first frame (the ratio
            Z0 / Zt of camera-to-floor distances for a camera looking down at a flat floor).
        converged: True when the pose is locked; False reports loss of track (the pose is
            then the tracker's last good one).
        iterations: ESM iterations spent, all pyramid levels together.
        rms: robust residual of the finest level [gray levels], after gain and bias.
        correlation: zero-mean normalised cross-correlation of template and warped frame.
        visible: fraction of template pixels used at the finest level (inside the frame and
            not ignored).
        gain, bias: photometric model frame ~ gain * template + bias.
    """

    x: float
    y: float
    theta: float
    scale: float
    converged: bool
    iterations: int
    rms: float
    correlation: float
    visible: float
    gain: float = 1.0
    bias: float = 0.0

    def matrix(self) -> npt.NDArray[np.float64]:
        """(3, 3) map from template-centred coordinates to frame pixels."""
        c = self.scale * math.cos(self.theta)
        s = self.scale * math.sin(self.theta)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class _Level:
    """One pyramid level of the template and its precomputed ESM data."""

    factor: int  # level pixel = factor * full-resolution pixel
    size: tuple[int, int]  # (w, h) of the template at this level [level px]
    centre: tuple[float, float]  # template-centred origin in template pixels [level px]
    stride: int  # the error uses every stride-th interior pixel in u and v
    template: npt.NDArray[np.float32]  # (h, w)
    template_range: tuple[float, float]  # (min, max) of the template [gray levels]
    interior: npt.NDArray[np.float32]  # (n,) template values of the sampled interior pixels
    interior64: npt.NDArray[np.float64]  # (n,) the same in float64, for the correlation
    half_grad_template: npt.NDArray[np.float32]  # (2, n) half of d/du, d/dv at the sampled pixels
    pxy: npt.NDArray[np.float32]  # (2, n) template-centred x, y of the sampled pixels [level px]
    radius: float  # half-diagonal [level px], to express angle steps as pixel motion
    max_iterations: int
    tolerance_px: float  # stop when the update moves no template corner further [level px]


class _Work:
    """Scratch arrays for the iterations at one level of (w, h) = `size` sampled every
    `stride`-th pixel: each frame's iterations reuse them instead of allocating images."""

    def __init__(self, size: tuple[int, int], stride: int) -> None:
        lw, lh = size
        sampled = (len(range(1, lh - 1, stride)), len(range(1, lw - 1, stride)))
        n = sampled[0] * sampled[1]
        self.warped = np.empty((lh, lw), np.float32)
        self.warped_mask = np.empty((lh, lw), np.uint8)
        self.jac = np.empty((6, n), np.float32)
        self.jac[5] = 1.0
        self.jw = np.empty((6, n), np.float32)
        self.values_2d = self.jac[4].reshape(sampled)
        self.grad = np.empty((2, n), np.float32)
        self.du_2d = self.grad[0].reshape(sampled)
        self.dv_2d = self.grad[1].reshape(sampled)
        self.by_u = np.empty((2, n), np.float32)
        self.by_v = np.empty((2, n), np.float32)
        self.tmp = np.empty(n, np.float32)
        self.residual = np.empty(n, np.float32)
        self.abs_res = np.empty(n, np.float32)
        self.weight = np.empty(n, np.float32)


# A frame the tracker accepts: RGB or gray, uint8 or float32 (checked by `_check_frame`).
_Frame = npt.NDArray[np.uint8] | npt.NDArray[np.float32]

# OpenCV's stubs type every output array as "any numeric"; the calls used here return the
# dtype of their input (cvtColor, GaussianBlur, pyrDown, dilate, warpAffine) or float32
# (matchTemplate), so the results are cast to that known dtype.


def _check_frame(frame: npt.NDArray[np.generic], name: str = "frame") -> _Frame:
    if (
        not isinstance(frame, np.ndarray)
        or frame.ndim not in (2, 3)
        or (frame.ndim == 3 and frame.shape[2] != 3)
    ):
        raise InvalidInputError(
            f"{name} must be RGB (H, W, 3) or gray (H, W), got shape {getattr(frame, 'shape', None)}"
        )
    if frame.dtype not in (np.uint8, np.float32):
        raise InvalidInputError(f"{name} must be uint8 or float32, got {frame.dtype}")
    return cast(_Frame, frame)


class TemplateTracker:
    """Track a rectangular floor patch from the first frame through later frames.

    Args:
        first_frame: RGB uint8 (H, W, 3) or gray (H, W) (uint8, or float32 gray levels >= 0).
        roi: (x, y, w, h) template rectangle in the first frame: top-left pixel and size [px].
        levels: pyramid levels; by default as many as keep the coarsest template >= 16 px
            (4 for 200 x 200).
        min_correlation: loss-of-track threshold on the final normalised cross-correlation.
        min_visible: loss-of-track threshold on the fraction of template pixels used.
        scale_range: (min, max) accepted scale; outside it the track is reported lost.
        search_px: margin [px] of frame around the predicted template read on each frame;
            the basin of convergence cannot exceed it.
        read_window: how the tracker reads pixels [y0, y1) x [x0, x1) of a frame, as
            `read_window(frame, x0, y0, x1, y1)` (same channels and dtype; e.g.
            `Lens.undistort_window`, the pinhole view of a raw frame, so that the template
            and its poses live in the pinhole geometry); by default the frame's slice.
        fine_tolerance_px, fine_iterations: the finest level stops once an update moves no
            template corner further than this [px], after at most this many iterations; a
            frame where it does not is a lost track. A camera that keeps moving (a vehicle
            on its way to a grasp, not a scan's hovering one) needs a looser tolerance.
    """

    def __init__(
        self,
        first_frame: npt.NDArray[np.generic],
        roi: tuple[int, int, int, int],
        *,
        levels: int | None = None,
        min_correlation: float = 0.6,
        min_visible: float = 0.4,
        scale_range: tuple[float, float] = (0.5, 2.0),
        search_px: int = 64,
        read_window: Callable[[_Frame, int, int, int, int], _Frame] | None = None,
        fine_tolerance_px: float = 0.005,
        fine_iterations: int = 10,
    ) -> None:
        frame = _check_frame(first_frame, "first_frame")
        fh, fw = frame.shape[:2]
        try:
            x, y, w, h = (int(v) for v in roi)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"roi must be (x, y, w, h) integers, got {roi!r}") from exc
        if w < 8 or h < 8 or x < 0 or y < 0 or x + w > fw or y + h > fh:
            raise InvalidInputError(
                f"roi (x, y, w, h) = {roi} must be at least 8 x 8 and inside the {fw} x {fh} frame"
            )
        if levels is None:
            levels = max(1, 1 + int(math.floor(math.log2(min(w, h) / 16.0))))
        if not 1 <= levels <= 6 or min(w, h) >> (levels - 1) < 8:
            raise InvalidInputError(
                f"levels must be 1..6 and leave the coarsest template >= 8 px, got {levels}"
            )
        self._min_correlation = float(min_correlation)
        self._min_visible = float(min_visible)
        self._scale_range = (float(scale_range[0]), float(scale_range[1]))
        self._search_px = int(search_px)
        self._read_window = read_window
        self._size = (w, h)
        self._pose = (x + (w - 1) / 2.0, y + (h - 1) / 2.0, 0.0, 1.0)  # last good pose
        self._photometric = (1.0, 0.0)
        self._scratch: dict[tuple[tuple[int, int], int], _Work] = {}

        # The template keeps made-up border values where the roi touches the frame's edge
        # rather than outside markers.
        pyramid, origin = self._pyramid(frame, self._pose, levels, mark_outside=False)
        self._levels: list[_Level] = []
        for lvl in range(levels):
            factor = 1 << lvl
            lw, lh = max(w >> lvl, 2), max(h >> lvl, 2)
            centre = ((lw - 1) / 2.0, (lh - 1) / 2.0)
            template = self._warp(
                pyramid[lvl], self._affine(self._pose, factor, centre, origin), (lw, lh)
            )
            # Above about 100 x 100 pixels every second row and column carry the error: a
            # quarter of the work for the finest level, and its noise is still far below 0.01 px.
            stride = 2 if (lw - 2) * (lh - 2) > _MAX_SAMPLES else 1
            du, dv = _differences(template, stride)
            vv, uu = np.mgrid[1 : lh - 1 : stride, 1 : lw - 1 : stride].astype(np.float32)
            interior = np.ascontiguousarray(template[1 : lh - 1 : stride, 1 : lw - 1 : stride])
            interior = interior.ravel()
            self._levels.append(
                _Level(
                    factor=factor,
                    size=(lw, lh),
                    centre=centre,
                    stride=stride,
                    template=template,
                    template_range=(float(template.min()), float(template.max())),
                    interior=interior,
                    interior64=interior.astype(np.float64),
                    half_grad_template=0.25 * np.stack((du, dv)),
                    pxy=np.stack(
                        ((uu - np.float32(centre[0])).ravel(), (vv - np.float32(centre[1])).ravel())
                    ),
                    radius=math.hypot(centre[0], centre[1]),
                    max_iterations=int(fine_iterations) if lvl == 0 else 15,
                    tolerance_px=float(fine_tolerance_px) if lvl == 0 else 0.1,
                )
            )
        if float(np.std(self._levels[0].interior)) < 1.0:
            raise InvalidInputError(
                f"roi {roi} has no texture to track (intensity std < 1 gray level)"
            )

    @property
    def size(self) -> tuple[int, int]:
        """Template (w, h) [px]."""
        return self._size

    def track(
        self,
        frame: npt.NDArray[np.generic],
        ignore: npt.NDArray[np.bool_] | None = None,
        *,
        start: tuple[float, float, float, float] | None = None,
    ) -> TrackResult:
        """Find the template in `frame`, starting from the last good pose.

        Args:
            frame: RGB uint8 (H, W, 3) or gray (H, W), the same camera as the first frame.
            ignore: optional bool (H, W), True on pixels to leave out (e.g. laser light).
            start: optional (x [px], y [px], theta [rad], scale) to start from instead.

        Returns:
            TrackResult; when `converged` is False the pose is the last good one.
        """
        gray = _check_frame(frame)
        if ignore is not None and (ignore.shape != gray.shape[:2]):
            raise InvalidInputError(
                f"ignore must be a bool mask of shape {gray.shape[:2]}, got {ignore.shape}"
            )
        pose = self._pose if start is None else tuple(float(v) for v in start)
        if len(pose) != 4 or not all(math.isfinite(v) for v in pose) or pose[3] <= 0:
            raise InvalidInputError(f"start must be finite (x, y, theta, scale > 0), got {start}")
        gain, bias = self._photometric if start is None else (1.0, 0.0)
        pyramid, origin = self._pyramid(gray, pose, len(self._levels))
        masks = (
            self._mask_pyramid(ignore, origin, [p.shape for p in pyramid])
            if ignore is not None
            else None
        )

        fit = self._coarse_to_fine(pyramid, masks, origin, pose, gain, bias, search=True)
        iterations = fit[6]
        if not self._locked(fit):
            # Lost by the usual path: a second, slower try, only for such frames (so a frame
            # the usual path keeps is unchanged, and costs no more). Where the stripe's light
            # crosses a patch that also lights up (green algae), the mask covers most of the
            # coarse template: a correlation search there locks onto the wrong floor, while
            # the previous frame's pose is still within the finer levels' basin. So the retry
            # starts from the warm start, searches nothing, and gives the finest level more
            # iterations to settle its robust weights.
            retry = self._coarse_to_fine(
                pyramid,
                masks,
                origin,
                pose,
                gain,
                bias,
                search=False,
                fine_iterations=_RETRY_ITERATIONS_FACTOR * self._levels[0].max_iterations,
            )
            iterations += retry[6]
            if self._locked(retry):
                fit = retry
        x, y, theta, scale, gain, bias, _, converged, rms, correlation, visible = fit
        if self._locked(fit):
            self._pose = (x, y, theta, scale)
            self._photometric = (gain, bias)
            return TrackResult(
                x, y, theta, scale, True, iterations, rms, correlation, visible, gain, bias
            )
        lx, ly, lt, ls = self._pose
        g0, b0 = self._photometric
        return TrackResult(lx, ly, lt, ls, False, iterations, rms, correlation, visible, g0, b0)

    def _locked(
        self, fit: tuple[float, float, float, float, float, float, int, bool, float, float, float]
    ) -> bool:
        """Whether a `_coarse_to_fine` fit is a lock (else the frame is a lost track)."""
        scale, converged, correlation, visible = fit[3], fit[7], fit[9], fit[10]
        return (
            converged
            and correlation >= self._min_correlation
            and visible >= self._min_visible
            and self._scale_range[0] <= scale <= self._scale_range[1]
        )

    def _coarse_to_fine(
        self,
        pyramid: list[npt.NDArray[np.float32]],
        masks: list[npt.NDArray[np.uint8]] | None,
        origin: tuple[int, int],
        pose: tuple[float, float, float, float],
        gain: float,
        bias: float,
        *,
        search: bool,
        fine_iterations: int | None = None,
    ) -> tuple[float, float, float, float, float, float, int, bool, float, float, float]:
        """The levels coarse to fine from `pose`: the finest level's fit (pose [px, rad],
        gain, bias, converged, rms, correlation, visible) with the iterations of all levels.

        `search`: a coarsest level that does not lock may restart from a correlation search;
        `fine_iterations`: the finest level's budget instead of its own."""
        iterations = 0
        rms = correlation = visible = 0.0
        converged = False
        x, y, theta, scale = pose
        top = len(self._levels) - 1
        for lvl in range(top, -1, -1):
            level = self._levels[lvl]
            mask = None if masks is None else masks[lvl]
            budget = fine_iterations if lvl == 0 else None
            fit = self._solve_level(
                level,
                pyramid[lvl],
                mask,
                origin,
                (x, y, theta, scale),
                gain,
                bias,
                lvl in (0, top),
                budget,
            )
            if search and lvl == top and not (fit[7] and fit[9] >= self._min_correlation):
                # The warm start is out of the coarsest level's basin: search exhaustively
                # and refit from the best match, keeping whichever correlates better.
                found = self._coarse_search(pyramid[lvl], mask, origin, (x, y, theta, scale))
                if found != (x, y, theta, scale):
                    iterations += fit[6]
                    refit = self._solve_level(level, pyramid[lvl], mask, origin, found, gain, bias)
                    fit = refit if refit[9] > fit[9] else fit
            if lvl > 0 and fit[10] < self._min_visible:
                # Masks spread as levels shrink, so a band the finest level sees around can
                # cover most of a coarse template: keep the pose for the finer levels, whose
                # visibility is what decides loss of track.
                iterations += fit[6]
                continue
            (x, y, theta, scale, gain, bias, n_iter, converged, rms, correlation, visible) = fit
            iterations += n_iter
            if (
                not (self._scale_range[0] <= scale <= self._scale_range[1])
                or visible < self._min_visible
            ):
                converged = False
                break
        return x, y, theta, scale, gain, bias, iterations, converged, rms, correlation, visible

    # -- internals -------------------------------------------------------------------------

    def _pyramid(
        self,
        frame: _Frame,
        pose: tuple[float, float, float, float],
        levels: int,
        mark_outside: bool = True,
    ) -> tuple[list[npt.NDArray[np.float32]], tuple[int, int]]:
        """Gray float32 pyramid of the frame around the template at `pose`, and its origin."""
        fh, fw = frame.shape[:2]
        x, y, theta, scale = pose
        w, h = self._size
        half = 0.5 * scale * (abs(math.cos(theta)) * w + abs(math.sin(theta)) * h)
        half_y = 0.5 * scale * (abs(math.sin(theta)) * w + abs(math.cos(theta)) * h)
        margin = self._search_px + 4
        align = 1 << (levels - 1)  # an aligned origin keeps level pixels on frame pixels
        x0 = int(max(0, math.floor(x - half - margin))) // align * align
        y0 = int(max(0, math.floor(y - half_y - margin))) // align * align
        x1 = int(min(fw, math.ceil(x + half + margin)))
        y1 = int(min(fh, math.ceil(y + half_y + margin)))
        if x1 - x0 < 8 or y1 - y0 < 8:
            x0, y0, x1, y1 = 0, 0, fw, fh
        crop = (
            frame[y0:y1, x0:x1]
            if self._read_window is None
            else self._read_window(frame, x0, y0, x1, y1)
        )
        if crop.ndim == 3:
            crop = cast(_Frame, cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY))
        if crop.dtype == np.float32:
            if crop.size and float(crop.min()) < 0.0:
                raise InvalidInputError("float32 frames must hold gray levels >= 0")
            base = np.ascontiguousarray(crop, dtype=np.float32)  # already float32: no conversion
        else:
            base = crop.astype(np.float32)
        # A light blur (sigma 0.7 px) before any warp: bilinear interpolation then smooths
        # the template and the frame alike whatever the sub-pixel phase, and half the noise goes.
        pyramid = [cast(npt.NDArray[np.float32], cv2.GaussianBlur(base, (3, 3), _BLUR_SIGMA_PX))]
        for _ in range(levels - 1):
            pyramid.append(cast(npt.NDArray[np.float32], cv2.pyrDown(pyramid[-1])))
        # Filters reflect the image at its border, so the outer pixels hold made-up values
        # where the crop meets the frame's edge: mark them outside (the two outer pixels of
        # a reduced level).
        clipped = (x0 == 0, y0 == 0, x1 == fw, y1 == fh) if mark_outside else (False,) * 4
        for level in pyramid:
            b = 1 if level is pyramid[0] else 2
            if clipped[0]:
                level[:, :b] = _SENTINEL
            if clipped[1]:
                level[:b] = _SENTINEL
            if clipped[2]:
                level[:, -b:] = _SENTINEL
            if clipped[3]:
                level[-b:] = _SENTINEL
        return pyramid, (x0, y0)

    def _coarse_search(
        self,
        image: npt.NDArray[np.float32],
        mask: npt.NDArray[np.uint8] | None,
        origin: tuple[int, int],
        pose: tuple[float, float, float, float],
    ) -> tuple[float, float, float, float]:
        """Shift `pose` to the best normalised correlation of the coarsest template.

        An exhaustive search over +-search_px (at the pose's rotation and scale) gives ESM a
        start within a coarse pixel, so the basin is the search window rather than the
        few coarse pixels a gradient method reaches on its own.
        """
        level = self._levels[-1]
        margin = max(1, math.ceil(self._search_px / level.factor))
        lw, lh = level.size
        centre = (level.centre[0] + margin, level.centre[1] + margin)
        affine = self._affine(pose, level.factor, centre, origin)
        size = (lw + 2 * margin, lh + 2 * margin)
        window = self._warp(image, affine, size)
        # Light brighter or darker than anything in the template (laser, glints) is clipped
        # to the template's range so it cannot dominate the correlation.
        blank = window < _OUTSIDE
        np.clip(window, level.template_range[0], level.template_range[1], out=window)
        if mask is not None:
            blank |= (
                cv2.warpAffine(mask, affine, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
                > 0
            )
        if blank.any():
            score = _masked_correlation(window, ~blank, level.template)
        else:
            score = cast(
                npt.NDArray[np.float32],
                cv2.matchTemplate(window, level.template, cv2.TM_CCOEFF_NORMED),
            )
        _, _, _, (iu, iv) = cv2.minMaxLoc(score)
        x, y, theta, scale = pose
        shift = cmath.rect(scale, theta) * complex(iu - margin, iv - margin) * level.factor
        return x + shift.real, y + shift.imag, theta, scale

    @staticmethod
    def _mask_pyramid(
        ignore: npt.NDArray[np.bool_], origin: tuple[int, int], shapes: list[tuple[int, ...]]
    ) -> list[npt.NDArray[np.uint8]]:
        """Ignore masks per level (255 = ignored), grown by what pyrDown and gradients spread."""
        x0, y0 = origin
        h0, w0 = shapes[0][:2]
        mask = np.ascontiguousarray(ignore[y0 : y0 + h0, x0 : x0 + w0]).view(np.uint8) * np.uint8(
            255
        )
        mask = cast(npt.NDArray[np.uint8], cv2.dilate(mask, _SQUARE3))  # the blur's 3 x 3 footprint
        out = [mask]
        for _ in shapes[1:]:
            # pyrDown's 5 x 5 kernel has no zero weight, so a level pixel is non-zero exactly
            # when any pixel it blurs is: the reduced mask is that of the reduced image.
            mask = cast(npt.NDArray[np.uint8], cv2.pyrDown(mask))
            out.append(mask)
        # Central differences reach one pixel further.
        return [cast(npt.NDArray[np.uint8], cv2.dilate(m, _SQUARE3)) for m in out]

    @staticmethod
    def _affine(
        pose: tuple[float, float, float, float],
        factor: int,
        centre: tuple[float, float],
        origin: tuple[int, int],
    ) -> npt.NDArray[np.float64]:
        """2x3 map from template pixels of a level to pixels of that level's frame crop."""
        x, y, theta, scale = pose
        c, s = scale * math.cos(theta), scale * math.sin(theta)
        tx = (x - origin[0]) / factor
        ty = (y - origin[1]) / factor
        return np.array(
            [
                [c, -s, tx - c * centre[0] + s * centre[1]],
                [s, c, ty - s * centre[0] - c * centre[1]],
            ]
        )

    @staticmethod
    def _warp(
        image: npt.NDArray[np.float32], affine: npt.NDArray[np.float64], size: tuple[int, int]
    ) -> npt.NDArray[np.float32]:
        warped = cv2.warpAffine(
            image,
            affine,
            size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=_SENTINEL,
        )
        return cast(npt.NDArray[np.float32], warped)

    def _work(self, level: _Level) -> _Work:
        """The scratch arrays of a level's iterations (made on first use, kept for later frames)."""
        key = (level.size, level.stride)
        work = self._scratch.get(key)
        if work is None:
            work = _Work(level.size, level.stride)
            self._scratch[key] = work
        return work

    def _solve_level(
        self,
        level: _Level,
        image: npt.NDArray[np.float32],
        mask: npt.NDArray[np.uint8] | None,
        origin: tuple[int, int],
        pose: tuple[float, float, float, float],
        gain: float,
        bias: float,
        statistics: bool = True,
        max_iterations: int | None = None,
    ) -> tuple[float, float, float, float, float, float, int, bool, float, float, float]:
        """ESM iterations at one level; returns the pose, photometry and fit statistics.

        The statistics (rms, correlation) are 0 unless `statistics`: only the coarsest level
        (to decide on a search) and the finest (to report) need them. The arrays of an
        iteration live in the level's scratch (`_Work`), so no iteration allocates an image.
        """
        x, y, theta, scale = pose
        lw, lh = level.size
        st = level.stride
        n = level.interior.size
        half_grad_t = level.half_grad_template
        rows, cols = slice(1, lh - 1, st), slice(1, lw - 1, st)
        work = self._work(level)
        jac = work.jac  # d residual / d (tx, ty, rot, log-scale, gain, bias); jac[5] is 1
        values = jac[4]  # the warped frame at the sampled pixels (the gain's column)
        grad, tmp = work.grad, work.tmp  # (2, n) twice d/du and d/dv
        residual, abs_res, weight = work.residual, work.abs_res, work.weight
        # Gain and bias only at the two finest levels: far from the solution a coarse level
        # could otherwise lower the residual by dropping the contrast instead of aligning.
        n_params = 6 if level.factor <= 2 else 4
        jw = work.jw[:n_params]
        converged = False
        visible = 0.0
        solved = False  # the arrays hold an iteration's residual and weights
        free: npt.NDArray[np.bool_] | None = None
        mask_at = (0.0, 0.0)
        iterations = 0
        budget = level.max_iterations if max_iterations is None else max_iterations
        for iterations in range(1, budget + 1):  # noqa: B007 - count is returned
            affine = self._affine((x, y, theta, scale), level.factor, level.centre, origin)
            warped = cast(
                npt.NDArray[np.float32],
                cv2.warpAffine(
                    image,
                    affine,
                    (lw, lh),
                    dst=work.warped,
                    flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                    borderMode=cv2.BORDER_CONSTANT,
                    borderValue=_SENTINEL,
                ),
            )
            # A pixel is usable when it and its four gradient neighbours are inside the crop
            # and not ignored.
            valid = None
            if warped.min() < _OUTSIDE:
                inside = (warped > _OUTSIDE).view(np.uint8)
                valid = cv2.erode(inside, _CROSS)[rows, cols] > 0
            if mask is not None:
                # The mask is dilated beyond its light, so it is re-warped only once the pose
                # has moved half a level pixel since it last was.
                if (
                    free is None
                    or abs(affine[0, 2] - mask_at[0]) + abs(affine[1, 2] - mask_at[1]) > 0.5
                ):
                    warped_mask = cv2.warpAffine(
                        mask,
                        affine,
                        (lw, lh),
                        dst=work.warped_mask,
                        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                    )
                    free = warped_mask[rows, cols] == 0
                    mask_at = (affine[0, 2], affine[1, 2])
                valid = free if valid is None else valid & free
            np.copyto(work.values_2d, warped[rows, cols])
            # Central differences: twice the gradients.
            np.subtract(warped[rows, 2:lw:st], warped[rows, 0 : lw - 2 : st], out=work.du_2d)
            np.subtract(warped[2:lh:st, cols], warped[0 : lh - 2 : st, cols], out=work.dv_2d)
            if valid is None:
                weight.fill(1.0)
                visible = 1.0
            else:
                np.copyto(weight, valid.ravel())
                visible = np.count_nonzero(valid) / n  # the weights' sum, exactly
                if visible < self._min_visible:
                    break
                # Sentinel values must not reach the sums, even with weight 0.
                values *= weight
                grad *= weight
            np.multiply(values, np.float32(gain), out=residual)
            residual += np.float32(bias)
            residual -= level.interior
            np.abs(residual, out=abs_res)
            solved = True
            # Robust scale from the median of a subsample: light the model cannot explain
            # (an unmasked stripe, glints) must not inflate it.
            sample = (
                abs_res[::_SCALE_SUBSAMPLE]
                if valid is None
                else abs_res[weight > 0][::_SCALE_SUBSAMPLE]
            )
            sigma = (
                1.4826 * float(np.partition(sample, sample.size // 2)[sample.size // 2]) + 1e-3
                if sample.size
                else 1.0
            )
            if level.factor == 1:
                # Tukey's biweight at the finest level: gross outliers (an unmasked stripe)
                # get no weight at all, so they cannot pull the photometric bias either.
                np.multiply(abs_res, np.float32(1.0 / (_TUKEY_C * sigma)), out=tmp)
                np.square(tmp, out=tmp)
                np.subtract(np.float32(1.0), tmp, out=tmp)
                np.maximum(np.float32(0.0), tmp, out=tmp)
                np.square(tmp, out=tmp)
            else:
                np.maximum(abs_res, np.float32(1e-6), out=tmp)
                np.divide(np.float32(_HUBER_K * sigma), tmp, out=tmp)
                np.minimum(np.float32(1.0), tmp, out=tmp)
            weight *= tmp
            # ESM: mean of the current and template gradients times the group Jacobian at the
            # identity, J = [du, dv, -py du + px dv, px du + py dv] for (tx, ty, rot, log-scale).
            g_uv = np.multiply(grad, np.float32(0.25 * gain), out=jac[:2])
            g_uv += half_grad_t
            g_u, g_v = g_uv
            # Rows (px g_v, py g_v) and (py g_u, px g_u): rot = px g_v - py g_u and
            # log-scale = px g_u + py g_v, two products and two sums of pairs.
            by_v = np.multiply(level.pxy, g_v, out=work.by_v)
            by_u = np.multiply(level.pxy[::-1], g_u, out=work.by_u)
            np.subtract(by_v[0], by_u[0], out=jac[2])
            np.add(by_v[1], by_u[1], out=jac[3])
            np.multiply(jac[:n_params], weight, out=jw)
            hessian = (jw @ jac[:n_params].T).astype(np.float64)
            rhs = (jw @ residual).astype(np.float64)
            hessian.reshape(-1)[:: n_params + 1] *= 1.0 + 1e-9
            try:
                step = (-np.linalg.solve(hessian, rhs)).tolist()
            except np.linalg.LinAlgError:
                break
            if not all(map(math.isfinite, step)):
                break
            tx, ty, rot, log_scale = step[:4]
            d_gain, d_bias = (step[4], step[5]) if n_params == 6 else (0.0, 0.0)
            # Compose H <- H exp(step): the sim(2) exponential, as complex numbers.
            a = complex(log_scale, rot)
            v = (cmath.exp(a) - 1.0) / a if abs(a) > 1e-9 else 1.0 + 0.5 * a
            move = cmath.rect(scale, theta) * v * complex(tx, ty) * level.factor
            x += move.real
            y += move.imag
            theta += rot
            scale *= math.exp(log_scale)
            gain += d_gain
            bias += d_bias
            corner_motion = math.hypot(tx, ty) + level.radius * math.hypot(rot, log_scale)
            if corner_motion < level.tolerance_px:
                converged = True
                break
        rms = correlation = 0.0
        if statistics and solved and visible >= self._min_visible:
            # Statistics of the inliers (residual under twice the Huber threshold), so light
            # the fit rightly ignored does not read as loss of track.
            inliers = weight >= 0.5
            rms = math.sqrt(
                float(np.dot(weight, residual * residual)) / max(float(weight.sum()), 1.0)
            )
            correlation = _correlation(values, level.interior64, inliers)
        return x, y, theta, scale, gain, bias, iterations, converged, rms, correlation, visible


def _masked_correlation(
    image: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], template: npt.NDArray[np.float32]
) -> npt.NDArray[np.float32]:
    """Zero-mean normalised correlation of `template` at every offset in `image`, over valid pixels.

    Built from plain correlations of the masked image, so pixels outside the frame or
    ignored count for no offset (filling them would penalise the offsets they overlap).
    """
    m = valid.astype(np.float32)
    im = np.where(valid, image, np.float32(0.0))
    ones = np.ones_like(template)

    def corr(a: npt.NDArray[np.float32], t: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        return cast(npt.NDArray[np.float32], cv2.matchTemplate(a, t, cv2.TM_CCORR))

    count = corr(m, ones)
    s_t, s_tt = corr(m, template), corr(m, template * template)
    s_i, s_ii = corr(im, ones), corr(im * im, ones)
    s_ti = corr(im, template)
    safe = np.maximum(count, np.float32(1.0))
    cov = s_ti - s_t * s_i / safe
    var = np.maximum(s_tt - s_t * s_t / safe, 0.0) * np.maximum(s_ii - s_i * s_i / safe, 0.0)
    score = cov / np.sqrt(np.maximum(var, np.float32(1e-12)))
    score[count < 0.5 * template.size] = -1.0  # too little overlap to judge
    return score


def _differences(
    image: npt.NDArray[np.float32], stride: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Central differences (twice the gradients d/du, d/dv) at pixels (1 + stride i, 1 + stride j), flat."""
    h, w = image.shape
    rows, cols = slice(1, h - 1, stride), slice(1, w - 1, stride)
    du = image[rows, 2:w:stride] - image[rows, 0 : w - 2 : stride]
    dv = image[2:h:stride, cols] - image[0 : h - 2 : stride, cols]
    return du.ravel(), dv.ravel()


def _correlation(
    a: npt.NDArray[np.float32], b: npt.NDArray[np.float64], use: npt.NDArray[np.bool_]
) -> float:
    """Zero-mean normalised cross-correlation of a and b over `use`."""
    count = int(np.count_nonzero(use))
    if count < max(16, use.size // 4):  # too few inliers to call it a match
        return 0.0
    a = a[use].astype(np.float64)
    b = b[use]
    a -= a.mean()
    b -= b.mean()
    denom = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / denom if denom > 0 else 0.0

"""The camera's lens: raw (distorted) pixels of the camera and pinhole pixels of its K.

The camera advertises OpenCV's k1 k2 p1 p2 k3 (`CameraInfo.distortion`, `/api/camera`). The
pipeline works in the *pinhole view*: the image a pinhole camera of the same K and size would
see. Stripe peaks are found on the raw image and mapped into that view before triangulating;
the floor tracker reads the pinhole view of its search window only; the scan's 2D view is the
first frame in the pinhole view. Every pixel the API speaks of is one of K in that view.

With all coefficients 0 the lens is the identity and nothing is resampled (`Lens.identity`):
every result is then exactly what it was without a lens.

Pixels: OpenCV's convention, integer coordinates are pixel centres; peaks are (row, col),
OpenCV points are (x = col, y = row). Normalised coordinates are K^-1 (col, row, 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast, overload

import cv2
import numpy as np
import numpy.typing as npt

from server.errors import InvalidInputError
from server.pipeline.transforms import checked_camera_matrix

__all__ = ["Image", "Lens"]

# An image the lens resamples: RGB or gray, uint8 or float32 (what the tracker reads).
Image = npt.NDArray[np.uint8] | npt.NDArray[np.float32]

# cv2.undistortPoints iterates a fixed point; its default 5 iterations leave up to 1e-3 px
# at the corners of the sim's dive lens at 640x480. Each lens gets the fewest iterations
# (at most `_MAX_ITERATIONS`) that bring the image's border pixels back to within
# `_ACCURACY_PX` (8 for the dive lens: 0.1 ms for 480 peaks).
_ACCURACY_PX = 1e-5
_MAX_ITERATIONS = 40


class Lens:
    """OpenCV's distortion `distortion` (k1 k2 p1 p2 k3) of a camera with matrix K [px] and
    image size (width, height) [px].

    The undistortion maps (pinhole pixel -> raw pixel, fixed point) are built on first use,
    once per lens; building them costs a few milliseconds at 640x480.
    """

    def __init__(
        self,
        K: npt.ArrayLike,  # noqa: N803 - the usual name of the matrix
        distortion: Sequence[float] | npt.ArrayLike,
        size: tuple[int, int],
    ) -> None:
        self.K = checked_camera_matrix(K, "K")
        d = np.asarray(distortion, dtype=np.float64).reshape(-1)
        if d.shape != (5,) or not np.all(np.isfinite(d)):
            raise InvalidInputError(
                f"distortion must be 5 finite values (k1 k2 p1 p2 k3), got {np.asarray(distortion).tolist()}"
            )
        w, h = (int(v) for v in size)
        if w < 1 or h < 1:
            raise InvalidInputError(f"image size must be positive, got {size}")
        self.distortion = d
        self.size = (w, h)
        self._maps: tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]] | None = None
        self._criteria = (cv2.TERM_CRITERIA_COUNT, 5, 0.0)
        if not self.identity:
            self._criteria = self._fewest_iterations()

    def _fewest_iterations(self) -> tuple[int, int, float]:
        """cv2.undistortPoints' criteria for this lens: the fewest fixed-point iterations
        whose undistortion of the image's border (where the lens is strongest) distorts back
        to within `_ACCURACY_PX`."""
        w, h = self.size
        us, vs = np.linspace(0.0, w - 1.0, 33), np.linspace(0.0, h - 1.0, 25)
        border = np.concatenate(
            [
                np.stack((np.zeros_like(us), us), axis=1),
                np.stack((np.full_like(us, h - 1.0), us), axis=1),
                np.stack((vs, np.zeros_like(vs)), axis=1),
                np.stack((vs, np.full_like(vs, w - 1.0)), axis=1),
            ]
        )  # [row, col]
        xy = np.ascontiguousarray(border[:, ::-1]).reshape(-1, 1, 2)
        for n in range(5, _MAX_ITERATIONS + 1):
            criteria = (cv2.TERM_CRITERIA_COUNT, n, 0.0)
            out = cv2.undistortPoints(
                xy, self.K, self.distortion, R=None, P=self.K, criteria=criteria
            ).reshape(-1, 2)
            back = self.distort_peaks(out[:, ::-1])
            if float(np.abs(back - border).max()) <= _ACCURACY_PX:
                break
        return criteria

    @property
    def identity(self) -> bool:
        """All coefficients are 0: raw pixels are pinhole pixels, nothing is resampled."""
        return not bool(np.any(self.distortion))

    # -- points ----------------------------------------------------------------------------

    def undistort_peaks(self, peaks: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Raw pixels (N, 2) [row, col] -> the pinhole pixels (N, 2) [row, col] of K that see
        the same rays (cv2.undistortPoints with P = K). The identity lens returns its input."""
        rc = np.asarray(peaks, dtype=np.float64).reshape(-1, 2)
        if self.identity or rc.shape[0] == 0:
            return rc
        xy = np.ascontiguousarray(rc[:, ::-1]).reshape(-1, 1, 2)
        out = cv2.undistortPoints(
            xy, self.K, self.distortion, R=None, P=self.K, criteria=self._criteria
        ).reshape(-1, 2)
        return np.ascontiguousarray(out[:, ::-1], dtype=np.float64)

    def distort_peaks(self, peaks: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Pinhole pixels (N, 2) [row, col] of K -> the raw pixels (N, 2) [row, col] where the
        camera sees them (OpenCV's model, as cv2.projectPoints applies it)."""
        rc = np.asarray(peaks, dtype=np.float64).reshape(-1, 2)
        if self.identity or rc.shape[0] == 0:
            return rc
        K = self.K
        y = (rc[:, 0] - K[1, 2]) / K[1, 1]
        x = (rc[:, 1] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        k1, k2, p1, p2, k3 = (float(v) for v in self.distortion)
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack((K[1, 1] * yd + K[1, 2], K[0, 0] * xd + K[0, 1] * yd + K[0, 2]), axis=1)

    # -- images ----------------------------------------------------------------------------

    def _fixed_maps(self) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]]:
        if self._maps is None:
            # Fixed-point maps (1/32 px) remap about a third faster than float ones.
            map1, map2 = cv2.initUndistortRectifyMap(
                self.K, self.distortion, None, self.K, self.size, cv2.CV_16SC2
            )
            self._maps = (
                cast(npt.NDArray[np.int16], map1),
                cast(npt.NDArray[np.uint16], map2),
            )
        return self._maps

    def _check_image(self, image: npt.NDArray[np.generic]) -> None:
        if not isinstance(image, np.ndarray) or image.shape[1::-1] != self.size:
            raise InvalidInputError(
                f"image must be {self.size[0]}x{self.size[1]} (the lens's camera), got shape "
                f"{getattr(image, 'shape', None)}"
            )

    @overload
    def undistort_image(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]: ...
    @overload
    def undistort_image(self, image: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
    @overload
    def undistort_image(self, image: Image) -> Image: ...
    def undistort_image(self, image: Image) -> Image:
        """The pinhole view (H, W[, C]) of a raw image of this camera: pixel (u, v) takes the
        raw image at the distorted position of its ray (bilinear). The identity lens returns
        its input (not a copy)."""
        self._check_image(image)
        if self.identity:
            return image
        map1, map2 = self._fixed_maps()
        out = cv2.remap(image, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return cast(Image, out)

    @overload
    def undistort_window(
        self, image: npt.NDArray[np.uint8], x0: int, y0: int, x1: int, y1: int
    ) -> npt.NDArray[np.uint8]: ...
    @overload
    def undistort_window(
        self, image: npt.NDArray[np.float32], x0: int, y0: int, x1: int, y1: int
    ) -> npt.NDArray[np.float32]: ...
    @overload
    def undistort_window(self, image: Image, x0: int, y0: int, x1: int, y1: int) -> Image: ...
    def undistort_window(self, image: Image, x0: int, y0: int, x1: int, y1: int) -> Image:
        """Pixels [y0, y1) x [x0, x1) of the pinhole view of a raw image, resampled from the
        raw image alone (the rest of the view is not computed): what a tracker reads around
        its template. The identity lens returns that slice of the image."""
        self._check_image(image)
        if self.identity:
            return image[y0:y1, x0:x1]
        map1, map2 = self._fixed_maps()
        out = cv2.remap(
            image,
            map1[y0:y1, x0:x1],
            map2[y0:y1, x0:x1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return cast(Image, out)

    def gray_window_reader(self) -> GrayWindows:
        """A reader of the pinhole view's gray windows from raw RGB frames (a tracker's
        `read_window`); one per caller, as it keeps a gray frame of its own."""
        return GrayWindows(self)


class GrayWindows:
    """`read(frame, x0, y0, x1, y1)`: pixels [y0, y1) x [x0, x1) of the pinhole view of the
    gray image of a raw frame, as `Lens.undistort_window(cv2.cvtColor(frame, RGB2GRAY), ...)`
    gives them, bit for bit, with only the raw pixels that window reads turned gray.

    The bilinear remap reads raw pixels X..X + 1, Y..Y + 1 (clamped to the image) for map
    entry (X, Y); the extremes of X over each pinhole column and of Y over each pinhole row,
    taken once, bound the raw rectangle any window reads. Those pixels are converted into a
    gray frame kept from call to call (the rest of it is never read). Gray frames pass
    straight to `Lens.undistort_window`, float32 RGB ones are made gray whole first. Not
    thread-safe: one per tracker.
    """

    def __init__(self, lens: Lens) -> None:
        self.lens = lens
        w, h = lens.size
        self._gray = np.zeros((h, w), np.uint8)
        if lens.identity:
            self._x_range = self._y_range = None
        else:
            map1, _ = lens._fixed_maps()
            x, y = map1[..., 0], map1[..., 1]
            self._x_range = (x.min(axis=0).astype(np.intp), x.max(axis=0).astype(np.intp))
            self._y_range = (y.min(axis=1).astype(np.intp), y.max(axis=1).astype(np.intp))

    def __call__(self, frame: Image, x0: int, y0: int, x1: int, y1: int) -> Image:
        lens = self.lens
        if (
            frame.ndim == 2
            or frame.dtype != np.uint8
            or self._x_range is None
            or self._y_range is None
        ):
            if frame.ndim == 3:
                frame = cast(Image, cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
            return lens.undistort_window(frame, x0, y0, x1, y1)
        lens._check_image(frame)
        w, h = lens.size
        bx0 = min(max(int(self._x_range[0][x0:x1].min()), 0), w - 1)
        bx1 = min(max(int(self._x_range[1][x0:x1].max()) + 2, bx0 + 1), w)
        by0 = min(max(int(self._y_range[0][y0:y1].min()), 0), h - 1)
        by1 = min(max(int(self._y_range[1][y0:y1].max()) + 2, by0 + 1), h)
        region = self._gray[by0:by1, bx0:bx1]
        out = cv2.cvtColor(frame[by0:by1, bx0:bx1], cv2.COLOR_RGB2GRAY, dst=region)
        if out is not region and not np.shares_memory(out, region):
            region[...] = out  # OpenCV made a new array: copy it in
        return lens.undistort_window(self._gray, x0, y0, x1, y1)

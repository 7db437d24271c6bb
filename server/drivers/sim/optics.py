"""The dive camera's optics, as cheap post-processes of the GL render (dive profile only).

The GL pass renders a pinhole, the *render camera* (`render_camera`), a little wider than the
output so that the ray of every output pixel is inside it. `LensWarp` resamples that render
to the *output camera* (`config.camera`: its size and K) through the lens's OpenCV
distortion (k1 k2 p1 p2 k3, `sim.camera.distortion`), so that a world point lands where
`cv2.projectPoints` with that K and distortion puts it. Before the warp, in the render
camera, `LampLight` multiplies the image by the light of the vehicle's lamps (a cone about the
optical axis with a hot spot, falling with distance) and the lens's vignetting, and
`MotionBlur` smears it along the image motion of the scene over the exposure.

The stages run in the renderer's order: stripe and marine snow, then the lamps' gain (on
the whole image, so the stripe and the specks take the lens's vignetting and the cone too),
the water, the blur, the warp, then the sensor's noise on the output frame.

Frames and pixels: OpenCV's camera convention (x right, y down, z along the optical axis);
integer pixel coordinates are pixel centres. Normalised coordinates are (x / z, y / z).
Everything here is numpy and OpenCV: the maps and gain images are built once per renderer,
each frame costs a few whole-image OpenCV calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import cv2
import numpy as np
import numpy.typing as npt

from server.cameras.config import CameraConfig
from server.drivers.sim.config import SimCameraConfig
from server.errors import ConfigError

if TYPE_CHECKING:
    from server.config import Config

Distortion = tuple[float, float, float, float, float]
FloatArray = npt.NDArray[np.float64]

# The render keeps the output's size as long as widening it to cover the lens costs the
# centre of the image at most this much resolution (render focal length over output's); a
# stronger lens gets a larger render instead. The GL pass costs in proportion to its pixels,
# so the default lens (8 % wider) renders at the output's size.
MAX_CENTRE_MAGNIFICATION = 1.15
# Render pixels kept between the outermost output ray and the render's edge (the bilinear
# warp reads the next pixel too).
_EDGE_MARGIN_PX = 1.0
# Lamp light falls as (z_ref / z)^2 with the depth z, for z_ref the median depth of the first
# frame (the exposure set when the dive starts); the gain is held within these bounds.
_MAX_RANGE_GAIN = 255.0 / 128.0
_MIN_RANGE_GAIN = 0.2
# Depth steps of the range gain's lookup table, per z_ref (1.6 % gain per step at z_ref).
_RANGE_STEPS_PER_REF = 128.0
# Sample stride of the depth image for its median [px] (the median of 1/64 of the pixels).
_MEDIAN_STRIDE = 8
# Motion blur below this image displacement over the exposure is not applied [px].
MIN_BLUR_PX = 0.5
# The monotonicity check samples the radial model this far past the output's corner radius.
_MONOTONIC_MARGIN = 1.05


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera: size [px], focal lengths and principal point [px]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def of(cls, cam: CameraConfig) -> PinholeCamera:
        return cls(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)

    @property
    def K(self) -> FloatArray:  # noqa: N802 - the usual name of the matrix
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view, as MuJoCo's camera wants it (the same expression as
        `CameraConfig.fovy_deg`, so the ideal camera is the same number)."""
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))


# -- the lens model -------------------------------------------------------------------------


def distort(xy: FloatArray, d: Distortion) -> FloatArray:
    """OpenCV's distortion of normalised points (N, 2) -> distorted normalised points (N, 2)."""
    k1, k2, p1, p2, k3 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    c = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * c + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * c + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def _jacobian(
    xy: FloatArray, d: Distortion
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """d(xd, yd) / d(x, y) of `distort` at points (N, 2): (dxd/dx, dxd/dy, dyd/dx, dyd/dy)."""
    k1, k2, p1, p2, k3 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    c = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)  # dc/dx = g x, dc/dy = g y
    a = c + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x
    b = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
    e = c + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x
    return a, b, b, e


def undistort(xy_d: FloatArray, d: Distortion, iterations: int = 30) -> FloatArray:
    """The normalised points (N, 2) that `distort` maps to `xy_d` (N, 2), by Newton's method
    from the distorted points (the lens is monotonic over the image: see `check_lens`)."""
    xy = xy_d.copy()
    for _ in range(iterations):
        res = distort(xy, d) - xy_d
        a, b, c, e = _jacobian(xy, d)
        det = a * e - b * c
        xy[:, 0] -= (e * res[:, 0] - b * res[:, 1]) / det
        xy[:, 1] -= (a * res[:, 1] - c * res[:, 0]) / det
        if float(np.abs(res).max(initial=0.0)) < 1e-13:
            break
    return xy


def _normalised(cam: PinholeCamera, u: FloatArray, v: FloatArray) -> FloatArray:
    return np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy], axis=1)


def _border_pixels(cam: PinholeCamera) -> tuple[FloatArray, FloatArray]:
    """(u, v) of every pixel on the image's outermost rows and columns."""
    w, h = cam.width, cam.height
    us = np.arange(w, dtype=np.float64)
    vs = np.arange(h, dtype=np.float64)
    u = np.concatenate([us, us, np.zeros(h), np.full(h, w - 1.0)])
    v = np.concatenate([np.zeros(w), np.full(w, h - 1.0), vs, vs])
    return u, v


def check_lens(cam: CameraConfig | PinholeCamera, d: Distortion) -> None:
    """ConfigError unless the lens `d` is monotonic out to the corners of the image `cam`:
    along every radius the distorted radius grows until past the corners, and the model's
    Jacobian keeps a positive determinant over that disc. A lens that folds back inside the
    image has no inverse: the warp (and any undistortion) would be ambiguous."""
    cam = cam if isinstance(cam, PinholeCamera) else PinholeCamera.of(cam)
    if not any(d):
        return
    k1, k2, _, _, k3 = d
    corners_d = _normalised(
        cam, np.array([0.0, cam.width - 1.0] * 2), np.array([0.0] * 2 + [cam.height - 1.0] * 2)
    )
    reach = _MONOTONIC_MARGIN * float(np.hypot(corners_d[:, 0], corners_d[:, 1]).max())
    # The undistorted radius whose radial image is `reach`: walk out while the radial model
    # still grows.
    r = np.linspace(0.0, 4.0 * reach, 4001)
    s = r * r
    radial = r * (1.0 + s * (k1 + s * (k2 + s * k3)))
    slope = 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3))
    past = np.nonzero(radial >= reach)[0]
    folds = np.nonzero(slope <= 0.0)[0]
    if past.size == 0 or (folds.size and folds[0] <= past[0]):
        raise ConfigError(
            f"config key 'sim.camera.distortion' = {list(d)!r} is invalid: the lens is not "
            f"monotonic out to the image corners (radius {reach / _MONOTONIC_MARGIN:.3f} "
            "normalised); choose k2 (and k3) so that the distorted radius keeps growing"
        )
    r_max = float(r[past[0]])
    # The tangential terms too: the full model's Jacobian over the disc r <= r_max.
    g = np.linspace(-r_max, r_max, 161)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) <= r_max]
    a, b, c, e = _jacobian(xy, d)
    if not np.all((a * e - b * c > 0.0) & (a > 0.0) & (e > 0.0)):
        raise ConfigError(
            f"config key 'sim.camera.distortion' = {list(d)!r} is invalid: the lens folds "
            "inside the image (its tangential terms p1, p2 are too large for its radial ones)"
        )


# -- the render camera ----------------------------------------------------------------------


def _lens_extent(out: PinholeCamera, d: Distortion) -> tuple[float, float, float]:
    """(max |x|, max |y|, max radius) of the undistorted normalised rays of the output's
    pixels. The lens is a homeomorphism over the image, so they are reached on its border."""
    u, v = _border_pixels(out)
    xy = undistort(_normalised(out, u, v), d)
    return (
        float(np.abs(xy[:, 0]).max()),
        float(np.abs(xy[:, 1]).max()),
        float(np.hypot(xy[:, 0], xy[:, 1]).max()),
    )


def _fit_focal(width: int, height: int, x_max: float, y_max: float) -> float:
    """The largest focal length [px] whose centred image of (width, height) holds the
    normalised half-extents (x_max, y_max) with `_EDGE_MARGIN_PX` to spare."""
    return min(
        ((width - 1) / 2.0 - _EDGE_MARGIN_PX) / x_max,
        ((height - 1) / 2.0 - _EDGE_MARGIN_PX) / y_max,
    )


def lens_render_camera(out: PinholeCamera, d: Distortion) -> PinholeCamera:
    """The pinhole that sees every ray of the output `out` through the lens `d`: the output's
    size while widening costs the centre at most `MAX_CENTRE_MAGNIFICATION`, else larger.
    Its principal point is its centre (MuJoCo's cameras have no other), its pixels square."""
    if not any(d):
        return out
    x_max, y_max, _ = _lens_extent(out, d)
    w, h = out.width, out.height
    f = _fit_focal(w, h, x_max, y_max)
    magnification = min(out.fx, out.fy) / f
    if magnification > MAX_CENTRE_MAGNIFICATION:
        grow = magnification / MAX_CENTRE_MAGNIFICATION
        w, h = math.ceil(w * grow), math.ceil(h * grow)
        f = _fit_focal(w, h, x_max, y_max)
    return PinholeCamera(w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0)


def dive_optics_on(config: Config) -> bool:
    """Any optical effect of the dive is on (the profile is dive and a magnitude is not 0)."""
    if not config.sim.dive:
        return False
    c = config.sim.camera
    return (
        any(c.distortion)
        or c.exposure_s > 0
        or c.lamp_hotspot_gain != 1.0
        or c.vignetting_corner != 1.0
    )


def render_camera(config: Config) -> PinholeCamera:
    """The camera the GL pass renders: the output camera (`config.camera`) in the ideal
    profile, under dive the wider pinhole its lens needs (`lens_render_camera`)."""
    out = PinholeCamera.of(config.camera)
    if not config.sim.dive:
        return out
    check_lens(out, config.sim.camera.distortion)
    return lens_render_camera(out, config.sim.camera.distortion)


# -- the effects ----------------------------------------------------------------------------


def median_depth_m(depth_m: npt.NDArray[np.float32]) -> float:
    """Median of a depth image [m], from every `_MEDIAN_STRIDE`-th pixel of every such row."""
    return float(np.median(depth_m[::_MEDIAN_STRIDE, ::_MEDIAN_STRIDE]))


class LensWarp:
    """Resamples a render of `render` to the output camera `out` through the lens `d`: output
    pixel (u, v) takes the render at the ray `undistort((u, v))`, bilinear for the image and
    nearest for the depth (a depth is never blended across an edge)."""

    def __init__(self, out: PinholeCamera, d: Distortion, render: PinholeCamera) -> None:
        self.out, self.render = out, render
        v, u = np.mgrid[0 : out.height, 0 : out.width].astype(np.float64)
        xy = undistort(_normalised(out, u.ravel(), v.ravel()), d)
        map_x = (render.fx * xy[:, 0] + render.cx).reshape(out.height, out.width)
        map_y = (render.fy * xy[:, 1] + render.cy).reshape(out.height, out.width)
        self.map_x = map_x.astype(np.float32)
        self.map_y = map_y.astype(np.float32)
        # Fixed-point maps (1/32 px) remap about a third faster than float ones.
        self._map1, self._map2 = cv2.convertMaps(self.map_x, self.map_y, cv2.CV_16SC2)
        self._nearest = np.rint(np.dstack([map_x, map_y])).astype(np.int16)
        # Normalised radius of the farthest output ray (the corners'), for the vignetting.
        self.corner_radius = float(np.hypot(xy[:, 0], xy[:, 1]).max())

    def __call__(
        self, rgb: npt.NDArray[np.uint8], depth_m: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        out = cv2.remap(
            rgb, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        depth = cv2.remap(
            depth_m, self._nearest, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE
        )
        return cast(npt.NDArray[np.uint8], out), cast(npt.NDArray[np.float32], depth)


def lamp_gain(
    cfg: SimCameraConfig,
    rx: npt.NDArray[np.float32],
    ry: npt.NDArray[np.float32],
    corner_radius: float,
) -> npt.NDArray[np.float64]:
    """The lamps' cone times the lens's vignetting (H, W), 1 on the optical axis, for pixels
    whose normalised ray is (rx[col], ry[row]) and an output whose corner rays have the
    normalised radius `corner_radius`.

    Lamp: exp(-ln(hotspot) (theta / half cone)^2) of the angle theta off the axis, so the
    cone's edge gets 1 / `lamp_hotspot_gain` of its centre and beyond it the light dies off.
    Vignetting: (1 + a tan^2 theta)^-2 (the shape of the cos^4 law), a set so that the
    output's corners get `vignetting_corner`.
    """
    tan2 = (rx.astype(np.float64)[None, :] ** 2) + (ry.astype(np.float64)[:, None] ** 2)
    theta = np.arctan(np.sqrt(tan2))
    half_cone = math.radians(cfg.lamp_cone_deg) / 2.0
    lamp = np.exp(-math.log(cfg.lamp_hotspot_gain) * (theta / half_cone) ** 2)
    a = (cfg.vignetting_corner**-0.5 - 1.0) / corner_radius**2
    vignetting = (1.0 + a * tan2) ** -2
    return cast(npt.NDArray[np.float64], lamp * vignetting)


class LampLight:
    """The vehicle's lamps and the lens's vignetting, as one gain per pixel: the static cone
    and vignetting (`lamp_gain`) times the lamps' fall with depth, (z_ref / z)^2 for the
    median depth z_ref of the first frame. The gain stays <= 1 off the axis at z_ref, so
    nothing that was not saturated saturates there."""

    def __init__(
        self,
        cfg: SimCameraConfig,
        rx: npt.NDArray[np.float32],
        ry: npt.NDArray[np.float32],
        corner_radius: float,
    ) -> None:
        gain = lamp_gain(cfg, rx, ry, corner_radius)
        self.static_gain = gain
        self._static_u8 = np.clip(np.round(gain * 255.0), 0, 255).astype(np.uint8)
        self.z_ref_m: float | None = None
        self._range_lut = np.zeros((1, 256), dtype=np.uint8)

    def range_gain(self, depth_m: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
        """The lamps' fall with depth, 128 = 1 (H, W); the first call sets z_ref."""
        if self.z_ref_m is None:
            self.z_ref_m = max(median_depth_m(depth_m), 1e-3)
            z = np.maximum(np.arange(256, dtype=np.float64), 0.5) / _RANGE_STEPS_PER_REF
            g = np.clip(z**-2, _MIN_RANGE_GAIN, _MAX_RANGE_GAIN)  # (z / z_ref)^-2
            self._range_lut = np.round(g * 128.0).astype(np.uint8).reshape(1, 256)
        idx = cv2.convertScaleAbs(depth_m, alpha=_RANGE_STEPS_PER_REF / self.z_ref_m)
        return cast(npt.NDArray[np.uint8], cv2.LUT(idx, self._range_lut))

    def __call__(
        self, rgb: npt.NDArray[np.uint8], depth_m: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.uint8]:
        # static (255 = 1) x range (128 = 1) / 255: the gain with 128 = 1, then the image.
        gain = cv2.multiply(self._static_u8, self.range_gain(depth_m), scale=1.0 / 255.0)
        out = cv2.multiply(rgb, cv2.merge([gain, gain, gain]), scale=1.0 / 128.0)
        return cast(npt.NDArray[np.uint8], out)


def blur_displacement_px(
    render: PinholeCamera,
    exposure_s: float,
    angular_radps: npt.ArrayLike,
    linear_mps: npt.ArrayLike,
    depth_m: float,
) -> tuple[float, float]:
    """(du, dv) [px]: how far the scene at `depth_m` on the optical axis moves in the image
    over the exposure, for the camera's angular [rad/s] and linear [m/s] velocity in its own
    (OpenCV) frame. A static point p moves at -v - w x p in the camera frame, so at
    p = (0, 0, Z): du/dt = fx (-v_x / Z - w_y), dv/dt = fy (-v_y / Z + w_x). Rotation about
    the axis and motion along it (zoom) blur radially; they are left out."""
    w = np.asarray(angular_radps, dtype=np.float64)
    v = np.asarray(linear_mps, dtype=np.float64)
    z = max(depth_m, 1e-3)
    du = exposure_s * render.fx * (-v[0] / z - w[1])
    dv = exposure_s * render.fy * (-v[1] / z + w[0])
    return float(du), float(dv)


def line_kernel(du: float, dv: float) -> npt.NDArray[np.float32]:
    """A normalised (k, k) kernel: a segment from -(du, dv) / 2 to (du, dv) / 2 about its
    centre, sampled every quarter pixel and spread bilinearly (sub-pixel lengths too)."""
    half = math.ceil(max(abs(du), abs(dv)) / 2.0 + 1e-9)
    k = 2 * half + 1
    n = max(2, math.ceil(4.0 * math.hypot(du, dv)) + 1)
    s = np.linspace(-0.5, 0.5, n)
    x, y = half + s * du, half + s * dv
    x0, y0 = np.floor(x).astype(np.intp), np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    kernel = np.zeros((k + 1, k + 1), dtype=np.float64)
    np.add.at(kernel, (y0, x0), (1 - fx) * (1 - fy))
    np.add.at(kernel, (y0, x0 + 1), fx * (1 - fy))
    np.add.at(kernel, (y0 + 1, x0), (1 - fx) * fy)
    np.add.at(kernel, (y0 + 1, x0 + 1), fx * fy)
    kernel = kernel[:k, :k]
    return cast(npt.NDArray[np.float32], (kernel / kernel.sum()).astype(np.float32))


class MotionBlur:
    """The image's smear over the exposure: the scene at the frame's median depth moves by
    `blur_displacement_px`, and the whole image is filtered with that line (`line_kernel`).
    One displacement for the whole image: the depth's spread and rotation about the axis
    make the real smear vary across it, which a single cheap filter leaves out."""

    def __init__(self, render: PinholeCamera, exposure_s: float) -> None:
        self.render, self.exposure_s = render, exposure_s
        self.last_displacement_px = (0.0, 0.0)

    def __call__(
        self,
        rgb: npt.NDArray[np.uint8],
        depth_m: npt.NDArray[np.float32],
        angular_radps: npt.ArrayLike,
        linear_mps: npt.ArrayLike,
    ) -> npt.NDArray[np.uint8]:
        if self.exposure_s <= 0:
            return rgb
        z = median_depth_m(depth_m)
        du, dv = blur_displacement_px(self.render, self.exposure_s, angular_radps, linear_mps, z)
        self.last_displacement_px = (du, dv)
        if math.hypot(du, dv) < MIN_BLUR_PX:
            return rgb
        out = cv2.filter2D(rgb, -1, line_kernel(du, dv), borderType=cv2.BORDER_REFLECT)
        return cast(npt.NDArray[np.uint8], out)


class DiveOptics:
    """The dive's optical stages of one renderer, each None when its magnitude is 0:
    `light` (lamps and vignetting), `blur` (motion blur) and `warp` (the lens), built for
    the render camera `render` (`render_camera`) whose normalised rays are (rx, ry)."""

    def __init__(
        self,
        config: Config,
        render: PinholeCamera,
        rx: npt.NDArray[np.float32],
        ry: npt.NDArray[np.float32],
    ) -> None:
        cfg = config.sim.camera
        out = PinholeCamera.of(config.camera)
        self.out, self.render = out, render
        self.warp: LensWarp | None = None
        if any(cfg.distortion):
            self.warp = LensWarp(out, cfg.distortion, render)
            corner_radius = self.warp.corner_radius
        else:
            corner_radius = math.hypot(
                max(out.cx, out.width - 1 - out.cx) / out.fx,
                max(out.cy, out.height - 1 - out.cy) / out.fy,
            )
        self.light: LampLight | None = None
        if cfg.lamp_hotspot_gain != 1.0 or cfg.vignetting_corner != 1.0:
            self.light = LampLight(cfg, rx, ry, corner_radius)
        self.blur: MotionBlur | None = MotionBlur(render, cfg.exposure_s)
        if cfg.exposure_s <= 0:
            self.blur = None

"""Synthetic images with known answers for the perception tests and benchmarks.

Underwater-looking textured floors, laser stripes with a Gaussian cross-profile whose
centre column is known per row, greenish blobs, and floor images seen through a known
similarity warp. Everything is seeded; nothing here is used by the console itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage, special

# Colour the simulated laser adds at full strength (RGB, 8-bit units).
LASER_RGB = np.array([40.0, 255.0, 60.0])
# Bluish-green sand seen through water (RGB, 8-bit units).
SAND_RGB = np.array([28.0, 86.0, 96.0])


def texture(
    shape: tuple[int, int],
    rng: np.random.Generator,
    scales_px: tuple[float, ...] = (1.0, 3.0, 8.0, 24.0),
) -> npt.NDArray[np.float32]:
    """Multi-scale smoothed noise, zero mean and unit standard deviation, (H, W) float32."""
    out = np.zeros(shape, np.float32)
    for scale in scales_px:
        layer = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), scale)
        out += layer / (layer.std() + 1e-9)
    out -= out.mean()
    return out / (out.std() + 1e-9)


def underwater_floor(
    shape: tuple[int, int],
    rng: np.random.Generator,
    *,
    brightness: float = 1.0,
    contrast: float = 0.3,
    chroma: float = 3.0,
) -> npt.NDArray[np.float32]:
    """A textured blue-green sand floor with water falloff, (H, W, 3) float32 RGB, 8-bit units.

    Args:
        brightness: overall gain (dim water < 1).
        contrast: relative standard deviation of the sand's luminance texture.
        chroma: standard deviation [8-bit units] of greenish/bluish patches (G - B changes).
    """
    h, w = shape
    lum = 1.0 + contrast * texture(shape, rng)
    hue = chroma * texture(shape, rng, (6.0, 20.0))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    falloff = 1.0 - 0.35 * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2)  # light cone
    img = np.empty((h, w, 3), np.float32)
    for k in range(3):
        img[..., k] = SAND_RGB[k] * lum
    img[..., 1] += hue * 0.5
    img[..., 2] -= hue * 0.5
    return np.clip(img * (brightness * falloff)[..., None], 0.0, None)


def dark_floor(shape: tuple[int, int]) -> npt.NDArray[np.float32]:
    """A flat, dark blue floor (the 'clean' case), (H, W, 3) float32 RGB."""
    img = np.empty((*shape, 3), np.float32)
    img[...] = (6.0, 14.0, 22.0)
    return img


def add_stripe(
    img: npt.NDArray[np.float32],
    centre_col: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    *,
    sigma_px: float = 1.5,
    strength: float = 0.7,
    rows: tuple[int, int] | None = None,
) -> npt.NDArray[np.float64]:
    """Add a laser stripe (in place) whose horizontal cross-profile in each row is a Gaussian.

    Args:
        img: (H, W, 3) float32 RGB image, modified in place.
        centre_col: maps row indices (float) to the stripe centre column [px, pixel centres].
        sigma_px: standard deviation of the cross-profile along the row [px].
        strength: attenuation factor applied to `LASER_RGB`.
        rows: [first, last) rows the stripe spans; all rows when None.

    Returns:
        (N, 2) [row, col] ground-truth centres of the rows the stripe spans.
    """
    h, w = img.shape[:2]
    r0, r1 = rows if rows is not None else (0, h)
    r = np.arange(r0, r1, dtype=np.float64)
    c = centre_col(r)
    cols = np.arange(w, dtype=np.float64)
    profile = strength * np.exp(-0.5 * ((cols[None, :] - c[:, None]) / sigma_px) ** 2)
    img[r0:r1] += (profile[..., None] * LASER_RGB).astype(np.float32)
    return np.stack((r, c), axis=1)


def add_blob(
    img: npt.NDArray[np.float32],
    centre_rc: tuple[float, float],
    radius_px: float,
    rgb: tuple[float, float, float] = (34.0, 150.0, 62.0),
) -> None:
    """Paint (in place) a soft-edged greenish blob (algae, a green object) of the given colour."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = np.hypot(yy - centre_rc[0], xx - centre_rc[1]) - radius_px
    alpha = special.expit(-d / 1.5)[..., None]
    img[...] = img * (1.0 - alpha) + alpha * np.asarray(rgb, np.float32)


def to_uint8(
    img: npt.NDArray[np.float32], rng: np.random.Generator, noise_sigma: float = 2.0
) -> npt.NDArray[np.uint8]:
    """Add sensor noise [8-bit units], then round and saturate like a camera."""
    noisy = (
        img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32) if noise_sigma > 0 else img
    )
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


class StripeScene(NamedTuple):
    """An RGB uint8 image with a laser stripe and its ground truth."""

    image: npt.NDArray[np.uint8]
    truth: npt.NDArray[np.float64]  # (N, 2) [row, col] stripe centre of every row it spans


def stripe_scene(
    shape: tuple[int, int],
    seed: int,
    *,
    textured: bool = True,
    sigma_px: float = 1.5,
    strength: float = 0.7,
    slope: float = 0.0,
    curvature_px: float = 0.0,
    rows: tuple[int, int] | None = None,
    blob_offset_px: float | None = None,
    blob_radius_px: float = 20.0,
    brightness: float = 1.0,
    noise_sigma: float = 2.0,
) -> StripeScene:
    """A stripe (column = c0 + slope (r - rm) + curvature ((r - rm) / rm)^2) on a floor.

    Args:
        textured: blue-green sand with water falloff when True, else a flat dark floor.
        slope: column change per row (0.5 is about 27 deg from vertical).
        curvature_px: extra column offset at the top and bottom rows [px].
        blob_offset_px: when given, a greenish blob whose centre is this far right of the
            stripe at the middle row.
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    img = underwater_floor(shape, rng, brightness=brightness) if textured else dark_floor(shape)
    mid_row = (h - 1) / 2
    c0 = rng.uniform(0.4, 0.6) * w

    def centre(r: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return c0 + slope * (r - mid_row) + curvature_px * ((r - mid_row) / mid_row) ** 2

    truth = add_stripe(img, centre, sigma_px=sigma_px, strength=strength, rows=rows)
    if blob_offset_px is not None:
        add_blob(img, (mid_row, c0 + blob_offset_px), blob_radius_px)
    return StripeScene(to_uint8(img, rng, noise_sigma), truth)


# A pale surface (a light-grey box top, a shell) seen through water (RGB, 8-bit units).
PALE_RGB = np.array([130.0, 194.0, 187.0])


def saturated_stripe_scene(
    shape: tuple[int, int],
    seed: int,
    *,
    peak: float = 200.0,
    sigma_px: float = 2.0,
    slope: float = 0.15,
    full_well: float = 235.0,
    rgb: npt.ArrayLike = LASER_RGB,
    water_gain: float = 0.92,
    blur_px: float = 1.0,
    noise_sigma: float = 2.0,
) -> StripeScene:
    """A bright stripe on a pale, lightly textured surface, saturated as the dive sim renders
    it: the light (a Gaussian cross-profile of `peak` times `rgb` / 255) past the sensor's
    `full_well` spills into the neighbouring columns (`composite_saturating`, the sim's own),
    then the water's gain, a blur and sensor noise. The laser channel's top flattens under 255
    while the other channels' share of the light still rises under it.

    The stripe spans rows 10 % to 90 % of the image, its centre column c0 + slope (r - rm).
    """
    from server.drivers.sim.stripe import composite_saturating  # the sim's own saturation

    rng = np.random.default_rng(seed)
    h, w = shape
    base = PALE_RGB + 6.0 * texture(shape, rng)[..., None]
    img = np.clip(np.rint(base), 0, 255).astype(np.uint8)
    rows = np.arange(h // 10, h - h // 10)
    mid_row = (h - 1) / 2
    c0 = rng.uniform(0.4, 0.6) * w
    centre = c0 + slope * (rows - mid_row)
    r, c = np.meshgrid(rows, np.arange(w), indexing="ij")
    x = c - centre[:, None]
    near = np.abs(x) <= 5.0 * sigma_px
    light = (
        peak
        * np.exp(-0.5 * (x[near] / sigma_px) ** 2)[:, None]
        * (np.asarray(rgb, np.float64) / 255.0)
    )
    composite_saturating(img, r[near], c[near], light, full_well)
    seen = cv2.GaussianBlur(img.astype(np.float32) * water_gain, (0, 0), blur_px)
    return StripeScene(to_uint8(seen, rng, noise_sigma), np.stack((rows, centre), axis=1))


class Similarity(NamedTuple):
    """Pose of a template in an image: centre (x, y) [px], rotation theta [rad], scale."""

    x: float
    y: float
    theta: float
    scale: float = 1.0

    def matrix(self) -> npt.NDArray[np.float64]:
        """3x3 map from template-centred coordinates to image pixels."""
        c, s = np.cos(self.theta) * self.scale, np.sin(self.theta) * self.scale
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])


class FloorScene:
    """A large floor texture viewed through exact similarity warps (cubic spline sampling).

    Every view samples the same continuous spline surface at exact coordinates, so the pose
    of one view relative to another is known to machine precision.
    """

    def __init__(self, floor: npt.NDArray[np.float32]) -> None:
        """floor: (H, W, C) or (H, W) texture; its spline coefficients are computed once."""
        planes = floor.reshape(*floor.shape[:2], -1)
        self._coeffs = [
            ndimage.spline_filter(planes[..., k].astype(np.float64), order=3, mode="mirror")
            for k in range(planes.shape[2])
        ]
        self.shape = floor.shape[:2]

    def render(self, pose: Similarity, shape: tuple[int, int]) -> npt.NDArray[np.float32]:
        """The (H, W, C) view in which floor-centred point p appears at pixel `pose.matrix() @ p`.

        Floor-centred coordinates are floor pixels relative to the floor's centre pixel.
        """
        h, w = shape
        floor_from_image = np.linalg.inv(pose.matrix())
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        fx = floor_from_image[0, 0] * xx + floor_from_image[0, 1] * yy + floor_from_image[0, 2]
        fy = floor_from_image[1, 0] * xx + floor_from_image[1, 1] * yy + floor_from_image[1, 2]
        coords = np.stack((fy + (self.shape[0] - 1) / 2, fx + (self.shape[1] - 1) / 2))
        channels = [
            ndimage.map_coordinates(c, coords, order=3, mode="mirror", prefilter=False)
            for c in self._coeffs
        ]
        return np.stack(channels, axis=-1).astype(np.float32)


def pinhole_coordinates(
    K: npt.NDArray[np.float64], distortion: tuple[float, ...], shape: tuple[int, int]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(u, v) (H, W): the pinhole pixel of K that each raw pixel of a camera with OpenCV's
    lens `distortion` sees (cv2.undistortPoints to 1e-12 px). A scene rendered at these
    coordinates is the raw frame of that camera."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    raw = np.stack((u.ravel(), v.ravel()), axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14)
    pin = cv2.undistortPoints(
        raw, K, np.asarray(distortion, np.float64), R=None, P=K, criteria=criteria
    ).reshape(h, w, 2)
    return pin[..., 0], pin[..., 1]


def render_floor_at(
    scene: FloorScene, pose: Similarity, u: npt.NDArray[np.float64], v: npt.NDArray[np.float64]
) -> npt.NDArray[np.float32]:
    """`scene.render(pose, ...)` sampled at pinhole coordinates (u, v) (H, W) instead of the
    pixel grid: with `pinhole_coordinates`, the raw frame of a camera with a lens."""
    floor_from_image = np.linalg.inv(pose.matrix())
    fx = floor_from_image[0, 0] * u + floor_from_image[0, 1] * v + floor_from_image[0, 2]
    fy = floor_from_image[1, 0] * u + floor_from_image[1, 1] * v + floor_from_image[1, 2]
    coords = np.stack((fy + (scene.shape[0] - 1) / 2, fx + (scene.shape[1] - 1) / 2))
    channels = [
        ndimage.map_coordinates(c, coords, order=3, mode="mirror", prefilter=False)
        for c in scene._coeffs
    ]
    return np.stack(channels, axis=-1).astype(np.float32)


def add_stripe_at(
    img: npt.NDArray[np.float32],
    u: npt.NDArray[np.float64],
    v: npt.NDArray[np.float64],
    centre_col: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    *,
    sigma_px: float = 1.5,
    strength: float = 0.7,
) -> None:
    """`add_stripe` (in place) for an image whose pixels see the pinhole coordinates (u, v)
    (H, W): the stripe is Gaussian across pinhole columns, centred on `centre_col(v)`."""
    profile = strength * np.exp(-0.5 * ((u - centre_col(v)) / sigma_px) ** 2)
    img += (profile[..., None] * LASER_RGB).astype(np.float32)

"""The simulated seafloor's shape: the flat plane z = 0 of the ideal profile, or the dive's
relief, as height samples that MuJoCo's height field and the truth share.

World frame, z up, metres. `z[i][j]` is the floor's height at x = x0 + j d, y = y0 + i d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class FloorTruth:
    """The true seafloor: its mean height and a height field over the area around the start
    pose (world frame, z up) [m]."""

    z_mean: float
    origin_xy: tuple[float, float]  # (x0, y0) of sample z[0][0] [m]
    spacing_m: float
    z: npt.NDArray[np.float64]  # (rows along y, columns along x) heights [m]

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Bilinear floor height at world (x, y) [m]; points outside the field take the
        nearest edge sample."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        rows, cols = self.z.shape
        u = np.clip((x - self.origin_xy[0]) / self.spacing_m, 0.0, cols - 1.0)
        v = np.clip((y - self.origin_xy[1]) / self.spacing_m, 0.0, rows - 1.0)
        j0 = np.minimum(np.floor(u).astype(np.intp), cols - 2)
        i0 = np.minimum(np.floor(v).astype(np.intp), rows - 2)
        fu, fv = u - j0, v - i0
        z = self.z
        top = z[i0, j0] * (1 - fu) + z[i0, j0 + 1] * fu
        bottom = z[i0 + 1, j0] * (1 - fu) + z[i0 + 1, j0 + 1] * fu
        return np.asarray(top * (1 - fv) + bottom * fv)

    def as_dict(self) -> dict[str, object]:
        return {
            "z_mean": self.z_mean,
            "heightfield": {
                "origin_xy": list(self.origin_xy),
                "spacing_m": self.spacing_m,
                "z": np.round(self.z, 6).tolist(),
            },
        }


def flat_floor(centre_xy: tuple[float, float], extent_m: float, spacing_m: float) -> FloorTruth:
    """The ideal floor, the plane z = 0, sampled over a square of side `extent_m` [m]."""
    n = int(round(extent_m / spacing_m)) + 1
    half = (n - 1) * spacing_m / 2
    return FloorTruth(
        z_mean=0.0,
        origin_xy=(centre_xy[0] - half, centre_xy[1] - half),
        spacing_m=spacing_m,
        z=np.zeros((n, n)),
    )

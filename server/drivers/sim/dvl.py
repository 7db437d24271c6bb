"""The altimeter: the vertical distance from the robot's `dvl` site to the floor [m].

Ideal profile: one exact ray from the site straight down (world -z) that sees the floor geom
alone (the object and the arm are not in its way): the site's true height over the floor.

Dive profile: a DVL's four beams, each `beam_angle_deg` from the site's z axis (the beams'
axis, down), in the Janus "x" layout (azimuths 45, 135, 225 and 315 deg about that axis, from
the site's x axis). Every `1 / rate_hz` seconds of robot time the beams are cast against the
visible geoms (floor, object, arm; not the vehicle's own body) out to `max_range_m`; each valid
beam's range gets N(0, noise_m) (so the 4-beam altitude's noise is about noise_m cos(beam) / 2)
and its vertical component (range times the beam's downward direction cosine); the altitude is
their mean over the valid beams, None without one. A fraction `outlier_fraction` of samples is
a spurious reading instead (a fish, bubbles, a lost lock): uniform in 0.1-2 times the true
mean. The sample holds until the next. Draws come from `default_rng([seed, DVL_STREAM])`, six
per sample in a fixed order (four beam noises, the outlier's two), whatever the beams hit.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt

from server.config import Config

DVL_STREAM = 0x44_564C  # "DVL": this module's random stream
FLOOR_GEOM = "floor"
# Beam azimuths about the site's z axis, from its x axis [deg] (Janus "x": between the axes).
BEAM_AZIMUTHS_DEG = (45.0, 135.0, 225.0, 315.0)
# Geom groups the beams see: the rendered ones (MuJoCo draws groups 0-2 by default); the
# object's collision hulls are in group 3.
VISIBLE_GROUPS = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
# A spurious reading is uniform in this range of the true mean's multiples.
OUTLIER_RANGE = (0.1, 2.0)
_CLOCK_SLACK_S = 1e-6
_DOWN = np.array([0.0, 0.0, -1.0])


def beam_directions_site(beam_angle_deg: float) -> npt.NDArray[np.float64]:
    """(4, 3) unit beam directions in the `dvl` site's frame (z: the beams' axis)."""
    a = math.radians(beam_angle_deg)
    return np.array(
        [
            [
                math.sin(a) * math.cos(math.radians(az)),
                math.sin(a) * math.sin(math.radians(az)),
                math.cos(a),
            ]
            for az in BEAM_AZIMUTHS_DEG
        ]
    )


def ray_geom(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom: int,
    point: npt.NDArray[np.float64],
    direction: npt.NDArray[np.float64],
) -> float:
    """Distance [m] along the unit `direction` from world `point` to geom `geom` alone (a
    plane, a height field, a mesh or any primitive), -1 when the ray misses it."""
    kind = model.geom_type[geom]
    if kind == mujoco.mjtGeom.mjGEOM_HFIELD:
        return float(mujoco.mj_rayHfield(model, data, geom, point, direction))
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        return float(mujoco.mj_rayMesh(model, data, geom, point, direction))
    return float(
        mujoco.mju_rayGeom(
            data.geom_xpos[geom],
            data.geom_xmat[geom],
            model.geom_size[geom],
            point,
            direction,
            int(kind),
        )
    )


class Dvl:
    """The altimeter of `config`'s profile (module docstring), on the robot's `dvl` site."""

    def __init__(self, model: mujoco.MjModel, config: Config, seed: int) -> None:
        self.model = model
        self.config = config.sim.dvl
        self.dive = config.sim.dive
        self.site = model.site(config.robot.sites.dvl).id
        self.body = int(model.site_bodyid[self.site])
        self.floor = model.geom(FLOOR_GEOM).id
        self.period_s = 1.0 / self.config.rate_hz
        self.beams_site = beam_directions_site(self.config.beam_angle_deg)
        self._rng = np.random.default_rng([seed, DVL_STREAM])
        self.samples = -1  # the last sample taken (sample k at k / rate_hz s)
        self._held: float | None = None
        self._geomid = np.zeros(len(self.beams_site), dtype=np.int32)
        self._dist = np.zeros(len(self.beams_site))

    def beams_world(self, data: mujoco.MjData) -> npt.NDArray[np.float64]:
        """(4, 3) unit beam directions in the world frame, as the site is posed in `data`."""
        R = data.site_xmat[self.site].reshape(3, 3)
        return np.asarray(self.beams_site @ R.T)

    def exact(self, data: mujoco.MjData) -> float | None:
        """The site's true height over the floor [m] (straight down to the floor geom alone),
        None when the floor is not under it."""
        dist = ray_geom(self.model, data, self.floor, data.site_xpos[self.site].copy(), _DOWN)
        return dist if dist >= 0 else None

    def altitude(self, data: mujoco.MjData) -> float | None:
        """The altitude [m] at `data`'s robot time: exact (ideal), or the DVL's sample held
        since its last update (dive)."""
        if not self.dive:
            return self.exact(data)
        due = math.floor((data.time + _CLOCK_SLACK_S) / self.period_s)
        n = due - self.samples
        if n > 0:
            # Draws of samples the caller skipped are spent all the same (a fixed stream).
            for _ in range(n - 1):
                self._draw()
            self._held = self._sample(data, *self._draw())
            self.samples = due
        return self._held

    def _draw(self) -> tuple[npt.NDArray[np.float64], float, float]:
        noise = self._rng.standard_normal(len(self.beams_site))
        outlier, wild = self._rng.random(2)
        return noise, float(outlier), float(wild)

    def _sample(
        self, data: mujoco.MjData, noise: npt.NDArray[np.float64], outlier: float, wild: float
    ) -> float | None:
        cfg = self.config
        dirs = self.beams_world(data)
        mujoco.mj_multiRay(
            self.model,
            data,
            data.site_xpos[self.site].copy(),
            dirs.ravel(),
            VISIBLE_GROUPS,
            1,
            self.body,
            self._geomid,
            self._dist,
            None,
            len(dirs),
            cfg.max_range_m,
        )
        down = -dirs[:, 2]
        valid = (self._dist >= 0) & (self._dist <= cfg.max_range_m) & (down > 0)
        if not valid.any():
            return None
        vertical = self._dist[valid] * down[valid]
        if outlier < cfg.outlier_fraction:
            lo, hi = OUTLIER_RANGE
            return float(vertical.mean() * (lo + (hi - lo) * wild))
        measured = (self._dist[valid] + cfg.noise_m * noise[valid]) * down[valid]
        return float(measured.mean())

"""Letting the object come to rest on the dive's relief before a scene starts.

On ripples and a slope an object laid at a random yaw can come to rest balanced on a ridge
(an amphora on a handle's edge) and tip over seconds later, in the middle of a scan. So the
settling jiggles it first (small random turns, as a surge would), which tips it out of any
unstable balance, then steps on until it has been still for a while.
"""

from __future__ import annotations

import mujoco
import numpy as np

# The settling's own random stream: np.random.default_rng([seed, SETTLE_STREAM]).
SETTLE_STREAM = 0x5E771E
# The jiggle: every JIGGLE_PERIOD_S for JIGGLE_S, a random change of the object's angular
# velocity about its own x and y axes (horizontal as it was laid), of this standard deviation
# [s, s, rad/s].
JIGGLE_S = 2.0
JIGGLE_PERIOD_S = 0.1
JIGGLE_RADPS = 0.05
# At rest: slower than these [m/s, rad/s] for REST_HOLD_S [s].
REST_SPEED_MPS = 0.001
REST_ANGULAR_SPEED_RADPS = 0.01
REST_HOLD_S = 1.0
# At most this much sim time in all [s] (then the scene starts whatever the object does).
SETTLE_MAX_S = 12.0


def settle_on_relief(m: mujoco.MjModel, d: mujoco.MjData, body: int, seed: int) -> float:
    """Step `d` until the free body `body` rests on the relief: the jiggle, then until it
    has been still for REST_HOLD_S, within SETTLE_MAX_S. Returns the sim time spent [s]."""
    rng = np.random.default_rng([seed, SETTLE_STREAM])
    dof = int(m.jnt_dofadr[m.body_jntadr[body]])
    dt = m.opt.timestep
    jiggle_every = max(1, round(JIGGLE_PERIOD_S / dt))
    jiggle_steps = round(JIGGLE_S / dt)
    still_steps = round(REST_HOLD_S / dt)
    still = 0
    steps = round(SETTLE_MAX_S / dt)
    for k in range(steps):
        if k < jiggle_steps:
            if k % jiggle_every == 0:
                # qvel[3:6] of a free joint: angular velocity in the body frame.
                d.qvel[dof + 3 : dof + 5] += rng.normal(0.0, JIGGLE_RADPS, 2)
        else:
            at_rest = (
                np.abs(d.qvel[dof : dof + 3]).max() < REST_SPEED_MPS
                and np.abs(d.qvel[dof + 3 : dof + 6]).max() < REST_ANGULAR_SPEED_RADPS
            )
            still = still + 1 if at_rest else 0
            if still >= still_steps:
                return k * dt
        mujoco.mj_step(m, d)
    return steps * dt

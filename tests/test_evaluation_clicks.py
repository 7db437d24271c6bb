"""The operator's clicks that tests and benchmarks make from the sim's truth
(tests/evaluation.py `clicks_from_truth`) go across the object's body however it lies: a bottle
on its side rolls freely about its axis, most seeds by over 60 deg, and a can that fell over
has its y upright; clicks along the body would ask the planner for a grasp no operator makes."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from server.drivers.sim.driver import ObjectTruth
from server.pipeline.transforms import rot_z
from tests.evaluation import clicks_from_truth
from tests.objects import MESHES, bottle, can

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
# A camera 1 m over the floor looking straight down: image x is world x, image y world -y.
T_WORLD_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
T_WORLD_CAMERA[2, 3] = 1.0
YAW_RAD = math.radians(30.0)


def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _truth(vertices: np.ndarray, faces: np.ndarray, R: np.ndarray) -> SimpleNamespace:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    position = (0.05, -0.03, 0.04)
    obj = ObjectTruth("mesh", position, (w, x, y, z), vertices @ R.T + position, faces)
    return SimpleNamespace(objects=[obj])


def _across_world(truth: SimpleNamespace, parts: tuple) -> np.ndarray:
    """The clicks' direction in the world's horizontal plane (unit)."""
    p1, p2 = clicks_from_truth(truth, T_WORLD_CAMERA, K, parts=parts)  # type: ignore[arg-type]
    d = np.array([p1[0] - p2[0], -(p1[1] - p2[1])])
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("roll_deg", [0.0, 45.0, 70.0, 90.0, 135.0])
def test_a_bottle_rolled_about_its_axis_is_clicked_across_it(roll_deg: float) -> None:
    v, f = bottle()
    R = rot_z(YAW_RAD) @ _rot_x(math.radians(roll_deg))
    across = _across_world(_truth(v, f, R), MESHES["bottle"][1])
    axis = np.array([math.cos(YAW_RAD), math.sin(YAW_RAD)])
    assert abs(float(across @ axis)) < 1e-9


def test_a_can_that_fell_over_is_clicked_across_its_body() -> None:
    v, f = can()
    # On its side, its axis (z) along the world's 30 deg, its y upright.
    R = rot_z(YAW_RAD) @ np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    truth = _truth(v, f, R)
    assert np.linalg.norm(R[:2, 1]) < 1e-9
    across = _across_world(truth, MESHES["can"][1])
    axis = np.array([math.cos(YAW_RAD), math.sin(YAW_RAD)])
    assert abs(float(across @ axis)) < 1e-9
    # Standing, it is clicked across its y.
    standing = _across_world(_truth(v, f, rot_z(YAW_RAD)), MESHES["can"][1])
    assert abs(float(standing @ [-math.sin(YAW_RAD), math.cos(YAW_RAD)])) == pytest.approx(1.0)

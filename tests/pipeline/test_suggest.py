"""Suggested grasps on synthetic scans with answers known by hand: a box is taken across its
short side at its middle, a standing cylinder across its diameter, a stone near the view's
edge is not what the vehicle came for, a bare floor has nothing to take; every suggestion is
what the route's own plan makes of its clicks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from server.config import Config, load_config
from server.errors import InvalidInputError
from server.pipeline.grasp import PreparedCloud
from server.pipeline.ik import VehicleArmIK
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.planning import plan_grasp_motion
from server.pipeline.suggest import (
    _RULES,
    TERMS,
    WEIGHTS,
    Suggestions,
    antipodality,
    bulk_proximity,
    find_candidates,
    jaw_fit,
    landing_robustness,
    prominence,
    suggest_grasps,
)
from server.pipeline.transforms import quat_wxyz_to_matrix, rot_z

# The robot's camera at its start pose: about 1 m over the floor, looking down.
START = (0.0, 0.0, 1.35, 0.0)
IMAGE = (320, 240)
K = np.array([[277.0, 0.0, 159.5], [0.0, 277.0, 119.5], [0.0, 0.0, 1.0]])
# Where the objects stand (world, m): under the camera, a little off its axis.
CENTRE = np.array([0.80, 0.12])


@pytest.fixture(scope="module")
def config() -> Config:
    return load_config()


@pytest.fixture(scope="module")
def robot(config: Config) -> tuple[VehicleArmIK, RobotKinematics, npt.NDArray[np.float64]]:
    kinematics = RobotKinematics.from_robot(config.robot)
    ik = VehicleArmIK.from_robot(config.robot, config.ik)
    return ik, kinematics, kinematics.T_world_camera(np.array(START))


def _rays(T_wc: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
    """Origin (3,) and unit directions (N, 3) in the world of every pixel centre (every other
    row, as a sweep's stripes leave gaps)."""
    u, v = np.meshgrid(np.arange(IMAGE[0]), np.arange(0, IMAGE[1], 2))
    pix = np.column_stack((u.ravel(), v.ravel(), np.ones(u.size)))
    d = (pix @ np.linalg.inv(K).T) @ T_wc[:3, :3].T
    return T_wc[:3, 3], d / np.linalg.norm(d, axis=1, keepdims=True)


def _scan(T_wc: npt.NDArray[np.float64], hit: object) -> npt.NDArray[np.float64]:
    """The points the camera sees: each ray's nearest hit of the floor z = 0 or the object
    (`hit(origin, dirs)` -> the ray parameter of the object, inf where it misses)."""
    o, d = _rays(T_wc)
    t_floor = -o[2] / d[:, 2]
    t = np.minimum(np.where(t_floor > 0, t_floor, np.inf), hit(o, d))  # type: ignore[operator]
    ok = np.isfinite(t)
    return o + t[ok, None] * d[ok]


def _box_hit(  # noqa: ANN202
    size: tuple[float, float, float], yaw_rad: float, centre: npt.NDArray = CENTRE
):
    """Ray parameter of a box (lx, ly, h) standing on the floor at `centre` (world x, y),
    turned by yaw."""
    R = rot_z(yaw_rad)
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    hi = -lo + np.array([0.0, 0.0, size[2]])

    def hit(o: npt.NDArray, d: npt.NDArray) -> npt.NDArray:
        ol = R.T @ (o - np.append(centre, 0.0))
        dl = d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - ol) / dl, (hi - ol) / dl
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((near <= far) & (near > 0), near, np.inf)

    return hit


def _cylinder_hit(radius: float, height: float, centre: npt.NDArray = CENTRE):  # noqa: ANN202
    """Ray parameter of an upright cylinder standing on the floor at `centre` (world x, y)."""

    def hit(o: npt.NDArray, d: npt.NDArray) -> npt.NDArray:
        oc = o[:2] - centre
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (d[:, :2] @ oc)
        c = oc @ oc - radius**2
        disc = b**2 - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = (-b - np.sqrt(disc)) / (2 * a)
            z_side = o[2] + t_side * d[:, 2]
            side = np.where((disc >= 0) & (z_side >= 0) & (z_side <= height), t_side, np.inf)
            t_top = (height - o[2]) / d[:, 2]
        xy = o[:2] + t_top[:, None] * d[:, :2]
        top = np.where(np.linalg.norm(xy - centre, axis=1) <= radius, t_top, np.inf)
        return np.minimum(side, top)

    return hit


def _suggest(
    points: npt.NDArray,
    T_wc: npt.NDArray,
    robot: tuple,
    config: Config,
    k: int = 5,
    weights: dict[str, float] | None = None,
) -> Suggestions:
    ik, kinematics, _ = robot
    return suggest_grasps(
        PreparedCloud.of(points, T_wc, config.grasp.floor_percentile),
        K,
        IMAGE,
        START,
        k=k,
        ik=ik,
        kinematics=kinematics,
        grasp=config.grasp,
        approach=config.execution,
        weights=weights,
    )


def _closing_world(q_wxyz: list[float] | tuple[float, ...]) -> npt.NDArray:
    """G's Y (the closing direction) in the world's XY plane, unit."""
    y = quat_wxyz_to_matrix(q_wxyz)[:, 1]
    return y[:2] / np.linalg.norm(y[:2])


def _check_round_trip(
    result: Suggestions, points: npt.NDArray, T_wc: npt.NDArray, robot: tuple, config: Config
) -> None:
    """Every suggestion's clicks, planned as the route plans them (the whole cloud, nothing
    prepared), give its G within 1 mm and 1 deg."""
    ik, kinematics, _ = robot
    for s in result.suggestions:
        planned = plan_grasp_motion(
            points,
            T_wc,
            K,
            IMAGE,
            s.p1_uv,
            s.p2_uv,
            s.slab_width_m,
            START,
            ik=ik,
            kinematics=kinematics,
            grasp=config.grasp,
            approach=config.execution,
        )
        T = planned.T_world_grasp
        G = s.grasp.as_matrix()
        assert np.linalg.norm(T[:3, 3] - G[:3, 3]) < 1e-3
        angle = math.degrees(math.acos(np.clip((np.trace(T[:3, :3].T @ G[:3, :3]) - 1) / 2, -1, 1)))
        assert angle < 1.0
        assert abs(planned.plan.width_m - s.object_width_m) < 1e-3


@pytest.mark.parametrize("yaw_deg", [0.0, 35.0])
def test_a_box_is_taken_across_its_short_side_at_its_middle(robot, config, yaw_deg) -> None:
    size = (0.16, 0.06, 0.06)  # 16 cm is wider than the jaw takes; 6 cm fits it
    yaw = math.radians(yaw_deg)
    T_wc = robot[2]
    points = _scan(T_wc, _box_hit(size, yaw))
    result = _suggest(points, T_wc, robot, config)
    assert result.reason is None and len(result.suggestions) >= 2
    best = result.suggestions[0]
    short_axis = rot_z(yaw)[:2, 1]
    long_axis = rot_z(yaw)[:2, 0]
    # Across the short side: the closing line within one direction step (15 deg) of it.
    assert abs(_closing_world(best.grasp.quaternion_wxyz) @ short_axis) > math.cos(
        math.radians(8.0)
    )
    # At its middle (the slabs are 1 cm apart), over its top, 6 cm wide.
    g = np.asarray(best.grasp.position_m)
    assert abs((g[:2] - CENTRE) @ long_axis) < 0.015
    assert abs((g[:2] - CENTRE) @ short_axis) < 0.01
    assert abs(best.object_width_m - size[1]) < 0.01
    assert 0.0 < g[2] < size[2]
    # Best first, scores in [0, 1], reasons in words; nothing across the long side.
    scores = [s.score for s in result.suggestions]
    assert scores == sorted(scores, reverse=True) and all(0.0 <= x <= 1.0 for x in scores)
    assert all(len(s.why) > 20 for s in result.suggestions)
    assert all(s.object_width_m <= config.grasp.max_opening_m for s in result.suggestions)
    _check_round_trip(result, points, T_wc, robot, config)


def test_a_standing_cylinder_is_taken_across_its_diameter(robot, config) -> None:
    radius, height = 0.04, 0.07
    T_wc = robot[2]
    points = _scan(T_wc, _cylinder_hit(radius, height))
    result = _suggest(points, T_wc, robot, config)
    assert result.reason is None and result.suggestions
    best = result.suggestions[0]
    g = np.asarray(best.grasp.position_m)
    # Through the axis (the nearest of the 1 cm slabs, whose top band is nearer still).
    assert np.linalg.norm(g[:2] - CENTRE) < 0.006
    assert abs(best.object_width_m - 2 * radius) < 0.004
    # The jaw closes square on both sides: the contacts' normals along the closing line.
    assert best.terms["antipodal"] > 0.8
    # A chord off the axis scores lower than the diameter.
    off = [
        s
        for s in result.suggestions
        if np.linalg.norm(np.asarray(s.grasp.position_m)[:2] - CENTRE) > 0.012
    ]
    assert all(s.score < best.score for s in off)
    _check_round_trip(result, points, T_wc, robot, config)


def test_a_stone_near_the_edge_of_the_view_is_not_suggested(robot, config) -> None:
    # A 6 cm box under the camera and a stone (a 3 cm high, 6 cm wide cylinder: it fits the
    # jaw as well) 0.4 m off it, near the view's edge: the vehicle came for the box.
    stone_xy = np.array([1.10, 0.40])
    box, stone = _box_hit((0.16, 0.06, 0.06), 0.0), _cylinder_hit(0.03, 0.03, stone_xy)
    T_wc = robot[2]
    points = _scan(T_wc, lambda o, d: np.minimum(box(o, d), stone(o, d)))

    def on_stone(result: Suggestions) -> list[bool]:
        return [
            bool(np.linalg.norm(np.asarray(s.grasp.position_m)[:2] - stone_xy) < 0.05)
            for s in result.suggestions
        ]

    result = _suggest(points, T_wc, robot, config)
    assert len(result.suggestions) == 5 and not any(on_stone(result))
    assert all(s.terms["prominence"] == 1.0 for s in result.suggestions)
    # Without the term the stone grips as well as the box does: it is in the list.
    blind = _suggest(points, T_wc, robot, config, weights={**WEIGHTS, "prominence": 0.0})
    stone_ones = [s for s, on in zip(blind.suggestions, on_stone(blind), strict=True) if on]
    assert stone_ones and all(s.terms["prominence"] == 0.0 for s in stone_ones)


def test_a_stone_is_not_offered_when_the_object_s_own_candidates_fail(robot, config) -> None:
    # The box and the stone near the view's edge, with the box's candidates left out (as when
    # all of them fail to plan, or the scan missed the box's top): the list is empty, and
    # says why, rather than topped by the stone.
    stone_xy = np.array([1.10, 0.40])
    box, stone = _box_hit((0.16, 0.06, 0.06), 0.0), _cylinder_hit(0.03, 0.03, stone_xy)
    T_wc = robot[2]
    points = _scan(T_wc, lambda o, d: np.minimum(box(o, d), stone(o, d)))
    ik, kinematics, _ = robot
    prepared = PreparedCloud.of(points, T_wc, config.grasp.floor_percentile)
    found = find_candidates(
        prepared, kinematics=kinematics, grasp=config.grasp, approach=config.execution
    )
    assert found.runs is not None
    g_world = found.runs.g[found.sel] @ T_wc[:3, :3].T + T_wc[:3, 3]
    on_stone = np.linalg.norm(g_world[:, :2] - stone_xy, axis=1) < 0.05
    stone_only = replace(found, pool=found.pool[on_stone[found.pool]])
    assert len(stone_only.pool) and np.all(found.terms["prominence"][stone_only.pool] == 0.0)

    def suggest(weights: dict[str, float] | None) -> Suggestions:
        return suggest_grasps(
            prepared,
            K,
            IMAGE,
            START,
            k=5,
            ik=ik,
            kinematics=kinematics,
            grasp=config.grasp,
            approach=config.execution,
            weights=weights,
            candidates=stone_only,
        )

    result = suggest(None)
    assert result.suggestions == []
    assert result.reason is not None and "beside the scan's main object" in result.reason
    # And what became of the box, cut by cut: its cuts (the model's runs whose G is on it),
    # by the first rule each failed, and those that fit the jaw but are out of the pool.
    runs = found.runs
    g_runs = runs.g @ T_wc[:3, :3].T + T_wc[:3, 3]
    on_box = np.linalg.norm(g_runs[:, :2] - CENTRE, axis=1) < 0.12
    story = result.reason.split("; the scan's main object itself has none: of its ")[1]
    assert story.startswith(f"{int(on_box.sum())} cuts, ")
    assert f"{int((runs.valid & on_box).sum())} without two facing contacts" in story
    counts = np.bincount(runs.why_not[on_box], minlength=len(_RULES))
    for rule, n in zip(_RULES[1:], counts[1:], strict=True):
        assert (f"{n} {rule}" in story) == (n > 0), rule
    # Most of the box's cuts fit the jaw: the scan saw enough of it, no rescan is asked for.
    assert counts[1] + counts[4] < counts[0] and "scan it again" not in story
    # Without the term, the stone is what is offered.
    blind = suggest({**WEIGHTS, "prominence": 0.0})
    assert blind.suggestions and all(
        np.linalg.norm(np.asarray(s.grasp.position_m)[:2] - stone_xy) < 0.05
        for s in blind.suggestions
    )


def test_a_main_object_whose_far_side_is_in_shadow_asks_for_another_scan(robot, config) -> None:
    # A 16 x 6 x 10 cm box (the jaw takes it across its 6 cm side, or a corner) with the floor
    # around it in shadow but on its -y side, and the stone near the view's edge: no cut
    # across the box is seen to end on both sides, the stone is refused as beside it, and the
    # reason asks to scan the box again.
    stone_xy = np.array([1.10, 0.40])
    box, stone = _box_hit((0.16, 0.06, 0.10), 0.0), _cylinder_hit(0.03, 0.03, stone_xy)
    T_wc = robot[2]
    points = _scan(T_wc, lambda o, d: np.minimum(box(o, d), stone(o, d)))
    dx, dy = points[:, 0] - CENTRE[0], points[:, 1] - CENTRE[1]
    shadow = (points[:, 2] < 0.01) & (np.hypot(dx, dy) < 0.3) & (dy > -0.03)
    result = _suggest(points[~shadow], T_wc, robot, config)
    assert result.suggestions == [] and result.reason is not None
    assert "beside the scan's main object" in result.reason
    story = result.reason.split("; the scan's main object itself has none: of its ")[1]
    assert "not seen to end (the scan missed the floor beyond)" in story
    assert story.endswith('scan it again, marked on the live view (`roi_object`) and from more '
                          'sides (`coverage: "auto"`)')  # fmt: skip
    # With the floor there, the box is taken.
    lit = _suggest(points, T_wc, robot, config)
    assert lit.suggestions and all(
        np.linalg.norm(np.asarray(s.grasp.position_m)[:2] - CENTRE) < 0.1 for s in lit.suggestions
    )


def _on_image_row(T_wc: npt.NDArray, u: float, v: float, z_m: float) -> npt.NDArray:
    """The world point (x, y) at height `z_m` seen at pixel (u, v)."""
    d = T_wc[:3, :3] @ (np.linalg.inv(K) @ np.array([u, v, 1.0]))
    o = T_wc[:3, 3]
    return (o + (z_m - o[2]) / d[2] * d)[:2]


@pytest.mark.parametrize("edge_v", [-0.5, IMAGE[1] - 0.5])
def test_a_box_at_the_views_edge_is_taken_with_a_click_on_the_edge(robot, config, edge_v) -> None:
    """A box whose far side is 2 cm inside the view's edge (over its top): the clicks 2.5 cm
    beyond the contacts would fall outside the image, so the one there comes in to the edge,
    as an operator's would, and the box is still taken across its short side."""
    T_wc = robot[2]
    size = (0.16, 0.06, 0.06)
    u_mid = float(K[0, 2])
    edge = _on_image_row(T_wc, u_mid, edge_v, size[2])
    inward = _on_image_row(T_wc, u_mid, K[1, 2], size[2]) - edge
    inward /= np.linalg.norm(inward)
    centre = edge + (0.5 * size[1] + 0.02) * inward
    yaw = math.atan2(-inward[0], inward[1])  # the box's short side (its y) along `inward`
    points = _scan(T_wc, _box_hit(size, yaw, centre))
    result = _suggest(points, T_wc, robot, config)
    assert result.reason is None and result.suggestions, result.reason
    best = result.suggestions[0]
    assert abs(_closing_world(best.grasp.quaternion_wxyz) @ inward) > math.cos(math.radians(8.0))
    assert abs(best.object_width_m - size[1]) < 0.01
    g = np.asarray(best.grasp.position_m)
    assert abs((g[:2] - centre) @ inward) < 0.01
    # One click on the edge (within a pixel), both in the image.
    v = [best.p1_uv[1], best.p2_uv[1]]
    assert min(abs(x - edge_v) for x in v) < 1.0
    assert all(-0.5 <= x <= IMAGE[1] - 0.5 for x in v)
    _check_round_trip(result, points, T_wc, robot, config)


def test_a_bare_floor_has_nothing_to_grasp_and_says_so(robot, config) -> None:
    T_wc = robot[2]
    points = _scan(T_wc, lambda o, d: np.full(len(d), np.inf))
    result = _suggest(points, T_wc, robot, config)
    assert result.suggestions == []
    assert result.reason is not None and "floor" in result.reason


def test_a_plate_lower_than_the_fingertips_can_reach_is_floor(robot, config) -> None:
    # 6 mm thick: under the 1 cm that counts as standing out of the floor.
    T_wc = robot[2]
    points = _scan(T_wc, _box_hit((0.2, 0.2, 0.006), 0.3))
    result = _suggest(points, T_wc, robot, config)
    assert result.suggestions == []
    assert result.reason is not None and "floor" in result.reason


def test_k_limits_the_count_and_is_checked(robot, config) -> None:
    T_wc = robot[2]
    points = _scan(T_wc, _box_hit((0.16, 0.06, 0.06), 0.0))
    assert len(_suggest(points, T_wc, robot, config, k=1).suggestions) == 1
    for bad in (0, 21):
        with pytest.raises(InvalidInputError, match="k must be"):
            _suggest(points, T_wc, robot, config, k=bad)


def test_the_terms_score_the_hand_computed_cases() -> None:
    assert sum(WEIGHTS.values()) == pytest.approx(1.0) and set(WEIGHTS) == set(TERMS)
    # A seen wall square to the closing line; one 60 deg off; a hidden wall under an edge whose
    # ray leans 20 deg outward counts as steep as that ray (cos 20 deg), one whose ray leans
    # inward as vertical.
    a = antipodality(
        np.array([1.0, 0.5, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0, 1.0]),
        np.array([0.0, 0.0, math.radians(20.0), math.radians(-20.0)]),
    )
    assert a[0] == pytest.approx(1.0) and a[1] == pytest.approx(0.0)
    assert a[2] == pytest.approx((math.cos(math.radians(20.0)) - 0.5) / 0.5)
    assert a[3] == pytest.approx(1.0)
    # The jaw: 6 cm centred is comfortable; 14 cm is its limit; off-centre loses the margin.
    fit = jaw_fit(
        np.array([0.06, 0.14, 0.06]),
        np.array([0.03, 0.07, 0.06]),
        np.array([0.14, 0.16, 0.14]),
        0.14,
    )
    assert fit.tolist() == pytest.approx([1.0, 0.0, 0.5])
    # 1 cm off: the same width and height on both sides, full marks; nothing on one side, half;
    # 1 cm narrower on one side (a cone's tip), three quarters; 2 cm wider (a lip), full marks.
    rob = landing_robustness(
        np.array([[0.0, 0.0], [0.0, np.nan], [-0.01, 0.0], [0.02, 0.0]]),
        np.zeros((4, 2)),
        np.full(4, 0.02),
    )
    assert rob.tolist() == pytest.approx([1.0, 0.5, 0.75, 1.0])
    assert bulk_proximity(np.array([0.0, 0.15, 0.6])).tolist() == pytest.approx([1.0, 0.5, 0.0])
    # Salience = peak x (1 - r)^2: 6 cm on the axis (the most salient), 3 cm on the axis (half
    # of it: a quarter of the way from 0.4 to 0.8), 6 cm halfway to the field's edge (a quarter).
    prom = prominence(np.array([0.06, 0.03, 0.06]), np.array([0.0, 0.0, 0.5]))
    assert prom.tolist() == pytest.approx([1.0, 0.25, 0.0])

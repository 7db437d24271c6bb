"""The re-anchoring floor odometry and the relocalisation, against known answers.

Synthetic: a textured floor plane seen by a pinhole camera at known poses (each image the
floor texture warped by the camera's exact homography), moved so that the scan's template
leaves the image, scales past what a similarity bears, or is hidden; the odometry's 0Mt
against the poses that made the images. Sim: a scan at 320x240, then the vehicle moved and
turned, the visual pose against `SimDriver.frame_truth`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from server.pipeline.attitude import AttitudeSamples, tilt_rotation
from server.pipeline.floor_odometry import FloorAnchor, FloorOdometry, choose_floor_template
from server.pipeline.pose import Pose
from server.pipeline.relocalisation import Relocalisation, fit_floor_plane
from tests.pipeline.synthetic import texture

W, H = 320, 240
F_PX = 277.0
K = np.array([[F_PX, 0.0, (W - 1) / 2], [0.0, F_PX, (H - 1) / 2], [0.0, 0.0, 1.0]])
NO_LENS = (0.0, 0.0, 0.0, 0.0, 0.0)
# The camera looks straight down from the vehicle (x right = the vehicle's x, z down).
R_VC = np.diag([1.0, -1.0, -1.0])
# The floor texture: 1 mm per pixel, 3 m square, centred on the origin (world z = 0).
FLOOR_MM = 1.0
FLOOR_PX = 3000


@pytest.fixture(scope="module")
def floor() -> npt.NDArray[np.uint8]:
    rng = np.random.default_rng(14)
    lum = 110.0 + 32.0 * texture((FLOOR_PX, FLOOR_PX), rng, (3.0, 9.0, 27.0))
    gray = np.clip(lum, 0, 255).astype(np.uint8)
    return np.repeat(gray[:, :, None], 3, axis=2)


def camera(x: float, y: float, height: float, yaw: float, roll: float = 0.0, pitch: float = 0.0):
    """T_world_camera (4, 4) of a camera at (x, y, height) [m] on a vehicle with these angles."""
    T = np.eye(4)
    T[:3, :3] = Pose(0.0, 0.0, 0.0, yaw, roll=roll, pitch=pitch).rotation() @ R_VC
    T[:3, 3] = (x, y, height)
    return T


def render(
    floor: npt.NDArray[np.uint8],
    T_world_camera: npt.NDArray[np.float64],
    R_world_floor: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.uint8]:
    """The image the camera takes of the floor plane through the origin (z = 0, or turned by
    `R_world_floor`: a slope), by its exact homography, bilinear."""
    R, c = T_world_camera[:3, :3], T_world_camera[:3, 3]
    e = np.eye(3) if R_world_floor is None else R_world_floor
    s = FLOOR_MM / 1000.0
    x0 = -0.5 * FLOOR_PX * s
    S = np.array([[s, 0.0, x0], [0.0, s, x0], [0.0, 0.0, 1.0]])  # texture px -> floor (x, y, 1)
    H_img = K @ R.T @ np.column_stack([e[:, 0], e[:, 1], -c]) @ S
    img = cv2.warpPerspective(floor, H_img, (W, H), flags=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def anchor_at(
    floor: npt.NDArray[np.uint8],
    T0: npt.NDArray[np.float64],
    roi: tuple[int, int, int, int],
    roll_pitch: tuple[float, float] = (0.0, 0.0),
) -> FloorAnchor:
    """The odometry's start at camera T0 with the scan's template at `roi`: depth from the pose."""
    x, y, w, h = roi
    m = np.linalg.solve(K, [x + (w - 1) / 2, y + (h - 1) / 2, 1.0])
    ray = T0[:3, :3] @ m
    depth = -T0[2, 3] / ray[2]  # z of the floor point along the optical axis (m has z = 1)
    return FloorAnchor(
        render(floor, T0), roi, K, NO_LENS, depth, tilt_rotation(*roll_pitch) @ R_VC, R_VC
    )


def pose_error(
    T_est: npt.NDArray[np.float64], T_true: npt.NDArray[np.float64]
) -> tuple[float, float]:
    """(translation error [m], rotation error [deg]) of an estimated transform."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(dR) - 1.0) / 2.0))))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), angle


def test_chained_templates_follow_a_long_move(floor: npt.NDArray[np.uint8]) -> None:
    """The camera moves 12 cm, heaves 20 cm down and turns 15 deg: the scan's corner template
    leaves the image and scales past a similarity's reach, so the odometry re-anchors, and
    0Mt stays on the truth within a millimetre and 0.05 deg."""
    T0 = camera(0.0, 0.0, 1.0, 0.0)
    odo = FloorOdometry(anchor_at(floor, T0, (12, 12, 100, 100)))
    n = 60
    for k in range(1, n + 1):
        s = k / n
        Tt = camera(0.12 * s, 0.04 * s, 1.0 - 0.2 * s, math.radians(15.0) * s)
        step = odo.update(render(floor, Tt), 0.1 * k, (0.0, 0.0))
        assert step.ok, f"lost at frame {k}"
        err_m, err_deg = pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ Tt)
        assert err_m < 1e-3 and err_deg < 0.05, (k, err_m, err_deg)
    assert odo.keyframes >= 3  # the corner, then at least one re-anchor for the move and scale


def test_a_sloping_floor_is_followed_with_its_plane(floor: npt.NDArray[np.uint8]) -> None:
    """The floor slopes 5 deg up along x (a seabed's); the camera moves 35 cm up the slope and
    rises 25 cm, re-anchoring on the way. With the floor's plane (the normal the scan's floor
    points give) 0Mt stays within 1.5 mm; taken level, the chain's depths and homographies are
    off and the camera is placed over a centimetre off."""
    slope = math.radians(5.0)
    c, s_ = math.cos(slope), math.sin(slope)
    R_wf = np.array([[c, 0.0, -s_], [0.0, 1.0, 0.0], [s_, 0.0, c]])  # floor x rises along x
    T0 = camera(0.0, 0.0, 1.0, 0.0)
    roi = (110, 70, 100, 100)
    x, y, w, h = roi
    ray = T0[:3, :3] @ np.linalg.solve(K, [x + (w - 1) / 2, y + (h - 1) / 2, 1.0])
    normal_w = R_wf[:, 2]
    depth = float(normal_w @ -T0[:3, 3]) / float(normal_w @ ray)
    first = render(floor, T0, R_wf)
    anchor = FloorAnchor(first, roi, K, NO_LENS, depth, R_VC, R_VC)
    # The plane's normal toward the floor, in cam0.
    n_cam0 = T0[:3, :3].T @ -normal_w
    errors = {}
    for name, normal in (("plane", n_cam0), ("level", None)):
        odo = FloorOdometry(anchor, floor_normal_cam0=normal)
        worst = 0.0
        for k in range(1, 71):
            f = k / 70
            Tt = camera(0.35 * f, 0.0, 1.0 + 0.35 * f * math.tan(slope) + 0.25 * f, 0.0)
            step = odo.update(render(floor, Tt, R_wf), 0.1 * k, (0.0, 0.0))
            assert step.ok, (name, k)
            worst = max(worst, pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ Tt)[0])
        assert odo.keyframes >= 2
        errors[name] = worst
    assert errors["plane"] < 1.5e-3, errors
    assert errors["level"] > 1e-2, errors


def test_the_floor_plane_is_fitted_to_the_floor_not_the_object_on_it() -> None:
    """A scan's points in cam0: a floor sloping 5 deg with 1 mm of noise, and a 6 cm box on
    it covering a fifth of them: the plane's normal within 0.05 deg of the truth, the box's
    points 4-6 cm over it, the floor's within their noise."""
    rng = np.random.default_rng(5)
    slope = math.radians(5.0)
    normal_w = np.array([-math.sin(slope), 0.0, math.cos(slope)])  # up, the floor rises along x
    T0 = camera(0.1, -0.05, 1.0, 0.4, roll=0.02, pitch=-0.03)
    xy = rng.uniform(-0.3, 0.3, size=(5000, 2))
    z = xy[:, 0] * math.tan(slope) + rng.normal(0.0, 0.001, 5000)
    box = (np.abs(xy[:, 0]) < 0.12) & (np.abs(xy[:, 1]) < 0.12)
    z[box] += 0.06
    p_cam0 = (np.column_stack([xy, z]) - T0[:3, 3]) @ T0[:3, :3]
    down = T0[:3, :3].T @ (0.0, 0.0, -1.0)
    normal, height = fit_floor_plane(p_cam0, down)
    truth = T0[:3, :3].T @ -normal_w
    assert math.degrees(math.acos(min(1.0, float(normal @ truth)))) < 0.05
    assert np.all(np.abs(height[~box]) < 0.005) and np.all(height[box] > 0.05)
    assert float(normal @ p_cam0[~box].mean(axis=0)) > 0.9  # n . P = h > 0: toward the floor


def test_a_tilting_camera_is_followed_with_its_attitude(floor: npt.NDArray[np.uint8]) -> None:
    """Roll and pitch of a few degrees (the IMU's, given per frame), start tilted: the floor's
    motion with the attitude stays within a millimetre of the truth."""
    roll0, pitch0 = math.radians(2.0), math.radians(-1.5)
    T0 = camera(0.0, 0.0, 1.0, 0.2, roll0, pitch0)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100), (roll0, pitch0)))
    n = 40
    for k in range(1, n + 1):
        s = k / n
        roll = roll0 + math.radians(-3.0) * s
        pitch = pitch0 + math.radians(2.5) * s
        Tt = camera(-0.08 * s, 0.06 * s, 1.0 + 0.1 * s, 0.2 - 0.2 * s, roll, pitch)
        step = odo.update(render(floor, Tt), 0.1 * k, (roll, pitch))
        assert step.ok, f"lost at frame {k}"
    err_m, err_deg = pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ Tt)
    assert err_m < 1.5e-3 and err_deg < 0.05, (err_m, err_deg)


def _hidden(image: npt.NDArray[np.uint8], occluded: npt.NDArray[np.bool_]) -> npt.NDArray[np.uint8]:
    """`image` with an orange occluder (the arm) painted over `occluded`."""
    shown = image.copy()
    shown[occluded] = (200, 120, 40)
    return shown


def test_a_hidden_template_is_replaced_by_one_off_the_occluder(
    floor: npt.NDArray[np.uint8],
) -> None:
    """The camera holds still while an occluder (the arm) slides over the template: the
    odometry takes a new template clear of it, and 0Mt stays the identity."""
    T0 = camera(0.3, -0.2, 0.9, 0.5)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100)))
    image = render(floor, T0)
    keyframes = []
    for k in range(1, 21):
        occluded = np.zeros((H, W), bool)
        occluded[:, : 8 * k] = True  # its edge sweeps from the left to mid-image
        shown = _hidden(image, occluded)
        step = odo.update(shown, 0.1 * k, (0.0, 0.0), occluded=occluded)
        assert step.ok, f"lost at frame {k}"
        err_m, err_deg = pose_error(step.T_cam0_camt, np.eye(4))
        assert err_m < 5e-4 and err_deg < 0.02, (k, err_m, err_deg)
        keyframes.append(step.keyframe)
    # The scan's template (columns 110-209) is kept while the occluder is off it, then
    # replaced: the last one sees only floor, and still gives the identity.
    assert keyframes[:13] == [0] * 13 and keyframes[-1] >= 1


def _band(edge_px: int) -> npt.NDArray[np.bool_]:
    """An occluder (the arm) over the columns left of `edge_px`."""
    mask = np.zeros((H, W), bool)
    mask[:, :edge_px] = True
    return mask


@pytest.mark.parametrize("look_ahead", [False, True])
def test_a_template_in_the_occluders_way_is_replaced_before_it_is_covered(
    floor: npt.NDArray[np.uint8], look_ahead: bool
) -> None:
    """The camera holds still while the occluder sweeps in from the left at 60 px a frame and
    stops at column 250 (the arm swinging to its pre-grasp posture). Told where it will be two
    frames on (`occluded_soon`), the odometry replaces the scan's template before it is
    covered and keeps every frame, each new one clear of the sweep, 0Mt the identity. Without,
    the template is covered before it could be replaced, and the pose is lost."""
    T0 = camera(0.3, -0.2, 0.9, 0.5)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100)))
    image = render(floor, T0)
    lost = 0
    for k in range(1, 16):
        occluded = _band(min(60 * k, 250))
        shown = _hidden(image, occluded)
        soon = _band(min(60 * (k + 2), 250)) if look_ahead else None
        step = odo.update(shown, 0.1 * k, (0.0, 0.0), occluded=occluded, occluded_soon=soon)
        if not step.ok:
            lost += 1
            continue
        err_m, err_deg = pose_error(step.T_cam0_camt, np.eye(4))
        assert err_m < 5e-4 and err_deg < 0.02, (k, err_m, err_deg)
    if look_ahead:
        assert lost == 0 and odo.keyframes >= 2
    else:
        assert lost >= 10


def test_a_smaller_template_is_taken_where_no_full_one_fits(
    floor: npt.NDArray[np.uint8],
) -> None:
    """The occluder sweeps in slowly and stops at column 255: the 65 columns it leaves hold no
    chained template of full side (75 px and the border's margin) but one of
    `SMALL_TEMPLATE_FRACTION` of it, and the pose goes on through it."""
    from server.pipeline.floor_odometry import SMALL_TEMPLATE_FRACTION

    T0 = camera(0.3, -0.2, 0.9, 0.5)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100)))
    image = render(floor, T0)
    # The last frame's free strip (columns 255-319, inside the border's margin) holds a
    # patch of the small side but none of the full one.
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    small = round(odo.template_px * SMALL_TEMPLATE_FRACTION)
    assert choose_floor_template(gray, odo.template_px, _band(255), 10 + 75 // 8) is None
    assert choose_floor_template(gray, small, _band(255), 10 + small // 8) is not None
    for k in range(1, 21):
        occluded = _band(min(16 * k, 255))
        shown = _hidden(image, occluded)
        step = odo.update(shown, 0.1 * k, (0.0, 0.0), occluded=occluded)
        assert step.ok, f"lost at frame {k}"
        err_m, err_deg = pose_error(step.T_cam0_camt, np.eye(4))
        assert err_m < 5e-4 and err_deg < 0.02, (k, err_m, err_deg)
    assert step.visible == 1.0  # the last template is clear of the occluder


@pytest.mark.parametrize(("drift_m", "returns"), [(0.01, True), (0.05, False)])
def test_the_scan_template_seen_again_takes_the_chains_drift_away(
    floor: npt.NDArray[np.uint8], drift_m: float, returns: bool
) -> None:
    """The camera moves 60 cm and turns 30 deg, so the scan's template leaves the view and a
    chained one follows, then comes back. The chain is given a drift of `drift_m` along x at
    the far end. Back where the scan's template shows, the odometry takes it again and 0Mt is
    on the truth within half a millimetre: a 1 cm drift is gone. A 5 cm one is more than a
    chain drifts (`RETURN_MAX_M`): that lock is refused and the chain goes on."""
    from server.pipeline.floor_odometry import RETURN_MAX_M

    assert (drift_m < RETURN_MAX_M) == returns
    T0 = camera(0.0, 0.0, 1.0, 0.0)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100)))
    n = 30
    path = [k / n for k in range(1, n + 1)] + [1 - k / n for k in range(1, n + 1)]
    returned_at = None
    for i, s in enumerate(path):
        Tt = camera(0.6 * s, 0.1 * s, 1.0, math.radians(30.0) * s)
        step = odo.update(render(floor, Tt), 0.1 * (i + 1), (0.0, 0.0))
        assert step.ok, f"lost at frame {i}"
        if i == n - 1:
            assert step.keyframe >= 1  # the scan's template is out of view
            odo._keyframe.T_cam0_camk[0, 3] += drift_m  # the chain's drift
        if step.returned and returned_at is None:
            returned_at = i
            assert step.keyframe == 0
    err_m, err_deg = pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ Tt)
    if returns:
        assert returned_at is not None and returned_at > n
        assert err_m < 5e-4 and err_deg < 0.02, (err_m, err_deg)
    else:
        assert returned_at is None
        assert err_m == pytest.approx(drift_m, abs=1e-3)


def test_a_blank_view_is_lost_until_the_floor_comes_back(floor: npt.NDArray[np.uint8]) -> None:
    """Frames without texture (the view blocked) are lost, keeping the last pose; once the
    floor shows again the template is found and 0Mt is right."""
    T0 = camera(0.0, 0.0, 1.0, 0.0)
    odo = FloorOdometry(anchor_at(floor, T0, (110, 70, 100, 100)))
    T1 = camera(0.005, 0.003, 1.0, 0.01)
    assert odo.update(render(floor, T1), 0.1, (0.0, 0.0)).ok
    blank = np.full((H, W, 3), 90, np.uint8)
    for k in range(2, 5):
        step = odo.update(blank, 0.1 * k, (0.0, 0.0))
        assert not step.ok
        assert pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ T1)[0] < 5e-4
    T2 = camera(0.008, 0.004, 1.0, 0.012)
    step = odo.update(render(floor, T2), 0.5, (0.0, 0.0))
    assert step.ok
    assert pose_error(step.T_cam0_camt, np.linalg.inv(T0) @ T2)[0] < 5e-4


def test_a_new_template_keeps_clear_of_what_is_excluded(floor: npt.NDArray[np.uint8]) -> None:
    gray = cv2.cvtColor(render(floor, camera(0.0, 0.0, 1.0, 0.0)), cv2.COLOR_RGB2GRAY)
    exclude = np.zeros((H, W), bool)
    exclude[:, 100:] = True
    roi = choose_floor_template(gray, 75, exclude, 10)
    assert roi is not None
    x, y, w, h = roi
    assert x >= 10 and y >= 10 and x + w <= 100 and y + h <= H - 10 and w == h == 75
    exclude[:] = True
    assert choose_floor_template(gray, 75, exclude, 10) is None


def test_a_new_template_goes_on_floor_the_scan_measured(floor: npt.NDArray[np.uint8]) -> None:
    """The scan measured the floor only left of column 100 (a point per pixel there): when
    the occluder hides part of the scan's template, the new template is taken there (its
    middle on the scan's points), where without the points the best free patch is right of
    the occluder."""
    T0 = camera(0.3, -0.2, 0.9, 0.5)
    anchor = anchor_at(floor, T0, (110, 70, 100, 100))
    # Floor points in cam0 under the view's left part (columns 0-99).
    us, vs = np.meshgrid(np.arange(0, 100, 1.0), np.arange(0, H, 1.0))
    rays = np.column_stack([us.ravel(), vs.ravel(), np.ones(us.size)]) @ np.linalg.inv(K).T
    R0, c0 = T0[:3, :3], T0[:3, 3]
    scale = -c0[2] / (rays @ R0.T)[:, 2]  # to the plane z = 0 of the world
    points_cam0 = rays * scale[:, None]
    chosen = {}
    for given in (True, False):
        odo = FloorOdometry(anchor, floor_points_cam0=points_cam0 if given else None)
        image = render(floor, T0)
        occluded = np.zeros((H, W), bool)
        occluded[:, 100:150] = True  # over the scan's template's left 40 %
        shown = _hidden(image, occluded)
        step = odo.update(shown, 0.1, (0.0, 0.0), occluded=occluded)
        assert step.ok and step.reanchored
        chosen[given] = odo._keyframe.floor.track0.x  # the new template's centre [px]
        err_m, _ = pose_error(step.T_cam0_camt, np.eye(4))
        assert err_m < 5e-4
    assert chosen[True] + odo.template_px / 4 <= 100, chosen
    assert chosen[False] > 150, chosen  # the free choice is elsewhere: the test means it


def test_the_offset_maps_scan_targets_to_navigation_setpoints() -> None:
    """Visual minus navigation: a scan-frame goal minus the offset is the navigation's
    setpoint, and a navigation pose plus it is the scan frame's."""
    r = Relocalisation(True, 0.03, -0.02, 0.005, 0.01, 5.0, 5.0)
    goal = Pose(1.0, 2.0, 1.5, 0.3)
    nav = r.to_navigation(goal)
    assert (nav.x, nav.y, nav.z) == pytest.approx((0.97, 2.02, 1.495))
    assert nav.yaw == pytest.approx(0.29)
    back = r.to_scan(nav)
    assert (back.x, back.y, back.z, back.yaw) == pytest.approx((1.0, 2.0, 1.5, 0.3))
    assert r.as_dict(7.5) == {
        "ok": True,
        "dx_m": 0.03,
        "dy_m": -0.02,
        "dz_m": 0.005,
        "dyaw_rad": 0.01,
        "age_s": 2.5,
    }


@pytest.mark.parametrize("realism", ["ideal", "dive"])
def test_the_sim_vehicle_is_followed_after_its_scan(realism: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A scan at 320x240, then the vehicle moves 7 cm, rises 8 cm and turns 11 deg with the arm
    in its grasp posture (in view): the odometry from the scan's end state follows the true
    camera (`frame_truth`, in the true camera at the scan's first frame) within 2 mm in the
    ideal world, 1 cm on the dive (its lens, tilt, IMU noise, snow and relief)."""
    from server.config import load_config
    from server.drivers.sim import SimDriver
    from server.pipeline.kinematics import RobotKinematics
    from server.pipeline.relocalisation import Relocaliser
    from server.tasks.headless import run_sim_scan

    config = load_config().replace(
        **{
            "camera.width": 320,
            "camera.height": 240,
            "sim.realtime": False,
            "sim.realism": realism,
            "scan.speed": 0.3,
        }
    )
    kin = RobotKinematics.from_robot(config.robot)
    with SimDriver(config) as driver:
        runner = run_sim_scan(config, "amphora", 3, tmp_path, driver=driver)
        rec = runner.record
        assert rec.status == "done", rec.error
        anchor = runner.floor_anchor()
        assert anchor is not None
        T_vc = kin.T_world_camera(np.zeros(4))
        reloc = Relocaliser(
            anchor,
            np.array(rec.T_world_camera),
            T_vc,
            kin.copy(),
            points_world=runner.cloud()[0],
            laser_rgb=(40, 255, 60),
        )
        C0 = driver.frame_truth(rec.started_robot_s).T_world_camera
        driver.set_stepped(True)
        state = driver.read_state()
        v = state.vehicle
        driver.send_joint_targets(dict(config.robot.postures.equilibrium))
        driver.send_vehicle_setpoint(Pose(v.x + 0.05, v.y - 0.05, v.z + 0.08, v.yaw + 0.2))
        frame = driver.latest_frame()
        seq = frame.seq if frame else 0
        errors, lost = [], 0
        since_s = state.stamp_s - 1.0
        for _ in range(60):
            frame = driver.wait_frame(seq, 10.0)
            assert frame is not None
            seq = frame.seq
            state = driver.read_state()
            states = driver.states_between(since_s, frame.stamp_s)
            states = [s for s in states if since_s < s.stamp_s <= frame.stamp_s]
            since_s = frame.stamp_s
            samples = AttitudeSamples(
                np.array([s.stamp_s for s in states]),
                np.array([[s.vehicle.roll, s.vehicle.pitch] for s in states]).reshape(-1, 2),
            )
            reloc.update(frame.rgb, frame.stamp_s, state.vehicle, state.joints, samples)
            step = reloc.last_step
            assert step is not None
            if not step.ok:
                lost += 1
                continue
            truth = np.linalg.solve(C0, driver.frame_truth(frame.stamp_s).T_world_camera)
            errors.append(pose_error(step.T_cam0_camt, truth))
        moved = np.linalg.solve(C0, driver.frame_truth(frame.stamp_s).T_world_camera)
        driver.set_stepped(False)
    assert np.linalg.norm(moved[:3, 3]) > 0.08  # it did move
    assert lost <= 6, lost  # a few frames while the arm swings in over the template
    worst_m = max(e[0] for e in errors)
    worst_deg = max(e[1] for e in errors)
    median_deg = float(np.median([e[1] for e in errors]))
    # The dive's IMU (0.1 deg a sample) tilts the camera by its noise, which moves the
    # visual position by as much times the altitude (2 mm per 0.1 deg at 1 m): the worst of
    # 60 frames is about three of its deviations (0.26-0.31 deg in the runs seen, 0.30
    # over a level floor plane), the median about one. On the dive the position's error is
    # largest along the optical axis (4-7 mm in the runs seen).
    limit_m, limit_deg, limit_median_deg = (
        (2e-3, 0.1, 0.05) if realism == "ideal" else (0.01, 0.45, 0.2)
    )
    assert worst_m < limit_m and worst_deg < limit_deg, (worst_m, worst_deg)
    assert median_deg < limit_median_deg, median_deg
    assert reloc.odometry.keyframes >= 2


def _still_view_relocaliser(floor: npt.NDArray[np.uint8]):  # type: ignore[no-untyped-def]
    """A Relocaliser from a camera 1 m over the floor (the vehicle's frame is the camera's,
    turned by R_VC), and the view it takes from there."""
    from server.config import load_config
    from server.pipeline.kinematics import RobotKinematics
    from server.pipeline.relocalisation import Relocaliser

    T0 = camera(0.0, 0.0, 1.0, 0.0)
    T_vc = np.eye(4)
    T_vc[:3, :3] = R_VC
    robot = load_config().robot
    reloc = Relocaliser(
        anchor_at(floor, T0, (110, 70, 100, 100)),
        T0,
        T_vc,
        RobotKinematics.from_robot(robot),
        laser_rgb=(40, 255, 60),
    )
    return reloc, render(floor, T0), dict(robot.postures.stow)


@pytest.mark.parametrize(("speed_mps", "refused_after_s"), [(0.001, None), (0.05, 1.0)])
def test_a_fix_that_stands_still_while_the_navigation_moves_is_refused(
    floor: npt.NDArray[np.uint8], speed_mps: float, refused_after_s: float | None
) -> None:
    """The camera's view does not change (a template on something that moves with it) while
    the navigation moves along x: at 1 mm/s, within what the navigation may drift, every fix
    counts; at 5 cm/s the offset passes DRIFT_M (5 cm) plus DRIFT_RATE_MPS times the time
    from the first fix, and DRIFT_M from the last 2 s's median, at about 1 s, and from then on
    the fix is refused: lost, its offset the last good one's."""
    from server.pipeline.relocalisation import DRIFT_M, DRIFT_RATE_MPS

    reloc, view, joints = _still_view_relocaliser(floor)
    first_refused = None
    for k in range(31):
        t = 0.1 * k
        fix = reloc.update(view, t, Pose(speed_mps * t, 0.0, 1.0, 0.0), joints)
        assert reloc.last_step is not None and reloc.last_step.ok  # the view itself tracks
        if not fix.ok and first_refused is None:
            first_refused = t
            assert reloc.refused_reason is not None and "more than it can drift" in (
                reloc.refused_reason
            )
        if fix.ok:
            assert fix.dx_m == pytest.approx(-speed_mps * t, abs=1e-3)
        else:  # held at the last good fix, which was within the bound
            assert abs(fix.dx_m) <= DRIFT_M + DRIFT_RATE_MPS * fix.fix_stamp_s + 1e-3
    if refused_after_s is None:
        assert first_refused is None and reloc.refused == 0
    else:
        assert first_refused == pytest.approx(refused_after_s, abs=0.15)
        assert reloc.refused == 31 - round(first_refused / 0.1)


def test_the_arm_silhouette_covers_the_upper_arm_beside_the_lens() -> None:
    """At the pose where the arm reaches down (the IK's equilibrium posture), the upper arm
    passes beside the camera, one end behind the lens: every pixel where its axis shows, out
    to the image's edge, is inside the silhouette (it was drawn from the forearm on only)."""
    from server.config import load_config
    from server.pipeline.kinematics import CAMERA_FRAME, RobotKinematics
    from server.pipeline.relocalisation import arm_silhouette

    robot = load_config().robot
    kin = RobotKinematics.from_robot(robot)
    size = (640, 480)
    Kc = np.array([[554.0, 0.0, 319.5], [0.0, 554.0, 239.5], [0.0, 0.0, 1.0]])
    joints = dict(robot.postures.equilibrium)
    mask = arm_silhouette(kin, Kc, size, joints, margin_px=0.0)
    q = kin.configuration(np.zeros(4), joints)
    T_cw = np.linalg.inv(kin.frame_poses(q)[CAMERA_FRAME])
    upper = [
        (a, b) for c, a, b in kin.link_capsules_world(q, whole_arm=True) if c.label == "upper arm"
    ]
    assert upper, "the arm's capsules before the forearm"
    shown = 0
    for a_w, b_w in upper:
        a, b = np.array([a_w, b_w]) @ T_cw[:3, :3].T + T_cw[:3, 3]
        for s in np.linspace(0.0, 1.0, 41):
            p = a + s * (b - a)
            if p[2] < 0.05:
                continue
            u, v = (Kc @ (p / p[2]))[:2]
            if 0 <= u < size[0] and 0 <= v < size[1]:
                shown += 1
                assert mask[int(v), int(u)], (u, v, p)
    assert shown >= 5, "the upper arm shows in this view"


def test_the_arms_sweep_ahead_covers_where_its_joints_are_heading() -> None:
    """The arm's look-ahead at a slewing joint's speed holds its silhouette where the slew
    takes it in `ARM_LOOKAHEAD_S` (and its present one's neighbourhood), stops at the joint's
    limit, and is nothing while the arm is still."""
    from server.config import load_config
    from server.pipeline.kinematics import RobotKinematics
    from server.pipeline.relocalisation import ARM_LOOKAHEAD_S, Relocaliser, arm_silhouette

    robot = load_config().robot
    kin = RobotKinematics.from_robot(robot)
    T0 = camera(0.0, 0.0, 1.0, 0.0)
    T_vc = np.eye(4)
    T_vc[:3, :3] = R_VC
    rng = np.random.default_rng(3)
    lum = 110.0 + 32.0 * texture((FLOOR_PX, FLOOR_PX), rng, (3.0, 9.0, 27.0))
    reloc = Relocaliser(
        anchor_at(
            np.repeat(np.clip(lum, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2),
            T0,
            (110, 70, 100, 100),
        ),
        T0,
        T_vc,
        kin,
    )
    joints = dict(robot.postures.equilibrium)
    assert reloc._arm_ahead(joints, {n: 0.0 for n in joints}) is None
    assert reloc._arm_ahead(joints, None) is None
    slew = robot.joint_names[0]
    speed = 0.4
    ahead = reloc._arm_ahead(joints, {slew: speed})
    assert ahead is not None
    there = dict(joints)
    lo, hi = kin.joint_limits(slew)
    there[slew] = min(hi, joints[slew] + speed * ARM_LOOKAHEAD_S)
    target = arm_silhouette(kin, reloc.K, reloc.image_size, there, reloc._arm_margin_px)
    now = arm_silhouette(kin, reloc.K, reloc.image_size, joints, reloc._arm_margin_px)
    assert target.any() and not (target & ~ahead).any()
    assert (ahead & ~now).sum() > 0.2 * now.sum()  # it reaches beyond where the arm is

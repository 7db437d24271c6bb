"""The Zenoh link: frame conventions, the ROS 2 messages, and the console's driver against a
real `seagrasp robot-sim` process on loopback (160x120 camera)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from server.config import Config, load_config
from server.drivers.base import CameraInfo, RobotState
from server.drivers.zenoh import ZenohDriver, launch
from server.drivers.zenoh._session import joint_name_maps, key_for
from server.drivers.zenoh.config import ZenohConfig
from server.errors import ConfigError, DriverError
from server.pipeline.pose import Pose
from server.ros import _codec as codec
from server.ros._frames import (
    body_vector_from_wire,
    body_vector_to_wire,
    pose_from_wire,
    pose_to_wire,
    quaternion_from_rotation,
    rotation_from_quaternion,
)
from tests.drivers.packages import renamed_package

# Decoding in the tests goes through rosbags directly, not through the code under test.
ROS = get_typestore(Stores.ROS2_HUMBLE)

# The method's exact world ("ideal"): the tests check known answers.
CONFIG_TOML = """
[sim]
realism = "ideal"
[camera]
width = 160
height = 120
[zenoh]
connect_timeout_s = 60.0
"""


# --- frames ---------------------------------------------------------------------------------


def test_ned_pose_of_a_known_enu_pose() -> None:
    # 1 m east, 2 m north, 3 m below the surface, facing east: NED (2, 1, 3), heading 90 deg.
    p, q = pose_to_wire(Pose(1.0, 2.0, -3.0, 0.0), "ned")
    np.testing.assert_allclose(p, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(
        q, [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], atol=1e-12
    )
    # Facing north in ENU (yaw 90 deg) is heading 0 in NED: the identity quaternion.
    _, q = pose_to_wire(Pose(0.0, 0.0, 0.0, math.pi / 2), "ned")
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(body_vector_to_wire([1.0, 2.0, 3.0], "ned"), [1.0, -2.0, -3.0])


@pytest.mark.parametrize("frames", ["enu", "ned"])
def test_pose_round_trip_through_the_wire(frames: str) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        x, y, z = rng.uniform(-50, 50, 3)
        yaw = rng.uniform(-math.pi, math.pi)
        back = pose_from_wire(*pose_to_wire(Pose(x, y, z, yaw), frames), frames)  # type: ignore[arg-type]
        assert back.distance_to(Pose(x, y, z, yaw)) == pytest.approx((0.0, 0.0), abs=1e-9)
        v = rng.normal(size=3)
        np.testing.assert_allclose(body_vector_from_wire(body_vector_to_wire(v, frames), frames), v)  # type: ignore[arg-type]


def test_quaternion_rotation_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        R = rotation_from_quaternion(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(quaternion_from_rotation(R), q, atol=1e-9)


def test_yaw_survives_roll_and_pitch_noise_on_the_wire() -> None:
    # A real vehicle reports small roll and pitch; the console keeps the heading.
    yaw, roll = 0.7, 0.05
    c, s = math.cos(roll / 2), math.sin(roll / 2)
    q_yaw = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    R = rotation_from_quaternion(q_yaw) @ rotation_from_quaternion([c, s, 0.0, 0.0])
    assert pose_from_wire([0, 0, 0], quaternion_from_rotation(R), "enu").yaw == pytest.approx(
        yaw, abs=1e-9
    )


# --- messages -------------------------------------------------------------------------------


def test_keys_follow_the_bridge_mapping() -> None:
    cfg = Config().zenoh
    assert key_for(cfg, "/robot/joint_states") == "robot/joint_states"
    assert key_for(cfg, "camera/image_raw") == "camera/image_raw"
    ns = Config().replace(**{"zenoh.namespace": "/girona500"}).zenoh
    assert key_for(ns, "/robot/joint_states") == "girona500/robot/joint_states"


def test_messages_decode_as_their_ros2_types() -> None:
    js = ROS.deserialize_cdr(
        codec.encode_joint_state(12.25, ["a", "b"], [0.5, -1.0], [0.1, 0.2]),
        "sensor_msgs/msg/JointState",
    )
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (12, 250_000_000)
    assert (
        js.name == ["a", "b"]
        and list(js.position) == [0.5, -1.0]
        and list(js.velocity) == [0.1, 0.2]
    )
    assert len(js.effort) == 0

    odo = ROS.deserialize_cdr(
        codec.encode_odometry(
            1.0,
            Pose(1.0, 2.0, 3.0, math.pi / 2),
            [0.1, 0, 0],
            [0, 0, 0.2],
            "enu",
            "world",
            "base_link",
        ),
        "nav_msgs/msg/Odometry",
    )
    assert odo.header.frame_id == "world" and odo.child_frame_id == "base_link"
    p, o = odo.pose.pose.position, odo.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)
    assert (o.x, o.y, o.z, o.w) == pytest.approx(
        (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    )
    assert odo.twist.twist.linear.x == 0.1 and odo.twist.twist.angular.z == 0.2

    info = CameraInfo(320, 240, 277.0, 278.0, 159.5, 119.5, (0.1, -0.2, 0.0, 0.0, 0.01))
    ci = ROS.deserialize_cdr(
        codec.encode_camera_info(2.0, info, "cam"), "sensor_msgs/msg/CameraInfo"
    )
    assert (ci.width, ci.height, ci.distortion_model) == (320, 240, "plumb_bob")
    assert list(ci.k) == [277.0, 0, 159.5, 0, 278.0, 119.5, 0, 0, 1]
    assert codec.decode_camera_info(codec.encode_camera_info(2.0, info, "cam")).value == info

    rng = ROS.deserialize_cdr(codec.encode_range(3.0, 0.98, "dvl"), "sensor_msgs/msg/Range")
    assert rng.range == pytest.approx(0.98) and rng.radiation_type == 0
    assert codec.decode_range(codec.encode_range(3.0, None, "dvl")).value is None

    ok, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    img = ROS.deserialize_cdr(
        codec.encode_compressed_image(4.0, jpeg.tobytes(), "cam"), "sensor_msgs/msg/CompressedImage"
    )
    assert "jpeg" in img.format and img.data.tobytes() == jpeg.tobytes()

    ps = ROS.deserialize_cdr(
        codec.encode_pose_stamped(5.0, Pose(1, 2, 3, 0), "ned", "world_ned"),
        "geometry_msgs/msg/PoseStamped",
    )
    assert (ps.pose.position.x, ps.pose.position.y, ps.pose.position.z) == (2.0, 1.0, -3.0)

    hb = ROS.deserialize_cdr(
        codec.encode_heartbeat(1_700_000_000.5, "seagrasp"), "std_msgs/msg/Header"
    )
    assert hb.frame_id == "seagrasp" and hb.stamp.sec == 1_700_000_000


def test_a_malformed_message_is_a_driver_error() -> None:
    with pytest.raises(DriverError, match="not a valid sensor_msgs/msg/JointState"):
        codec.decode_joint_state(b"\x00\x01\x00\x00\x05")


class _Sample:
    """What the driver's callbacks read of a Zenoh sample."""

    def __init__(self, data: bytes) -> None:
        self.payload = self
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


def test_states_from_split_publishers_and_a_restarted_clock() -> None:
    # No session: the callbacks are fed directly, as Zenoh would call them.
    drv = ZenohDriver(load_config())
    joints = drv.config.robot.joint_names
    arm, jaw = list(joints[:4]), ["JawOpening"]

    def feed(t: float, elbow: float) -> None:
        drv._on_odometry(
            _Sample(
                codec.encode_odometry(
                    t, Pose(0, 0, 1, 0), [0, 0, 0], [0, 0, 0], "enu", "world", "base_link"
                )
            )
        )
        drv._on_joint_states(_Sample(codec.encode_joint_state(t, arm, [0.0, 0.2, elbow, 0.0])))
        # The jaw's driver stamps a little earlier and arrives later: out of order.
        drv._on_joint_states(_Sample(codec.encode_joint_state(t - 0.004, jaw, [0.1])))

    for i in range(50):
        feed(10.0 + 0.01 * i, 1.0 + 0.01 * i)
    states = drv.states_between(10.1, 10.2)
    stamps = [s.stamp_s for s in states]
    assert stamps == sorted(stamps) and len(stamps) >= 10
    assert all(tuple(s.joints) == joints and s.joints["JawOpening"] == 0.1 for s in states)
    assert drv.read_state().joints["Elbow"] == pytest.approx(1.49)
    # A restarted robot: its clock starts again, and so does the history.
    feed(0.5, 0.9)
    feed(0.51, 0.91)
    stamps = [s.stamp_s for s in drv.states_between(0.0, 1e9)]
    assert stamps and max(stamps) == 0.51 and min(stamps) > 0.4
    assert drv.read_state().joints["Elbow"] == pytest.approx(0.91)


def _feed(drv: ZenohDriver, t: float, names: list[str], values: list[float]) -> None:
    drv._on_odometry(
        _Sample(
            codec.encode_odometry(
                t, Pose(0, 0, 1, 0), [0, 0, 0], [0, 0, 0], "enu", "world", "base_link"
            )
        )
    )
    drv._on_joint_states(_Sample(codec.encode_joint_state(t, names, values)))


def test_the_wire_names_the_packages_joints_as_zenoh_joint_names_says() -> None:
    config = load_config()
    names = config.robot.joint_names
    # None given: the package's own names on the wire.
    assert config.zenoh.joint_names == ()
    assert joint_name_maps(config.zenoh, names) == (dict(zip(names, names, strict=True)),) * 2
    wire = ["arm_slew", "arm_shoulder", "arm_elbow", "arm_roll", "gripper"]
    drv = ZenohDriver(config.replace(**{"zenoh.joint_names": wire}))
    # In another order, with a joint of no arm's (ignored): the state is the package's joints.
    _feed(drv, 1.0, ["gripper", "thruster_rpm", *wire[:4]], [0.5, 900.0, 0.1, 0.2, 0.3, 0.4])
    state = drv.read_state()
    assert set(state.joints) == set(names)
    assert [state.joints[n] for n in names] == [0.1, 0.2, 0.3, 0.4, 0.5]
    # One wire name per joint of the robot, or none.
    with pytest.raises(ConfigError, match="'zenoh.joint_names'.*one name per joint of the robot"):
        config.replace(**{"zenoh.joint_names": wire[:4]})
    with pytest.raises(DriverError, match="gives 4 names.*for the robot's 5 joints"):
        joint_name_maps(ZenohConfig(joint_names=tuple(wire[:4])), names)


# --- against robot-sim ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def config_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("zenoh") / "config.toml"
    path.write_text(CONFIG_TOML)
    return path


@pytest.fixture(scope="module")
def robot(config_path: Path) -> Iterator[launch.ChildProcess]:
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    proc = launch.robot_sim(config_path, endpoint, log_path=config_path.with_name("robot-sim.log"))
    proc.endpoint = endpoint  # type: ignore[attr-defined]
    proc.start()
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def config(config_path: Path, robot: launch.ChildProcess) -> Config:
    return load_config(config_path).replace(**{"zenoh.connect": [robot.endpoint]})  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def driver(config: Config) -> Iterator[ZenohDriver]:
    with ZenohDriver(config) as drv:
        yield drv


class Tap:
    """The test's own Zenoh session: every sample on the link's keys, raw."""

    def __init__(self, endpoint: str, keys: dict[str, str]) -> None:
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.samples: dict[str, list[tuple[float, bytes]]] = {name: [] for name in keys}
        self._lock = threading.Lock()
        self._subs = [
            self.session.declare_subscriber(key, self._callback(name)) for name, key in keys.items()
        ]

    def _callback(self, name: str):  # noqa: ANN202
        def cb(sample: zenoh.Sample) -> None:
            with self._lock:
                self.samples[name].append((time.monotonic(), sample.payload.to_bytes()))

        return cb

    def take(self, name: str) -> list[tuple[float, bytes]]:
        with self._lock:
            out, self.samples[name] = self.samples[name], []
        return out

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def tap(robot: launch.ChildProcess, driver: ZenohDriver) -> Iterator[Tap]:
    t = Tap(robot.endpoint, driver.keys)  # type: ignore[attr-defined]
    time.sleep(0.5)  # let the subscriptions reach the publishers
    yield t
    t.close()


def test_state_camera_and_link_arrive_from_robot_sim(driver: ZenohDriver, config: Config) -> None:
    assert driver.is_connected
    info = driver.camera_info
    assert (info.width, info.height) == (160, 120)
    assert info.fx == pytest.approx(config.camera.fx)
    f0 = driver.latest_frame()
    f1 = driver.wait_frame(f0.seq if f0 else 0, 2.0)
    assert f1 is not None and f1.rgb.shape == (120, 160, 3) and f1.rgb.std() > 1.0
    state = driver.read_state()
    assert tuple(state.joints) == config.robot.joint_names
    assert state.altitude_m is not None and 0.3 < state.altitude_m < 3.0
    # Sim stamps, used as they are: a frame's stamp is within the states the driver holds.
    states = driver.states_between(f1.stamp_s - 0.05, f1.stamp_s + 0.05)
    assert states and states[0].stamp_s <= f1.stamp_s
    time.sleep(1.0)
    link = driver.link_status
    assert link.alive and link.last_message_age_s is not None and link.last_message_age_s < 0.5
    assert link.rates_hz["joint_states"] > 50.0  # the sim's 100 Hz control rate, on 2 busy cores
    assert 5.0 < link.rates_hz["camera"] < 25.0  # its 15 fps camera
    assert 0.5 < driver.real_time_factor < 1.5


def test_messages_on_the_wire_are_the_named_ros2_types(
    driver: ZenohDriver, tap: Tap, config: Config
) -> None:
    time.sleep(1.0)
    driver.send_joint_targets(
        {"JawRotate": 0.1, "JawOpening": 0.2}, {"JawRotate": 0.5}, {"JawOpening": 1.5}
    )
    driver.send_vehicle_setpoint(driver.read_state().vehicle)
    time.sleep(0.5)
    js = ROS.deserialize_cdr(tap.take("joint_states")[-1][1], "sensor_msgs/msg/JointState")
    assert tuple(js.name) == config.robot.joint_names
    assert len(js.position) == len(js.velocity) == 5
    odo = ROS.deserialize_cdr(tap.take("odometry")[-1][1], "nav_msgs/msg/Odometry")
    assert odo.header.frame_id == "world" and odo.child_frame_id == "base_link"
    assert odo.pose.pose.position.z > 0.5  # ENU: z up, the vehicle above the floor
    rng = ROS.deserialize_cdr(tap.take("altitude")[-1][1], "sensor_msgs/msg/Range")
    assert 0.3 < rng.range < 3.0
    img = ROS.deserialize_cdr(tap.take("camera")[-1][1], "sensor_msgs/msg/CompressedImage")
    rgb = cv2.imdecode(img.data, cv2.IMREAD_COLOR)
    assert "jpeg" in img.format and rgb.shape == (120, 160, 3)
    ci = ROS.deserialize_cdr(tap.take("camera_info")[-1][1], "sensor_msgs/msg/CameraInfo")
    assert (ci.width, ci.height) == (160, 120) and ci.header.frame_id == "camera_optical_frame"
    # The camera's stamps are robot (sim) time, matching the joint states' clock.
    assert (
        abs(
            (img.header.stamp.sec + img.header.stamp.nanosec * 1e-9)
            - (js.header.stamp.sec + js.header.stamp.nanosec * 1e-9)
        )
        < 1.0
    )
    # What the console sent.
    cmd = ROS.deserialize_cdr(tap.take("joint_commands")[-1][1], "sensor_msgs/msg/JointState")
    assert cmd.name == ["JawRotate", "JawOpening"] and list(cmd.position) == [0.1, 0.2]
    # Speed limits per joint (the joint's own, `robot.max_speed`, where none was given),
    # effort limits where given (NaN: none).
    assert list(cmd.velocity) == [0.5, config.robot.max_speed["JawOpening"]]
    assert math.isnan(cmd.effort[0]) and cmd.effort[1] == 1.5
    sp = ROS.deserialize_cdr(tap.take("pose_setpoint")[-1][1], "geometry_msgs/msg/PoseStamped")
    assert sp.header.frame_id == "world"
    beats = tap.take("heartbeat")
    hb = ROS.deserialize_cdr(beats[-1][1], "std_msgs/msg/Header")
    assert hb.frame_id == "seagrasp" and abs(hb.stamp.sec - time.time()) < 5
    assert len(beats) >= 10  # 10 Hz for about 1.5 s


def test_joint_command_is_followed_at_its_speed_limit(driver: ZenohDriver) -> None:
    start = driver.read_state().joints["Slew"]
    target = start + 0.3 if start < 0.5 else start - 0.3
    sent = driver.send_joint_targets({"Slew": target}, {"Slew": 0.25})
    assert sent == {"Slew": pytest.approx(target)}
    time.sleep(0.6)
    t0 = driver.read_state().stamp_s
    time.sleep(0.4)
    states = driver.states_between(t0, t0 + 0.4)
    slope = (states[-1].joints["Slew"] - states[0].joints["Slew"]) / (
        states[-1].stamp_s - states[0].stamp_s
    )
    assert abs(slope) == pytest.approx(0.25, rel=0.2)
    deadline = time.monotonic() + 5.0
    while abs(driver.read_state().joints["Slew"] - target) > 0.01 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert driver.read_state().joints["Slew"] == pytest.approx(target, abs=0.01)
    # Clipped to the joint's limits, and said so in the return value.
    hi = driver.joint_limits["Slew"][1]
    assert driver.send_joint_targets({"Slew": 5.0}, {"Slew": 0.25}) == {"Slew": hi}
    driver.send_joint_targets({"Slew": start}, {"Slew": 1.0})


def _after_robot_time(driver: ZenohDriver, seconds: float, timeout_s: float = 60.0) -> RobotState:
    """The driver's state once the robot's own clock (its stamps) has run `seconds` on."""
    start = driver.read_state().stamp_s
    deadline = time.monotonic() + timeout_s
    while (state := driver.read_state()).stamp_s < start + seconds:
        assert time.monotonic() < deadline, f"the robot's clock did not run {seconds} s on"
        time.sleep(0.05)
    return state


def test_vehicle_setpoint_moves_the_vehicle(driver: ZenohDriver) -> None:
    v0 = driver.read_state().vehicle
    goal = Pose(v0.x + 0.15, v0.y, v0.z, v0.yaw)
    assert driver.send_vehicle_setpoint(goal) == goal
    v1 = _after_robot_time(driver, 4.0).vehicle
    assert v1.x - v0.x > 0.06, "the vehicle did not move toward the setpoint"
    driver.send_vehicle_setpoint(v0)


def test_stream_camera_replaces_the_topic(
    config: Config, driver: ZenohDriver, tmp_path: Path
) -> None:
    video = tmp_path / "dive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    for i in range(10):
        writer.write(np.full((120, 160, 3), 20 * i, np.uint8))
    writer.release()
    cfg = config.replace(**{"camera.source": str(video), "camera.source_latency_s": 0.2})
    with ZenohDriver(cfg) as streamed:
        frame = streamed.wait_frame(0, 5.0)
        robot_now = driver.read_state().stamp_s
        assert frame is not None and frame.rgb.shape == (120, 160, 3)
        # Stamped on arrival in robot time, minus the latency offset.
        assert frame.stamp_s == pytest.approx(robot_now - 0.2, abs=0.3)
        time.sleep(1.0)
        assert 5.0 < streamed.link_status.rates_hz["camera"] < 15.0


def test_deadman_holds_the_robot_when_the_console_goes_silent(
    config: Config, robot: launch.ChildProcess, driver: ZenohDriver
) -> None:
    keys = driver.keys
    driver.disconnect()  # the module's console goes quiet for this test, and reconnects after
    tap = Tap(robot.endpoint, {"joint_states": keys["joint_states"]})  # type: ignore[attr-defined]
    try:
        with ZenohDriver(config) as console:
            elbow0 = console.read_state().joints["Elbow"]
            target = elbow0 - 0.6 if elbow0 > 1.0 else elbow0 + 0.6
            console.send_joint_targets({"Elbow": target}, {"Elbow": 0.1})  # 6 s of motion
            time.sleep(0.8)
        # The console's session is closed: no heartbeat from here on.
        silent_from = time.monotonic()
        time.sleep(config.zenoh.deadman_timeout_s + 0.6)
        tap.take("joint_states")
        time.sleep(1.0)
        samples = tap.take("joint_states")
        assert samples and samples[0][0] > silent_from
        elbows = [
            ROS.deserialize_cdr(b, "sensor_msgs/msg/JointState").position[2] for _, b in samples
        ]
        assert max(elbows) - min(elbows) < 0.01, "the arm kept moving without the console"
        assert abs(elbows[-1] - target) > 0.3, "the arm went on to the target"
        # A command without a heartbeat is ignored.
        pub = tap.session.declare_publisher(keys["joint_commands"])
        pub.put(codec.encode_joint_state(0.0, ["Elbow"], [target], [1.0]))
        time.sleep(0.8)
        elbows = [
            ROS.deserialize_cdr(b, "sensor_msgs/msg/JointState").position[2]
            for _, b in tap.take("joint_states")
        ]
        assert max(elbows) - min(elbows) < 0.01
        # A console that comes back commands again.
        with ZenohDriver(config) as console:
            console.send_joint_targets({"Elbow": elbow0}, {"Elbow": 1.0})
            deadline = time.monotonic() + 5.0
            while (
                abs(console.read_state().joints["Elbow"] - elbow0) > 0.01
                and time.monotonic() < deadline
            ):
                time.sleep(0.05)
            assert console.read_state().joints["Elbow"] == pytest.approx(elbow0, abs=0.01)
    finally:
        tap.close()
        driver.connect()


def test_ned_switch_end_to_end(config_path: Path, tmp_path: Path) -> None:
    # Both sides set to NED: the wire carries NED / FRD, the console still works in ENU.
    ned_path = tmp_path / "ned.toml"
    ned_path.write_text(CONFIG_TOML + 'frames = "ned"\n')
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    proc = launch.robot_sim(ned_path, endpoint, log_path=tmp_path / "robot-sim.log")
    proc.start()
    try:
        cfg = load_config(ned_path).replace(**{"zenoh.connect": [endpoint]})
        with ZenohDriver(cfg) as ned:
            tap = Tap(endpoint, {"odometry": ned.keys["odometry"]})
            try:
                time.sleep(0.5)
                v0 = ned.read_state().vehicle
                odo = ROS.deserialize_cdr(tap.take("odometry")[-1][1], "nav_msgs/msg/Odometry")
                p, o = odo.pose.pose.position, odo.pose.pose.orientation
                assert v0.z > 0.5 and p.z == pytest.approx(
                    -v0.z, abs=0.01
                )  # down is +z on the wire
                assert (p.x, p.y) == pytest.approx((v0.y, v0.x), abs=0.01)  # north, east
                yaw_ned = 2 * math.atan2(o.z, o.w)  # the FRD body, level
                assert yaw_ned == pytest.approx(math.pi / 2 - v0.yaw, abs=0.02)
            finally:
                tap.close()
            # An ENU setpoint 0.15 m east moves the vehicle east.
            ned.send_vehicle_setpoint(Pose(v0.x + 0.15, v0.y, v0.z, v0.yaw))
            v1 = _after_robot_time(ned, 4.0).vehicle
            assert v1.x - v0.x > 0.06 and abs(v1.z - v0.z) < 0.05
    finally:
        proc.stop()


def test_robot_sim_serves_the_robot_its_config_names(tmp_path: Path) -> None:
    # Another robot package on both sides, its joints named otherwise on the wire.
    renamed_package(tmp_path)
    path = tmp_path / "renamed.toml"
    wire = ["j0", "j1", "j2", "j3", "j4"]
    path.write_text(
        CONFIG_TOML
        + f"joint_names = {json.dumps(wire)}\n"
        + f'[robot]\nname = "renamed-arm"\ndirs = [{json.dumps(str(tmp_path))}]\n'
    )
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    proc = launch.robot_sim(path, endpoint, log_path=tmp_path / "robot-sim.log")
    proc.start()
    try:
        cfg = load_config(path).replace(**{"zenoh.connect": [endpoint]})
        names = cfg.robot.joint_names
        assert names == ("base_yaw", "upper_pitch", "fore_pitch", "wrist_roll", "grip")
        with ZenohDriver(cfg) as console:
            tap = Tap(endpoint, {"joint_states": console.keys["joint_states"]})
            try:
                state = _after_robot_time(console, 0.5)
                assert tuple(state.joints) == names
                # The robot's start posture, the package's.
                assert state.joints["grip"] == pytest.approx(0.4, abs=0.02)
                js = ROS.deserialize_cdr(
                    tap.take("joint_states")[-1][1], "sensor_msgs/msg/JointState"
                )
                assert js.name == wire
            finally:
                tap.close()
            target = state.joints["fore_pitch"] + 0.1
            console.send_joint_targets({"fore_pitch": target}, {"fore_pitch": 0.5})
            moved = _after_robot_time(console, 1.5)
            assert moved.joints["fore_pitch"] == pytest.approx(target, abs=0.01)
    finally:
        proc.stop()


def test_the_second_robot_over_the_link(tmp_path: Path) -> None:
    """bluerov2-alpha5 on both sides: the console sees its joints, in its order, and its
    sliding jaw follows a command in metres."""
    path = tmp_path / "alpha.toml"
    path.write_text(CONFIG_TOML + '[robot]\nname = "bluerov2-alpha5"\n')
    endpoint = f"tcp/127.0.0.1:{launch.free_port()}"
    proc = launch.robot_sim(path, endpoint, log_path=tmp_path / "robot-sim.log")
    proc.start()
    try:
        cfg = load_config(path).replace(**{"zenoh.connect": [endpoint]})
        with ZenohDriver(cfg) as console:
            state = _after_robot_time(console, 0.5)
            assert tuple(state.joints) == ("axis_e", "axis_d", "axis_c", "axis_b", "axis_a")
            assert state.joints["axis_a"] == pytest.approx(0.0, abs=0.002)
            console.send_joint_targets({"axis_a": 0.02}, {"axis_a": 0.02})
            moved = _after_robot_time(console, 2.5)
            assert moved.joints["axis_a"] == pytest.approx(0.02, abs=0.002)
    finally:
        proc.stop()


def test_no_robot_is_a_clear_error(config: Config) -> None:
    cfg = config.replace(**{"zenoh.connect": [f"tcp/127.0.0.1:{launch.free_port()}"]})
    with pytest.raises(DriverError, match="no joint_states, odometry, camera_info from the robot"):
        ZenohDriver(cfg).connect(timeout_s=1.0)


def test_link_lost_stops_commands(driver: ZenohDriver, robot: launch.ChildProcess) -> None:
    # Last in this module: it ends the robot process.
    assert driver.is_connected
    robot.kill()
    t0 = time.monotonic()
    while driver.is_connected and time.monotonic() - t0 < 5.0:
        time.sleep(0.02)
    lost_after = time.monotonic() - t0
    assert not driver.is_connected and lost_after < 2.0
    assert not driver.link_status.alive
    with pytest.raises(DriverError, match="link to the robot lost"):
        driver.send_joint_targets({"Elbow": 1.0})
    with pytest.raises(DriverError, match="link to the robot lost"):
        driver.send_vehicle_setpoint(Pose(0, 0, 1, 0))
    assert driver.read_state() is not None  # the last state stays readable

"""Offline reprocessing of a scan recording: tracking, peaks and reconstruction again, on the
recorded frames, with the recording's own config or another one.

The frames go through `ScanReconstructor.process`, the code a live scan runs, with the
joints and altitude the live scan used at each frame (recorded on /seagrasp/scan/joints and
/seagrasp/scan/altitude), with the live scan's stop rules (lost track, end of sweep, the
stripe gone: the same `server.pipeline.sweep.SweepMonitor`), its template choice and its
cleaning of the finished cloud (`clean_cloud`). With the recording's own config it is the live
cloud (to the float32 rounding of the recorded altitude).

The robot is the recording's: its package is found by name (in `robot_dirs`, the recorded
`robot.dirs`, then config/robots) and must hash as it did when the scan was recorded, else
the recording is refused with one line naming both (`server.recording.robot`). Recordings
made before robot packages are `PRE_PACKAGE_ROBOT`'s (the only robot then); their configs'
old keys load through `server.config.migrate_moved_keys`.

Deterministic, bit for bit: the same recording and config give the same cloud. For that,
OpenCV runs on one thread meanwhile (its parallel reductions add up in an order that varies
from run to run, moving a tracked pose by ~1e-10 px); the work is spread over frames
instead: images are read and decoded ahead of the pipeline on threads of their own.
"""

from __future__ import annotations

import queue
import threading
import time
import tomllib
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
import numpy.typing as npt
from mcap.reader import make_reader

from server.config import DEFAULT_CONFIG_PATH, Config, from_dict, migrate_moved_keys
from server.drivers.base import CameraInfo
from server.errors import ConfigError, InvalidInputError
from server.pipeline.attitude import AttitudeSamples, camera_in_world
from server.pipeline.kinematics import RobotKinematics
from server.pipeline.lens import Lens
from server.pipeline.scan import ScanReconstructor, clean_cloud, height_colors
from server.pipeline.sweep import SweepEnd, SweepMonitor, choose_template
from server.recording import _messages as msg
from server.recording.reader import Recording
from server.recording.robot import check_robot, check_same_robot, robot_of_meta
from server.robot.package import find_package, read_package

# Frames read ahead of the pipeline, and the threads decoding their images.
PREFETCH_FRAMES = 8
DECODE_THREADS = 2
_FRAME_TOPICS = (
    "/seagrasp/scan/meta",
    "/camera/image_raw/compressed",
    "/seagrasp/scan/attitude",
    "/seagrasp/scan/joints",
    "/seagrasp/scan/altitude",
)
# What a processed frame has in every recording; the attitude comes before them when the
# vehicle's was recorded (`ScanRecorder.frame`).
_FRAME_PARTS = {"image", "joints", "altitude"}


@dataclass(frozen=True)
class RecordedFrame:
    """One processed frame of a recorded scan, as the live pipeline had it."""

    stamp_s: float
    rgb: npt.NDArray[np.uint8]
    joints: dict[str, float]
    altitude_m: float | None
    attitude: AttitudeSamples | None = None  # the IMU samples the frame brought


@dataclass(frozen=True)
class ReprocessResult:
    """The cloud of a reprocessed scan and how it went.

    `status` is "done" or "failed" (with `error`: lost track, as a live scan would fail);
    `sweep_end`: how the sweep ended, by the live scan's rules (None: the recording ended first);
    `frames`: frames processed; `converged`: frames whose track converged; `recorded_frames`:
    frames in the recording; `wall_s`: time taken [s]; `truncated`: the file was cut short.
    """

    points_world: npt.NDArray[np.float64]  # (N, 3) [m]
    colors: npt.NDArray[np.uint8]  # (N, 3) height colours
    status: str
    error: str | None
    frames: int
    converged: int
    recorded_frames: int
    roi: tuple[int, int, int, int]
    config: Config
    wall_s: float
    truncated: bool
    sweep_end: SweepEnd | None = None


def read_meta(path: str | Path) -> dict[str, Any]:
    """The /seagrasp/scan/meta document of a scan recording (InvalidInputError if none)."""
    for m in Recording(path).messages(["/seagrasp/scan/meta"]):
        return msg.decode_json(m.data)
    raise InvalidInputError(
        f"'{path}' is not a scan recording: it has no /seagrasp/scan/meta message "
        "(a grasp execution's recording has no frames to reprocess)"
    )


def _layered(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """`over`'s keys on top of `base`'s, table by table (neither is changed)."""
    out = dict(base)
    for key, value in over.items():
        below = out.get(key)
        out[key] = (
            _layered(below, value)
            if isinstance(value, Mapping) and isinstance(below, Mapping)
            else value
        )
    return out


def recorded_robot_config(
    meta: Mapping[str, Any], robot_dirs: Sequence[str | Path] = ()
) -> dict[str, Any]:
    """The recorded config (the meta's `config`, old keys migrated) on top of its robot's
    package as found here, on top of config/default.toml (as `load_config` layers them: a key
    an older recording predates gets today's value for that robot). The package is the one
    named in the recording, searched in `robot_dirs`, the recorded `robot.dirs`, then
    config/robots. ConfigError when it is missing or its hash is not the recorded one (the
    package changed since)."""
    recorded = robot_of_meta(meta)
    data = migrate_moved_keys(dict(meta["config"]), "the recording's config")
    robot_section = data.get("robot")
    section: Mapping[str, Any] = robot_section if isinstance(robot_section, Mapping) else {}
    dirs = tuple(dict.fromkeys([*map(str, robot_dirs), *section.get("dirs", ())]))
    layer = read_package(find_package(recorded.name, dirs))
    found = layer["robot"]
    source = f"the recording of scan '{meta.get('scan_id', '?')}'"
    check_same_robot(recorded, found["name"], found["package_hash"], source, "reprocess")
    layer = migrate_moved_keys(layer, str(Path(found["package_dir"]) / "robot.toml"))
    try:
        with DEFAULT_CONFIG_PATH.open("rb") as fh:
            defaults = migrate_moved_keys(tomllib.load(fh), str(DEFAULT_CONFIG_PATH))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file '{DEFAULT_CONFIG_PATH}' cannot be read: {exc}") from None
    out = _layered(_layered(defaults, layer), data)
    identity = {k: found[k] for k in ("name", "package_dir", "package_hash")}
    out["robot"] = {**out["robot"], **identity, "dirs": list(dirs)}
    return out


def scan_config(
    meta: Mapping[str, Any],
    overrides_toml: str | Path | None = None,
    *,
    robot_dirs: Sequence[str | Path] = (),
) -> Config:
    """The config the scan was recorded with, its robot package found here
    (`recorded_robot_config`), with the keys of a TOML file on top (any subset)."""
    config = from_dict(recorded_robot_config(meta, robot_dirs))
    if overrides_toml is None:
        return config
    try:
        with open(overrides_toml, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file '{overrides_toml}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{overrides_toml}' is not valid TOML: {exc}") from None
    return config.replace(**_flatten(data))


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat |= _flatten(value, dotted + ".")
        else:
            flat[dotted] = value
    return flat


def recorded_frame_count(path: str | Path) -> int | None:
    """Processed frames in a complete recording (from its summary), None if cut short."""
    recording = Recording(path)
    if not recording.complete:
        return None
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None or summary.statistics is None:
        return None
    ids = [c.id for c in summary.channels.values() if c.topic == "/seagrasp/scan/joints"]
    return sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)


class _RawFrame(NamedTuple):
    stamp_s: float
    image: bytes  # the CompressedImage message (CDR)
    joints: dict[str, float]
    altitude_m: float | None
    attitude: AttitudeSamples | None


def _raw_frames(path: str | Path) -> Iterator[_RawFrame]:
    """The processed frames of a scan recording, in order, images still compressed."""
    parts: dict[int, dict[str, Any]] = {}
    for m in Recording(path).messages(_FRAME_TOPICS[1:]):
        part = parts.setdefault(m.log_time_ns, {})
        if m.topic == "/camera/image_raw/compressed":
            part["image"] = m.data
        elif m.topic == "/seagrasp/scan/joints":
            js = msg.decode_joint_state(m.data)
            part["joints"] = dict(zip(js.names, js.position, strict=True))
        elif m.topic == "/seagrasp/scan/attitude":
            part["attitude"] = AttitudeSamples(*msg.decode_attitude_samples(m.data))
        else:
            part["altitude"] = msg.decode_range(m.data).value
        if _FRAME_PARTS <= part.keys():
            del parts[m.log_time_ns]
            yield _RawFrame(
                m.stamp_s, part["image"], part["joints"], part["altitude"], part.get("attitude")
            )
        # Images of frames the pipeline never processed have no joints: forget them.
        for stale in [t for t in parts if t < m.log_time_ns - 1_000_000_000]:
            del parts[stale]


def _decoded(raw: _RawFrame) -> RecordedFrame:
    return RecordedFrame(
        raw.stamp_s, msg.decode_image(raw.image)[3], raw.joints, raw.altitude_m, raw.attitude
    )


def recorded_frames(path: str | Path) -> Iterator[RecordedFrame]:
    """The processed frames of a scan recording, in order, decoded on this thread."""
    for raw in _raw_frames(path):
        yield _decoded(raw)


def _prefetched(path: str | Path) -> Generator[RecordedFrame, None, None]:
    """`recorded_frames(path)`, read on a thread and decoded on `DECODE_THREADS` more (PNG
    decoding releases the GIL), in order, at most PREFETCH_FRAMES ahead."""
    q: queue.Queue[Future[RecordedFrame] | BaseException | None] = queue.Queue(
        maxsize=PREFETCH_FRAMES
    )
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=DECODE_THREADS, thread_name_prefix="reprocess-decode")

    def put(item: Future[RecordedFrame] | BaseException | None) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def read() -> None:
        try:
            for raw in _raw_frames(path):
                if not put(pool.submit(_decoded, raw)):
                    return
            put(None)
        except BaseException as exc:  # handed to the consumer, which raises it
            put(exc)

    thread = threading.Thread(target=read, name="reprocess-read", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item.result()
    finally:
        stop.set()
        thread.join(5.0)
        pool.shutdown(wait=True, cancel_futures=True)


def reprocess(
    path: str | Path,
    config: Config | None = None,
    *,
    robot_dirs: Sequence[str | Path] = (),
    progress: Callable[[int, int | None], None] | None = None,
    laser_calibration: Mapping[str, Any] | None | Literal["recorded"] = "recorded",
) -> ReprocessResult:
    """Run the scan pipeline again on a recording.

    Args:
        path: a scan's recording.mcap (complete or cut short).
        config: None for the recording's own; else the pipeline settings to use ([scan]
            template_px, max_lost_frames, motion_compensation, stripe_filter; [laser]
            color_rgb, fan_deg), with the
            recording's robot package (ConfigError naming both if not).
        robot_dirs: folders searched for the recorded robot package before its recorded
            `robot.dirs` and config/robots.
        progress: called after each frame with (frames done, frames in the recording or None).
        laser_calibration: "recorded" for the one the scan used (its meta's, so that the
            cloud comes back bit for bit), None for the kinematic model alone, or another
            (a `GET /api/calibration/laser` body).
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # process-wide: see the module docstring
    try:
        return _reprocess(path, config, robot_dirs, progress, laser_calibration)
    finally:
        cv2.setNumThreads(threads)


def _reprocess(
    path: str | Path,
    config: Config | None,
    robot_dirs: Sequence[str | Path],
    progress: Callable[[int, int | None], None] | None,
    laser_calibration: Mapping[str, Any] | None | Literal["recorded"] = "recorded",
) -> ReprocessResult:
    t_start = time.perf_counter()
    meta = read_meta(path)
    recorded_cfg = scan_config(meta, robot_dirs=robot_dirs)
    cfg = config if config is not None else recorded_cfg
    check_robot(robot_of_meta(meta), cfg.robot, f"recording '{Path(path).name}'", "reprocess")
    total = recorded_frame_count(path)
    camera: dict[str, Any] = {
        k: (tuple(v) if k == "distortion" else v) for k, v in meta["camera"].items()
    }
    info = CameraInfo(**camera)
    K = info.K
    T_world_cam0 = np.asarray(meta["T_world_camera"], dtype=np.float64)
    # The sweep's range, in the sweep joint's unit (under the API's older names too).
    params = meta["params"]
    sweep_from = params.get("sweep_from", params.get("elbow_from"))
    sweep_to = params.get("sweep_to", params.get("elbow_to"))
    sweep_joint = cfg.robot.sweep_joint
    kinematics = RobotKinematics.from_robot(cfg.robot)
    from server.tasks.calibration import record_transform

    calibration = (
        meta.get("laser_calibration") if laser_calibration == "recorded" else laser_calibration
    )
    kinematics.laser_correction = record_transform(calibration)
    frames = _prefetched(path)
    frame0 = next(frames, None)
    if frame0 is None:
        raise InvalidInputError(f"recording '{path}' holds no processed frame")
    roi: tuple[int, int, int, int] = tuple(meta["roi"])
    if not meta["roi_given"] and cfg.scan.template_px != recorded_cfg.scan.template_px:
        # On the scan's view, as the live scan chose it: the first frame through the lens.
        h, w = frame0.rgb.shape[:2]
        view = Lens(K, info.distortion, (w, h)).undistort_image(frame0.rgb)
        roi = choose_template(view, kinematics, K, frame0.joints, sweep_to, cfg.scan.template_px)
    points: list[npt.NDArray[np.float64]] = []
    status, error = "done", None
    done = converged = 0
    end: SweepEnd | None = None
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="peaks") as pool:
        recon = ScanReconstructor(
            frame0.rgb,
            K,
            roi,
            kinematics,
            meta["altitude0_m"],
            reference_rgb=cfg.laser.color_rgb,
            executor=pool,
            motion_compensation=cfg.scan.motion_compensation,
            attitude_samples=frame0.attitude,
            distortion=info.distortion,  # the recorded calibration
            stripe_filter=cfg.scan.stripe_filter,
            fan_deg=cfg.laser.fan_deg,
        )
        monitor = SweepMonitor(sweep_from, sweep_to, cfg.scan.max_lost_frames)
        taken: list[float] = []
        for i, frame in enumerate(_chain(frame0, frames)):
            result = recon.process(
                frame.rgb,
                frame.stamp_s,
                frame.joints,
                frame.altitude_m,
                attitude_samples=frame.attitude if i > 0 else None,
            )
            done += 1
            if progress is not None:
                progress(done, total)
            converged += result.converged
            # As a live scan: the first frame is the sweep's start; a frame that ends the sweep
            # as failed adds nothing.
            end = (
                None
                if i == 0
                else monitor.update(frame.joints[sweep_joint], result.converged, len(result.peaks))
            )
            if end is not None and end.status == "failed":
                status, error = "failed", end.message
                break
            if result.converged and len(result.points_cam0):
                points.append(result.points_cam0 @ T_world_cam0[:3, :3].T + T_world_cam0[:3, 3])
            if result.converged:
                taken.append(frame.stamp_s)
            if end is not None:
                break
        refined = recon.refined_path()
        if refined is not None:
            # A 6-DOF motion's final pass, as a live scan's (`ScanTask._refine`, before its
            # later sweeps): WMC0 with the attitude from both sides of the first frame, and
            # the frames it took, again.
            attitude0 = recon.refined_attitude0()
            if attitude0 is not None:
                T_vehicle_camera = kinematics.T_world_camera(np.zeros(4), meta["joints0"])
                T_world_cam0 = camera_in_world(meta["vehicle0"], attitude0, T_vehicle_camera)
            kept = set(taken)
            points = [
                f.points_cam0 @ T_world_cam0[:3, :3].T + T_world_cam0[:3, 3]
                for f in refined
                if f.stamp_s in kept and len(f.points_cam0)
            ]
        later = _later_sweeps(
            path, frames, K, info.distortion, kinematics, cfg, T_world_cam0, pool, progress, total
        )
    done += later.frames
    converged += later.converged
    frames.close()
    pts = np.concatenate(points) if points else np.empty((0, 3))
    if later.points_world:
        # A multi-sweep scan's: every sweep's points cleaned together (`fuse_later_sweeps`).
        pts = np.concatenate([pts, *later.points_world])
    pts = pts[clean_cloud(pts)]  # as a live scan's finished cloud
    colors = height_colors(pts[:, 2]) if len(pts) else np.empty((0, 3), np.uint8)
    return ReprocessResult(
        points_world=pts,
        colors=colors,
        status=status,
        error=error,
        frames=done,
        converged=converged,
        recorded_frames=total if total is not None else done,
        roi=roi,
        config=cfg,
        wall_s=time.perf_counter() - t_start,
        truncated=total is None,
        sweep_end=end,
    )


@dataclass
class _Later:
    """What the later sweeps of a multi-sweep recording gave: their points in the world, one
    array per sweep, and the frames processed and converged."""

    points_world: list[npt.NDArray[np.float64]]
    frames: int = 0
    converged: int = 0


def recorded_sweeps(path: str | Path) -> list[dict[str, Any]]:
    """The later sweeps of a multi-sweep scan recording (`/seagrasp/scan/sweep`), in order:
    each its start's document with the registration's `registered` and `T_cam0_camk` (the
    registered pose, None when the sweep was not registered or the recording ends first)."""
    starts: dict[int, dict[str, Any]] = {}
    for m in Recording(path).messages(["/seagrasp/scan/sweep"]):
        doc = msg.decode_json(m.data)
        if "registered" in doc:
            if doc["index"] in starts:
                starts[doc["index"]]["registered"] = bool(doc["registered"])
                starts[doc["index"]]["T_cam0_camk"] = doc["T_cam0_camk"]
        else:
            starts[doc["index"]] = {**doc, "registered": False, "T_cam0_camk": None}
    return [starts[i] for i in sorted(starts)]


def _later_sweeps(
    path: str | Path,
    frames: Iterator[RecordedFrame],
    K: npt.NDArray[np.float64],  # noqa: N803
    distortion: tuple[float, float, float, float, float],
    kinematics: RobotKinematics,
    cfg: Config,
    T_world_cam0: npt.NDArray[np.float64],  # noqa: N803
    pool: ThreadPoolExecutor,
    progress: Callable[[int, int | None], None] | None,
    total: int | None,
) -> _Later:
    """The later sweeps of a multi-sweep recording on the frames after the first sweep's, as
    the live scan ran them (`server.tasks.multi_sweep`): each from its recorded first frame
    with its recorded template, its range and the live stop rules, its points through its
    recorded registration into cam0 (a sweep the live scan did not register adds none)."""
    out = _Later([])
    sweep_joint = cfg.robot.sweep_joint
    for spec in recorded_sweeps(path):
        frame0 = next((f for f in frames if abs(f.stamp_s - spec["started_robot_s"]) < 1e-9), None)
        if frame0 is None:
            break
        recon = ScanReconstructor(
            frame0.rgb,
            K,
            tuple(spec["roi"]),
            kinematics,
            spec["altitude0_m"],
            reference_rgb=cfg.laser.color_rgb,
            executor=pool,
            motion_compensation=cfg.scan.motion_compensation,
            attitude_samples=frame0.attitude,
            distortion=distortion,
            stripe_filter=cfg.scan.stripe_filter,
            fan_deg=cfg.laser.fan_deg,
        )
        result0 = recon.process(frame0.rgb, frame0.stamp_s, frame0.joints, frame0.altitude_m)
        out.frames += 1
        points = [result0.points_cam0] if len(result0.points_cam0) else []
        taken = [frame0.stamp_s]
        monitor = SweepMonitor(spec["sweep_from"], spec["sweep_to"], cfg.scan.max_lost_frames)
        for frame in frames:
            result = recon.process(
                frame.rgb,
                frame.stamp_s,
                frame.joints,
                frame.altitude_m,
                attitude_samples=frame.attitude,
            )
            out.frames += 1
            out.converged += result.converged
            if progress is not None:
                progress(out.frames, total)
            end = monitor.update(frame.joints[sweep_joint], result.converged, len(result.peaks))
            if end is not None and end.status == "failed":
                break
            if result.converged:
                taken.append(frame.stamp_s)
                if len(result.points_cam0):
                    points.append(result.points_cam0)
            if end is not None:
                break
        if not spec["registered"] or spec["T_cam0_camk"] is None:
            continue
        refined = recon.refined_path()
        if refined is not None:
            kept = set(taken)
            points = [f.points_cam0 for f in refined if f.stamp_s in kept and len(f.points_cam0)]
        camk = np.concatenate(points) if points else np.empty((0, 3))
        T = np.asarray(spec["T_cam0_camk"], dtype=np.float64)
        # As the live scan maps them: into cam0, then into the world.
        cam0 = camk @ T[:3, :3].T + T[:3, 3]
        out.points_world.append(cam0 @ T_world_cam0[:3, :3].T + T_world_cam0[:3, 3])
    return out


def _chain(first: RecordedFrame, rest: Iterator[RecordedFrame]) -> Iterator[RecordedFrame]:
    yield first
    # Not `yield from`: closing this (the first sweep's loop ending) must leave `rest` open
    # for a multi-sweep recording's later sweeps.
    for frame in rest:  # noqa: UP028
        yield frame

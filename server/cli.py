"""The `seagrasp` command (also `python -m server`): one subcommand per task
(`serve`, `scan`, `robot-sim`, `reprocess`, `calibrate`, `make-cert`, `operators`).

Every expected failure (busy port, bad config, no GL backend, ...) ends with one line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import errno
import os
import socket
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server import __version__
from server.config import Config, load_config
from server.drivers.sim.config import BUILTIN_SCENES, REALISMS
from server.errors import ConfigError, PortBusyError, SeagraspError

if TYPE_CHECKING:
    from server.tls import ServerCertificate

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report Ctrl-C


def main(argv: Sequence[str] | None = None) -> int:
    # Headless rendering by default; must be set before anything imports mujoco.
    os.environ.setdefault("MUJOCO_GL", "egl")
    # The pipeline's many small matrix products run slower, not faster, with BLAS threads
    # competing with the sim, vision and server threads for a few cores.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except SeagraspError as exc:
        print(f"seagrasp: error: {exc.message}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seagrasp", description="Operator console for semi-autonomous underwater grasping."
    )
    parser.add_argument("--version", action="version", version=f"seagrasp {__version__}")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(commands)
    return parser


# --- shared options -----------------------------------------------------------------------


def _add_robot_options(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument(
        "--robot",
        metavar="NAME",
        help="robot package to run: config/robots/NAME/ or NAME/ in a --robot-dir "
        "(default: the config's robot.name, arm5e-g500)",
    )
    cmd.add_argument(
        "--robot-dir",
        action="append",
        metavar="DIR",
        help="folder of robot packages, searched before config/robots (repeatable)",
    )


def _add_config_options(cmd: argparse.ArgumentParser, *, driver: bool = True) -> None:
    cmd.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file overriding config/default.toml (any subset of its keys)",
    )
    _add_robot_options(cmd)
    if driver:
        cmd.add_argument(
            "--driver",
            help="robot driver: sim | zenoh | replay (default: the config's driver.type)",
        )
    cmd.add_argument(
        "--data-dir",
        metavar="DIR",
        help="where scans (and their recordings) are stored (default: the config's "
        "server.data_dir, data)",
    )


def _config_from(args: argparse.Namespace, flag_keys: dict[str, str]) -> Config:
    """The config file's values, then every flag the user gave (`flag_keys`: attr -> key)."""
    overrides: dict[str, Any] = {
        "driver.type": getattr(args, "driver", None),
        "server.data_dir": args.data_dir,
    }
    overrides |= {key: getattr(args, attr) for attr, key in flag_keys.items()}
    return _load(args).replace(**{k: v for k, v in overrides.items() if v is not None})


def _load(args: argparse.Namespace) -> Config:
    """The config of `--config`, on the robot package of `--robot` / `--robot-dir`."""
    return load_config(args.config, robot=args.robot, robot_dirs=args.robot_dir or ())


# --- seagrasp serve -------------------------------------------------------------------------


def _add_serve(commands: Any) -> None:
    cmd = commands.add_parser(
        "serve",
        help="run the console (web page, REST API, live camera)",
        description="Run the console and print the URL to open.",
    )
    _add_config_options(cmd)
    cmd.add_argument("--host", help="address to listen on (default: 127.0.0.1, this machine only)")
    cmd.add_argument("--port", type=int, help="HTTP port (default: 8000; 0 picks a free one)")
    cmd.add_argument(
        "--viser-port", type=int, help="3D view port (default: 8080; 0 picks a free one)"
    )
    cmd.add_argument(
        "--tls-cert",
        metavar="FILE",
        help="serve HTTPS and WSS with this PEM certificate (with --tls-key; seagrasp "
        "make-cert writes both; default: server.tls_cert, none)",
    )
    cmd.add_argument(
        "--tls-key", metavar="FILE", help="the certificate's PEM private key (server.tls_key)"
    )
    cmd.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="with --driver zenoh: the robot's Zenoh endpoint, e.g. tcp/10.0.0.2:7447 "
        "(repeatable; default: zenoh.connect)",
    )
    cmd.add_argument(
        "--recording",
        metavar="FILE.mcap",
        help="with --driver replay (implied): the recording to play back",
    )
    _add_realism_option(cmd)
    cmd.add_argument(
        "--speed",
        type=_replay_speed,
        metavar="1.0|max",
        help="with --driver replay: robot time per wall time, or max (default: replay.speed)",
    )
    cmd.set_defaults(run=_serve)


def _add_realism_option(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument(
        "--realism",
        choices=REALISMS,
        help="the sim's world: ideal (the method's model, exactly) or dive (drifting "
        "navigation, tilting vehicle, DVL, lens, relief, marine snow...; default: sim.realism)",
    )


def _replay_speed(text: str) -> float | str:
    if text == "max":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number or max") from None


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api import create_app
    from server.drivers import make_driver
    from server.operators import operators_path, read_operators
    from server.tls import check_server_files

    if args.recording is not None and args.driver is None:
        args.driver = "replay"
    config = _config_from(
        args,
        {
            "host": "server.host",
            "port": "server.port",
            "viser_port": "server.viser_port",
            "tls_cert": "server.tls_cert",
            "tls_key": "server.tls_key",
            "connect": "zenoh.connect",
            "recording": "replay.recording",
            "speed": "replay.speed",
            "realism": "sim.realism",
        },
    )
    if config.driver.type == "replay" and not config.replay.recording:
        raise SeagraspError("--driver replay needs --recording FILE.mcap (or replay.recording)")
    srv = config.server
    tls = check_server_files(srv.tls_cert, srv.tls_key)
    # An operators file that does not parse is one line now, before the robot starts.
    read_operators(operators_path(srv.data_dir))
    with contextlib.closing(_listen_socket(srv.host, srv.port)) as sock:
        # The 3D view starts later, in the app; its port is checked now, with the console's.
        _check_viser_port(srv.viser_host, srv.viser_port, console=(srv.host, sock.getsockname()[1]))
        driver = make_driver(config)
        try:
            if config.driver.type == "zenoh":
                _say_connecting(config)
            driver.connect()  # here, not in the app, so a missing GL backend is one line
            app = create_app(config, driver=driver)
            port = sock.getsockname()[1]
            _warn_transport(srv.host, port, tls)
            print(
                f"seagrasp: console at {_url(srv.host, port, tls)}/?token={app.state.token}",
                flush=True,
            )
            server = uvicorn.Server(
                uvicorn.Config(
                    app,
                    log_level="info",
                    lifespan="on",
                    ssl_certfile=srv.tls_cert or None,
                    ssl_keyfile=srv.tls_key or None,
                    # The websockets carry JPEG frames and viser's float arrays, which barely
                    # compress; deflating a point cloud of a few MB would hold the event loop
                    # for ~50 ms.
                    ws_per_message_deflate=False,
                )
            )
            server.run(sockets=[sock])
            if not server.started:
                raise SeagraspError("the console failed to start (see the log above)")
        finally:
            driver.disconnect()
    return 0


def _say_connecting(config: Config) -> None:
    """What a remote robot's connect waits for, and how long: it is silent until it fails."""
    z = config.zenoh
    # As ZenohDriver.connect: camera info comes with the camera topic, not with a stream read here.
    wanted = (
        "joint states and odometry"
        if config.camera.source
        else "joint states, odometry and camera info"
    )
    print(
        f"seagrasp: connecting to the robot at {', '.join(z.connect) or '(no zenoh.connect endpoint)'} "
        f"(waiting up to {z.connect_timeout_s:g} s for its {wanted})...",
        file=sys.stderr,
        flush=True,
    )


def _listen_socket(host: str, port: int) -> socket.socket:
    """A socket bound to host:port, made here so a busy port is reported before anything starts."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    # As uvicorn does: a port in TIME_WAIT is reusable, one with a listener is not.
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise PortBusyError(host, port, flag="--port") from None
        raise SeagraspError(
            f"cannot listen on {host}:{port}: {exc.strerror}", code="bad_address"
        ) from None
    # Listening now: browsers opening the printed URL queue until uvicorn accepts.
    sock.listen(2048)
    return sock


def _check_viser_port(host: str, port: int, console: tuple[str, int]) -> None:
    """PortBusyError now if the 3D view could not listen on host:port (0: any free port).

    viser itself would move on to the next free port without a word. Probed as it binds
    (asyncio's SO_REUSEADDR): only a port with a listener, or bound without that, is busy.
    """
    if port == 0:
        return
    wildcard = {"0.0.0.0", "::", ""}
    if port == console[1] and (host == console[0] or host in wildcard or console[0] in wildcard):
        raise SeagraspError(
            f"the console and the 3D view would both listen on port {port}: "
            "pass --viser-port N with another port (0 picks a free one)",
            code="port_busy",
        )
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortBusyError(
                    host, port, flag="--viser-port", what=" (the 3D view)"
                ) from None
            raise SeagraspError(
                f"the 3D view cannot listen on {host}:{port} (server.viser_host, --viser-port): "
                f"{exc.strerror}",
                code="bad_address",
            ) from None


def _check_output(path: str, flag: str = "--out") -> None:
    """SeagraspError now, before a long run, if `path` could not be written as a file."""
    out = Path(path)
    folder = out.parent
    if out.is_dir():
        raise SeagraspError(
            f"{flag} {path} is a folder: give a file name, e.g. {out / 'cloud.ply'}",
            code="bad_output",
        )
    if not folder.is_dir():
        raise SeagraspError(
            f"cannot write {flag} {path}: the folder {folder} does not exist", code="bad_output"
        )
    if not os.access(folder, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise SeagraspError(f"cannot write {flag} {path}: permission denied", code="bad_output")


def _url(host: str, port: int, tls: ServerCertificate | None = None) -> str:
    """The address to open: under TLS, one the certificate names (else browsers refuse it)."""
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
        if tls is not None and not tls.names(host):
            host = next(iter(tls.ip_addresses + tls.dns_names), host)
    scheme = "http" if tls is None else "https"
    return f"{scheme}://[{host}]:{port}" if ":" in host else f"{scheme}://{host}:{port}"


def _warn_transport(host: str, port: int, tls: ServerCertificate | None) -> None:
    """One line on stderr when the network could read the token, or browsers will refuse."""
    from server.tls import is_loopback

    if tls is None:
        if not is_loopback(host):
            print(
                f"seagrasp: warning: serving plain HTTP on {host or '*'}:{port}: the token "
                "travels in clear text to anyone on the network; serve HTTPS with --tls-cert "
                "FILE --tls-key FILE (seagrasp make-cert makes them)",
                file=sys.stderr,
                flush=True,
            )
        return
    named = ", ".join(tls.dns_names + tls.ip_addresses) or "no host"
    if host not in ("0.0.0.0", "::", "") and not tls.names(host):
        print(
            f"seagrasp: warning: the certificate {tls.cert} names {named}, not {host}: "
            f"browsers will refuse https://{host}:{port} (seagrasp make-cert --host {host} ...)",
            file=sys.stderr,
            flush=True,
        )
    if tls.not_valid_after <= datetime.datetime.now(datetime.UTC):
        print(
            f"seagrasp: warning: the certificate {tls.cert} expired on "
            f"{tls.not_valid_after:%Y-%m-%d}: browsers will refuse it (seagrasp make-cert "
            "makes a new one)",
            file=sys.stderr,
            flush=True,
        )


# --- seagrasp scan --------------------------------------------------------------------------


def _add_scan(commands: Any) -> None:
    cmd = commands.add_parser(
        "scan",
        help="run one laser scan on the sim without the server and write its cloud",
        description="Reset the sim to a scene, sweep the laser over it, write the cloud as PLY. The scan "
        "is kept in the data dir with its recording.mcap, as the console keeps it (`seagrasp "
        "reprocess` takes the recording). The same config, scene and seed give the same cloud.",
    )
    _add_config_options(cmd, driver=False)  # the sim only: no --driver
    cmd.add_argument("--scene", choices=BUILTIN_SCENES, help="scene to build (default: sim.scene)")
    cmd.add_argument("--seed", type=int, help="scene seed (default: sim.seed)")
    _add_realism_option(cmd)
    cmd.add_argument("--out", metavar="FILE.ply", required=True, help="where to write the cloud")
    cmd.add_argument(
        "--sweep-from",
        type=float,
        metavar="VALUE",
        help="the sweep joint at the sweep start [rad, or m for a prismatic joint] "
        "(default: scan.sweep_from)",
    )
    cmd.add_argument(
        "--sweep-to",
        type=float,
        metavar="VALUE",
        help="the sweep joint at the sweep end [rad or m] (default: scan.sweep_to)",
    )
    cmd.add_argument(
        "--speed",
        type=float,
        metavar="SPEED",
        help="the sweep joint's speed [rad/s or m/s] (default: scan.speed)",
    )
    cmd.add_argument(
        "--roi-object",
        type=int,
        nargs=4,
        metavar=("X", "Y", "W", "H"),
        help="the object's box on the camera's first frame [px of K, as the scan's view.jpg]: "
        "the sweep's range and speed, where not given, are planned to put the stripe over it",
    )
    cmd.add_argument(
        "--coverage",
        choices=("single", "auto"),  # server.tasks.scan.COVERAGES (not imported to parse)
        default="single",
        help="'auto': after the first sweep the vehicle moves to light what it left in shadow, "
        "up to scan.coverage_max_sweeps sweeps (default: single)",
    )
    # Their first names, still taken (both given: they must agree).
    cmd.add_argument("--elbow-from", type=float, help=argparse.SUPPRESS)
    cmd.add_argument("--elbow-to", type=float, help=argparse.SUPPRESS)
    cmd.set_defaults(run=_scan)


def _scan(args: argparse.Namespace) -> int:
    import shutil

    from tqdm import tqdm

    from server.pipeline.kinematics import RobotKinematics
    from server.scans.store import StorageError
    from server.tasks import ScanParams
    from server.tasks.headless import ScanInterrupted, run_sim_scan
    from server.tasks.scan import sweep_joint

    config = _config_from(
        args, {"scene": "sim.scene", "seed": "sim.seed", "realism": "sim.realism"}
    ).replace(**{"sim.realtime": False, "driver.type": "sim"})
    scene, seed = config.sim.scene, config.sim.seed
    params = ScanParams(
        sweep_from=args.sweep_from,
        sweep_to=args.sweep_to,
        speed=args.speed,
        elbow_from=args.elbow_from,
        elbow_to=args.elbow_to,
        roi_object=tuple(args.roi_object) if args.roi_object else None,
        coverage=args.coverage,
    )
    # The sweep is checked against the sweep joint's limits now, before the sim starts.
    image_size = (config.camera.width, config.camera.height)
    params.resolve(config.scan, image_size, sweep_joint(RobotKinematics.from_robot(config.robot)))
    _check_output(args.out)
    data_dir = Path(config.server.data_dir)
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(
            f"cannot use the data dir {data_dir} (--data-dir, server.data_dir): "
            f"{exc.strerror or exc}"
        ) from None
    if not os.access(data_dir, os.W_OK):
        raise StorageError(
            f"cannot write to the data dir {data_dir} (--data-dir, server.data_dir): permission denied"
        )
    try:
        with tqdm(total=100, unit="%", desc=f"scan {scene} seed {seed}", file=sys.stderr) as bar:

            def progress(record: Any) -> None:
                bar.n = round(100 * record.progress)
                bar.set_postfix(frames=record.frames, points=record.points, refresh=False)
                bar.refresh()

            runner = run_sim_scan(
                config,
                scene,
                seed,
                data_dir,
                params,
                progress=progress,
                record=config.recording.enabled,
            )
    except ScanInterrupted as stop:
        rec = stop.runner.record
        print(
            f"seagrasp: interrupted: scan {rec.id} {rec.status} after {rec.frames} frames, the sim stopped; "
            f"kept in {stop.runner.store.dir(rec.id)} with its {rec.points} points so far"
            f"{_recording_note(stop.runner)}; nothing written to {args.out}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(
            f"seagrasp: interrupted before the scan started, the sim stopped; nothing written "
            f"(to {args.out} or {data_dir})",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    rec = runner.record
    scan_dir = runner.store.dir(rec.id)
    try:
        shutil.copyfile(scan_dir / "cloud.ply", args.out)
    except OSError as exc:
        raise StorageError(
            f"cannot write --out {args.out}: {exc.strerror or exc} (the scan is kept in {scan_dir})"
        ) from None
    print(
        f"seagrasp: scan {rec.status}: {rec.points} points from {rec.frames} frames -> {args.out}"
    )
    print(f"seagrasp: scan {rec.id} kept in {scan_dir}{_recording_note(runner)}", flush=True)
    if rec.status != "done":
        raise SeagraspError(f"the scan {rec.status}: {rec.error}")
    if rec.error:  # done, but its recording or storage had trouble
        print(f"seagrasp: warning: {rec.error}", file=sys.stderr)
    return 0


def _recording_note(runner: Any) -> str:
    """Where a headless scan's recording is, for the lines that report the scan."""
    recorder = runner.recorder
    if recorder is None:
        return " (not recorded: recording.enabled is false)"
    return f" (recording: {recorder.path})"


# --- seagrasp robot-sim ---------------------------------------------------------------------


def _add_robot_sim(commands: Any) -> None:
    cmd = commands.add_parser(
        "robot-sim",
        help="run the MuJoCo sim as a remote robot: ROS 2 messages over Zenoh",
        description="Run the simulated robot as its own process speaking the robot side of the "
        "Zenoh link (the topics in [zenoh.topics]); `serve --driver zenoh` connects to it.",
    )
    cmd.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file overriding config/default.toml (the console's file: same topics)",
    )
    cmd.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; "
        "default: zenoh.listen, else tcp/127.0.0.1:7447)",
    )
    cmd.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to as well, e.g. a router (repeatable)",
    )
    cmd.add_argument("--scene", choices=BUILTIN_SCENES, help="scene to build (default: sim.scene)")
    cmd.add_argument("--seed", type=int, help="scene seed (default: sim.seed)")
    _add_realism_option(cmd)
    _add_robot_options(cmd)
    cmd.set_defaults(run=_robot_sim)


def _robot_sim(args: argparse.Namespace) -> int:
    import logging
    import signal
    import threading

    from server.drivers.sim import SimDriver
    from server.drivers.zenoh.robot_sim import RobotSimNode

    flags = {
        "sim.scene": args.scene,
        "sim.seed": args.seed,
        "sim.realism": args.realism,
        "zenoh.listen": args.listen,
    }
    config = _load(args).replace(**{k: v for k, v in flags.items() if v is not None})
    listen = config.zenoh.listen or ("tcp/127.0.0.1:7447",)
    logging.basicConfig(level=logging.INFO, format="seagrasp robot-sim: %(levelname)s %(message)s")
    # SIGTERM ends it as Ctrl-C does: the session closes and the port is free again.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    with (
        SimDriver(config) as sim,
        RobotSimNode(sim, config, listen=listen, connect=args.connect or ()),
    ):
        print(
            f"seagrasp: robot-sim ({config.sim.scene}, seed {config.sim.seed}) listening on "
            f"{', '.join(listen)}",
            flush=True,
        )
        threading.Event().wait()
    return 0


# --- seagrasp reprocess ---------------------------------------------------------------------


def _add_reprocess(commands: Any) -> None:
    cmd = commands.add_parser(
        "reprocess",
        help="run tracking, peaks and reconstruction again on a scan recording",
        description="Reprocess a scan's recording.mcap offline and write the cloud as PLY. Without "
        "--config the recording's own config is used (which gives the live cloud back); "
        "a --config file overrides any subset of it ([scan] template_px, max_lost_frames, "
        "motion_compensation; [laser] color_rgb).",
    )
    cmd.add_argument("recording", metavar="FILE.mcap", help="a scan recording")
    cmd.add_argument("--config", metavar="FILE", help="TOML file overriding the recording's config")
    cmd.add_argument("--out", metavar="FILE.ply", required=True, help="where to write the cloud")
    cmd.add_argument(
        "--robot",
        metavar="NAME",
        help="the robot package the recording must have been made with (default: whichever "
        "it was; reprocess always runs the recording's robot)",
    )
    cmd.add_argument(
        "--robot-dir",
        action="append",
        metavar="DIR",
        help="folder searched for the recording's robot package before its recorded "
        "robot.dirs and config/robots (repeatable)",
    )
    cmd.add_argument(
        "--calibration",
        metavar="current|none|FILE",
        help="the laser calibration to apply (default: the one the scan recorded, which gives "
        "the live cloud back): current (the one in use in --data-dir for the robot), none (the "
        "kinematic model alone), or a JSON file (GET /api/calibration/laser's body, laser.json)",
    )
    cmd.add_argument(
        "--data-dir",
        metavar="DIR",
        help="the console's data dir, for --calibration current (default: the config's)",
    )
    cmd.set_defaults(run=_reprocess)


def _laser_calibration_arg(
    value: str | None, data_dir: str | None, robot_name: str
) -> dict[str, Any] | None | str:
    """--calibration's calibration: "recorded" without one, None for `none`, else the GET
    body of `current` (in use in the data dir) or of a JSON file."""
    import json

    from server.errors import InvalidInputError
    from server.tasks.calibration import CalibrationRecord, CalibrationStore

    if value is None:
        return "recorded"
    if value == "none":
        return None
    if value == "current":
        root = data_dir if data_dir is not None else str(load_config().server.data_dir)
        rec = CalibrationStore(root, robot_name).in_use()
        if rec is None:
            raise InvalidInputError(
                f"--calibration current: no laser calibration is in use for robot "
                f"'{robot_name}' in {root}"
            )
        return rec.as_dict(in_use=True)
    try:
        body = json.loads(Path(value).read_text())
        return CalibrationRecord.from_dict(body).as_dict(in_use=True)
    except OSError as exc:
        raise InvalidInputError(f"--calibration {value}: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InvalidInputError(
            f"--calibration {value}: not a laser calibration (GET /api/calibration/laser's "
            f"body): {exc}"
        ) from None


def _reprocess(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from server.recording.reprocess import read_meta, reprocess, scan_config
    from server.scans.store import StorageError, ply_bytes

    _check_output(args.out)
    robot_dirs = args.robot_dir or ()
    config = scan_config(read_meta(args.recording), args.config, robot_dirs=robot_dirs)
    if args.robot is not None and args.robot != config.robot.name:
        raise ConfigError(
            f"--robot {args.robot}: the recording {args.recording} was made with the robot "
            f"package '{config.robot.name}', which reprocess runs (leave --robot out)"
        )
    with tqdm(
        unit="frame", desc=f"reprocess {os.path.basename(args.recording)}", file=sys.stderr
    ) as bar:

        def progress(done: int, total: int | None) -> None:
            bar.total = total
            bar.update(done - bar.n)

        calibration = _laser_calibration_arg(args.calibration, args.data_dir, config.robot.name)
        result = reprocess(
            args.recording,
            config,
            robot_dirs=robot_dirs,
            progress=progress,
            laser_calibration=calibration,  # type: ignore[arg-type]
        )
    try:
        with open(args.out, "wb") as fh:
            fh.write(ply_bytes(result.points_world, result.colors))
    except OSError as exc:
        raise StorageError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    cut = " (the recording was cut short)" if result.truncated else ""
    print(
        f"seagrasp: reprocess {result.status}: {len(result.points_world)} points from {result.frames} of "
        f"{result.recorded_frames} frames{cut}, {result.frames / max(result.wall_s, 1e-9):.1f} frames/s "
        f"-> {args.out}"
    )
    if result.status != "done":
        raise SeagraspError(f"the reprocessed scan {result.status}: {result.error}")
    return 0


# --- seagrasp calibrate --------------------------------------------------------------------


def _add_calibrate(commands: Any) -> None:
    cmd = commands.add_parser(
        "calibrate",
        help="calibrate the laser from recorded sweeps of one floor patch",
        description="Fit the laser mount error's observable part (the plane's tilt about the "
        "laser's y and z, its offset along x) to scan recordings of the same floor from a still "
        "vehicle, made from configurations that differ (the shoulder angle, or the height by 10 "
        "cm or more), registered by the floor tracker to the first one. A fit that converges "
        "within [calibration]'s limits goes in use in DIR (calibration/<robot>/laser.json): "
        "every later scan of a console on DIR applies it.",
    )
    cmd.add_argument("recordings", nargs="+", metavar="RECORDING", help="scan recordings (.mcap)")
    cmd.add_argument("--data-dir", metavar="DIR", required=True, help="the console's data dir")
    cmd.add_argument("--config", metavar="FILE", help="TOML file overriding the recording's config")
    cmd.set_defaults(run=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    from server.pipeline.kinematics import RobotKinematics
    from server.recording.reprocess import read_meta, scan_config
    from server.tasks.calibration import (
        CalibrationRecord,
        CalibrationStore,
        calibrate_from_recordings,
    )

    config = scan_config(read_meta(args.recordings[0]), args.config)
    store = CalibrationStore(args.data_dir, config.robot.name)
    record = CalibrationRecord(source=[os.path.basename(p) for p in args.recordings])
    try:
        cal, _ = calibrate_from_recordings(
            args.recordings, RobotKinematics.from_robot(config.robot), config
        )
    except SeagraspError as exc:
        record.status, record.error = "failed", exc.message
        record.finished_utc = datetime.datetime.now(datetime.UTC).isoformat()
        store.save_latest(record)
        raise
    record.done(cal)
    record.status = "done"
    record.finished_utc = datetime.datetime.now(datetime.UTC).isoformat()
    store.save_latest(record)
    store.use(record)
    print(
        f"seagrasp: calibrate done: ry {cal.ry_deg:+.3f} +/- {cal.sigma_ry_deg:.3f} deg, "
        f"rz {cal.rz_deg:+.3f} +/- {cal.sigma_rz_deg:.3f} deg, dx {cal.dx_m * 1e3:+.3f} +/- "
        f"{cal.sigma_dx_m * 1e3:.3f} mm from {cal.points} points (residual "
        f"{cal.residual_mm:.2f} mm) -> {store.dir / 'laser.json'}"
    )
    return 0


# --- seagrasp make-cert ---------------------------------------------------------------------


def _add_make_cert(commands: Any) -> None:
    cmd = commands.add_parser(
        "make-cert",
        help="make a private CA and a TLS certificate for serve --tls-cert/--tls-key",
        description="Write a server certificate and key (cert.pem, key.pem) for the names and "
        "addresses the console is opened by, signed by a small CA (ca.pem, its key ca-key.pem) "
        "that each browser trusts once. A CA already in DIR signs the new certificate.",
    )
    cmd.add_argument(
        "--host",
        action="append",
        required=True,
        metavar="NAME|ADDRESS",
        help="a DNS name or IP address browsers open the console by, e.g. topside.local or "
        "10.0.0.5 (repeatable; one subject-alternative name each)",
    )
    cmd.add_argument("--out", metavar="DIR", required=True, help="folder to write the files into")
    cmd.set_defaults(run=_make_cert)


def _make_cert(args: argparse.Namespace) -> int:
    from server.tls import make_certificates

    made = make_certificates(args.host, args.out)
    if made.ca_created:
        print(
            f"seagrasp: new CA {made.ca_cert}: trust it once in each browser (README, HTTPS); "
            f"its key {made.ca_key} (mode 0600) signs certificates they will all accept: keep it "
            "private"
        )
    else:
        print(f"seagrasp: signed by the CA already in {made.ca_cert.parent} ({made.ca_cert.name})")
    print(
        f"seagrasp: certificate {made.cert} for {', '.join(made.hosts)}, valid until "
        f"{made.not_valid_after:%Y-%m-%d}; its key {made.key} (mode 0600)"
    )
    print(f"seagrasp: serve it with --tls-cert {made.cert} --tls-key {made.key}")
    return 0


# --- seagrasp operators ---------------------------------------------------------------------


def _add_operators(commands: Any) -> None:
    cmd = commands.add_parser(
        "operators",
        help="the people who may use the console: add (prints their token), list, revoke",
        description="Each person gets a token and a role: an operator watches and commands, a "
        "viewer watches, asks for suggestions and presses Stop. Only each token's SHA-256 is "
        "kept, in <data-dir>/operators.toml (mode 0600); a running console follows the file "
        "within a second. The token `seagrasp serve` prints (or $SEAGRASP_TOKEN) is the "
        "operator 'default'.",
    )
    actions = cmd.add_subparsers(title="actions", metavar="ACTION", required=True)

    def action(name: str, help_: str, run: Callable[[argparse.Namespace], int]) -> Any:
        sub = actions.add_parser(name, help=help_, description=help_)
        sub.add_argument(
            "--data-dir",
            metavar="DIR",
            help="the console's data dir (default: the config's server.data_dir, data)",
        )
        sub.add_argument("--config", metavar="FILE", help="TOML file giving server.data_dir")
        sub.set_defaults(run=run)
        return sub

    add = action("add", "add a person and print their new token, only this once", _operators_add)
    add.add_argument("name", metavar="NAME", help="1-32 letters, digits, '_' or '-'")
    add.add_argument("--role", required=True, choices=("operator", "viewer"))
    action("list", "list the people (names and roles; never tokens or hashes)", _operators_list)
    revoke = action("revoke", "remove a person: their token stops working", _operators_revoke)
    revoke.add_argument("name", metavar="NAME")


def _operators_file(args: argparse.Namespace) -> Path:
    from server.operators import operators_path

    # Only the data dir is needed: the whole config (and its robot package) is read only
    # when the flag does not give it.
    data_dir = args.data_dir or load_config(args.config).server.data_dir
    return operators_path(data_dir)


def _operators_add(args: argparse.Namespace) -> int:
    from server.operators import add_operator

    path = _operators_file(args)
    token = add_operator(path, args.name, args.role)
    # The token alone on stdout (for a script or a pipe); what it is on stderr.
    print(token, flush=True)
    print(
        f"seagrasp: added {args.name} ({args.role}) to {path}: give them the token above, "
        "which is shown only this once (they open the page with ?token=<token>)",
        file=sys.stderr,
    )
    return 0


def _operators_list(args: argparse.Namespace) -> int:
    from server.operators import read_operators

    path = _operators_file(args)
    entries = read_operators(path)
    if not entries:
        print(
            f"seagrasp: no operators in {path}; the token `seagrasp serve` prints is 'default'",
            file=sys.stderr,
        )
        return 0
    width = max(len(name) for name in entries)
    for name, entry in entries.items():
        print(f"{name:<{width}}  {entry.operator.role:<8}  added {entry.added_utc or '?'}")
    return 0


def _operators_revoke(args: argparse.Namespace) -> int:
    from server.operators import revoke_operator

    path = _operators_file(args)
    removed = revoke_operator(path, args.name)
    print(
        f"seagrasp: revoked {removed.name} ({removed.role}) in {path}: a running console "
        "refuses their token and closes their sockets within a second"
    )
    return 0


_COMMANDS: tuple[Callable[[Any], None], ...] = (
    _add_serve,
    _add_scan,
    _add_robot_sim,
    _add_reprocess,
    _add_calibrate,
    _add_make_cert,
    _add_operators,
)

"""The `seagrasp` command (also `python -m server`): one subcommand per task, `serve` for now.

Every expected failure (busy port, bad config, no GL backend, ...) ends with one line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import socket
import sys
from collections.abc import Callable, Sequence
from typing import Any

from server import __version__
from server.config import Config, load_config
from server.errors import SeagraspError

EXIT_ERROR = 2


def main(argv: Sequence[str] | None = None) -> int:
    # Headless rendering by default; must be set before anything imports mujoco.
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except SeagraspError as exc:
        print(f"seagrasp: error: {exc.message}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return 130


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seagrasp", description="Operator console for semi-autonomous underwater grasping.")
    parser.add_argument("--version", action="version", version=f"seagrasp {__version__}")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(commands)
    return parser


# --- shared options -----------------------------------------------------------------------

def _add_config_options(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument("--config", metavar="FILE",
                     help="TOML file overriding config/default.toml (any subset of its keys)")
    cmd.add_argument("--driver", help="robot driver: sim (default: the config's driver.type)")
    cmd.add_argument("--data-dir", metavar="DIR", help="where scans are stored (default: data)")


def _config_from(args: argparse.Namespace, flag_keys: dict[str, str]) -> Config:
    """The config file's values, then every flag the user gave (`flag_keys`: attr -> key)."""
    overrides: dict[str, Any] = {"driver.type": args.driver, "server.data_dir": args.data_dir}
    overrides |= {key: getattr(args, attr) for attr, key in flag_keys.items()}
    return load_config(args.config).replace(**{k: v for k, v in overrides.items() if v is not None})


# --- seagrasp serve -------------------------------------------------------------------------

def _add_serve(commands: Any) -> None:
    cmd = commands.add_parser("serve", help="run the console (web page, REST API, live camera)",
                              description="Run the console and print the URL to open.")
    _add_config_options(cmd)
    cmd.add_argument("--host", help="address to listen on (default: 127.0.0.1, this machine only)")
    cmd.add_argument("--port", type=int, help="HTTP port (default: 8000; 0 picks a free one)")
    cmd.add_argument("--viser-port", type=int, help="3D viewer port (default: 8080)")
    cmd.set_defaults(run=_serve)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api import create_app
    from server.drivers import make_driver

    config = _config_from(args, {"host": "server.host", "port": "server.port",
                                 "viser_port": "server.viser_port"})
    with contextlib.closing(_listen_socket(config.server.host, config.server.port)) as sock:
        driver = make_driver(config)
        try:
            driver.connect()  # here, not in the app, so a missing GL backend is one line
            app = create_app(config, driver=driver)
            port = sock.getsockname()[1]
            print(f"seagrasp: console at {_url(config.server.host, port)}/?token={app.state.token}",
                  flush=True)
            server = uvicorn.Server(uvicorn.Config(app, log_level="info", lifespan="on"))
            server.run(sockets=[sock])
            if not server.started:
                raise SeagraspError("the console failed to start (see the log above)")
        finally:
            driver.disconnect()
    return 0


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
            raise SeagraspError(f"port {port} on {host} is busy (another console?): "
                                f"stop it or pass --port N", code="port_busy") from None
        raise SeagraspError(f"cannot listen on {host}:{port}: {exc.strerror}",
                            code="bad_address") from None
    # Listening now: browsers opening the printed URL queue until uvicorn accepts.
    sock.listen(2048)
    return sock


def _url(host: str, port: int) -> str:
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


_COMMANDS: tuple[Callable[[Any], None], ...] = (_add_serve,)

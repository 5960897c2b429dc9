"""The serve command: selfosc-mav as a long-running companion service with a web page (:mod:`selfosc_mav.service`).
Registered by :mod:`selfosc_mav.cli`.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import socket
from pathlib import Path
from typing import Any

from pydantic import Field

from selfosc_mav.cli_common import CONNECT_HELP, EXIT_OK, add_profile_after_command, require_connection, signing_key
from selfosc_mav.cli_options import GlobalOptions
from selfosc_mav.errors import ConfigError

DEFAULT_HTTP = "127.0.0.1:8088"

_SERVE_EPILOG = """\
The service holds the MAVLink connection (with the GCS heartbeat), reconnects after a link loss or a vehicle
reboot, and serves the page and its JSON API on --http: vehicle status, tune-yaw / tune-depth with the CLI's
options (one run at a time), live progress with Stop (the Ctrl-C path: the RC override is released at once),
the results, every run of --out with its files, and restore of any backup.

--http binds the loopback address by default; any other address (e.g. 0.0.0.0 on a BlueOS vehicle, for the
pilot's laptop) needs --allow-remote: anyone who reaches the port can then tune the vehicle. Port 0 picks a
free port; the line "serving on http://HOST:PORT/" gives it.

Every POST (start, stop, restore) needs the header X-Selfosc-Token with the token the page carries (a fresh
random one per process), so other web pages cannot drive the vehicle. A script that talks to the API without
the page sets the token itself: SELFOSC_SERVE_TOKEN=... in the environment of the service.
"""

#: Environment variable giving the service's token (default: a fresh random one per process).
TOKEN_ENV = "SELFOSC_SERVE_TOKEN"


class ServeOptions(GlobalOptions):
    """``selfosc-mav serve``."""

    http: str = Field(default=DEFAULT_HTTP, min_length=1)
    out: Path = Path("runs")
    allow_remote: bool = False


def add_serve_command(sub: Any) -> None:
    p = sub.add_parser(
        "serve",
        help="run as a companion service: a web page to tune, watch and undo",
        description="Hold the vehicle's MAVLink connection and serve a web page and JSON API to run tune-yaw / "
        "tune-depth, watch them, stop them, download their reports and restore backups.",
        epilog=CONNECT_HELP + "\n\n" + _SERVE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    # --connect also after the command (selfosc-mav serve --connect URL); the other connection options go before it
    p.add_argument("--connect", default=argparse.SUPPRESS, metavar="URL",
                   help="pymavlink connection string of the vehicle (also accepted before the command)")
    p.add_argument("--http", default=DEFAULT_HTTP, metavar="HOST:PORT",
                   help=f"address of the web page and API ({DEFAULT_HTTP}; a non-loopback host needs --allow-remote)")
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder of the runs, reports and backups (runs/)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow --http on an address other than loopback (reachable from other machines)")
    add_profile_after_command(p)
    p.set_defaults(handler=_run_serve, needs_vehicle=True, options_model=ServeOptions)


def parse_http(text: str, allow_remote: bool) -> tuple[str, int]:
    """``HOST:PORT`` of ``--http`` (``[v6]:PORT`` for IPv6); ConfigError naming the value when it is malformed,
    or when the host is not loopback and ``allow_remote`` is not set."""
    host, sep, port_text = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host:
        raise ConfigError(f"--http {text}: give HOST:PORT, e.g. {DEFAULT_HTTP}")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"--http {text}: the port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"--http {text}: the port must be 0..65535 (0: any free port)")
    if not allow_remote and not _is_loopback(host):
        raise ConfigError(f"--http {text}: {host} is not a loopback address, so other machines could tune the "
                          "vehicle through it; pass --allow-remote to mean it")
    return host, port


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def _bind(host: str, port: int) -> socket.socket:
    """The listening socket (bound here, so the real port of ``--http HOST:0`` is known before serving)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
    except OSError as exc:
        sock.close()
        raise ConfigError(f"--http {host}:{port}: cannot listen there ({exc.strerror or exc})") from None
    return sock


def _run_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from selfosc_mav.cli_common import connect
    from selfosc_mav.config import load_profile
    from selfosc_mav.service.app import LOOPBACK_HOSTS, create_app

    require_connection(args)
    host, port = parse_http(args.http, args.allow_remote)
    profile = load_profile(args.profile)
    signing_key(args)  # a bad key file is bad input: exit 2 before listening
    # the runs' log reaches the page at INFO; the terminal keeps the -v level it was given
    root = logging.getLogger()
    for handler in root.handlers:
        handler.setLevel(root.level)
    logging.getLogger("selfosc_mav").setLevel(min(logging.INFO, root.level))
    token = os.environ.get(TOKEN_ENV) or None
    # on loopback only loopback names are answered (DNS rebinding); beyond it the vehicle's names are not known
    hosts = None if args.allow_remote else LOOPBACK_HOSTS | {host}
    app = create_app(lambda: connect(args), args.out, profile, url=args.connect, token=token, allowed_hosts=hosts)
    sock = _bind(host, port)
    shown = f"[{host}]" if ":" in host else host
    print(f"serving on http://{shown}:{sock.getsockname()[1]}/ (vehicle {args.connect}, profile {profile.name}, "
          f"runs in {args.out})", flush=True)
    # open event streams get 5 s to end on SIGTERM/Ctrl-C; then the shutdown stops a run by the Ctrl-C path
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=5))
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    print("selfosc-mav serve: stopped", flush=True)
    return EXIT_OK

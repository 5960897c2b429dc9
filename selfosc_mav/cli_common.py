"""What every vehicle command of the CLI shares: exit codes, the connection options, the signing key, the
connected vehicle. Like :mod:`selfosc_mav.cli`, the CLI modules are the only ones that print.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.signing import load_signing_key

#: Exit codes (README "Exit status"; tune-yaw / tune-depth ``--help``).
EXIT_OK = 0
"""Done: tuned (gains written, read back, and verified when ``--verify`` asked for it), restored, designed."""
EXIT_VERDICT = 1
"""The command ran and failed: aborted (safety, pilot, link), an error (no answer, a write that did not read back),
a verification step that stopped; for design and analyze also a design the stability check rejects."""
EXIT_USAGE = 2
"""Bad input: an option, a profile, a file (the message names the value and where it came from)."""
EXIT_KEPT = 3
"""tune: the new gains stay although they missed the NISE threshold, because they did better than the previous
gains on the same step."""
EXIT_UNCHANGED = 4
"""tune: nothing changed on the vehicle: a dry run, a design the stability check rejects, or the previous gains
put back after the verification (``--revert-on-fail``, or they did better on the same step)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C or SIGTERM (the RC override released, nothing more written)."""

#: The exit codes of tune-yaw / tune-depth, as their ``--help`` shows them.
TUNE_EXIT_HELP = """\
exit status:
  0  tuned: gains written and read back (and with --verify, the step passed the NISE threshold)
  1  aborted or failed: safety abort, pilot takeover, link or telemetry lost, no answer, verification step
     stopped (the parameters are then as the message says)
  2  bad input (option, profile, file)
  3  new gains kept: short of the NISE threshold but better than the previous gains on the same step
  4  nothing changed on the vehicle: dry run, design rejected by the stability check, or the previous gains
     put back after the verification step (--revert-on-fail, or they did better)
  130 interrupted (Ctrl-C or SIGTERM)"""

CONNECT_HELP = """\
pymavlink connection string of the vehicle, e.g.
  udpin:0.0.0.0:14550        listen for a vehicle (BlueOS / MAVProxy --out) sending to port 14550
  udpout:127.0.0.1:PORT      the bundled simulator started with --listen 127.0.0.1:PORT
  tcp:127.0.0.1:5760         ArduSub SITL's TCP port
  /dev/ttyACM0               serial (add --baud)"""


_PROFILE_HELP = "vehicle profile: a bundled name (falcon, videoray, bluerov2_heavy) or a TOML path"

#: Environment variables of the MAVLink signing key (read by selfosc_mav.link.signing.load_signing_key).
SIGNING_ENV_VARS = ("SELFOSC_SIGNING_KEY", "SELFOSC_SIGNING_KEY_FILE")


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    """Top-level options shared by every vehicle command."""
    group = parser.add_argument_group("vehicle connection (tune-yaw, tune-depth, restore)")
    group.add_argument("--connect", metavar="URL", help=CONNECT_HELP.splitlines()[0])
    group.add_argument("--baud", type=int, default=115200, help="serial baud rate, 1..10000000 (115200)")
    group.add_argument("--sysid", type=int, default=None,
                       help="vehicle system id to talk to, 1..255 (default: the only one)")
    group.add_argument("--compid", type=int, default=None,
                       help="vehicle component id, 0..255 (default: the autopilot)")
    group.add_argument("--source-system", type=int, default=255,
                       help="our MAVLink system id, 1..255 (255 = ArduSub's default GCS id, needed for RC override)")
    group.add_argument("--connect-timeout", type=float, default=15.0,
                       help="seconds to wait for a heartbeat, (0, 3600] (15)")
    group.add_argument("--signing-key-file", type=Path, default=None, metavar="PATH",
                       help="MAVLink 2 signing key: a file with the 32-byte key in hex (64 digits) or a passphrase "
                       "(SHA-256, as MAVProxy's 'signing setup'); or set SELFOSC_SIGNING_KEY_FILE, or "
                       "SELFOSC_SIGNING_KEY (the key itself, never on the command line)")
    parser.add_argument("--profile", default="bluerov2_heavy", help=_PROFILE_HELP)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")


def add_profile_after_command(p: argparse.ArgumentParser) -> None:
    """``--profile`` accepted after the command as well; given in both places, the one after the command wins
    (SUPPRESS: absent here, the value before the command stays)."""
    p.add_argument("--profile", default=argparse.SUPPRESS, help=_PROFILE_HELP + " (also accepted before the command)")


def connect(args: argparse.Namespace) -> Any:
    from selfosc_mav.link.mavlink import MavlinkLink

    require_connection(args)
    options: dict[str, Any] = {}
    key = signing_key(args)
    if key is not None:
        options["signing_key"] = key
    return MavlinkLink.connect(
        args.connect,
        timeout_s=args.connect_timeout,
        system_id=args.sysid,
        component_id=args.compid,
        source_system=args.source_system,
        baud=args.baud,
        **options,
    )


def require_connection(args: argparse.Namespace) -> None:
    """ConfigError unless ``--connect`` was given (checked before anything else is done with a vehicle)."""
    if not args.connect:
        raise ConfigError("no vehicle given: pass --connect URL (e.g. --connect udpin:0.0.0.0:14550)")


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The MAVLink signing key of ``--signing-key-file`` or the environment (None: no signing).

    The key itself is never printed, logged or written anywhere: errors name only its source.
    """
    path: Path | None = getattr(args, "signing_key_file", None)
    env = {name: os.environ[name] for name in SIGNING_ENV_VARS if name in os.environ}
    if path is not None:
        source = f"--signing-key-file {path}"
    elif "SELFOSC_SIGNING_KEY_FILE" in env:
        source = f"SELFOSC_SIGNING_KEY_FILE={env['SELFOSC_SIGNING_KEY_FILE']}"
    elif "SELFOSC_SIGNING_KEY" in env:
        source = "SELFOSC_SIGNING_KEY (value not shown)"
    else:
        return None
    try:
        key = load_signing_key(path, env)
    except (OSError, ValueError) as exc:  # ConfigError is a ValueError; its message names the source only
        detail = str(exc)
        secret = env.get("SELFOSC_SIGNING_KEY")
        if secret:
            detail = detail.replace(secret, "<key>")
        raise ConfigError(f"signing key from {source}: {detail}") from None
    return key


@contextmanager
def vehicle(args: argparse.Namespace) -> Iterator[Any]:
    link = connect(args)
    try:
        yield link
    finally:
        link.close()

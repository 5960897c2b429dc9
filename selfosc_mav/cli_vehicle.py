"""Command-line subcommands that talk to a vehicle (tune-yaw, tune-depth, restore) or read its records
(analyze), and how every subcommand runs: options validated first, SIGTERM as Ctrl-C, errors as messages
and exit codes. The commands live in :mod:`selfosc_mav.cli_tune` and :mod:`selfosc_mav.cli_restore`.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

from selfosc_mav.cli_common import EXIT_INTERRUPTED, EXIT_USAGE, EXIT_VERDICT
from selfosc_mav.cli_options import validate_options
from selfosc_mav.cli_restore import add_restore_command
from selfosc_mav.cli_tune import add_tune_commands
from selfosc_mav.errors import ConfigError, SelfOscError

log = logging.getLogger("selfosc_mav")


def add_vehicle_commands(sub: Any) -> None:
    add_tune_commands(sub)
    add_restore_command(sub)


# -- running a command -----------------------------------------------------------------------------------------


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, so every cleanup path of Ctrl-C also runs for `kill`."""

    def _raise(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        previous = signal.signal(signal.SIGTERM, _raise)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def configure_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def run_handler(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand with SIGTERM handled and errors turned into messages and exit codes."""
    configure_logging(getattr(args, "verbose", 0))
    try:
        model = getattr(args, "options_model", None)
        if model is not None:  # every value checked before the handler can connect to anything
            validate_options(model, args)
        with sigterm_as_interrupt():
            return handler(args)
    except KeyboardInterrupt:
        print(f"\nselfosc-mav {args.command}: interrupted; RC override released, nothing more written",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except SelfOscError as exc:
        print(f"selfosc-mav {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_VERDICT
    except OSError as exc:  # a folder that cannot be written, a full disk: a message, not a traceback
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"selfosc-mav {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_VERDICT

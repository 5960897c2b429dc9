"""Command-line subcommands that talk to a vehicle (tune-yaw, tune-depth, restore) or read its records
(analyze). Registered by :mod:`selfosc_mav.cli`; like it, this module is the only place that prints.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from selfosc_mav.axes import Axis
from selfosc_mav.cli_options import (
    AnalyzeOptions,
    RestoreOptions,
    TuneCommandOptions,
    check_verify_step,
    validate_options,
)
from selfosc_mav.errors import ConfigError, ExperimentAbort, SelfOscError
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import Progress
from selfosc_mav.link.signing import load_signing_key

EXIT_OK = 0
EXIT_VERDICT = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

log = logging.getLogger("selfosc_mav")

_CONNECT_HELP = """\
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
    group.add_argument("--connect", metavar="URL", help=_CONNECT_HELP.splitlines()[0])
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


def _add_profile_after_command(p: argparse.ArgumentParser) -> None:
    """``--profile`` accepted after the command as well; given in both places, the one after the command wins
    (SUPPRESS: absent here, the value before the command stays)."""
    p.add_argument("--profile", default=argparse.SUPPRESS, help=_PROFILE_HELP + " (also accepted before the command)")


def add_vehicle_commands(sub: Any) -> None:
    for axis, name in (("yaw", "tune-yaw"), ("heave", "tune-depth")):
        _add_tune(sub, axis, name)
    _add_analyze(sub)
    _add_restore(sub)


# -- tune ------------------------------------------------------------------------------------------------------

_TUNE_EPILOG = """\
what happens: pre-checks (armed, MANUAL, telemetry rate) -> for each relay experiment of the profile:
settle, relay on the error through RC override until the limit cycle is steady -> identification (eqs. 3-6)
-> model choice (paper section 4) -> I-PD design (eqs. 10-14) -> stability check (eqs. 18-28) -> backup of
every parameter to be written -> write and read back -> optional closed-loop step (--verify).
Ctrl-C or SIGTERM at any time releases the RC override and writes nothing more; records are kept.

exit status: 0 tuned (or dry run done), 1 aborted / rejected / verification failed, 2 bad input,
130 interrupted.
"""


def _add_tune(sub: Any, axis: str, name: str) -> None:
    what = "heading" if axis == "yaw" else "depth"
    p = sub.add_parser(
        name,
        help=f"identify and tune the {what} hold over MAVLink",
        description=f"Run relay experiments on the {axis} channel, identify the model, design and write the "
        f"{what}-hold I-PD gains.",
        epilog=_CONNECT_HELP + "\n\n" + _TUNE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder for records, report, plot, backup (runs/)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the JSON report here")
    p.add_argument("--dry-run", action="store_true", help="do everything but write parameters")
    p.add_argument("--force", action="store_true", help="write even a design the stability check rejects")
    p.add_argument("--arm", action="store_true", help="arm the vehicle if it is disarmed")
    p.add_argument("--verify", action="store_true",
                   help="after writing, step the hold mode and compare with the model function")
    p.add_argument("--revert-on-fail", action="store_true", help="restore the backup if --verify fails")
    unit = "deg" if axis == "yaw" else "m"
    limit = "below the profile's yaw.max_excursion_deg" if axis == "yaw" else (
        "below heave.max_depth_m - heave.min_depth_m, and from the setpoint depth not beyond heave.max_depth_m")
    p.add_argument("--verify-step", type=float, default=None,
                   help=f"verification step [{unit}], > 0 and {limit} "
                   f"(default {'30 deg' if axis == 'yaw' else '1 m down'})")
    p.add_argument("--nise-threshold", type=float, default=0.05,
                   help="largest normalized integral-square error that passes --verify, in (0, 10] (0.05)")
    p.add_argument("--dialect", choices=("auto", "ipd", "ardusub-4.6", "ardusub-4.7"), default=None,
                   help="parameter dialect: auto (from the vehicle's parameter names), ipd (native I-PD), "
                        "ardusub-4.6 / ardusub-4.7 (stock ArduSub ATC_/PSC_ gains; profile: auto)")
    p.add_argument("--model-function", choices=("bessel", "butterworth"), default=None,
                   help="closed-loop model function (profile default)")
    p.add_argument("--omega0", type=float, default=None,
                   help="model function frequency [rad/s], in (0, 100] (profile default)")
    p.add_argument("--structure", choices=("auto", "linear", "nonlinear", "affine"), default="auto",
                   help="model structure: auto = the paper's two-experiment rule")
    p.add_argument("--extra-delay-ms", type=float, default=0.0,
                   help="known loop latency beyond sampling, corrected for in the estimates [ms], 0..2000")
    p.add_argument("--estimator", choices=("refined", "df"), default="refined",
                   help="estimates the design uses: refined = output-error fit of the recorded oscillation "
                   "(default), df = the paper's describing function (eqs. 3-6, delay-corrected)")
    p.add_argument("--telemetry-rate", type=float, default=None, metavar="HZ",
                   help="telemetry rate to ask for during the experiments, 1..1000 Hz (profile default)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    _add_profile_after_command(p)
    p.set_defaults(handler=lambda args: _run_tune(args, axis), needs_vehicle=True, options_model=TuneCommandOptions)


class _ProgressPrinter:
    """One progress line on a terminal (rewritten in place), a line per phase/cycle elsewhere."""

    def __init__(self, axis: str, enabled: bool) -> None:
        self.axis = axis
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._last_key: tuple[str, int] | None = None
        self._last_draw = 0.0

    def __call__(self, p: Progress) -> None:
        if not self.enabled:
            return
        unit, scale = ("°", 180 / math.pi) if self.axis == "yaw" else ("m", 1.0)
        amp = f"X_m {p.amplitude * scale:.3g}{unit}" if p.amplitude is not None else "X_m —"
        per = f"T {p.period_s:.2f} s" if p.period_s is not None else "T —"
        line = (f"  {p.phase:<6} t {p.elapsed_s:6.1f} s  cycles {p.cycles:2d}  {amp}  {per}  "
                f"time left {p.time_left_s:5.1f} s")
        key = (p.phase, p.cycles)
        now = time.monotonic()
        if self.tty:
            if now - self._last_draw > 0.1 or key != self._last_key:
                sys.stderr.write("\r" + line)
                sys.stderr.flush()
                self._last_draw = now
        elif key != self._last_key:
            print(line, file=sys.stderr, flush=True)
        self._last_key = key

    def end(self) -> None:
        if self.enabled and self.tty and self._last_key is not None:
            sys.stderr.write("\n")
        self._last_key = None


def _connect(args: argparse.Namespace) -> Any:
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


def _run_tune(args: argparse.Namespace, axis: str) -> int:
    from selfosc_mav.config import load_profile
    from selfosc_mav.report import human_summary, save_report
    from selfosc_mav.tune import AnalyzedExperiment, TuneOptions, tune

    require_connection(args)
    profile = load_profile(args.profile)
    # the step must fit the envelope: refused here, before connecting, rather than found out under water
    check_verify_step(axis, args.verify_step, args.verify, profile)
    signing_key(args)  # a bad key file is bad input: exit 2 before connecting
    step = None
    if args.verify_step is not None:
        step = math.radians(args.verify_step) if axis == "yaw" else args.verify_step
    options = TuneOptions(
        axis=axis,  # type: ignore[arg-type]
        out_dir=args.out,
        dry_run=args.dry_run,
        force=args.force,
        verify=args.verify,
        revert_on_fail=args.revert_on_fail,
        arm=args.arm,
        dialect=args.dialect,
        model_function=args.model_function,
        omega0_rad_s=args.omega0,
        structure=args.structure,
        extra_delay_s=args.extra_delay_ms / 1000.0,
        verify_step=step,
        nise_threshold=args.nise_threshold,
        estimator=args.estimator,
        telemetry_rate_hz=args.telemetry_rate,
    )
    printer = _ProgressPrinter(axis, enabled=not args.quiet)

    def on_experiment(number: int, exp: AnalyzedExperiment) -> None:
        printer.end()
        unit, scale = ("°", 180 / math.pi) if axis == "yaw" else ("m", 1.0)
        print(f"experiment {number}: X_m {exp.cycle.amplitude * scale:.4g}{unit}, ω {exp.cycle.omega_rad_s:.4g} "
              f"rad/s, {exp.cycle.cycles_used} periods (record {exp.record_path})", flush=True)

    with _vehicle(args) as link:
        print(f"connected to system {link.identity.system_id} via {args.connect}; profile {profile.name}; "
              f"{axis} tuning, outputs in {args.out}", flush=True)
        try:
            outcome = tune(link, profile, options, progress=printer, on_experiment=on_experiment)
        except ExperimentAbort as abort:
            printer.end()
            print(f"experiment aborted ({abort.reason}): {abort}", file=sys.stderr)
            released = ("RC override released" if abort.release_confirmed is not False else
                        "RC override release NOT confirmed by the vehicle: check it now (send neutral or disarm)")
            print(f"{released}, no parameter written; records in {args.out}", file=sys.stderr)
            return EXIT_VERDICT
        finally:
            printer.end()
    report = outcome.report
    print(human_summary(report))
    print(f"report: {outcome.report_path}")
    if outcome.plot_path is not None:
        print(f"plot:   {outcome.plot_path}")
    print(f"tuned parameter file: {report.tuned_params_file}")
    if args.json is not None:
        save_report(report, args.json)
        print(f"JSON report also at {args.json}")
    if report.verification is not None and not report.verification.passed:
        return EXIT_VERDICT
    return EXIT_OK


# -- analyze ---------------------------------------------------------------------------------------------------


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser(
        "analyze",
        help="redo identification and design offline from saved run records",
        description="Identify and design from one or two saved records (*.record.json, or the journal "
        "*.record.jsonl a killed run leaves), as tune-yaw/-depth "
        "would have; nothing is sent to a vehicle.",
    )
    p.add_argument("records", nargs="+", type=Path, metavar="RECORD", help="run record(s) of one axis")
    p.add_argument("--model-function", choices=("bessel", "butterworth"), default=None)
    p.add_argument("--omega0", type=float, default=None, help="model function frequency [rad/s], in (0, 100]")
    p.add_argument("--structure", choices=("auto", "linear", "nonlinear", "affine"), default="auto")
    p.add_argument("--extra-delay-ms", type=float, default=0.0,
                   help="known loop latency beyond sampling [ms], 0..2000")
    p.add_argument("--estimator", choices=("refined", "df"), default="refined",
                   help="estimates the design uses: refined (default) or df (describing function)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the JSON report here")
    _add_profile_after_command(p)
    p.set_defaults(handler=_run_analyze, needs_vehicle=False, options_model=AnalyzeOptions)


def _run_analyze(args: argparse.Namespace) -> int:
    from selfosc_mav.config import load_profile
    from selfosc_mav.errors import IdentificationError
    from selfosc_mav.report import human_summary, save_report
    from selfosc_mav.tune import TuneOptions, analyze_record, identify_and_design, planned_parameters

    profile = load_profile(args.profile)
    records = [RunRecord.load(path) for path in args.records]
    axes = {r.axis for r in records}
    if len(axes) != 1:
        raise ConfigError(f"records are of different axes {sorted(axes)}; analyze one axis at a time")
    axis = Axis(records[0].axis)
    ax = profile.for_axis(axis)
    analyzed = []
    for record, path in zip(records, args.records, strict=True):
        if record.outcome == "running":  # a journal (*.record.jsonl) of a run that was killed
            print(f"{path}: the run did not finish (killed?); analyzing the {record.relay_samples} relay samples "
                  "it recorded", file=sys.stderr)
        try:
            analyzed.append(analyze_record(record, ax, path, args.extra_delay_ms / 1000.0))
        except IdentificationError as exc:
            raise IdentificationError(f"record {path}: {exc}") from exc
    options = TuneOptions(axis=axis, out_dir=Path("."), model_function=args.model_function,
                          omega0_rad_s=args.omega0, structure=args.structure, estimator=args.estimator)
    report, design, _ = identify_and_design(axis, profile, analyzed, options, dialect="ipd")
    report.params_planned = planned_parameters(axis, "ipd", design)
    report.notes.append("offline analysis: nothing written")
    print(human_summary(report))
    if args.json is not None:
        save_report(report, args.json)
        print(f"JSON report: {args.json}")
    return EXIT_OK if design.stability.stable else EXIT_VERDICT


# -- restore ---------------------------------------------------------------------------------------------------


_RESTORE_EPILOG = """\
checks, in order, before anything is written: the file (NAME VALUE lines, finite values); its vehicle identity
header against the connected vehicle (system id, MAV_TYPE, autopilot); its dialect (a backup of IPD_* gains
needs a vehicle with IPD_* parameters); that the vehicle has every parameter in it. Then the current values
are read and saved as a new pre-restore backup, and the changed ones are written, each verified by its echo:
if any write fails, every value already changed is put back (all or nothing).

A plain NAME VALUE file without the identity header (not made by selfosc-mav) needs --force.

exit status: 0 restored (or dry run shown), 1 failed (and put back), 2 bad file, other vehicle or dialect, or
a parameter the vehicle does not have (nothing written), 130 interrupted (put back).
"""


def _add_restore(sub: Any) -> None:
    p = sub.add_parser(
        "restore",
        help="write a backup parameter file back to the vehicle it came from, all or nothing, verified",
        description="Put back the parameter values of a backup made by tune-yaw/-depth (or, with --force, any "
        "NAME VALUE parameter file), each verified by reading it back.",
        epilog=_RESTORE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("backup", type=Path, metavar="BACKUP", help="parameter file (backup-*.parm)")
    p.add_argument("--dry-run", action="store_true",
                   help="show each parameter's value on the vehicle and in the file, write nothing")
    p.add_argument("--force", action="store_true",
                   help="restore a plain parameter file that does not say which vehicle it came from "
                   "(a backup of another vehicle is refused even so)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder of the pre-restore backup (default: the folder of BACKUP)")
    p.add_argument("--param-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to decide whether the vehicle has each parameter, (0, 600] (10)")
    p.set_defaults(handler=_run_restore, needs_vehicle=True, options_model=RestoreOptions)


def _run_restore(args: argparse.Namespace) -> int:
    from selfosc_mav.backup import apply_restore, plan_restore, read_backup, write_backup

    require_connection(args)
    backup = read_backup(args.backup)
    if backup.identity is None and not args.force:  # known before connecting: refuse before connecting
        raise ConfigError(
            f"backup {args.backup} does not say which vehicle it came from (no selfosc-mav identity header); "
            "pass --force to restore it to this vehicle anyway"
        )
    signing_key(args)
    with _vehicle(args) as link:
        plan = plan_restore(link, backup, force=args.force, timeout_s=args.param_timeout)
        print(f"restore {args.backup} to {plan.vehicle.describe()} via {args.connect}", flush=True)
        print(_format_diff(plan.rows))
        changed = plan.changed
        if args.dry_run:
            print(f"dry run: {len(changed)} of {len(plan.rows)} parameters would change; nothing written")
            return EXIT_OK
        if not changed:
            print(f"every parameter of {args.backup} already has its value; nothing written")
            return EXIT_OK
        try:
            before = write_backup(plan.current, args.out or args.backup.parent, plan.vehicle,
                                  dialect=backup.dialect, axis=backup.axis, profile=backup.profile,
                                  made_for=f"restore of {args.backup.name}", prefix="pre-restore")
        except OSError as exc:
            print(f"selfosc-mav restore: error: cannot save the current values before restoring "
                  f"({exc.strerror or exc}: {exc.filename}); nothing written", file=sys.stderr)
            return EXIT_VERDICT
        print(f"current values saved to {before}", flush=True)
        try:
            stored = apply_restore(link, plan)
        except SelfOscError as exc:
            print(f"selfosc-mav restore: error: {exc}", file=sys.stderr)
            print(f"the values before this restore are in {before}", file=sys.stderr)
            return EXIT_VERDICT
    print(f"restored {len(plan.rows)} parameters from {args.backup} ({len(stored)} written, each read back equal; "
          f"{len(plan.rows) - len(stored)} already had their value)")
    return EXIT_OK


def _format_diff(rows: list[Any]) -> str:
    width = max([len("parameter")] + [len(r.name) for r in rows])
    lines = [f"  {'parameter':<{width}}  {'vehicle':>15}  {'file':>15}"]
    for r in rows:
        lines.append(f"  {r.name:<{width}}  {r.current:>15.9g}  {r.target:>15.9g}  "
                     f"{'changed' if r.changed else 'unchanged'}")
    return "\n".join(lines)


# -- shared ----------------------------------------------------------------------------------------------------


@contextmanager
def _vehicle(args: argparse.Namespace) -> Iterator[Any]:
    link = _connect(args)
    try:
        yield link
    finally:
        link.close()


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


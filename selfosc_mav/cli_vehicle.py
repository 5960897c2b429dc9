"""Command-line subcommands that talk to a vehicle (tune-yaw, tune-depth, restore) or read its records
(analyze). Registered by :mod:`selfosc_mav.cli`; like it, this module is the only place that prints.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from selfosc_mav.errors import ConfigError, ExperimentAbort, SelfOscError
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import Progress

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


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    """Top-level options shared by every vehicle command."""
    group = parser.add_argument_group("vehicle connection (tune-yaw, tune-depth, restore)")
    group.add_argument("--connect", metavar="URL", help=_CONNECT_HELP.splitlines()[0])
    group.add_argument("--baud", type=int, default=115200, help="serial baud rate (115200)")
    group.add_argument("--sysid", type=int, default=None, help="vehicle system id to talk to (default: the only one)")
    group.add_argument("--compid", type=int, default=None, help="vehicle component id (default: the autopilot)")
    group.add_argument("--source-system", type=int, default=255,
                       help="our MAVLink system id (255 = ArduSub's default GCS id, needed for RC override)")
    group.add_argument("--connect-timeout", type=float, default=15.0, help="seconds to wait for a heartbeat (15)")
    parser.add_argument("--profile", default="bluerov2_heavy",
                        help="vehicle profile: a bundled name (falcon, videoray, bluerov2_heavy) or a TOML path")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")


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
    p.add_argument("--verify-step", type=float, default=None,
                   help=f"verification step [{unit}] (default {'30 deg' if axis == 'yaw' else '1 m down'})")
    p.add_argument("--nise-threshold", type=float, default=0.05,
                   help="largest normalized integral-square error that passes --verify (0.05)")
    p.add_argument("--dialect", choices=("auto", "ipd", "ardusub-4.6", "ardusub-4.7"), default=None,
                   help="parameter dialect: auto (from the vehicle's parameter names), ipd (native I-PD), "
                        "ardusub-4.6 / ardusub-4.7 (stock ArduSub ATC_/PSC_ gains; profile: auto)")
    p.add_argument("--model-function", choices=("bessel", "butterworth"), default=None,
                   help="closed-loop model function (profile default)")
    p.add_argument("--omega0", type=float, default=None, help="model function frequency [rad/s] (profile default)")
    p.add_argument("--structure", choices=("auto", "linear", "nonlinear", "affine"), default="auto",
                   help="model structure: auto = the paper's two-experiment rule")
    p.add_argument("--extra-delay-ms", type=float, default=0.0,
                   help="known loop latency beyond sampling, corrected for in the estimates [ms]")
    p.add_argument("--estimator", choices=("refined", "df"), default="refined",
                   help="estimates the design uses: refined = output-error fit of the recorded oscillation "
                   "(default), df = the paper's describing function (eqs. 3-6, delay-corrected)")
    p.add_argument("--telemetry-rate", type=float, default=None, metavar="HZ",
                   help="telemetry rate to ask for during the experiments (profile default)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(handler=lambda args: _run_tune(args, axis), needs_vehicle=True)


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

    if not args.connect:
        raise ConfigError("no vehicle given: pass --connect URL (e.g. --connect udpin:0.0.0.0:14550)")
    return MavlinkLink.connect(
        args.connect,
        timeout_s=args.connect_timeout,
        system_id=args.sysid,
        component_id=args.compid,
        source_system=args.source_system,
        baud=args.baud,
    )


def _run_tune(args: argparse.Namespace, axis: str) -> int:
    from selfosc_mav.config import load_profile
    from selfosc_mav.report import human_summary
    from selfosc_mav.tune import AnalyzedExperiment, TuneOptions, tune

    profile = load_profile(args.profile)
    if args.verify_step is not None and not args.verify_step > 0:
        raise ConfigError(f"--verify-step must be > 0, got {args.verify_step}")
    if args.omega0 is not None and not args.omega0 > 0:
        raise ConfigError(f"--omega0 must be > 0 rad/s, got {args.omega0}")
    if args.telemetry_rate is not None and not 0 < args.telemetry_rate <= 1000:
        raise ConfigError(f"--telemetry-rate must be in (0, 1000] Hz, got {args.telemetry_rate}")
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
            print(f"RC override released, no parameter written; records in {args.out}", file=sys.stderr)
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
        report.save(args.json)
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
    p.add_argument("--omega0", type=float, default=None, help="model function frequency [rad/s]")
    p.add_argument("--structure", choices=("auto", "linear", "nonlinear", "affine"), default="auto")
    p.add_argument("--extra-delay-ms", type=float, default=0.0, help="known loop latency beyond sampling [ms]")
    p.add_argument("--estimator", choices=("refined", "df"), default="refined",
                   help="estimates the design uses: refined (default) or df (describing function)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the JSON report here")
    p.set_defaults(handler=_run_analyze, needs_vehicle=False)


def _run_analyze(args: argparse.Namespace) -> int:
    from selfosc_mav.config import load_profile
    from selfosc_mav.errors import IdentificationError
    from selfosc_mav.report import human_summary
    from selfosc_mav.tune import TuneOptions, analyze_record, axis_profile, identify_and_design, planned_parameters

    profile = load_profile(args.profile)
    records = [RunRecord.load(path) for path in args.records]
    axes = {r.axis for r in records}
    if len(axes) != 1:
        raise ConfigError(f"records are of different axes {sorted(axes)}; analyze one axis at a time")
    axis = records[0].axis
    ax = axis_profile(profile, axis)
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
        report.save(args.json)
        print(f"JSON report: {args.json}")
    return EXIT_OK if design.stability.stable else EXIT_VERDICT


# -- restore ---------------------------------------------------------------------------------------------------


def _add_restore(sub: Any) -> None:
    p = sub.add_parser(
        "restore",
        help="write a backup parameter file back to the vehicle, verified",
        description="Put back the parameter values of a backup made by tune-yaw/-depth (or any NAME VALUE "
        "parameter file), each verified by reading it back.",
    )
    p.add_argument("backup", type=Path, metavar="BACKUP", help="parameter file (backup-*.parm)")
    p.set_defaults(handler=_run_restore, needs_vehicle=True)


def _run_restore(args: argparse.Namespace) -> int:
    from selfosc_mav.paramfile import read_params
    from selfosc_mav.writeback import restore_backup

    values = read_params(args.backup)
    if not values:
        raise ConfigError(f"backup {args.backup} has no parameters")
    with _vehicle(args) as link:
        stored = restore_backup(link, values)
    for name, value in stored.items():
        print(f"{name} = {value:.9g}")
    print(f"restored {len(stored)} parameters from {args.backup}, each read back equal")
    return EXIT_OK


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
        with sigterm_as_interrupt():
            return handler(args)
    except KeyboardInterrupt:
        print(f"\nselfosc-mav {args.command}: interrupted; RC override released, nothing more written",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except SelfOscError as exc:
        print(f"selfosc-mav {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_VERDICT


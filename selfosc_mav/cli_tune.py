"""The tune-yaw / tune-depth and analyze commands: a tune over MAVLink, or its identification and design
redone offline from saved records. Registered by :mod:`selfosc_mav.cli_vehicle`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from selfosc_mav.axes import AXES, Axis, AxisSpec, spec
from selfosc_mav.cli_common import (
    CONNECT_HELP,
    EXIT_KEPT,
    EXIT_OK,
    EXIT_UNCHANGED,
    EXIT_VERDICT,
    TUNE_EXIT_HELP,
    add_profile_after_command,
    require_connection,
    signing_key,
    vehicle,
)
from selfosc_mav.cli_options import (
    DEFAULT_VERIFY_STEP,
    AnalyzeOptions,
    TuneCommandOptions,
    check_verify_step,
    omega0_arg,
)
from selfosc_mav.enums import Verdict
from selfosc_mav.errors import ConfigError, ExperimentAbort, UnstableDesignError
from selfosc_mav.experiment.plan import Progress
from selfosc_mav.experiment.record import RunRecord


def add_tune_commands(sub: Any) -> None:
    """tune-yaw, tune-depth (one per axis) and analyze."""
    for axis_spec in AXES.values():
        _add_tune(sub, axis_spec)
    _add_analyze(sub)


# -- tune ------------------------------------------------------------------------------------------------------

_TUNE_EPILOG = """\
what happens: pre-checks (armed, MANUAL, telemetry rate) -> for each relay experiment of the profile:
settle, relay on the error through RC override until the limit cycle is steady -> identification (eqs. 3-6)
-> model choice (paper section 4) -> I-PD design (eqs. 10-14) -> stability check (eqs. 18-28) -> backup of
every parameter to be written -> write and read back -> optional closed-loop step (--verify).
Ctrl-C or SIGTERM at any time releases the RC override and writes nothing more; records are kept.
"""


#: What ``--verify-step`` must stay below, in the profile's words.
_VERIFY_STEP_LIMIT = {
    Axis.YAW: "below the profile's yaw.max_excursion_deg",
    Axis.HEAVE: "below heave.max_depth_m - heave.min_depth_m, and from the setpoint depth not beyond heave.max_depth_m",
}


def _add_tune(sub: Any, s: AxisSpec) -> None:
    axis, what = s.axis, s.quantity
    p = sub.add_parser(
        s.command,
        help=f"identify and tune the {what} hold over MAVLink",
        description=f"Run relay experiments on the {axis} channel, identify the model, design and write the "
        f"{what}-hold I-PD gains.",
        epilog=CONNECT_HELP + "\n\n" + _TUNE_EPILOG + "\n" + TUNE_EXIT_HELP,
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
    unit = s.ascii_unit
    default = f"{DEFAULT_VERIFY_STEP[axis]:g} {unit}{'' if s.wrapped else ' down'}"
    p.add_argument("--verify-step", type=float, default=None,
                   help=f"verification step [{unit}], > 0 and {_VERIFY_STEP_LIMIT[axis]} (default {default})")
    p.add_argument("--nise-threshold", type=float, default=0.05,
                   help="largest normalized integral-square error that passes --verify, in (0, 10] (0.05)")
    p.add_argument("--dialect", choices=("auto", "ipd", "ardusub-4.6", "ardusub-4.7"), default=None,
                   help="parameter dialect: auto (from the vehicle's parameter names), ipd (native I-PD), "
                        "ardusub-4.6 / ardusub-4.7 (stock ArduSub ATC_/PSC_ gains; profile: auto)")
    p.add_argument("--model-function", choices=("bessel", "butterworth"), default=None,
                   help="closed-loop model function (profile default)")
    p.add_argument("--omega0", type=omega0_arg, default=None,
                   help="model function frequency [rad/s], in (0, 100], or auto: the fastest the identified plant "
                        "supports (no saturation on the verification step, stability margin, loop delay; profile "
                        "default)")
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
    add_profile_after_command(p)
    p.set_defaults(handler=lambda args: _run_tune(args, axis), needs_vehicle=True, options_model=TuneCommandOptions)


class _ProgressPrinter:
    """One progress line on a terminal (rewritten in place), a line per phase/cycle elsewhere."""

    def __init__(self, axis: Axis, enabled: bool) -> None:
        self.axis = axis
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._last_key: tuple[int, str, int] | None = None
        self._last_draw = 0.0

    def __call__(self, p: Progress) -> None:
        if not self.enabled:
            return
        unit, scale = spec(self.axis).display_unit, spec(self.axis).display_per_si
        amp = f"X_m {p.amplitude * scale:.3g}{unit}" if p.amplitude is not None else "X_m —"
        per = f"T {p.period_s:.2f} s" if p.period_s is not None else "T —"
        line = (f"  exp {p.experiment} {p.phase:<6} t {p.elapsed_s:6.1f} s  cycles {p.cycles:2d}  {amp}  {per}  "
                f"time left {p.time_left_s:5.1f} s")
        key = (p.experiment, p.phase, p.cycles)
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


def _run_tune(args: argparse.Namespace, axis: Axis) -> int:
    from selfosc_mav.analysis import AnalyzedExperiment
    from selfosc_mav.config import load_profile
    from selfosc_mav.report import human_summary, save_report
    from selfosc_mav.tune import TuneOptions, tune

    require_connection(args)
    profile = load_profile(args.profile)
    # the step must fit the envelope: refused here, before connecting, rather than found out under water
    check_verify_step(axis, args.verify_step, args.verify, profile)
    signing_key(args)  # a bad key file is bad input: exit 2 before connecting
    s = spec(axis)
    step = s.from_display(args.verify_step) if args.verify_step is not None else None
    options = TuneOptions(
        axis=axis,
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
        unit, scale = s.display_unit, s.display_per_si
        print(f"experiment {number}: X_m {exp.cycle.amplitude * scale:.4g}{unit}, ω {exp.cycle.omega_rad_s:.4g} "
              f"rad/s, {exp.cycle.cycles_used} periods (record {exp.record_path})", flush=True)

    with vehicle(args) as link:
        print(f"connected to system {link.identity.system_id} via {args.connect}; profile {profile.name}; "
              f"{axis} tuning, outputs in {args.out}", flush=True)
        try:
            outcome = tune(link, profile, options, progress=printer, on_experiment=on_experiment)
        except UnstableDesignError as exc:  # a verdict, not a failure: nothing was written
            printer.end()
            print(f"selfosc-mav {s.command}: design rejected: {exc}", file=sys.stderr)
            return EXIT_UNCHANGED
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
    return _TUNE_EXIT[outcome.verdict]


#: The exit code of each verdict of a finished tune (README "Exit status").
_TUNE_EXIT = {Verdict.TUNED: EXIT_OK, Verdict.KEPT_SHORT: EXIT_KEPT, Verdict.UNCHANGED: EXIT_UNCHANGED}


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
    p.add_argument("--omega0", type=omega0_arg, default=None,
                   help="model function frequency [rad/s], in (0, 100], or auto")
    p.add_argument("--structure", choices=("auto", "linear", "nonlinear", "affine"), default="auto")
    p.add_argument("--extra-delay-ms", type=float, default=0.0,
                   help="known loop latency beyond sampling [ms], 0..2000")
    p.add_argument("--estimator", choices=("refined", "df"), default="refined",
                   help="estimates the design uses: refined (default) or df (describing function)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the JSON report here")
    add_profile_after_command(p)
    p.set_defaults(handler=_run_analyze, needs_vehicle=False, options_model=AnalyzeOptions)


def _run_analyze(args: argparse.Namespace) -> int:
    from selfosc_mav.config import load_profile
    from selfosc_mav.errors import IdentificationError
    from selfosc_mav.report import human_summary, save_report
    from selfosc_mav.tune import TuneOptions, analyze_experiment, identify_and_design, planned_parameters

    profile = load_profile(args.profile)
    records = [RunRecord.load(path) for path in args.records]
    axes = {r.axis for r in records}
    if len(axes) != 1:
        raise ConfigError(f"records are of different axes {sorted(axes)}; analyze one axis at a time")
    axis = Axis(records[0].axis)
    ax = profile.for_axis(axis)
    analyzed = []
    notes: list[str] = []
    for number, (record, path) in enumerate(zip(records, args.records, strict=True), start=1):
        if record.outcome == "running":  # a journal (*.record.jsonl) of a run that was killed
            print(f"{path}: the run did not finish (killed?); analyzing the {record.relay_samples} relay samples "
                  "it recorded", file=sys.stderr)
        try:
            analyzed.append(analyze_experiment(record, ax, path, args.extra_delay_ms / 1000.0,
                                               f"experiment {number} ({path.name})", notes))
        except IdentificationError as exc:
            raise IdentificationError(f"record {path}: {exc}") from exc
    options = TuneOptions(axis=axis, out_dir=Path("."), model_function=args.model_function,
                          omega0_rad_s=args.omega0, structure=args.structure, estimator=args.estimator)
    report, design, _ = identify_and_design(axis, profile, analyzed, options, dialect="ipd")
    report.params_planned = planned_parameters(axis, "ipd", design)
    report.notes.extend(notes)
    report.notes.append("offline analysis: nothing written")
    print(human_summary(report))
    if args.json is not None:
        save_report(report, args.json)
        print(f"JSON report: {args.json}")
    return EXIT_OK if design.stability.stable else EXIT_VERDICT

"""The tuning pipeline: experiments → identification → design → stability check → backup → write → verify.

Library code only: it logs and returns a :class:`selfosc_mav.report.TuneReport`; the CLI prints. Nothing is
written to the vehicle unless the design passed its stability check (or the user forced it), a backup of
every parameter to be touched is on disk, and each write is verified by reading it back. A failed write
puts back the values already changed, from the backup.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np

from selfosc_mav.config import AxisProfile, Dialect, HeaveProfile, ModelFunctionKind, VehicleProfile
from selfosc_mav.design.dialects import ipd_parameters
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import ModelFunction, model_function
from selfosc_mav.errors import ConfigError, LinkError, ParameterError, UnstableDesignError
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import (
    Envelope,
    ExperimentPlan,
    ProgressCallback,
    RelayExperiment,
    wrap_angle,
)
from selfosc_mav.files import write_new
from selfosc_mav.ident.estimators import Estimates, estimate_parameters
from selfosc_mav.ident.limit_cycle import LimitCycle, analyze_limit_cycle
from selfosc_mav.ident.model_select import choose_model, choose_primary
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import MODE_ALT_HOLD, Axis, VehicleLink
from selfosc_mav.paramfile import format_params, read_params
from selfosc_mav.report import (
    ExperimentSummary,
    ModelParameters,
    TuneReport,
    VerificationSummary,
    plot_report,
)

log = logging.getLogger(__name__)

Structure = Literal["auto", "linear", "nonlinear", "affine"]


@dataclass(frozen=True)
class TuneOptions:
    """What the user chose on the command line (None = the vehicle profile's default)."""

    axis: Axis
    out_dir: Path
    dry_run: bool = False
    force: bool = False
    verify: bool = False
    revert_on_fail: bool = False
    arm: bool = False
    dialect: Dialect | None = None
    model_function: ModelFunctionKind | None = None
    omega0_rad_s: float | None = None
    structure: Structure = "auto"
    extra_delay_s: float = 0.0
    """Loop latency known beyond the sampling delay, added to the delay correction of the estimates."""
    verify_step: float | None = None
    """Heading [rad] or depth [m] step for --verify; None = a default for the axis."""
    nise_threshold: float = 0.05
    verify_duration_s: float | None = None


@dataclass
class AnalyzedExperiment:
    record: RunRecord
    record_path: Path | None
    cycle: LimitCycle
    estimates: Estimates
    delay_s: float


@dataclass
class TuneOutcome:
    """The report and where its files went."""

    report: TuneReport
    report_path: Path
    plot_path: Path | None = None
    records: list[Path] = field(default_factory=list)


def axis_profile(profile: VehicleProfile, axis: Axis) -> AxisProfile:
    return profile.yaw if axis == "yaw" else profile.heave


# -- experiments -------------------------------------------------------------------------------------------


def experiment_plans(profile: VehicleProfile, axis: Axis, arm: bool) -> list[ExperimentPlan]:
    """One :class:`ExperimentPlan` per relay experiment of the profile, in SI units."""
    ax = axis_profile(profile, axis)
    if isinstance(ax, HeaveProfile):
        envelope = Envelope(min_depth_m=ax.min_depth_m, max_depth_m=ax.max_depth_m)
        setpoint = -ax.setpoint_depth_m if ax.setpoint_depth_m is not None else None
    else:
        envelope = Envelope(max_excursion_rad=profile.yaw.max_excursion_rad)
        setpoint = None
    plans = []
    for spec in ax.experiments:
        relay = RelaySettings(hysteresis=ax.hysteresis_si(spec), amplitude=ax.relay_amplitude(spec))
        plans.append(
            ExperimentPlan(
                axis=axis,
                channel=ax.channel,
                relay=relay,
                setpoint=setpoint,
                settle_s=ax.settle_s,
                max_duration_s=ax.max_duration_s,
                min_cycles=ax.min_cycles,
                discard_cycles=ax.discard_cycles,
                steady_tol=ax.steady_tol,
                envelope=envelope,
                telemetry_rate_hz=profile.link.telemetry_rate_hz,
                min_rate_fraction=profile.link.min_rate_fraction,
                link_timeout_s=profile.link.link_timeout_s,
                arm_if_disarmed=arm,
            )
        )
    return plans


def loop_delay_s(record: RunRecord, extra_delay_s: float = 0.0) -> float:
    """Effective relay delay: half a sample interval (a crossing is seen at the next sample) plus latency.

    A delay τ rotates the relay's describing function by ωτ (issue 4), so it enters the estimates.
    """
    return 0.5 * record.mean_sample_interval_s() + extra_delay_s


def analyze_record(record: RunRecord, profile_axis: AxisProfile, record_path: Path | None = None,
                   extra_delay_s: float = 0.0, cycle: LimitCycle | None = None) -> AnalyzedExperiment:
    """Limit cycle and estimates of eqs. (3)–(6) from one record (IdentificationError if none)."""
    relay = RelaySettings(hysteresis=record.hysteresis, amplitude=record.relay_amplitude, offset=record.relay_offset)
    if cycle is None:
        i0 = record.relay_start_index
        cycle = analyze_limit_cycle(
            record.time_s[i0:], record.error[i0:], record.command[i0:], settings=relay,
            discard_cycles=profile_axis.discard_cycles, min_cycles=profile_axis.min_cycles,
            steady_tol=profile_axis.steady_tol,
        )
    delay = loop_delay_s(record, extra_delay_s)
    estimates = estimate_parameters(cycle, relay, delay_s=delay)
    return AnalyzedExperiment(record, record_path, cycle, estimates, delay)


# -- identification and design (pure) ----------------------------------------------------------------------


def _params(est: Estimates) -> ModelParameters:
    return ModelParameters(alpha=est.alpha, k_lin=est.k_lin, k_quad=est.k_quad, delta=est.delta)


def _summary(exp: AnalyzedExperiment) -> ExperimentSummary:
    c, est = exp.cycle, exp.estimates
    std = ModelParameters(alpha=est.alpha_std, k_lin=est.k_lin_std, k_quad=est.k_quad_std, delta=est.delta_std)
    return ExperimentSummary(
        record=str(exp.record_path) if exp.record_path else None,
        hysteresis=exp.record.hysteresis,
        relay_amplitude=exp.record.relay_amplitude,
        amplitude=c.amplitude,
        frequency_rad_s=c.omega_rad_s,
        t_high_s=c.t_high_s,
        t_low_s=c.t_low_s,
        periods_used=c.cycles_used,
        steady=c.steady,
        duration_s=exp.record.relay_duration_s(),
        telemetry_rate_hz=exp.record.telemetry_rate_hz,
        delay_s=exp.delay_s,
        estimates=_params(est),
        estimates_std=std,
    )


def identify_and_design(
    axis: Axis,
    profile: VehicleProfile,
    experiments: list[AnalyzedExperiment],
    options: TuneOptions,
    dialect: str,
) -> tuple[TuneReport, IPDDesign, ModelFunction]:
    """Model choice (paper §4), I-PD design (eqs. 10–14) and its stability check (eqs. 18–28)."""
    ax = axis_profile(profile, axis)
    if not experiments:
        raise ConfigError("no experiments to identify from")
    primary_index = choose_primary(
        [(e.cycle.amplitude, e.record.hysteresis) for e in experiments]
    ) if len(experiments) > 1 else 0
    primary = experiments[primary_index]
    notes: list[str] = []
    choice_info: dict[str, object] = {}
    if len(experiments) > 1:
        secondary = experiments[1 if primary_index == 0 else 0]
        choice = choose_model(primary.estimates, secondary.estimates)
        choice_info = choice.to_json_dict()
        structure: Literal["linear", "nonlinear", "affine"] = choice.structure
    else:
        choice = None
        structure = "linear"
        notes.append("one experiment only: linear model assumed (paper §4: the second experiment decides)")
    if options.structure != "auto":
        structure = options.structure
        notes.append(f"model structure set to {structure} by the user")
    est = primary.estimates
    if structure == "affine":
        if choice is None or choice.affine is None:
            raise ConfigError("the affine model (15) needs two experiments")
        identified = ModelParameters(alpha=choice.affine.alpha, k_lin=choice.affine.k_lin,
                                     k_quad=choice.affine.k_quad, delta=est.delta)
    else:
        identified = _params(est)
    kind = options.model_function or ax.model_function
    omega0 = options.omega0_rad_s or ax.omega0_rad_s
    mf = model_function(kind, omega0)
    design = design_ipd(
        alpha=identified.alpha,
        k_lin=identified.k_lin,
        k_quad=identified.k_quad,
        delta=identified.delta,
        structure=structure,
        model_fn=mf,
    )
    report = TuneReport(
        axis=axis,
        vehicle=profile.name,
        started_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        experiments=[_summary(e) for e in experiments],
        primary_experiment=primary_index,
        model=structure,
        model_choice=choice_info,
        identified=identified,
        design=design.to_json_dict(),
        dialect=dialect,
        notes=notes,
    )
    if ax.full_scale is not None:
        fs = ax.full_scale
        report.full_scale = fs
        report.identified_physical = ModelParameters(
            alpha=identified.alpha * fs, k_lin=identified.k_lin * fs, k_quad=identified.k_quad * fs,
            delta=identified.delta * fs,
        )
        report.design_physical = {
            k: float(v) * fs for k, v in report.design.items() if k in ("KI", "KP", "KD", "KD_star", "k_nl")
        }
    return report, design, mf


# -- the vehicle side ----------------------------------------------------------------------------------------


def resolve_dialect(link: VehicleLink, requested: Dialect) -> str:
    """``auto`` picks ``ipd`` when the vehicle has IPD_* parameters."""
    if requested != "auto":
        if requested != "ipd":
            raise ConfigError(f"dialect {requested!r} is not supported yet; use 'ipd'")
        return requested
    try:
        link.read_param("IPD_YAW_KI")
        return "ipd"
    except ParameterError:
        raise ConfigError(
            "the vehicle has no IPD_* parameters (a stock ArduSub?); writing ArduSub's own ATC_/PSC_ gains "
            "is not supported yet — run with --dry-run to get the design"
        ) from None


def planned_parameters(axis: Axis, dialect: str, design: IPDDesign) -> dict[str, float]:
    if dialect != "ipd":
        raise ConfigError(f"dialect {dialect!r} is not supported yet; use 'ipd'")
    return ipd_parameters(axis, design)


def backup_parameters(link: VehicleLink, names: list[str], out_dir: Path, vehicle: str, axis: Axis) -> Path:
    """Read every parameter about to be written and save them to a new file (never overwritten)."""
    values = {name: link.read_param(name) for name in names}
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    text = format_params(values, header=f"selfosc-mav backup of {vehicle} {axis} parameters, {stamp}\n"
                                        f"restore with: selfosc-mav restore <this file>")
    return write_new(out_dir / f"backup-{vehicle}-{axis}-{stamp}.parm", text)


def write_verified(link: VehicleLink, params: Mapping[str, float], backup: Mapping[str, float]) -> dict[str, float]:
    """Write each parameter with read-back verification; on any failure put back what was changed.

    The parameter whose write failed is put back too: a PARAM_SET whose echo was lost may still have been
    applied. Returns the values the vehicle stored. Raises ParameterError (after the rollback) naming the
    parameter; an interruption (Ctrl-C, SIGTERM) rolls back the same way and is re-raised.
    """
    written: dict[str, float] = {}
    attempted: list[str] = []
    try:
        for name, value in params.items():
            attempted.append(name)
            written[name] = link.write_param(name, value)
    except BaseException as exc:
        restored, failed = [], []
        for name in attempted:
            try:
                link.write_param(name, backup[name])
                restored.append(name)
            except (ParameterError, LinkError) as again:
                failed.append(f"{name} ({again})")
        detail = f"restored {', '.join(restored) or 'nothing'} from the backup"
        if failed:
            detail += f"; COULD NOT restore {', '.join(failed)} — use selfosc-mav restore"
        if isinstance(exc, ParameterError | LinkError):
            raise ParameterError(f"{exc}; {detail}") from exc
        log.error("interrupted while writing parameters: %s", detail)
        raise
    return written


def read_back(link: VehicleLink, params: Mapping[str, float]) -> tuple[dict[str, float], bool]:
    """Read every parameter again and compare within float32 precision."""
    values = {name: link.read_param(name) for name in params}
    same = all(np.float32(values[n]) == np.float32(v) for n, v in params.items())
    return values, same


def restore_backup(link: VehicleLink, backup: Mapping[str, float]) -> dict[str, float]:
    """Write a backup's values back, verified (ParameterError names what could not be restored)."""
    stored: dict[str, float] = {}
    failed: list[str] = []
    for name, value in backup.items():
        try:
            stored[name] = link.write_param(name, value)
        except ParameterError as exc:
            failed.append(f"{name}: {exc}")
    if failed:
        raise ParameterError("could not restore " + "; ".join(failed))
    return stored


# -- closed-loop verification --------------------------------------------------------------------------------


def default_step(axis: Axis) -> float:
    return math.radians(30.0) if axis == "yaw" else 1.0


def verify_step_response(
    link: VehicleLink,
    axis: Axis,
    mf: ModelFunction,
    step: float,
    duration_s: float,
    threshold: float,
    settle_s: float = 2.0,
    timeout_s: float = 3.0,
) -> VerificationSummary:
    """Step the hold mode's target and compare the normalized response with the model function's.

    Heading steps are positive (to starboard); depth steps go down by ``step`` metres (height −step).
    """
    before = link.status().custom_mode
    link.set_mode(MODE_ALT_HOLD)
    try:
        link.flush_samples(axis)
        first = link.next_sample(axis, timeout_s)
        sample = first
        while sample.time_s - first.time_s < settle_s:
            sample = link.next_sample(axis, timeout_s)
        x0 = sample.value
        signed_step = step if axis == "yaw" else -step
        if axis == "yaw":
            link.set_heading_target(wrap_angle(x0 + signed_step))
        else:
            link.set_depth_target(-(x0 + signed_step))
        t0 = sample.time_s
        times, response = [], []
        while sample.time_s - t0 < duration_s:
            sample = link.next_sample(axis, timeout_s)
            moved = wrap_angle(sample.value - x0) if axis == "yaw" else sample.value - x0
            times.append(sample.time_s - t0)
            response.append(moved / signed_step)
            if axis == "yaw" and len(times) % 50 == 0:  # ArduSub honours SET_ATTITUDE_TARGET for 5 s only
                link.set_heading_target(wrap_angle(x0 + signed_step))
    finally:
        try:
            link.set_mode(before)
        except LinkError as exc:
            log.warning("could not restore mode %d after verification: %s", before, exc)
    t = np.asarray(times)
    y = np.asarray(response)
    ym = np.asarray(mf.step_response(t))
    nise = float(np.trapezoid((y - ym) ** 2, t) / np.trapezoid((1.0 - ym) ** 2, t))
    return VerificationSummary(
        step=step, nise=nise, passed=nise <= threshold, threshold=threshold, duration_s=duration_s,
        time_s=t.tolist(), response=y.tolist(), model_response=ym.tolist(),
    )


# -- the whole job -------------------------------------------------------------------------------------------


def tune(
    link: VehicleLink,
    profile: VehicleProfile,
    options: TuneOptions,
    progress: ProgressCallback | None = None,
    on_experiment: Callable[[int, AnalyzedExperiment], None] | None = None,
) -> TuneOutcome:
    """Run the experiments on ``options.axis`` and tune it. Every file goes to ``options.out_dir``."""
    axis = options.axis
    ax = axis_profile(profile, axis)
    out = options.out_dir
    out.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    dialect = resolve_dialect(link, options.dialect or profile.dialect) if not options.dry_run else (
        options.dialect if options.dialect not in (None, "auto") else "ipd")
    analyzed: list[AnalyzedExperiment] = []
    record_paths: list[Path] = []
    for number, plan in enumerate(experiment_plans(profile, axis, options.arm), start=1):
        record_path = out / f"{axis}-{stamp}-exp{number}.record.json"
        record_paths.append(record_path)
        log.info("experiment %d: x_a %.4g, C %.3g", number, plan.relay.hysteresis, plan.relay.amplitude)
        result = RelayExperiment(link, plan, record_path, progress).run()
        exp = analyze_record(result.record, ax, record_path, options.extra_delay_s, cycle=result.limit_cycle)
        analyzed.append(exp)
        if on_experiment is not None:
            on_experiment(number, exp)
    report, design, mf = identify_and_design(axis, profile, analyzed, options, dialect)
    report_path = out / f"{axis}-{stamp}.report.json"
    outcome = TuneOutcome(report=report, report_path=report_path, records=record_paths)
    planned = planned_parameters(axis, dialect, design)
    report.params_planned = planned
    tuned_file = out / f"{axis}-{stamp}.tuned.parm"
    tuned_file.write_text(format_params(planned, header=f"selfosc-mav {axis} gains for {profile.name} ({dialect})"))
    report.tuned_params_file = str(tuned_file)
    try:
        if not design.stability.stable and not options.force:
            report.notes.append("design rejected by the stability check: nothing written (use --force to override)")
            raise UnstableDesignError(
                f"the {axis} design fails stability condition ({design.stability.condition}): "
                f"{design.stability.statement}; nothing was written"
            )
        if options.dry_run:
            report.notes.append("dry run: nothing written")
            return outcome
        backup_path = backup_parameters(link, list(planned), out, profile.name, axis)
        report.backup = str(backup_path)
        backup = read_params(backup_path)
        report.params_written = write_verified(link, planned, backup)
        report.written = True
        report.readback, report.verified = read_back(link, planned)
        if not report.verified:
            restore_backup(link, backup)
            raise ParameterError(f"read-back differs from what was written ({report.readback}); backup restored")
        if options.verify:
            step = options.verify_step or default_step(axis)
            duration = options.verify_duration_s or 12.0 / mf.omega0_rad_s
            report.verification = verify_step_response(link, axis, mf, step, duration, options.nise_threshold)
            if not report.verification.passed and options.revert_on_fail:
                restore_backup(link, backup)
                report.verification.reverted = True
                report.notes.append("verification failed: the backup was restored")
        return outcome
    finally:
        report.save(report_path)
        records = []
        for path in record_paths:
            if path.exists():
                records.append(RunRecord.load(path))
        outcome.plot_path = plot_report(report, records, out / f"{axis}-{stamp}.png")


"""The tuning pipeline: experiments → identification → design → stability check → backup → write → verify.

Library code only: it logs and returns a :class:`selfosc_mav.report.TuneReport`; the CLI prints. Nothing is
written to the vehicle unless the design passed its stability check (or the user forced it), a backup of
every parameter to be touched is on disk, and each write is verified by reading it back. A failed write
puts back the values already changed, from the backup (:mod:`selfosc_mav.writeback`); the closed-loop check
is :mod:`selfosc_mav.verify`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np

from selfosc_mav.backup import backup_parameters, read_backup
from selfosc_mav.config import AxisProfile, Dialect, HeaveProfile, ModelFunctionKind, VehicleProfile
from selfosc_mav.design.ardusub import ArduSubMapping
from selfosc_mav.design.dialects import DIALECT_PROBES, dialect_parameters
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import ModelFunction, model_function
from selfosc_mav.errors import (
    ConfigError,
    ExperimentAbort,
    IdentificationError,
    LinkError,
    ParameterError,
    ParameterMissingError,
    ParameterTimeoutError,
    UnstableDesignError,
)
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import (
    Envelope,
    ExperimentPlan,
    ProgressCallback,
    RelayExperiment,
)
from selfosc_mav.files import write_atomic
from selfosc_mav.ident.echo_delay import EchoDelay, echo_delay, switch_times
from selfosc_mav.ident.estimators import Estimates, estimate_parameters
from selfosc_mav.ident.input_gain import InputGain, input_gain
from selfosc_mav.ident.limit_cycle import LimitCycle, analyze_limit_cycle
from selfosc_mav.ident.model_select import ModelChoice, choose_model, choose_primary
from selfosc_mav.ident.refine import RecordSegment, RefinedFit, refine, refine_structures
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import Axis, VehicleLink, command_to_pwm
from selfosc_mav.link.params import param_presence
from selfosc_mav.paramfile import format_params
from selfosc_mav.report import ExperimentSummary, ModelParameters, TuneReport, VerificationSummary, plot_report
from selfosc_mav.verify import (
    StepGuard,
    VerificationAbort,
    check_step_fits,
    default_step,
    step_guard,
    verify_step_response,
)
from selfosc_mav.writeback import (
    READ_DEADLINE_S,
    RESTORE_DEADLINE_S,
    RestoreIncompleteError,
    read_back,
    restore_backup,
    write_verified,
)

log = logging.getLogger(__name__)

Structure = Literal["auto", "linear", "nonlinear", "affine"]

REFINED_ALPHA_SANITY = 0.3  # gross-error guard: refined α this far from the describing function is not trusted
Estimator = Literal["refined", "df"]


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
    estimator: Estimator = "refined"
    """Which estimates the design uses: the output-error refinement (default) or the describing function."""
    telemetry_rate_hz: float | None = None
    """Telemetry rate to ask for during the experiments; None = the vehicle profile's."""
    dialect_timeout_s: float = 30.0
    """How long ``--dialect auto`` may take to decide one probe parameter [s]."""
    read_deadline_s: float = READ_DEADLINE_S
    """How long the backup read and the read-back keep asking for one parameter before "no answer" [s]."""
    restore_deadline_s: float = RESTORE_DEADLINE_S
    """How long a rollback keeps re-sending the parameters not yet confirmed [s]."""


@dataclass
class AnalyzedExperiment:
    record: RunRecord
    record_path: Path | None
    cycle: LimitCycle
    estimates: Estimates
    """Describing-function estimates with the delay correction (``delay_s``)."""
    delay_s: float
    estimates_paper: Estimates | None = None
    """Describing-function estimates without any delay correction (the paper's eqs. 3–6)."""
    refined: dict[str, RefinedFit] = field(default_factory=dict)
    delay_sampling_s: float = 0.0
    delay_transport_s: float = 0.0
    delay_transport_std_s: float | None = None
    delay_source: Literal["fitted", "given", "none", "echo"] = "none"
    stop_reason: str | None = None
    echo: EchoDelay | None = None
    """Command-path delay from the override echo in RC_CHANNELS (when the vehicle reported it)."""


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


def experiment_plans(profile: VehicleProfile, axis: Axis, arm: bool,
                     telemetry_rate_hz: float | None = None) -> list[ExperimentPlan]:
    """One :class:`ExperimentPlan` per relay experiment of the profile, in SI units.

    ``telemetry_rate_hz`` overrides the profile's requested telemetry rate.
    """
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
                evidence_min_cycles=ax.evidence_min_cycles,
                evidence_rel_std=ax.evidence_rel_std,
                max_cycles=ax.max_cycles,
                envelope=envelope,
                telemetry_rate_hz=telemetry_rate_hz or profile.link.telemetry_rate_hz,
                min_rate_fraction=profile.link.min_rate_fraction,
                link_timeout_s=profile.link.link_timeout_s,
                echo_rate_hz=profile.link.echo_rate_hz,
                arm_if_disarmed=arm,
            )
        )
    return plans


def loop_delay_s(record: RunRecord, extra_delay_s: float = 0.0) -> float:
    """Effective relay delay: half a sample interval (a crossing is seen at the next sample) plus latency.

    A delay τ rotates the relay's describing function by ωτ (issue 4), so it enters the estimates.
    """
    return 0.5 * record.mean_sample_interval_s() + extra_delay_s


def record_segment(record: RunRecord) -> RecordSegment:
    """The record as the refinement sees it: x = −error (heading wrap-around gone), fitted from relay start."""
    return RecordSegment(
        time_s=record.time_s, position=[-e for e in record.error], command=record.command,
        fit_start=record.relay_start_index,
    )  # fmt: skip


def analyze_record(record: RunRecord, profile_axis: AxisProfile, record_path: Path | None = None,
                   extra_delay_s: float = 0.0, cycle: LimitCycle | None = None,
                   refine_fit: bool = True) -> AnalyzedExperiment:
    """Limit cycle, describing-function estimates of eqs. (3)–(6) and their output-error refinement.

    The loop delay folded into the describing-function estimates is the sampling delay measured in the
    record (mean lag of the relay switch behind the interpolated threshold crossing; half a sample interval
    when the record shows none) plus the transport delay: ``extra_delay_s`` when the user gives it, else the
    delay τ fitted by the refinement (issue 4: a delay τ rotates the describing function by ωτ), plus the
    phase-equivalent delay atan(ωT_a)/ω of an actuator lag T_a the refinement kept (in ``delay_s``, not in
    ``delay_transport_s``).
    IdentificationError if the record holds no usable limit cycle.
    """
    relay = RelaySettings(hysteresis=record.hysteresis, amplitude=record.relay_amplitude, offset=record.relay_offset)
    if cycle is None:
        i0 = record.relay_start_index
        # an experiment stopped by evidence may hold fewer cycles than the steady-state test asks for
        evidence = profile_axis.evidence_min_cycles
        cycle = analyze_limit_cycle(
            record.time_s[i0:], record.error[i0:], record.command[i0:], settings=relay,
            discard_cycles=profile_axis.discard_cycles,
            min_cycles=min(profile_axis.min_cycles, evidence) if evidence else profile_axis.min_cycles,
            steady_tol=profile_axis.steady_tol,
        )
    sampling = cycle.switch_lag_s if cycle.switch_lag_s > 0.0 else 0.5 * record.mean_sample_interval_s()
    echo = record_echo_delay(record)
    # The echo's lower bound is delay the loop certainly has; it tells the lag fit what not to call a lag.
    known = extra_delay_s if extra_delay_s > 0.0 else (max(echo.lower_s, 0.0) if echo is not None else 0.0)
    paper = estimate_parameters(cycle, relay)
    first = estimate_parameters(cycle, relay, delay_s=sampling + extra_delay_s)
    fits: dict[str, RefinedFit] = {}
    if refine_fit:
        try:
            by_structure = refine_structures(
                record_segment(record), alpha=first.alpha, k_lin=first.k_lin, k_quad=first.k_quad,
                delta=first.delta, delay_s=known,
            )  # fmt: skip
            fits = {str(name): fit for name, fit in by_structure.items()}
        except IdentificationError as exc:
            log.warning("output-error refinement failed: %s", exc)
    source: Literal["fitted", "given", "none", "echo"] = "none"
    transport, transport_std = extra_delay_s, None
    lag_phase_s = 0.0
    if extra_delay_s > 0.0:
        source = "given"
    elif echo is not None:  # used if no fit gives the whole loop's delay
        transport, transport_std, source = max(echo.delay_s, 0.0), echo.std_s, "echo"
    if fits:
        best = fits.get("affine") or min(fits.values(), key=lambda f: f.rms_residual)
        transport_std = best.std["delay_s"]
        if source in ("none", "echo"):
            transport, source = max(best.delay_s, 0.0), "fitted"
        if best.lag_s > 0.0 and cycle.omega_rad_s > 0.0:
            # a fitted actuator lag T_a enters the describing function through its phase atan(ωT_a)
            lag_phase_s = math.atan(cycle.omega_rad_s * best.lag_s) / cycle.omega_rad_s
    delay = sampling + transport + lag_phase_s
    estimates = estimate_parameters(cycle, relay, delay_s=delay)
    return AnalyzedExperiment(
        record, record_path, cycle, estimates, delay, estimates_paper=paper, refined=fits,
        delay_sampling_s=sampling, delay_transport_s=transport, delay_transport_std_s=transport_std,
        delay_source=source, echo=echo,
    )  # fmt: skip


def record_echo_delay(record: RunRecord) -> EchoDelay | None:
    """The command-path delay of a record's relay phase from its override echo (None without one)."""
    if record.echo_channel is None or not record.echo_time_s:
        return None
    pwm = [command_to_pwm(u) for u in record.command]
    return echo_delay(switch_times(record.time_s, pwm, record.relay_start_index), record.echo_time_s,
                      record.echo_pwm_us)


# -- identification and design (pure) ----------------------------------------------------------------------


def _params(est: Estimates) -> ModelParameters:
    return ModelParameters(alpha=est.alpha, k_lin=est.k_lin, k_quad=est.k_quad, delta=est.delta)


def _periods_elapsed(exp: AnalyzedExperiment) -> float | None:
    """Periods from the first relay switch to the last sample of the record."""
    if not exp.cycle.switch_times_s or exp.cycle.period_s <= 0.0:
        return None
    return (exp.record.time_s[-1] - exp.cycle.switch_times_s[0]) / exp.cycle.period_s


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
        delay_sampling_s=exp.delay_sampling_s,
        delay_transport_s=exp.delay_transport_s,
        delay_transport_std_s=exp.delay_transport_std_s,
        delay_source=exp.delay_source,
        delay_echo=exp.echo.to_json_dict() if exp.echo is not None else None,
        estimates_paper=_params(exp.estimates_paper) if exp.estimates_paper is not None else None,
        refined={name: fit.to_json_dict() for name, fit in exp.refined.items()} or None,
        periods_elapsed=_periods_elapsed(exp),
        stop_reason=exp.stop_reason,
    )


def _scaled(p: ModelParameters, full_scale: float) -> ModelParameters:
    """Normalized-command parameters in physical units (N·m or N per unit of x)."""
    return ModelParameters(alpha=p.alpha * full_scale, k_lin=p.k_lin * full_scale, k_quad=p.k_quad * full_scale,
                           delta=p.delta * full_scale)


def _refined_for(structure: str, primary: AnalyzedExperiment,
                 experiments: list[AnalyzedExperiment]) -> RefinedFit | None:
    """The refined fit of ``structure``: the primary experiment's, or a joint fit of all for the affine model."""
    if structure != "affine" or len(experiments) < 2:
        return primary.refined.get(structure)
    start = primary.refined.get("affine")
    if start is None:
        return None
    try:
        return refine(
            [record_segment(e.record) for e in experiments], structure="affine", alpha=start.alpha,
            k_lin=start.k_lin, k_quad=start.k_quad, delta=start.delta, delay_s=start.delay_s, staged=False,
            lag_s=start.lag_s, known_delay_s=primary.delay_transport_s if primary.delay_source == "given" else 0.0,
        )  # fmt: skip
    except IdentificationError as exc:
        log.warning("joint affine refinement failed (%s); using the primary experiment's", exc)
        return start


#: The affine model (15) is preferred by the refined evidence only if each drag term carries at least this
#: fraction of the drag at the oscillation's velocity amplitude (and is determined to better than 3 σ).
STRUCTURE_EVIDENCE_SHARE = 0.05


def _refined_evidence(experiments: list[AnalyzedExperiment], primary_index: int,
                      joint_affine: RefinedFit | None = None) -> dict[str, object]:
    """RMS residuals of the three refined structures per experiment, and the structure they point to.

    Of the single-drag structures (1) and (2) the one with the smaller residual over all experiments; the
    affine model (15) instead if both of its drag terms are positive, matter (STRUCTURE_EVIDENCE_SHARE of the
    drag at ẋ = X_m ω of the primary experiment) and are significant (relative std below 1/3).

    The affine terms are judged from ``joint_affine``, the fit of all experiments together, when given: one
    limit cycle has a single velocity amplitude, along which k_x ẋ and k_xx |ẋ|ẋ are nearly collinear, so
    under noise a single experiment's affine fit tends to put all the drag into one term (a 0.3% linear
    share on a BlueROV2 heave run whose truth has 29%); two amplitudes separate them (paper §4).
    """
    if not all(e.refined for e in experiments):
        return {}
    names = [n for n in ("linear", "nonlinear", "affine") if all(n in e.refined for e in experiments)]
    singles = [n for n in names if n != "affine"]
    if not singles:
        return {}
    rms = {n: [e.refined[n].rms_residual for e in experiments] for n in names}
    total = {n: float(np.sqrt(np.mean(np.square(v)))) for n, v in rms.items()}
    suggested = min(singles, key=lambda n: total[n])
    shares: dict[str, float] = {}
    primary = experiments[primary_index]
    fit = joint_affine if joint_affine is not None else primary.refined.get("affine")
    if fit is not None:
        speed = primary.cycle.amplitude * primary.cycle.omega_rad_s
        lin, quad = fit.k_lin * speed, fit.k_quad * speed * speed
        if lin > 0.0 and quad > 0.0:
            shares = {"k_lin": lin / (lin + quad), "k_quad": quad / (lin + quad)}
            # both terms matter and both are well determined (more than 3 standard deviations from 0)
            if (min(shares.values()) >= STRUCTURE_EVIDENCE_SHARE
                    and max(fit.relative_std("k_lin"), fit.relative_std("k_quad")) < 1.0 / 3.0):
                suggested = "affine"
    return {"rms_residual": rms, "rms_total": total, "affine_drag_shares": shares, "suggested": suggested,
            "primary": primary_index, "affine_judged_on": "joint" if joint_affine is not None else "primary"}


def _input_gain(experiments: list[AnalyzedExperiment]) -> InputGain | None:
    """Command dependence of the thrust gain from the experiments' α̃ at their relay amplitudes.

    The per-experiment affine refinement is the α least biased by the drag structure (and by a thruster
    lag, which the describing function reads as inertia); the describing function's α where it is missing.
    """
    if len(experiments) < 2:
        return None
    if all("affine" in e.refined for e in experiments):
        alphas = [e.refined["affine"].alpha for e in experiments]
    else:
        alphas = [e.estimates.alpha for e in experiments]
    return input_gain([e.record.relay_amplitude for e in experiments], alphas)


@dataclass
class _Identified:
    identified_df: ModelParameters
    estimator: Literal["refined", "df"]
    identified: ModelParameters
    identified_refined: ModelParameters | None
    identified_refined_std: ModelParameters | None
    notes: list[str]


def _pick_identified(structure: str, primary: AnalyzedExperiment, experiments: list[AnalyzedExperiment],
                     choice: ModelChoice | None, joint_affine: RefinedFit | None,
                     options: TuneOptions) -> _Identified:
    """The describing-function and refined parameters of ``structure`` and which of them the design uses."""
    notes: list[str] = []
    est = primary.estimates
    if structure == "affine":
        if choice is None or choice.affine is None:
            raise ConfigError("the affine model (15) needs two experiments")
        identified_df = ModelParameters(alpha=choice.affine.alpha, k_lin=choice.affine.k_lin,
                                        k_quad=choice.affine.k_quad, delta=est.delta)
    else:
        identified_df = _params(est)
    refined_fit = joint_affine if structure == "affine" and joint_affine is not None \
        else _refined_for(structure, primary, experiments)
    estimator = options.estimator
    if estimator == "refined" and refined_fit is None:
        notes.append("output-error refinement unavailable: the describing-function estimates are used")
        estimator = "df"
    elif (estimator == "refined" and refined_fit is not None and identified_df.alpha > 0
          and abs(refined_fit.alpha / identified_df.alpha - 1.0) > REFINED_ALPHA_SANITY):
        # The describing function's own α error is about 10% (paper §3.3, |p_α| < 0.1); a refined α further
        # than this from it means the fit went wrong (noise, a spurious lag), not that it is better.
        notes.append(f"the refined α {refined_fit.alpha:.4g} is {refined_fit.alpha / identified_df.alpha - 1:+.0%} "
                     f"from the describing function's {identified_df.alpha:.4g}: not trusted, the describing-"
                     "function estimates are used")
        estimator = "df"
    identified_refined = None
    identified_refined_std = None
    if refined_fit is not None:
        identified_refined = ModelParameters(alpha=refined_fit.alpha, k_lin=refined_fit.k_lin,
                                             k_quad=refined_fit.k_quad, delta=refined_fit.delta)
        identified_refined_std = ModelParameters(
            alpha=refined_fit.std["alpha"], k_lin=refined_fit.std["k_lin"], k_quad=refined_fit.std["k_quad"],
            delta=refined_fit.std["delta"],
        )  # fmt: skip
    identified = identified_refined if estimator == "refined" and identified_refined is not None else identified_df
    if identified.k_lin < 0.0 or identified.k_quad < 0.0:
        notes.append("a negative drag estimate was set to 0 for the design")
        identified = identified.model_copy(update={"k_lin": max(identified.k_lin, 0.0),
                                                   "k_quad": max(identified.k_quad, 0.0)})
    return _Identified(identified_df, estimator, identified, identified_refined, identified_refined_std, notes)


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
    paper_structure = structure
    joint_affine = _refined_for("affine", primary, experiments) if len(experiments) > 1 else None
    evidence = _refined_evidence(experiments, primary_index, joint_affine)
    if evidence:
        choice_info = {**choice_info, "refined_evidence": evidence, "paper_choice": paper_structure}
    suggested = evidence.get("suggested") if evidence else None
    if options.structure != "auto":
        structure = options.structure
        notes.append(f"model structure set to {structure} by the user")
    elif (options.estimator == "refined" and isinstance(suggested, str) and suggested != paper_structure
          and (suggested != "affine" or (choice is not None and choice.affine is not None))):
        structure = suggested  # type: ignore[assignment]
        notes.append(f"structure {structure}: the refined fits' residuals (paper's two-experiment rule: "
                     f"{paper_structure}); --estimator df keeps the paper's choice")
    gain = _input_gain(experiments)
    if gain is not None:
        choice_info = {**choice_info, "input_gain": gain.to_json_dict()}
        if (gain.command_dependent and gain.exponent > 1.0 and structure != "linear"
                and options.structure == "auto"):
            notes.append(
                f"the thrust per unit command grows with the command (α̃ {gain.alphas[0]:.4g} at C "
                f"{gain.amplitudes[0]:.3g}, {gain.alphas[1]:.4g} at C {gain.amplitudes[1]:.3g}: thrust ∝ "
                f"|u|^{gain.exponent:.2f}): the {structure} model's drag compensation would over-cancel the drag at "
                "large commands (negative damping), so the linear model is used"
            )
            structure = "linear"
    pick = _pick_identified(structure, primary, experiments, choice, joint_affine, options)
    if structure != "linear" and pick.identified.k_quad <= 0.0:
        # a quadratic model without quadratic drag cannot be designed for (eq. 12)
        if options.structure != "auto":
            raise ConfigError(f"--structure {structure}: the fit found no quadratic drag (k_quad "
                              f"{pick.identified.k_quad:.3g}); use --structure linear or auto")
        notes.append(f"the {structure} fit found no quadratic drag (k_quad {pick.identified.k_quad:.3g}): "
                     "linear model used")
        structure = "linear"
        pick = _pick_identified(structure, primary, experiments, choice, joint_affine, options)
    notes += pick.notes
    identified_df, estimator, identified = pick.identified_df, pick.estimator, pick.identified
    identified_refined, identified_refined_std = pick.identified_refined, pick.identified_refined_std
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
        estimator=estimator,
        identified_df=identified_df,
        identified_refined=identified_refined,
        identified_refined_std=identified_refined_std,
        design=design.to_json_dict(),
        dialect=dialect,
        notes=notes,
    )
    if ax.full_scale is not None:
        fs = ax.full_scale
        report.full_scale = fs
        report.identified_physical = _scaled(identified, fs)
        report.identified_df_physical = _scaled(identified_df, fs)
        if identified_refined is not None:
            report.identified_refined_physical = _scaled(identified_refined, fs)
        report.design_physical = {
            k: float(v) * fs for k, v in report.design.items() if k in ("KI", "KP", "KD", "KD_star", "k_nl")
        }
    return report, design, mf


# -- the vehicle side ----------------------------------------------------------------------------------------


DIALECTS = ("ipd", "ardusub-4.6", "ardusub-4.7")
#: How long ``--dialect auto`` may take to decide whether the vehicle has one probe parameter [s]; proving a
#: name absent on ArduSub <= 4.6 (which ignores unknown names) takes the complete parameter list.
DIALECT_TIMEOUT_S = 30.0


def resolve_dialect(link: VehicleLink, requested: Dialect, probe_timeout_s: float = DIALECT_TIMEOUT_S) -> str:
    """The parameter dialect to write: ``requested`` unless ``auto``.

    ``auto`` asks the vehicle whether it has one parameter per dialect (:data:`DIALECT_PROBES`), in order:
    IPD_* present → ``ipd`` (the simulator's native I-PD); PSC_D_POS_P → ``ardusub-4.7`` (master names,
    metre units); PSC_POSZ_P → ``ardusub-4.6`` (cm units). A stock ArduSub has no IPD_* parameters. Each
    answer is retried within ``probe_timeout_s`` [s] (``param_presence``), so a lost datagram cannot change
    the dialect.

    Raises
    ------
    ParameterTimeoutError
        A probe could not be decided (no answer): exit 1, never taken for an absent parameter.
    ConfigError
        The vehicle definitely has none of the probes: pass ``--dialect``.
    """
    if requested != "auto":
        if requested not in DIALECTS:
            raise ConfigError(f"unknown dialect {requested!r}; use auto or one of {', '.join(DIALECTS)}")
        return requested
    names = [name for name, _ in DIALECT_PROBES]
    present: dict[str, bool] = {}
    # the first probe alone (the simulator answers it at once), then the others together: one read window and at
    # most one more parameter list between them, on a firmware that is silent about unknown names
    for group in (names[:1], names[1:]):
        try:
            present.update(param_presence(link, group, probe_timeout_s))
        except ParameterTimeoutError as exc:
            raise ParameterTimeoutError(
                f"cannot tell the parameter dialect: no answer from the vehicle about {', '.join(group)} ({exc}); "
                "nothing was done. Check the link, or pass --dialect"
            ) from exc
        for name, dialect in DIALECT_PROBES:
            if present.get(name):
                log.info("dialect %s (the vehicle has %s)", dialect, name)
                return dialect
            if name not in present:
                break  # an earlier probe is undecided yet: a later one cannot win
    raise ConfigError(
        "the vehicle has none of " + ", ".join(n for n, _ in DIALECT_PROBES) + ": cannot tell which gains to "
        "write; pass --dialect, or run with --dry-run to get the design"
    )


def _roll_back(link: VehicleLink, report: TuneReport, backup: dict[str, float], backup_path: Path | None,
               why: str, deadline_s: float) -> str:
    """Put the backup back (retried until ``deadline_s``); returns what the parameters are now, for messages.

    Raises RestoreIncompleteError (after noting it in the report) when the restore cannot be confirmed.
    """
    try:
        restore_backup(link, backup, deadline_s=deadline_s, backup_path=backup_path)
    except RestoreIncompleteError as exc:
        report.notes.append(f"{why}: {exc}")
        raise
    state = f"the previous gains were restored from {backup_path or 'the backup'}"
    report.notes.append(f"{why}: {state}")
    return state


def _write_and_read_back(link: VehicleLink, report: TuneReport, planned: dict[str, float],
                         backup: dict[str, float], backup_path: Path | None, options: TuneOptions) -> None:
    """Verified writes, then a read-back of all; any failure puts the backup back.

    Raises ParameterError after the rollback (a RestoreIncompleteError when the rollback itself could not be
    confirmed: its message names the parameters in an unknown state and the restore command).
    """
    report.written = False
    report.params_written = write_verified(link, planned, backup, restore_deadline_s=options.restore_deadline_s,
                                           backup_path=backup_path)
    report.written = True
    try:
        report.readback, report.verified = read_back(link, planned, deadline_s=options.read_deadline_s)
    except BaseException as exc:
        report.verified = False
        why = (f"read-back got no answer ({exc})" if isinstance(exc, ParameterError | LinkError)
               else f"read-back interrupted ({exc!r})")
        try:
            state = _roll_back(link, report, backup, backup_path, why, options.restore_deadline_s)
        except RestoreIncompleteError:
            if isinstance(exc, ParameterError | LinkError):
                raise
            raise exc from None
        report.written = False
        if isinstance(exc, ParameterError | LinkError):
            raise ParameterError(f"{why}; {state}") from exc
        raise
    if not report.verified:
        differ = {n: v for n, v in report.readback.items() if np.float32(v) != np.float32(planned[n])}
        why = f"read-back differs from what was written ({differ})"
        state = _roll_back(link, report, backup, backup_path, why, options.restore_deadline_s)
        report.written = False
        raise ParameterError(f"{why}; {state}")


def _keep_the_better_gains(link: VehicleLink, report: TuneReport, new: VerificationSummary,
                           planned: dict[str, float], backup: dict[str, float], backup_path: Path | None,
                           options: TuneOptions, step_on_current_gains: Callable[[], VerificationSummary]) -> None:
    """The new gains missed the model function: never leave the vehicle worse than it was found.

    The previous gains (the backup) are put back and given the same step; whichever set followed the model
    function better stays. An interrupt, an abort (the pilot took over, the link was lost) or a failed step
    here leaves the previous gains in place; a pilot takeover is never followed by anything more.
    """
    _roll_back(link, report, backup, backup_path, f"verification failed (NISE {new.nise:.1%})",
               options.restore_deadline_s)
    report.written = False
    new.reverted = True
    report.notes.append("the same step on the previous gains decides which set stays")
    try:
        baseline = step_on_current_gains()
    except VerificationAbort as abort:
        state = f"the previous gains (restored from {backup_path or 'the backup'}) stay"
        report.notes.append(f"the step on the previous gains: {abort}; they stay")
        raise VerificationAbort(abort.reason, f"{abort}; {state}", moved=abort.moved, parameters=state) from abort
    except BaseException as exc:
        report.notes.append(f"the step on the previous gains did not complete ({exc!r}); they stay")
        raise
    new.baseline_nise = baseline.nise
    if baseline.nise <= new.nise:
        report.notes.append(f"the previous gains did better (NISE {baseline.nise:.1%}): they stay")
        return
    _write_and_read_back(link, report, planned, backup, backup_path, options)
    new.reverted = False
    report.notes.append(f"the previous gains did worse (NISE {baseline.nise:.1%}): the new gains were written "
                        "again and stay")


#: After a link loss in the verification step, how long to wait for the heartbeat to come back before the
#: backup is restored anyway [s]; if it does not, writes cannot succeed and the new gains stay.
LINK_BACK_GRACE_S = 3.0


def _link_is_back(link: VehicleLink, grace_s: float) -> bool:
    """Whether a fresh vehicle heartbeat is seen within ``grace_s`` [s] (writes can succeed again)."""
    deadline = time.monotonic() + grace_s
    while True:
        try:
            if link.status().heartbeat_age_s < 1.5:
                return True
        except LinkError:
            pass
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)


def _verify(link: VehicleLink, report: TuneReport, axis: Axis, mf: ModelFunction, guard: StepGuard,
            planned: dict[str, float], backup: dict[str, float], backup_path: Path | None,
            options: TuneOptions) -> None:
    """The guarded verification step on the new gains, and what follows from its outcome.

    Parameter rule after an abort: the new gains are not verified, so the backup is put back — unless the
    abort is a lost link that does not come back within :data:`LINK_BACK_GRACE_S` (writes cannot succeed
    then): the new gains, read back equal, stay, and the message says how to put the previous ones back.
    After a pilot takeover nothing more moves the vehicle (no baseline step, no mode change over the pilot's
    mode). Any other error during the step also restores.
    """
    step = options.verify_step or default_step(axis)
    duration = options.verify_duration_s or 12.0 / mf.omega0_rad_s

    def run_step(expect_mode: int | None) -> VerificationSummary:
        return verify_step_response(link, axis, mf, step, duration, options.nise_threshold, guard=guard,
                                    expect_mode=expect_mode, notes=report.notes)

    try:
        report.verification = run_step(None)
    except KeyboardInterrupt:
        report.notes.append("verification step interrupted")
        if options.revert_on_fail:
            _roll_back(link, report, backup, backup_path, "interrupted (--revert-on-fail)", options.restore_deadline_s)
            report.written = False
        raise
    except VerificationAbort as abort:
        report.notes.append(str(abort))
        grace = min(LINK_BACK_GRACE_S, options.restore_deadline_s)
        if abort.reason == "link_lost" and not _link_is_back(link, grace):
            abort.parameters = (f"the new gains (read back equal, not verified by the step) stay on the vehicle; put "
                                f"back the previous ones with: selfosc-mav restore {backup_path or '<backup>'}")
            report.notes.append(abort.parameters)
            raise VerificationAbort(abort.reason, f"{abort}; {abort.parameters}", moved=abort.moved,
                                    parameters=abort.parameters) from abort
        try:
            abort.parameters = _roll_back(link, report, backup, backup_path, "the new gains are not verified",
                                          options.restore_deadline_s)
        except RestoreIncompleteError as exc:
            abort.parameters = str(exc)
        report.written = False
        raise VerificationAbort(abort.reason, f"{abort}; {abort.parameters}", moved=abort.moved,
                                parameters=abort.parameters) from abort
    except Exception as exc:
        report.notes.append(f"verification step did not complete: {exc!r}")
        _roll_back(link, report, backup, backup_path, "the new gains are not verified", options.restore_deadline_s)
        report.written = False
        raise
    verification = report.verification
    if verification.passed:
        return
    if options.revert_on_fail:
        _roll_back(link, report, backup, backup_path, f"verification failed (NISE {verification.nise:.1%})",
                   options.restore_deadline_s)
        report.written = False
        verification.reverted = True
        return
    try:
        mode_left = link.status().custom_mode
    except LinkError as exc:
        raise VerificationAbort("link_lost", f"link lost after the verification step ({exc})", moved=True,
                                parameters="the new gains stay") from exc
    _keep_the_better_gains(link, report, verification, planned, backup, backup_path, options,
                           lambda: run_step(mode_left))


def planned_parameters(axis: Axis, dialect: str, design: IPDDesign) -> dict[str, float]:
    """What would be written for ``design`` in ``dialect`` (see :func:`planned_with_mapping`)."""
    return planned_with_mapping(axis, dialect, design)[0]


def planned_with_mapping(axis: Axis, dialect: str, design: IPDDesign) -> tuple[dict[str, float],
                                                                               ArduSubMapping | None]:
    """Parameters for ``dialect`` and, for the ArduSub dialects, the cascade mapping (poles, zeros, NISE)."""
    if dialect not in DIALECTS:
        raise ConfigError(f"unknown dialect {dialect!r}; use one of {', '.join(DIALECTS)}")
    return dialect_parameters(axis, dialect, design)


# -- the whole job -------------------------------------------------------------------------------------------


def tune(
    link: VehicleLink,
    profile: VehicleProfile,
    options: TuneOptions,
    progress: ProgressCallback | None = None,
    on_experiment: Callable[[int, AnalyzedExperiment], None] | None = None,
) -> TuneOutcome:
    """Run the experiments on ``options.axis`` and tune it. Every file goes to ``options.out_dir``.

    Before anything moves: a ``verify_step`` that cannot fit in the envelope is refused (ConfigError) and the
    dialect is decided (ParameterTimeoutError when the vehicle does not answer). After the first parameter
    write every failure puts the backup back before it is raised (see :mod:`selfosc_mav.writeback`); the
    report is saved on every path.
    """
    axis = options.axis
    ax = axis_profile(profile, axis)
    guard = step_guard(profile, axis)
    if options.verify_step is not None:
        check_step_fits(axis, options.verify_step, guard, source="--verify-step")
    out = options.out_dir
    out.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    dialect_note: str | None = None
    try:
        dialect = resolve_dialect(link, options.dialect or profile.dialect, options.dialect_timeout_s)
    except (ConfigError, ParameterTimeoutError) as exc:
        if not options.dry_run:
            raise
        dialect = "ipd"  # a dry run writes nothing: show the native I-PD parameters
        dialect_note = f"dialect not detected ({exc}): the dry run shows the ipd parameters"
    analyzed: list[AnalyzedExperiment] = []
    record_paths: list[Path] = []
    for number, plan in enumerate(experiment_plans(profile, axis, options.arm, options.telemetry_rate_hz), start=1):
        record_path = out / f"{axis}-{stamp}-exp{number}.record.json"
        record_paths.append(record_path)
        log.info("experiment %d: x_a %.4g, C %.3g", number, plan.relay.hysteresis, plan.relay.amplitude)
        result = RelayExperiment(link, plan, record_path, progress).run()
        if result.release_confirmed is False:
            # the vehicle may still apply the last relay command: nothing more is done to it, nothing written
            raise ExperimentAbort("release_unconfirmed", f"experiment {number}: {result.record.message}", False)
        exp = analyze_record(result.record, ax, record_path, options.extra_delay_s, cycle=result.limit_cycle)
        exp.stop_reason = result.stop_reason
        analyzed.append(exp)
        if on_experiment is not None:
            on_experiment(number, exp)
    report, design, mf = identify_and_design(axis, profile, analyzed, options, dialect)
    if dialect_note is not None:
        report.notes.append(dialect_note)
    report_path = out / f"{axis}-{stamp}.report.json"
    outcome = TuneOutcome(report=report, report_path=report_path, records=record_paths)
    planned, mapping = planned_with_mapping(axis, dialect, design)
    report.params_planned = planned
    if mapping is not None:
        report.dialect_mapping = mapping.to_json_dict()
        report.notes.extend(mapping.notes)
    try:
        if not design.stability.stable and not options.force:
            report.notes.append("design rejected by the stability check: nothing written (use --force to override)")
            raise UnstableDesignError(
                f"the {axis} design fails stability condition ({design.stability.condition}): "
                f"{design.stability.statement}; nothing was written"
            )
        # the design's output, for a dry run too; never for a rejected design
        tuned_file = write_atomic(out / f"{axis}-{stamp}.tuned.parm",
                                  format_params(planned, header=f"selfosc-mav {axis} gains for {profile.name} "
                                                                f"({dialect})"))
        report.tuned_params_file = str(tuned_file)
        if options.dry_run:
            report.notes.append("dry run: nothing written")
            return outcome
        try:
            backup_path = backup_parameters(link, list(planned), out, profile.name, axis, dialect,
                                            deadline_s=options.read_deadline_s)
        except ParameterError as exc:
            kind = (ParameterTimeoutError if isinstance(exc, ParameterTimeoutError) else
                    ParameterMissingError if isinstance(exc, ParameterMissingError) else ParameterError)
            raise kind(f"backup before writing failed, nothing was written: {exc}") from exc
        report.backup = str(backup_path)
        backup = read_backup(backup_path).values
        _write_and_read_back(link, report, planned, backup, backup_path, options)
        if options.verify:
            _verify(link, report, axis, mf, guard, planned, backup, backup_path, options)
        return outcome
    finally:
        report.save(report_path)
        records = []
        for path in record_paths:
            if path.exists():
                records.append(RunRecord.load(path))
        outcome.plot_path = plot_report(report, records, out / f"{axis}-{stamp}.png")

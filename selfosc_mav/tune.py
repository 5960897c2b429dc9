"""The tuning pipeline, top to bottom: dialect → experiments → identification → design → stability check →
tuned file → the gain transaction (backup → write → read back → verify).

Library code only: it logs and returns a :class:`TuneOutcome` whose ``report`` is the
:class:`~selfosc_mav.results.TuneResult`; the CLI prints. Each step lives in its own module: the
experiments' analysis in :mod:`selfosc_mav.analysis`, the identification policy in :mod:`selfosc_mav.policy`,
the parameter transaction (and the dialect detection) in :mod:`selfosc_mav.transaction`. Nothing is written
to the vehicle unless the design passed its stability check (or the user forced it) and a backup of every
parameter to be touched is on disk; the report is saved on every path.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from selfosc_mav.analysis import (
    AnalyzedExperiment,
    analyze_record,
    clear_of_rate_episodes,
    experiment_plans,
    record_segment,
)
from selfosc_mav.axes import Axis, spec
from selfosc_mav.config import AxisProfile, Dialect, ModelFunctionKind, VehicleProfile
from selfosc_mav.design.ardusub import ArduSubMapping
from selfosc_mav.design.ardusub_cascade import FirmwareSettings
from selfosc_mav.design.ardusub_cascade_map import SCREEN_PASSES
from selfosc_mav.design.dialects import ARDUSUB_DIALECTS, ardusub_mappings, dialect_parameters
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import ModelFunction, model_function
from selfosc_mav.design.omega0 import (
    Omega0Choice,
    advise_hysteresis,
    cascade_candidates,
    choose_by_cascade,
    choose_omega0,
    loop_delay_s,
    step_forces,
)
from selfosc_mav.enums import AbortReason, Estimator, StopReason, Structure, Verdict
from selfosc_mav.errors import (
    ConfigError,
    ExperimentAbort,
    IdentificationError,
    ParameterTimeoutError,
    UnstableDesignError,
)
from selfosc_mav.experiment.approach import approach_setpoint
from selfosc_mav.experiment.plan import ProgressCallback
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.bias import record_drift_note
from selfosc_mav.ident.limit_cycle import LimitCycle
from selfosc_mav.ident.refine import RefinedFit
from selfosc_mav.link.base import MODE_MANUAL, VehicleLink
from selfosc_mav.policy import identify
from selfosc_mav.report import plot_report, save_report
from selfosc_mav.results import Design, ExperimentSummary, Identification, TuneResult
from selfosc_mav.transaction import (
    DIALECTS,
    SETTINGS_READ_S,
    GainTransaction,
    StepPlan,
    drop_absent_compensation,
    read_firmware_settings,
    resolve_dialect,
)
from selfosc_mav.verify import check_step_fits, step_guard
from selfosc_mav.writeback import READ_DEADLINE_S, RESTORE_DEADLINE_S

__all__ = ["TuneOptions", "TuneOutcome", "analyze_experiment", "design_and_plan", "design_for", "identify_and_design",
           "planned_parameters", "planned_with_mapping", "tune", "verdict_of"]  # fmt: skip

log = logging.getLogger(__name__)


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
    omega0_rad_s: float | Literal["auto"] | None = None
    structure: Structure | Literal["auto"] = "auto"
    extra_delay_s: float = 0.0
    """Loop latency known beyond the sampling delay, added to the delay correction of the estimates."""
    verify_step: float | None = None
    """Heading [rad] or depth [m] step for --verify; None = the axis's default (``AxisSpec``)."""
    nise_threshold: float = 0.05
    verify_duration_s: float | None = None
    estimator: Estimator = Estimator.REFINED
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
class TuneOutcome:
    """The report and where its files went."""

    report: TuneResult
    report_path: Path
    plot_path: Path | None = None
    records: list[Path] = field(default_factory=list)
    verdict: Verdict = Verdict.UNCHANGED
    """What the tune left on the vehicle (:func:`verdict_of`); UNCHANGED until the new gains are written."""


def verdict_of(report: TuneResult, dry_run: bool) -> Verdict:
    """What a finished tune left on the vehicle: unchanged (dry run, nothing written, or the previous gains put
    back), the new gains kept short of the threshold (better than the previous on the same step), or tuned."""
    if dry_run or not report.written:
        return Verdict.UNCHANGED
    verification = report.verification
    if verification is not None and not verification.passed:
        return Verdict.KEPT_SHORT  # still written: the previous gains did worse on the same step
    return Verdict.TUNED


def design_for(identification: Identification, ax: AxisProfile, options: TuneOptions,
               experiments: Sequence[ExperimentSummary] = ()) -> Design:
    """The I-PD design (eqs. 10–14) of the identified model, and its stability check (eqs. 18–28); the model
    function is the user's or the axis profile's. ω0 ``auto`` is chosen for the identified plant
    (:func:`~selfosc_mav.design.omega0.choose_omega0`: the verification step, the thruster map, the loop delay
    the primary experiment measured), and the design's notes get the hysteresis advice from that experiment's
    noise (the refined fit's rms residual) when ω0 is chosen or the hysteresis used is too small. (The stock
    ArduSub dialects choose ω0 on the simulated cascade: :func:`design_and_plan`.)"""
    omega0 = options.omega0_rad_s or ax.omega0_rad_s
    choice = _omega0_ceiling(identification, ax, options, experiments) if omega0 == "auto" else None
    if choice is not None:
        log.info("%s", choice.reason)
    return _design_at(identification, ax, options, experiments,
                      choice.omega0_rad_s if choice is not None else float(omega0), choice)  # fmt: skip


def _primary(identification: Identification, experiments: Sequence[ExperimentSummary]
             ) -> tuple[ExperimentSummary | None, RefinedFit | None]:  # fmt: skip
    index = identification.primary_experiment
    primary = experiments[index] if 0 <= index < len(experiments) else None
    fit = primary.refined.get(identification.structure) if primary is not None and primary.refined else None
    return primary, fit


def _omega0_ceiling(identification: Identification, ax: AxisProfile, options: TuneOptions,
                    experiments: Sequence[ExperimentSummary]) -> Omega0Choice:  # fmt: skip
    """:func:`~selfosc_mav.design.omega0.choose_omega0` for the identified plant: the fastest ω0 the saturation,
    stability and delay limits allow on the verification step."""
    p, s, actuator = identification.identified, spec(options.axis), identification.actuator
    primary, fit = _primary(identification, experiments)
    lag = fit.lag_s if fit is not None and fit.lag_s > 0.0 else (actuator.lag_s if actuator is not None else 0.0)
    delay = (loop_delay_s(primary.delay_s, primary.delay_sampling_s, primary.delay_transport_s, lag)
             if primary is not None else options.extra_delay_s + lag)  # fmt: skip
    step = (options.verify_step or s.default_verify_step_si) * s.measured_per_step
    return choose_omega0(p.alpha, p.k_lin, p.k_quad, p.delta, identification.structure,
                         options.model_function or ax.model_function, step, actuator=actuator,
                         loop_delay_s=delay)  # fmt: skip


def _design_at(identification: Identification, ax: AxisProfile, options: TuneOptions,
               experiments: Sequence[ExperimentSummary], omega0: float, choice: Omega0Choice | None) -> Design:
    """The design at ``omega0``, with the choice's reason and the hysteresis advice in its notes."""
    p, s = identification.identified, spec(options.axis)
    mf = model_function(options.model_function or ax.model_function, omega0)
    ipd = design_ipd(alpha=p.alpha, k_lin=p.k_lin, k_quad=p.k_quad, delta=p.delta,
                     structure=identification.structure, model_fn=mf, actuator=identification.actuator)
    notes = [choice.reason] if choice is not None else []
    primary, fit = _primary(identification, experiments)
    if fit is not None and primary is not None:
        advice = advise_hysteresis(fit.rms_residual, primary.hysteresis, s.display_per_si, s.display_unit)
        notes += [advice.note] if choice is not None or advice.ok is False else []
    ipd = ipd.model_copy(update={"omega0_choice": choice, "notes": ipd.notes + tuple(notes)})
    return Design(ipd=ipd, model_function=mf)


def design_and_plan(
    axis: Axis, identification: Identification, ax: AxisProfile, options: TuneOptions,
    experiments: Sequence[ExperimentSummary], dialect: str, settings: FirmwareSettings | None = None,
) -> tuple[Design, dict[str, float], ArduSubMapping | None]:  # fmt: skip
    """The design and what it writes in ``dialect``.

    ``ipd``, or a ω0 the user gave (``--omega0`` a number): :func:`design_for` and :func:`planned_with_mapping`.
    A stock ArduSub dialect with the profile's ω0 or ``auto``: ω0 is chosen on the simulated firmware cascade
    (:func:`~selfosc_mav.design.omega0.choose_by_cascade`): the candidates of
    :func:`~selfosc_mav.design.omega0.cascade_candidates` (the profile's ω0, the limits' ceiling, between and
    below) are each designed and mapped with a cheaper search
    (:data:`~selfosc_mav.design.ardusub_cascade_map.SCREEN_PASSES`), the one the prediction says the firmware
    follows best (or the fastest within the margin) gets the full search. ``settings``: the vehicle's firmware
    settings with the loop delay (default: the recorded firmware's, no delay).
    """
    settings = settings or FirmwareSettings()
    user = options.omega0_rad_s
    if dialect not in ARDUSUB_DIALECTS or (user is not None and user != "auto"):
        design = design_for(identification, ax, options, experiments)
        planned, mapping = planned_with_mapping(axis, dialect, design.ipd, settings=settings)
        return design, planned, mapping
    declared = user or ax.omega0_rad_s
    profile = None if declared == "auto" else float(declared)
    ceiling = _omega0_ceiling(identification, ax, options, experiments)
    omegas = cascade_candidates(ceiling, profile)
    candidates = [_design_at(identification, ax, options, experiments, omega0, None).ipd for omega0 in omegas]
    # the candidates' searches in lock-step: one simulation per pass for all of them (the same predictions)
    predicted = []
    for omega0, screened in zip(omegas, ardusub_mappings(axis, dialect, candidates, settings=settings,
                                                         passes=SCREEN_PASSES), strict=True):  # fmt: skip
        predicted.append((omega0, screened.nise_predicted))
        log.info("omega0 candidate %.3g rad/s: predicted NISE %.2f%% on the simulated cascade", omega0,
                 100.0 * screened.nise_predicted)
    p, kind, s = identification.identified, options.model_function or ax.model_function, spec(axis)
    step = (options.verify_step or s.default_verify_step_si) * s.measured_per_step
    kx = p.k_lin if identification.structure != Structure.NONLINEAR else 0.0
    kxx = p.k_quad if identification.structure != Structure.LINEAR else 0.0
    choice = choose_by_cascade(ceiling, predicted, profile, peak_force=lambda w: step_forces(
        p.alpha, kx, kxx, p.delta, model_function(kind, w), step))  # fmt: skip
    log.info("%s", choice.reason)
    design = _design_at(identification, ax, options, experiments, choice.omega0_rad_s, choice)
    planned, mapping = planned_with_mapping(axis, dialect, design.ipd, settings=settings)
    return design, planned, mapping


def _identify(experiments: list[AnalyzedExperiment], options: TuneOptions) -> Identification:
    """The identification policy's verdict, each of its decisions logged with its reason."""
    identification = identify(experiments, options.structure, options.estimator)
    for decision in identification.decisions:
        log.info("identification, %s: %s (%s)", decision.rule, decision.outcome, decision.reason)
    return identification


def identify_and_design(
    axis: Axis, profile: VehicleProfile, experiments: list[AnalyzedExperiment], options: TuneOptions, dialect: str,
) -> tuple[TuneResult, IPDDesign, ModelFunction]:
    """Model choice (paper §4), I-PD design (eqs. 10–14) and its stability check, as a report with nothing
    written (the offline analysis, and the first half of :func:`tune`)."""
    identification = _identify(experiments, options)
    design = design_for(identification, profile.for_axis(axis), options, [e.summary() for e in experiments])
    report = TuneResult.assemble(
        axis=axis, vehicle=profile.name, started_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        experiments=[e.summary() for e in experiments], identification=identification, design=design,
        dialect=dialect, full_scale=profile.for_axis(axis).full_scale,
    )  # fmt: skip
    return report, design.ipd, design.model_function


def planned_parameters(axis: Axis, dialect: str, design: IPDDesign) -> dict[str, float]:
    """What would be written for ``design`` in ``dialect`` (see :func:`planned_with_mapping`)."""
    return planned_with_mapping(axis, dialect, design)[0]


def planned_with_mapping(axis: Axis, dialect: str, design: IPDDesign, loop_delay_s: float | None = None,
                         settings: FirmwareSettings | None = None
                         ) -> tuple[dict[str, float], ArduSubMapping | None]:  # fmt: skip
    """Parameters for ``dialect`` and, for the ArduSub dialects, the cascade mapping (poles, zeros, NISE);
    ``settings``: the vehicle's firmware settings (default: the recorded firmware's); ``loop_delay_s``, when given,
    replaces their loop delay (the transport delay the relay experiment measured, simulated inside the loop)."""
    if dialect not in DIALECTS:
        raise ConfigError(f"unknown dialect {dialect!r}; use one of {', '.join(DIALECTS)}")
    settings = settings or FirmwareSettings()
    if loop_delay_s is not None:
        settings = replace(settings, loop_delay_s=max(loop_delay_s, 0.0))
    return dialect_parameters(axis, dialect, design, settings=settings)


def analyze_experiment(record: RunRecord, ax: AxisProfile, record_path: Path | None, extra_delay_s: float,
                       label: str, notes: list[str], cycle: LimitCycle | None = None) -> AnalyzedExperiment:
    """One record analysed (:func:`~selfosc_mav.analysis.analyze_record`) without the cycles that overlap a
    telemetry gap (:func:`~selfosc_mav.analysis.clear_of_rate_episodes`); the record's notes (rate episodes,
    pilot watch, release) and what was cut go to ``notes``, each naming ``label`` (e.g. "experiment 2").
    ``cycle``: the limit cycle the experiment found, used when nothing was cut.
    """
    notes.extend(f"{label}: {note}" for note in record.notes)
    # issue 13: a drift the live test no longer saw when the experiment stopped (helper "drift")
    drift = record_drift_note(record_segment(record), f"the {record.axis} limit cycle", record.notes)
    if drift is not None:
        notes.append(f"{label}: {drift}")
    clear, cut = clear_of_rate_episodes(record)
    if cut is not None:
        try:
            exp = analyze_record(clear, ax, record_path, extra_delay_s)
        except IdentificationError as exc:
            notes.append(f"{label}: {cut}; but that stretch holds no usable limit cycle ({exc}), so the whole "
                         "record is used, gaps and all")
        else:
            notes.append(f"{label}: {cut}")
            log.warning("%s: %s", label, cut)
            return exp
    return analyze_record(record, ax, record_path, extra_delay_s, cycle=cycle)


def _run_experiments(link: VehicleLink, profile: VehicleProfile, options: TuneOptions, stamp: str,
                     record_paths: list[Path], progress: ProgressCallback | None,
                     on_experiment: Callable[[int, AnalyzedExperiment], None] | None,
                     notes: list[str]) -> list[AnalyzedExperiment]:
    """Each relay experiment of the profile, recorded to ``record_paths`` and analysed as it ends (the records'
    notes, each naming its experiment, go to ``notes``)."""
    axis, ax = Axis(options.axis), profile.for_axis(options.axis)
    analyzed: list[AnalyzedExperiment] = []
    plans = experiment_plans(profile, axis, options.arm, options.telemetry_rate_hz)
    paths = [options.out_dir / f"{axis}-{stamp}-exp{number}.record.json" for number in range(1, len(plans) + 1)]
    if ax.chain_experiments:  # one flight, the relay's settings changed at a switch (RelayExperiment.run_chain)
        record_paths.extend(paths)
        log.info("experiments %s chained", ", ".join(f"x_a {p.relay.hysteresis:.4g} C {p.relay.amplitude:.3g}"
                                                     for p in plans))
        results = RelayExperiment(link, plans[0], paths[0], progress).run_chain(list(zip(plans[1:], paths[1:],
                                                                                        strict=True)))
    else:
        results = []
    for number, plan in enumerate(plans, start=1):
        record_path = paths[number - 1]
        if not ax.chain_experiments:
            record_paths.append(record_path)
            log.info("experiment %d: x_a %.4g, C %.3g", number, plan.relay.hysteresis, plan.relay.amplitude)
            results.append(RelayExperiment(link, plan, record_path, progress, number).run())
        result = results[number - 1]
        if result.release_confirmed is False:
            # the vehicle may still apply the last relay command: nothing more is done to it, nothing written
            raise ExperimentAbort(AbortReason.RELEASE_UNCONFIRMED, f"experiment {number}: {result.record.message}",
                                  False)
        exp = analyze_experiment(result.record, ax, record_path, options.extra_delay_s, f"experiment {number}",
                                 notes, cycle=result.limit_cycle)
        exp.stop_reason = StopReason(result.stop_reason)
        analyzed.append(exp)
        if on_experiment is not None:
            on_experiment(number, exp)
    return analyzed


def _step_start(link: VehicleLink, profile: VehicleProfile, options: TuneOptions) -> Callable[[list[str]], None] | None:
    """Depth: the verification step starts at the profile's setpoint, reached in ALT_HOLD as before the relay
    (:func:`~selfosc_mav.experiment.approach.approach_setpoint`, on the new gains), then MANUAL as the
    experiments leave the vehicle. None for yaw (a heading step starts wherever the vehicle points)."""
    axis = Axis(options.axis)
    if spec(axis).wrapped:
        return None
    plan = experiment_plans(profile, axis, options.arm, options.telemetry_rate_hz)[0]

    def start(notes: list[str]) -> None:
        if approach_setpoint(link, plan, notes, then="the verification step starts from there") is not None:
            link.set_mode(MODE_MANUAL)

    return start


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
    write every failure puts the backup back before it is raised (:mod:`selfosc_mav.transaction`); the
    report is saved on every path.
    """
    axis, out = Axis(options.axis), options.out_dir
    guard = step_guard(profile, axis, options.telemetry_rate_hz)
    if options.verify_step is not None:
        check_step_fits(axis, options.verify_step, guard, source="--verify-step")
    out.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    notes: list[str] = []
    try:
        dialect = resolve_dialect(link, options.dialect or profile.dialect, options.dialect_timeout_s)
    except (ConfigError, ParameterTimeoutError) as exc:
        if not options.dry_run:
            raise
        dialect = "ipd"  # a dry run writes nothing: show the native I-PD parameters
        notes.append(f"dialect not detected ({exc}): the dry run shows the ipd parameters")
    record_paths: list[Path] = []
    experiments = _run_experiments(link, profile, options, stamp, record_paths, progress, on_experiment, notes)
    started = datetime.now(UTC).isoformat(timespec="seconds")
    identification = _identify(experiments, options)
    primary = experiments[identification.primary_experiment]
    # the vehicle's own cascade settings (filters, FF, pilot limits) and the measured transport delay, for the
    # stock ArduSub dialects' cascade simulation (nothing is read for ipd)
    settings, settings_note = read_firmware_settings(link, dialect, max(primary.delay_transport_s or 0.0, 0.0),
                                                     min(SETTINGS_READ_S, options.read_deadline_s))  # fmt: skip
    notes.extend([settings_note] if settings_note else [])
    design, planned, mapping = design_and_plan(axis, identification, profile.for_axis(axis), options,
                                               [e.summary() for e in experiments], dialect, settings)  # fmt: skip
    if mapping is not None:
        notes.extend(mapping.notes)
    if not options.dry_run:  # issue 13: an older vehicle without the thruster-map parameters gets the gains only
        planned, absent = drop_absent_compensation(link, axis, planned, options.dialect_timeout_s)
        notes.extend([absent] if absent else [])
    transaction = GainTransaction(link, planned, read_deadline_s=options.read_deadline_s,
                                  restore_deadline_s=options.restore_deadline_s)

    def report() -> TuneResult:
        return TuneResult.assemble(
            axis=axis, vehicle=profile.name, started_utc=started, experiments=[e.summary() for e in experiments],
            identification=identification, design=design, dialect=dialect,
            full_scale=profile.for_axis(axis).full_scale, mapping=mapping, write=transaction.outcome,
            verification=transaction.verification, notes=notes + transaction.notes,
        )  # fmt: skip

    outcome = TuneOutcome(report=report(), report_path=out / f"{axis}-{stamp}.report.json", records=record_paths)
    try:
        stability = design.ipd.stability
        if not stability.stable and not options.force:
            notes.append("design rejected by the stability check: nothing written (use --force to override)")
            raise UnstableDesignError(f"the {axis} design fails stability condition ({stability.condition}): "
                                      f"{stability.statement}; nothing was written")
        # the design's output, for a dry run too; never for a rejected design
        transaction.write_tuned_file(out / f"{axis}-{stamp}.tuned.parm",
                                     f"selfosc-mav {axis} gains for {profile.name} ({dialect})")
        if options.dry_run:
            notes.append("dry run: nothing written")
            return outcome
        transaction.back_up(out, profile.name, axis, dialect)
        transaction.write_and_read_back()
        if options.verify:
            transaction.verify(StepPlan(
                axis=axis, model_function=design.model_function,
                step=options.verify_step or spec(axis).default_verify_step_si,
                duration_s=options.verify_duration_s or 12.0 / design.model_function.omega0_rad_s,
                nise_threshold=options.nise_threshold, guard=guard, revert_on_fail=options.revert_on_fail,
                start=_step_start(link, profile, options),
            ))  # fmt: skip
        return outcome
    finally:
        outcome.report = report()
        outcome.verdict = verdict_of(outcome.report, options.dry_run)
        save_report(outcome.report, outcome.report_path)
        records = [RunRecord.load(path) for path in record_paths if path.exists()]
        outcome.plot_path = plot_report(outcome.report, records, out / f"{axis}-{stamp}.png")

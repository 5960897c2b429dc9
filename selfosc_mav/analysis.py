"""One relay experiment from plan to estimates: the plans of a profile, and the analysis of each record.

Per record: the limit cycle, the describing-function estimates of eqs. (3)–(6) with the loop delay folded
in (issue 4: a delay τ rotates the relay's describing function by ωτ), their output-error refinement per
structure, and the command-path delay the override echo shows. No policy here (which structure, which
estimates: :mod:`selfosc_mav.policy`), no vehicle (the experiments run in :mod:`selfosc_mav.experiment`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from selfosc_mav.axes import Axis
from selfosc_mav.config import AxisProfile, HeaveProfile, VehicleProfile
from selfosc_mav.enums import DelaySource, StopReason, Structure
from selfosc_mav.errors import IdentificationError
from selfosc_mav.experiment.plan import Envelope, ExperimentPlan
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.echo_delay import EchoDelay, echo_delay, switch_times
from selfosc_mav.ident.estimators import Estimates, estimate_parameters
from selfosc_mav.ident.limit_cycle import LimitCycle, analyze_limit_cycle
from selfosc_mav.ident.refine import RecordSegment, RefinedFit, refine_structures
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import command_to_pwm
from selfosc_mav.link.rate_watch import longest_clear_stretch
from selfosc_mav.results import ExperimentSummary, ModelParameters

log = logging.getLogger(__name__)


@dataclass
class AnalyzedExperiment:
    """One record and everything the analysis found in it."""

    record: RunRecord
    record_path: Path | None
    cycle: LimitCycle
    estimates: Estimates
    """Describing-function estimates with the delay correction (``delay_s``)."""
    delay_s: float
    estimates_paper: Estimates | None = None
    """Describing-function estimates without any delay correction (the paper's eqs. 3–6)."""
    refined: dict[str, RefinedFit] = field(default_factory=dict)
    """Output-error fits by structure (keys: :class:`~selfosc_mav.enums.Structure` values)."""
    delay_sampling_s: float = 0.0
    delay_transport_s: float = 0.0
    delay_transport_std_s: float | None = None
    delay_source: DelaySource = DelaySource.NONE
    stop_reason: StopReason | None = None
    echo: EchoDelay | None = None
    """Command-path delay from the override echo in RC_CHANNELS (when the vehicle reported it)."""
    declared_map: ThrusterMap | None = None
    """The thruster curve the vehicle profile declares for this axis (None: none declared)."""

    @property
    def hysteresis(self) -> float:
        """The relay hysteresis x_a of the record [rad or m]."""
        return self.record.hysteresis

    @property
    def relay_amplitude(self) -> float:
        """The relay output C of the record [normalized command]."""
        return self.record.relay_amplitude

    @property
    def relay_levels(self) -> tuple[float, float]:
        """The two relay outputs, offset ∓ C [normalized command]."""
        r = self.record
        return r.relay_offset - r.relay_amplitude, r.relay_offset + r.relay_amplitude

    def segment(self) -> RecordSegment:
        """The record as the refinement sees it (:func:`record_segment`)."""
        return record_segment(self.record)

    def periods_elapsed(self) -> float | None:
        """Periods from the first relay switch to the last sample of the record."""
        if not self.cycle.switch_times_s or self.cycle.period_s <= 0.0:
            return None
        return (self.record.time_s[-1] - self.cycle.switch_times_s[0]) / self.cycle.period_s

    def summary(self) -> ExperimentSummary:
        """The experiment as the report has it."""
        c, est = self.cycle, self.estimates
        std = ModelParameters(alpha=est.alpha_std, k_lin=est.k_lin_std, k_quad=est.k_quad_std, delta=est.delta_std)
        return ExperimentSummary(
            record=str(self.record_path) if self.record_path else None,
            hysteresis=self.record.hysteresis,
            relay_amplitude=self.record.relay_amplitude,
            amplitude=c.amplitude,
            frequency_rad_s=c.omega_rad_s,
            t_high_s=c.t_high_s,
            t_low_s=c.t_low_s,
            periods_used=c.cycles_used,
            steady=c.steady,
            duration_s=self.record.relay_duration_s(),
            telemetry_rate_hz=self.record.telemetry_rate_hz,
            delay_s=self.delay_s,
            estimates=ModelParameters.of(est),
            estimates_std=std,
            delay_sampling_s=self.delay_sampling_s,
            delay_transport_s=self.delay_transport_s,
            delay_transport_std_s=self.delay_transport_std_s,
            delay_source=self.delay_source,
            delay_echo=self.echo,
            estimates_paper=ModelParameters.of(self.estimates_paper) if self.estimates_paper is not None else None,
            refined={Structure(name): fit for name, fit in self.refined.items()} or None,
            periods_elapsed=self.periods_elapsed(),
            stop_reason=self.stop_reason,
        )


def experiment_plans(profile: VehicleProfile, axis: Axis, arm: bool,
                     telemetry_rate_hz: float | None = None) -> list[ExperimentPlan]:
    """One :class:`ExperimentPlan` per relay experiment of the profile, in SI units.

    ``telemetry_rate_hz`` overrides the profile's requested telemetry rate.
    """
    ax = profile.for_axis(axis)
    if isinstance(ax, HeaveProfile):
        envelope = Envelope(min_depth_m=ax.min_depth_m, max_depth_m=ax.max_depth_m)
        setpoint = -ax.setpoint_depth_m if ax.setpoint_depth_m is not None else None
        depth_start = ax.depth_start
    else:
        envelope = Envelope(max_excursion_rad=ax.max_excursion_rad)
        setpoint = None
        depth_start = "setpoint"  # no depth on this axis (unused)
    plans = []
    for spec in ax.experiments:
        relay = RelaySettings(hysteresis=ax.hysteresis_si(spec), amplitude=ax.relay_amplitude(spec))
        plans.append(
            ExperimentPlan(
                axis=axis,
                channel=ax.channel,
                relay=relay,
                setpoint=setpoint,
                depth_start=depth_start,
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


def record_echo_delay(record: RunRecord) -> EchoDelay | None:
    """The command-path delay of a record's relay phase from its override echo (None without one)."""
    if record.echo_channel is None or not record.echo_time_s:
        return None
    pwm = [command_to_pwm(u) for u in record.command]
    # A chained record's relay phase opens with the experiment before's switch, then this one's amplitude at the
    # next sample (RelayExperiment.run_chain): the old level lasts one sample, too short to be echoed, and
    # locating it would give a delay of the next reported change. Switches count from this record's own level on.
    i0, n = record.relay_start_index, len(record.command)
    tol = 2.5 / 400.0  # PWM rounding (1 µs of the 400 µs half range) with room
    own = next((i for i in range(i0, n)
                if abs(abs(record.command[i] - record.relay_offset) - record.relay_amplitude) <= tol), i0)
    start = own + 1 if own > i0 else i0
    return echo_delay(switch_times(record.time_s, pwm, start), record.echo_time_s, record.echo_pwm_us)


def declared_map(profile_axis: AxisProfile) -> ThrusterMap | None:
    """The profile's thruster curve as a :class:`ThrusterMap` (None when the profile declares none)."""
    curve = profile_axis.thrusters
    if curve is None:
        return None
    return ThrusterMap.from_pwm(curve.dead_band_us, curve.exponent, curve.reverse_ratio, curve.lag_s)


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
    source = DelaySource.NONE
    transport, transport_std = extra_delay_s, None
    lag_phase_s = 0.0
    if extra_delay_s > 0.0:
        source = DelaySource.GIVEN
    elif echo is not None:  # used if no fit gives the whole loop's delay
        transport, transport_std, source = max(echo.delay_s, 0.0), echo.std_s, DelaySource.ECHO
    if fits:
        best = fits.get(Structure.AFFINE) or min(fits.values(), key=lambda f: f.rms_residual)
        transport_std = best.std.delay_s
        if source in (DelaySource.NONE, DelaySource.ECHO):
            transport, source = max(best.delay_s, 0.0), DelaySource.FITTED
        if best.lag_s > 0.0 and cycle.omega_rad_s > 0.0:
            # a fitted actuator lag T_a enters the describing function through its phase atan(ωT_a)
            lag_phase_s = math.atan(cycle.omega_rad_s * best.lag_s) / cycle.omega_rad_s
    delay = sampling + transport + lag_phase_s
    estimates = estimate_parameters(cycle, relay, delay_s=delay)
    return AnalyzedExperiment(
        record, record_path, cycle, estimates, delay, estimates_paper=paper, refined=fits,
        delay_sampling_s=sampling, delay_transport_s=transport, delay_transport_std_s=transport_std,
        delay_source=source, echo=echo, declared_map=declared_map(profile_axis),
    )  # fmt: skip


# -- telemetry gaps (helper "runflow"; kept apart from the analysis above) --------------------------------------


def clear_of_rate_episodes(record: RunRecord) -> tuple[RunRecord, str | None]:
    """The record cut to its longest relay stretch clear of telemetry gaps, and a note saying what was cut.

    A rate episode (:class:`~selfosc_mav.link.rate_watch.RateEpisode`: the measurement came too slowly, e.g. a
    router resetting the stream rates) leaves cycles with few samples and a relay that switched late; those
    cycles would bias the describing function (eqs. 3–6) and the fit. The stretches of the relay phase between
    episodes (from an episode's last sample before the gap to the time its rate was back) are compared and
    the longest kept: the samples after it are dropped, and the relay start moves to its first sample (the
    samples before it remain as the command history the fit reads, :class:`RecordSegment`). The first, partial
    cycle is then discarded by the limit-cycle analysis as usual. No episode in the relay phase: the record
    itself and None.
    """
    i0 = record.relay_start_index
    if record.relay_samples < 2:
        return record, None
    t_relay, t_end = record.time_s[i0], record.time_s[-1]
    gaps = [ep for ep in record.rate_episodes if (ep.end_s is None or ep.end_s > t_relay) and ep.start_s < t_end]
    if not gaps:
        return record, None
    clear = longest_clear_stretch(gaps, t_relay, t_end)
    if clear is None:
        return record, None  # gaps all along: nothing clear to keep (the analysis says whether it can go on)
    a, b = clear
    first = next(i for i in range(i0, len(record.time_s)) if record.time_s[i] >= a)
    last = max(i for i in range(first, len(record.time_s)) if record.time_s[i] <= b)
    cut = record.model_copy(deep=True)
    for name in ("time_s", "value", "rate", "error", "command"):
        setattr(cut, name, getattr(record, name)[: last + 1])
    cut.relay_start_index = first
    keep = [k for k, te in enumerate(record.echo_time_s) if te <= record.time_s[last]]
    cut.echo_time_s = [record.echo_time_s[k] for k in keep]
    cut.echo_pwm_us = [record.echo_pwm_us[k] for k in keep]
    note = (f"{len(gaps)} telemetry gap(s) in the relay phase (rate episodes): the cycles overlapping them are "
            f"left out of the identification, which uses the {b - a:.1f} s from t = {a - t_relay:.1f} s to "
            f"{b - t_relay:.1f} s of the relay's {t_end - t_relay:.1f} s")
    return cut, note

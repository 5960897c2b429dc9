"""A slowly varying bias δ(t) in the output-error refinement, tried only on a drifting record, kept by evidence.

A current that drifts over tens of seconds makes the constant δ of eqs. (1), (2), (15) wrong for most of the
record: the open-loop simulation then walks away from the measurement between switches, and the fit trades
α, the drag and the delay against the drift (issue 13: α −5 to −34 %, a delay of 30–260 ms that is not
there). Here the bias is δ(t) = δ₀ + a piecewise-linear function on knots (:class:`BiasKnots`, δ₀ the mean),
at spacings of the whole record (a linear trend) and of 4, 2 and 1 oscillation periods. Hats on knots one
period apart have no content at the oscillation's frequency and its harmonics (their spectrum is a sinc²
with zeros at k/T), so the bias takes the slow part of the record and leaves the limit cycle to the plant.

The rule (:func:`fit_with_varying_bias`, and :func:`fit_drifting` as the refinement uses it):

1. Gate: the per-cycle δ of eq. (6), read from the recorded command's switches, drifts beyond tolerance and
   noise (:func:`selfosc_mav.ident.drift.assess_drift`). A stationary record keeps today's constant-δ fit,
   bit for bit, at no cost. A record too short for that test to clear (under four analysed cycles) is tried
   with δ(t) after its constant fit only if that fit leaves more than the noise unexplained, and slowly
   (:func:`poor_and_uncleared`).
2. Evidence: each spacing, coarse to fine, is fitted and replaces the best so far only if its F statistic
   ΔSSR/Δp / (SSR/dof) ≥ :data:`BIAS_MIN_F` *and* it lowers the sum of squared residuals by at least
   :data:`BIAS_MIN_GAIN` (the samples are correlated, so the F statistic alone overstates the evidence).

On a record the gate calls drifting, :func:`fit_drifting` fits δ(t) *first*, with the actuator lag and the
delay decided on that model, and the constant-δ fit only as the evidence's reference (pure delay, one
Levenberg–Marquardt run from the describing function, a small budget of evaluations:
:data:`selfosc_mav.ident.refine.REFERENCE_EVALUATIONS`, named in the kept fit's message). The full constant-δ
search (the lag's three starts and the restarts) is run only if the evidence rejects δ(t). Why: under a
constant δ the drift reads as delay (issue 13: 30–260 ms where there is none), so the lag search of every
structure ran on a phantom and cost most of the analysis (FALCON yaw, 30 % current, one record: 757 of 832 s
profiled; 56.7 CPU s before, 11.6 after), for a fit that the varying bias then replaced. A truncated reference
can only have a higher SSR than its optimum: the F test is then easier to pass than against the full search,
which the gate (a smooth drift of δ beyond 6 σ of noise) has already made the likely outcome.

Pure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Literal

import numpy as np
from scipy.optimize import least_squares

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.drift import (
    CycleSeries,
    DriftState,
    DriftVerdict,
    assess_drift,
    is_drift_note,
    measurement_noise,
)
from selfosc_mav.ident.forward_model import hermite, simulate_nodes
from selfosc_mav.ident.refined_fit import PARAMETER_NAMES, RefinedFit
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.segment import BiasKnots, PreparedSegment, RecordSegment, oscillation_period, prepare_segment

__all__ = ["BIAS_MODES", "BiasKnots", "BiasMode", "bias_evidence", "command_cycles", "command_drift",
           "drifting_output_error", "fit_drifting", "fit_with_varying_bias", "is_drifting", "knots_for",
           "knotted", "poor_and_uncleared", "record_drift_note", "slow_share", "uncleared"]

BiasMode = Literal["auto", "off", "on"]
#: ``"auto"``: the rule of this module; ``"off"``: constant δ always; ``"on"``: skip the gate (the evidence rule
#: still decides).
BIAS_MODES: tuple[BiasMode, ...] = ("auto", "off", "on")
#: Knot spacings tried, in oscillation periods, coarse to fine (None: one interval over the record, a cubic).
#: One: cubic B-splines four periods apart follow a current of period ≥ ~10 oscillation periods to < 1 % of
#: its amplitude ((ωh)⁴/384 for a sinusoid) and have no content at the oscillation's harmonics; each spacing
#: costs a fit of the record with K + 2 more parameters.
KNOT_PERIODS: tuple[float | None, ...] = (4.0,)
#: Least F statistic for a finer bias to replace the best so far (25 ≈ 5 σ, as LAG_MIN_F).
BIAS_MIN_F = 25.0
#: Least relative drop of the sum of squared residuals for a finer bias to replace the best so far.
BIAS_MIN_GAIN = 0.2
#: A constant fit with a relative residual above this is no start for the varying-bias fits.
POOR_FIT = 0.1

#: A constant-δ fit of a record too short for the drift test is challenged by δ(t) (:func:`poor_and_uncleared`)
#: when its RMS residual exceeds this many σ of the measurement noise ...
UNEXPLAINED_NOISE = 3.0
#: ... and this fraction of the signal's RMS (noise-free records: the forward model's own error stays below),
UNEXPLAINED_MIN = 0.01
#: ... and a record's residual is slow: more than this share of it survives the average over one period
#: (:func:`slow_share`).
SLOW_SHARE = 0.3

FitFunction = Callable[[list[PreparedSegment], dict[str, float]], RefinedFit]


def knots_for(p: PreparedSegment, spacing_s: float | None, cycles: CycleSeries | None = None) -> BiasKnots:
    """Equal knot intervals over the fitted samples, as close to ``spacing_s`` as fits (None: one interval).

    With ``cycles`` (per-cycle δ of eq. 6) the coefficients start at their least-squares fit to δ_i − mean.
    """
    t0, t1 = float(p.t[0]), float(p.t[-1])
    k = 1 if spacing_s is None else max(1, round((t1 - t0) / spacing_s))
    knots = BiasKnots(t0, t1, k)
    if cycles is None or len(cycles.delta) < knots.count:
        return knots
    d = np.asarray(cycles.delta) - float(np.mean(cycles.delta))
    a = knots.basis(np.asarray(cycles.times_s))
    coeffs = np.linalg.lstsq(a, d, rcond=None)[0]
    return BiasKnots(t0, t1, k, tuple(float(c) for c in coeffs))


def _relay_levels(p: PreparedSegment) -> tuple[float, float]:
    """The relay's high and low command of the fitted part: the medians of the command changes above and below
    their middle. Not the extremes: a chained record (RelayExperiment.run_chain) opens with the experiment
    before's level for a sample, and FALCON heave's 0.25 relay after a 0.5 one then read as no cycle at all."""
    u = p.change_u[p.change_t >= p.t[0]]
    if u.size == 0:
        return 0.0, 0.0
    middle = 0.5 * (float(np.max(u)) + float(np.min(u)))
    upper, lower = u[u > middle], u[u < middle]
    return (float(np.median(upper)) if upper.size else middle), (float(np.median(lower)) if lower.size else middle)


def command_cycles(p: PreparedSegment) -> tuple[CycleSeries, RelaySettings]:
    """Per-cycle δ (eq. 6) from the command's switches and x's peaks, and the relay the command shows.

    The relay's two levels are those the command takes most in the fitted part (:func:`_relay_levels`; C
    half their difference, the offset their mean); a cycle is a high phase and the low phase after it; the
    first cycle (start-up transient) is left out.
    Switch times are the samples the command changed at: the noise model's sampling term covers their jitter.
    """
    hi, lo = _relay_levels(p)
    # x_a is not in a prepared record; it only enters the noise model's slope (floored at 0.1 X_m there)
    settings = RelaySettings(hysteresis=1e-12, amplitude=max(0.5 * (hi - lo), 1e-12), offset=0.5 * (hi + lo))
    levels = np.where(p.change_u >= settings.offset + 0.5 * settings.amplitude, 1,
                      np.where(p.change_u <= settings.offset - 0.5 * settings.amplitude, -1, 0))  # fmt: skip
    sw_t = p.change_t[levels != 0]
    sw_s = levels[levels != 0]
    rows = []
    for i in range(len(sw_t) - 2):
        if sw_s[i] != 1 or sw_s[i + 1] != -1 or sw_s[i + 2] != 1 or sw_t[i] < p.t[0]:
            continue
        a, b, c = (int(np.searchsorted(p.t, v)) for v in (sw_t[i], sw_t[i + 1], sw_t[i + 2]))
        if b - a < 2 or c - b < 2:
            continue
        # x = −error rises while the command is high: its peak in the low phase, its trough in the high one
        peak, trough = float(np.max(p.y[b:c])), float(np.min(p.y[a:b]))
        t_high, t_low = float(sw_t[i + 1] - sw_t[i]), float(sw_t[i + 2] - sw_t[i + 1])
        rows.append((0.5 * (sw_t[i] + sw_t[i + 2]), settings.offset + settings.amplitude * (t_high - t_low)
                     / (t_high + t_low), 0.5 * (peak + trough), 0.5 * (peak - trough), t_high + t_low))  # fmt: skip
    cols = list(zip(*rows[1:], strict=True)) if len(rows) > 1 else [(), (), (), (), ()]
    return CycleSeries(*(tuple(float(v) for v in col) for col in cols)), settings


#: Cycles per window of the drift test on a record (as the live tracker's ``drift_window``): a record longer
#: than a current's period is no smooth curve as a whole, but every window of it is.
DRIFT_WINDOW = 8


def command_drift(p: PreparedSegment) -> DriftVerdict:
    """The drift test (:func:`~selfosc_mav.ident.drift.assess_drift`) on windows of a prepared record's cycles:
    the first drifting window's verdict, else the last window's."""
    series, settings = command_cycles(p)
    noise = measurement_noise(p.t, p.y)
    n = len(series.delta)
    verdict = assess_drift(series, settings, noise, window=DRIFT_WINDOW)
    for end in range(min(n, DRIFT_WINDOW), n, 2):
        head = CycleSeries(*(values[:end] for values in (series.times_s, series.delta, series.centre,
                                                         series.amplitude, series.period_s)))  # fmt: skip
        early = assess_drift(head, settings, noise, window=DRIFT_WINDOW)
        if early.state == DriftState.DRIFTING:
            return early
    return verdict


def _ssr(fit: RefinedFit) -> float:
    return fit.rms_residual**2 * fit.samples


def _params(fit: RefinedFit) -> int:
    return len(fit.covariance) if fit.covariance is not None else 0


def record_drift_note(segment: RecordSegment, what: str, notes: Sequence[str]) -> str | None:
    """The drift warning of the offline gate (:func:`command_drift`) for a record whose notes carry none.

    The live test warns only when the last window it looked at still drifted; an experiment stopped by its
    steady test or its cycle cap while a window before drifted is warned of here (BlueROV2 heave under a 45 s
    current: exp 2 stopped by max_cycles, δ of eq. (6) from −0.014 to −0.144 and back, no warning, α +13 %).
    """
    if any(is_drift_note(n) for n in notes):
        return None
    try:
        verdict = command_drift(prepare_segment(segment))
    except IdentificationError:
        return None
    return verdict.note(what)


#: Fewest analysed cycles on which the drift test clears a record as stationary: on three it judges by a strict
#: rule made not to raise false alarms (:data:`selfosc_mav.ident.drift.MIN_CYCLES`), not to vouch for a record
#: (BlueROV2 yaw under a 45 s current near its peak: three cycles within 1.3 % of C, yet δ(t) explained 93 %
#: of the constant fit's residual, and the run's α went from −71 % to −0.1 %).
CLEAR_CYCLES = 4


def uncleared(prepared: Sequence[PreparedSegment]) -> bool:
    """Whether some record is too short for the drift test to clear it (:data:`CLEAR_CYCLES`)."""
    return any(command_drift(p).cycles < CLEAR_CYCLES for p in prepared)


def poor_and_uncleared(constant: RefinedFit, prepared: Sequence[PreparedSegment], mode: BiasMode = "auto") -> bool:
    """Whether a constant-δ fit is to be challenged by δ(t) although the gate of rule 1 did not open.

    A record of two or three analysed cycles (the short stops of issue 13's time target) is too short for the
    per-cycle test to clear (:func:`uncleared`); a current then shows only in the fit: a constant δ leaves
    more unexplained than the measurement noise (:data:`UNEXPLAINED_NOISE` σ of
    :func:`~selfosc_mav.ident.drift.measurement_noise`) and than :data:`UNEXPLAINED_MIN` of the signal
    (FALCON and BlueROV2 under a 45 s current at 30 % of the relay: 2–43 % of the signal, where a stationary
    record's fit leaves its noise), and what it leaves is slow (:func:`slow_share`: a misfit of the drag law
    repeats every period). The evidence rule still decides. Only there: on the longer records of the real
    firmware (../shared/ardusub-sitl-traces/companion, still water) a constant δ leaves 2–33 % unexplained by
    unmodelled dynamics, which a δ(t) would then absorb (the disturbed yaw record's α −38 %, the heave runs'
    reverse ratio lost).
    """
    if mode != "auto" or constant.relative_residual <= UNEXPLAINED_MIN or not uncleared(prepared):
        return False
    noise = max(measurement_noise(p.t, p.y).std for p in prepared)
    if not constant.rms_residual > UNEXPLAINED_NOISE * noise:
        return False
    period = oscillation_period(list(prepared))
    return any(slow_share(p, constant, i, period) > SLOW_SHARE for i, p in enumerate(prepared))


def slow_share(p: PreparedSegment, fit: RefinedFit, index: int = 0, period: float | None = None) -> float:
    """RMS of a fit's residual averaged over one oscillation period, over the residual's RMS, on record ``index``.

    A current is slow: what a constant δ leaves of it survives the average over a period. A misfit of the plant
    (a drag law the record does not follow, a delay) repeats every period and averages out (FALCON yaw, a
    quadratic-only fit of its affine plant in still water: 0.14; the drift benchmark's short records under a
    45 s current: 0.57–0.84; white noise: about √(Δt/T)).
    """
    period = oscillation_period([p]) if period is None else period
    x0, v0 = fit.initial_states[index]
    with np.errstate(all="ignore"):
        nt, nx, nv = simulate_nodes(p, fit.alpha, fit.k_lin, fit.k_quad, fit.delta, fit.delay_s, x0, v0,
                                    max(period / 50.0, 1e-4), fit.lag_s)  # fmt: skip
        r = hermite(nt, nx, nv, p.t) - p.y
    if not np.all(np.isfinite(r)):
        return 0.0
    # running mean over [t − T/2, t + T/2] from the trapezoid integral of r
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(p.t))])
    inside = (p.t - 0.5 * period >= p.t[0]) & (p.t + 0.5 * period <= p.t[-1])
    if not np.any(inside):
        return 0.0
    t = p.t[inside]
    averaged = (np.interp(t + 0.5 * period, p.t, integral) - np.interp(t - 0.5 * period, p.t, integral)) / period
    total = float(np.sqrt(np.mean(np.square(r[inside]))))
    return float(np.sqrt(np.mean(np.square(averaged)))) / total if total > 0.0 else 0.0


def is_drifting(prepared: Sequence[PreparedSegment], mode: BiasMode = "auto") -> bool:
    """Whether the varying bias is to be tried: the gate of rule 1 (``"on"``: always; ``"off"``: never)."""
    if mode not in BIAS_MODES:
        raise ConfigError(f"bias mode must be one of {BIAS_MODES}, got {mode!r}")
    if mode == "off" or not prepared:
        return False
    return mode == "on" or any(command_drift(p).state == DriftState.DRIFTING for p in prepared)


def knotted(prepared: Sequence[PreparedSegment], spacing_periods: float | None = KNOT_PERIODS[0]
            ) -> list[PreparedSegment]:  # fmt: skip
    """The records with bias knots ``spacing_periods`` oscillation periods apart (None: one interval), their
    coefficients started at the per-cycle δ of eq. (6) (:func:`knots_for`)."""
    period = oscillation_period(list(prepared))
    spacing = None if spacing_periods is None else spacing_periods * period
    return [replace(p, bias_knots=knots_for(p, spacing, command_cycles(p)[0])) for p in prepared]


def bias_evidence(reference: RefinedFit, candidate: RefinedFit) -> float | None:
    """Rule 2: the F statistic of ``candidate`` (more parameters) over ``reference`` if it passes, else None."""
    extra = _params(candidate) - _params(reference)
    dof = max(candidate.samples - _params(candidate), 1)
    ssr_ref, ssr_new = _ssr(reference), _ssr(candidate)
    f_stat = (ssr_ref - ssr_new) / max(extra, 1) / max(ssr_new / dof, 1e-300)
    if not math.isfinite(f_stat) or f_stat < BIAS_MIN_F or ssr_new > (1.0 - BIAS_MIN_GAIN) * ssr_ref:
        return None
    return f_stat


def fit_drifting(
    prepared: Sequence[PreparedSegment], varying: Callable[[list[PreparedSegment]], RefinedFit],
    reference: Callable[[], RefinedFit], full_constant: Callable[[], RefinedFit],
) -> RefinedFit:  # fmt: skip
    """On a drifting record: the δ(t) fit if the evidence keeps it, else the full constant-δ fit (module docstring).

    Parameters
    ----------
    prepared : sequence of PreparedSegment
        The records (without knots).
    varying : callable
        ``varying(knotted_records)`` → the δ(t) fit, lag and delay decided on it.
    reference : callable
        The cheap constant-δ fit the evidence compares against.
    full_constant : callable
        The constant-δ fit as on a stationary record (only called if the evidence rejects δ(t)).
    """
    records = knotted(prepared)
    counts = "+".join(str(p.bias_knots.count) for p in records if p.bias_knots is not None)
    try:
        candidate = varying(records)
    except IdentificationError:
        return full_constant()  # a failed candidate is no evidence
    try:
        ref = reference()
    except IdentificationError:
        ref = None
    f_stat = bias_evidence(ref, candidate) if ref is not None else None
    if f_stat is None:
        return full_constant()
    evaluations = candidate.evaluations + (ref.evaluations if ref is not None else 0)
    return candidate.model_copy(update={
        "varying_bias": True,
        "message": f"{candidate.message}; varying bias: knots every {KNOT_PERIODS[0]:g} periods ({counts} "
                   f"coefficients, F = {f_stat:.0f} against the constant δ of {ref.evaluations if ref else 0} "
                   "evaluations)",
        "evaluations": evaluations})  # fmt: skip


def fit_with_varying_bias(
    prepared: Sequence[PreparedSegment], constant: RefinedFit, fit: FitFunction, mode: BiasMode = "auto",
    start: dict[str, float] | None = None,
) -> RefinedFit:  # fmt: skip
    """The constant-δ fit, or a fit with a varying δ(t) where the record drifts and the evidence says so.

    Parameters
    ----------
    prepared : sequence of PreparedSegment
        The records as the constant fit saw them.
    constant : RefinedFit
        The constant-δ fit of the same structure (its values start the others).
    fit : callable
        ``fit(prepared_with_knots, start)`` → RefinedFit: the least-squares problem with the lag and delay
        settings of the constant fit (:func:`selfosc_mav.ident.output_error.fit_output_error`, partially applied).
    mode : {"auto", "off", "on"}
        :data:`BIAS_MODES`.
    start : dict, optional
        The constant fit's own start values (the describing function's): the first varying-bias fit starts
        there instead when the constant fit is poor (relative residual above :data:`POOR_FIT`), as it is on a
        strongly drifting record.

    Returns
    -------
    RefinedFit
        ``constant`` itself unless a varying bias was kept; then its δ is the mean bias δ₀ and its message
        names the knots and the evidence.
    """
    if mode not in BIAS_MODES:
        raise ConfigError(f"bias mode must be one of {BIAS_MODES}, got {mode!r}")
    if mode == "off" or not prepared:
        return constant
    if mode == "auto":
        verdicts = [command_drift(p) for p in prepared]
        if not any(v.state == DriftState.DRIFTING for v in verdicts):
            return constant
    period = oscillation_period(list(prepared))
    fallback = {n: constant.value(n) for n in PARAMETER_NAMES}
    if start is not None and constant.relative_residual > POOR_FIT:
        fallback = {**fallback, **{n: start[n] for n in ("alpha", "k_lin", "k_quad", "delta") if n in start}}
    best, best_label = constant, "constant"
    tried: set[tuple[int, ...]] = set()
    evaluations = constant.evaluations
    cycles = [command_cycles(p)[0] for p in prepared]
    for spacing in KNOT_PERIODS:
        knotted = [replace(p, bias_knots=knots_for(p, None if spacing is None else spacing * period, c))
                   for p, c in zip(prepared, cycles, strict=True)]  # fmt: skip
        counts = tuple(p.bias_knots.count for p in knotted if p.bias_knots is not None)
        if counts in tried:
            continue
        tried.add(counts)
        good = best is not constant and best.relative_residual <= POOR_FIT
        begin = {n: best.value(n) for n in PARAMETER_NAMES} if good else fallback
        try:
            candidate = fit(knotted, begin)
        except IdentificationError:  # a failed candidate is no evidence: the best so far stands
            continue
        evaluations += candidate.evaluations
        extra = _params(candidate) - _params(best)
        dof = max(candidate.samples - _params(candidate), 1)
        ssr_best, ssr_new = _ssr(best), _ssr(candidate)
        f_stat = (ssr_best - ssr_new) / max(extra, 1) / max(ssr_new / dof, 1e-300)
        if not math.isfinite(f_stat) or f_stat < BIAS_MIN_F or ssr_new > (1.0 - BIAS_MIN_GAIN) * ssr_best:
            continue
        label = "trend" if spacing is None else f"knots every {spacing:g} periods"
        best, best_label = candidate, f"{label} ({'+'.join(map(str, counts))} coefficients, F = {f_stat:.0f})"
    if best is constant:
        return constant
    return best.model_copy(update={"varying_bias": True, "message": f"{best.message}; varying bias: {best_label}",
                                   "evaluations": evaluations})  # fmt: skip


def drifting_output_error(segment: RecordSegment, alpha: float, k_lin: float, k_quad: float, delta: float,
                          delay_s: float, lag_s: float = 0.0, *, varying: bool = False) -> float | None:  # fmt: skip
    """RMS output error of fixed α and drag with the initial state *and* the whole bias δ(t) fitted (δ₀ from
    ``delta`` on).

    For comparing two parameter sets on equal terms on a drifting record (the refined fit against the
    describing function, :mod:`selfosc_mav.ident.fit_choice`): with a constant δ both are swamped by the
    drift. None when the record does not drift (:func:`command_drift`) and ``varying`` is False (the fit
    compared kept a δ(t) on a record too short for that test, :func:`poor_and_uncleared`): the caller's
    constant-δ error holds.
    """
    p = prepare_segment(segment)
    if not varying and command_drift(p).state != DriftState.DRIFTING:
        return None
    period = oscillation_period([p])
    knots = knots_for(p, KNOT_PERIODS[0] * period if KNOT_PERIODS[0] is not None else None, command_cycles(p)[0])
    h_max = max(period / 50.0, 1e-4)
    big = 1e3 * max(float(np.ptp(p.y)), 1e-9)

    def residual(theta: np.ndarray) -> np.ndarray:
        bias = knots.function([float(c) for c in theta[3:]])
        with np.errstate(all="ignore"):
            nt, nx, nv = simulate_nodes(p, alpha, k_lin, k_quad, float(theta[2]), delay_s, float(theta[0]),
                                        float(theta[1]), h_max, max(lag_s, 0.0), bias)  # fmt: skip
            r = hermite(nt, nx, nv, p.t) - p.y
        return np.where(np.isfinite(r), np.clip(r, -big, big), big)

    start = [p.x0, p.v0, delta, *(knots.start or (0.0,) * knots.count)]
    result = least_squares(residual, start, max_nfev=100, x_scale="jac")
    return float(np.sqrt(np.mean(np.square(result.fun))))

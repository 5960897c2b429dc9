"""Is the relay limit cycle stationary? Per-cycle bias, centre, amplitude and period, and a typed verdict.

The paper's estimates (eqs. 3–6) assume a settled oscillation of a time-invariant plant. A slowly varying
disturbance (a current drifting over tens of seconds) breaks that while leaving the amplitude and the period
almost unchanged, so the steady-state test (:func:`~selfosc_mav.ident.steady.is_steady`) does not see it. It
moves the balance of the half-periods instead: eq. (6), δ_i = offset + C·(T_H,i − T_L,i)/(T_H,i + T_L,i), read
cycle by cycle, follows the bias; the centre of the swing (peak_high + peak_low)/2 moves with it.

Test: over the cycles looked at, δ has drifted when a smooth curve in time (a line through four cycles, a
parabola through more) explains most of its variance (R² ≥ :data:`R2_MIN`: a drift is smooth, an irregular
cycle is not) and that curve's range exceeds both a tolerance that matters (a fraction of the relay amplitude
C) and what the measured noise explains. The centre, the amplitude and the period are reported with it (range
or relative spread beyond their tolerance and noise), as what else moved. The noise model is
first order: measurement noise σ_e and the sampling interval Δt jitter each switch time by
σ_t² = (σ_e/|ė|)² + Δt²/12, with |ė| = ω·√(X_m² − x_a²) the error's slope at the threshold (sine
approximation); then σ(δ_i) = C·√6·σ_t/T (T_H − T_L = t₁ − 2t₂ + t₃), σ(T_i) = √2·σ_t, and a centre or
amplitude of two peaks has √(σ_e²/2 + (|ė|Δt)²/12) (the relay decides at a sample: the switch, and the peak
after it, move with that jitter) plus the peak's own sampling error X_m(ωΔt)²/8.

Pure: no I/O, no clock. Units: δ in command units, centre and amplitude in the error's units (rad or m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.samples import validated_series

if TYPE_CHECKING:  # limit_cycle imports the tracker, which imports this module
    from selfosc_mav.ident.limit_cycle import LimitCycle

__all__ = [
    "DRIFT_NOTE_MARK",
    "CycleSeries",
    "DriftState",
    "DriftTolerances",
    "DriftVerdict",
    "NoiseLevel",
    "assess_drift",
    "cycle_delta",
    "is_drift_note",
    "measurement_noise",
    "series_of",
]

#: Fewest cycles a verdict is given on. Three (the evidence rule may stop after three analysed cycles) are
#: judged strictly: δ monotonic over them and moved by twice the tolerance; four and more by a smooth curve.
MIN_CYCLES = 3
#: A range beyond this many per-cycle noise standard deviations is not noise (the range of 8 normal draws is
#: below 5.4 σ with 99.9 % probability).
K_RANGE = 6.0
#: Least share of the per-cycle δ's variance a line or parabola in time must explain for a drift: a slow
#: disturbance moves δ smoothly; the ArduSub SITL records of ../shared/ardusub-sitl-traces/companion, whose
#: cycles scatter by up to 36 % of C without any current, stay below 0.4.
R2_MIN = 0.6


#: The words every drift note carries (:meth:`DriftVerdict.note`), for finding it among a record's notes.
DRIFT_NOTE_MARK = "was not stationary"


def is_drift_note(text: str) -> bool:
    """Whether a note (a record's or a report's) is the drift warning of :meth:`DriftVerdict.note`."""
    return DRIFT_NOTE_MARK in text


class DriftState(StrEnum):
    """The verdict of :func:`assess_drift`."""

    STATIONARY = "stationary"
    DRIFTING = "drifting"
    TOO_FEW_CYCLES = "too_few_cycles"


@dataclass(frozen=True)
class DriftTolerances:
    """What change matters: δ as a fraction of C, the centre as a fraction of X_m, amplitude and period relative."""

    delta_fraction: float = 0.05
    centre_fraction: float = 0.10
    amplitude_rel: float = 0.10
    period_rel: float = 0.10


@dataclass(frozen=True)
class NoiseLevel:
    """Measurement noise of the error σ_e (units of the error) and the mean sampling interval Δt [s]."""

    std: float = 0.0
    sample_interval_s: float = 0.0


@dataclass(frozen=True)
class CycleSeries:
    """Per-cycle quantities of a limit cycle, oldest first (one entry per full cycle)."""

    times_s: tuple[float, ...]
    """Middle of each cycle [s] (any origin)."""
    delta: tuple[float, ...]
    """Eq. (6) per cycle [command units]."""
    centre: tuple[float, ...]
    """(peak_high + peak_low)/2 per cycle [units of the error]."""
    amplitude: tuple[float, ...]
    period_s: tuple[float, ...]


@dataclass(frozen=True)
class DriftVerdict:
    """Whether the limit cycle was stationary over ``cycles`` cycles, with the numbers behind it.

    Ranges are max − min over the cycles; ``delta_trend`` is the least-squares slope times the span (the
    change a straight line explains); the ``*_noise`` values are the per-cycle standard deviations the noise
    model expects (module docstring). ``reasons`` names the drift of δ and what else moved with it.
    """

    state: DriftState
    cycles: int
    relay_amplitude: float
    delta_range: float = 0.0
    delta_trend: float = 0.0
    delta_noise: float = 0.0
    centre_range: float = 0.0
    centre_noise: float = 0.0
    amplitude_spread: float = 0.0
    period_spread: float = 0.0
    span_s: float = 0.0
    reasons: tuple[str, ...] = ()

    @property
    def stationary(self) -> bool:
        """False only on a drift seen (too few cycles is not a drift)."""
        return self.state != DriftState.DRIFTING

    def note(self, what: str = "the limit cycle") -> str | None:
        """The warning line for a report or record (None unless drifting)."""
        if self.state != DriftState.DRIFTING:
            return None
        return (
            f"{what} {DRIFT_NOTE_MARK} over {self.cycles} cycles ({self.span_s:.0f} s): "
            f"{'; '.join(self.reasons)}. A slowly varying disturbance (a current) was acting: α and the drag "
            "from the describing function are biased; the refinement models a varying δ(t) when the evidence "
            "supports it. Repeat the experiment in calmer water, or with a larger relay amplitude"
        )


def cycle_delta(settings: RelaySettings, t_high_s: float, t_low_s: float) -> float:
    """Eq. (6) for one cycle: δ = offset + C·(T_H − T_L)/(T_H + T_L) [command units]."""
    return settings.offset + settings.amplitude * (t_high_s - t_low_s) / (t_high_s + t_low_s)


def series_of(cycle: LimitCycle, settings: RelaySettings) -> CycleSeries:
    """The per-cycle quantities of a measured limit cycle (its cycles used)."""
    ends = np.cumsum(cycle.periods)
    mids = ends - 0.5 * np.asarray(cycle.periods)
    return CycleSeries(
        times_s=tuple(float(v) for v in mids),
        delta=tuple(cycle_delta(settings, h, lo) for h, lo in zip(cycle.t_high, cycle.t_low, strict=True)),
        centre=tuple(0.5 * (h + lo) for h, lo in zip(cycle.peaks_high, cycle.peaks_low, strict=True)),
        amplitude=cycle.amplitudes,
        period_s=cycle.periods,
    )


def measurement_noise(time_s: ArrayLike, values: ArrayLike) -> NoiseLevel:
    """σ of white measurement noise from a smooth signal: each sample against the line through its neighbours.

    r_k = e_k − (w₋ e_{k−1} + w₊ e_{k+1}) with linear-interpolation weights has variance σ²(1 + w₋² + w₊²)
    for white noise, and only the curvature e''·Δt²/4 of a smooth signal (negligible at telemetry rates). The
    median keeps a relay switch or an outlier from inflating it (normal consistency 1.4826·MAD).
    """
    t, e = validated_series(time_s, values=values)
    if t.size < 5:
        return NoiseLevel(0.0, float(np.mean(np.diff(t))) if t.size > 1 else 0.0)
    h0 = t[1:-1] - t[:-2]
    h1 = t[2:] - t[1:-1]
    w_prev = h1 / (h0 + h1)
    w_next = h0 / (h0 + h1)
    r = (e[1:-1] - (w_prev * e[:-2] + w_next * e[2:])) / np.sqrt(1.0 + w_prev**2 + w_next**2)
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    return NoiseLevel(std=sigma, sample_interval_s=float(np.mean(np.diff(t))))


def _trend(times: np.ndarray, values: np.ndarray) -> float:
    """Least-squares slope × span (the change a straight line explains)."""
    dt = times - times.mean()
    sxx = float(dt @ dt)
    return float(dt @ (values - values.mean())) / sxx * float(times[-1] - times[0]) if sxx > 0.0 else 0.0


def _smooth(times: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    """(range, R²) of the least-squares line (4 points) or parabola (5 and more) through the values."""
    dt = times - times.mean()
    fitted = np.polyval(np.polyfit(dt, values, 2 if values.size >= 5 else 1), dt)
    ss_tot = float(np.sum((values - values.mean()) ** 2))
    r2 = 1.0 - float(np.sum((values - fitted) ** 2)) / ss_tot if ss_tot > 0.0 else 0.0
    return float(np.ptp(fitted)), r2


def _rel_spread(values: np.ndarray) -> float:
    mean = float(np.mean(values))
    return float(np.ptp(values)) / abs(mean) if mean != 0.0 else math.inf


def assess_drift(
    series: CycleSeries,
    settings: RelaySettings,
    noise: NoiseLevel = NoiseLevel(),
    tolerances: DriftTolerances = DriftTolerances(),
    window: int | None = None,
) -> DriftVerdict:
    """Stationarity of a limit cycle from its per-cycle quantities (module docstring for the test).

    Parameters
    ----------
    series : CycleSeries
        Per-cycle quantities (:func:`series_of`), oldest first.
    settings : RelaySettings
        The relay (x_a, C, offset).
    noise : NoiseLevel
        Measurement noise and sampling interval (:func:`measurement_noise`).
    tolerances : DriftTolerances
        Changes below these are not a drift, whatever the noise.
    window : int, optional
        Look only at the last ``window`` cycles (None: all).

    Returns
    -------
    DriftVerdict
        ``too_few_cycles`` below :data:`MIN_CYCLES` cycles.
    """
    first = 0 if window is None else max(len(series.delta) - window, 0)
    times = np.asarray(series.times_s[first:], dtype=float)
    n = times.size
    c = settings.amplitude
    if n < MIN_CYCLES:
        return DriftVerdict(DriftState.TOO_FEW_CYCLES, n, c)
    delta = np.asarray(series.delta[first:], dtype=float)
    centre = np.asarray(series.centre[first:], dtype=float)
    amp = np.asarray(series.amplitude[first:], dtype=float)
    period = np.asarray(series.period_s[first:], dtype=float)
    x_m, t_mean = float(np.mean(amp)), float(np.mean(period))
    omega = 2.0 * math.pi / t_mean
    slope = omega * math.sqrt(max(x_m**2 - settings.hysteresis**2, (0.1 * x_m) ** 2))
    dt = noise.sample_interval_s
    sigma_t = math.sqrt((noise.std / slope) ** 2 + dt * dt / 12.0) if slope > 0.0 else math.inf
    sigma_delta = c * math.sqrt(6.0) * sigma_t / t_mean
    # a peak moves with the decision's sampling jitter too (the error's slope at the switch times Δt/√12)
    sigma_peak = math.sqrt(noise.std**2 / 2.0 + (slope * dt) ** 2 / 12.0) + x_m * (omega * dt) ** 2 / 8.0
    sigma_period = math.sqrt(2.0) * sigma_t

    d_range = float(np.ptp(delta))
    d_trend = _trend(times, delta)
    d_smooth, d_r2 = _smooth(times, delta)
    d_tol = tolerances.delta_fraction * c
    if n == 3:  # no curve through three points means anything: monotonic and twice the tolerance
        steps = np.diff(delta)
        d_smooth, d_r2, d_tol = d_range, (1.0 if bool(np.all(steps > 0) or np.all(steps < 0)) else 0.0), 2 * d_tol
    reasons: list[str] = []
    # the verdict rests on δ: a drifting current moves it first; an irregular (rough) series is not a drift
    if d_smooth > d_tol and d_smooth > K_RANGE * sigma_delta and d_r2 >= R2_MIN:
        reasons.append(
            f"the bias δ of eq. (6) moved by {100 * d_smooth / c:.0f} % of the relay amplitude, smoothly "
            f"(R² {d_r2:.2f}; trend {100 * d_trend / c:+.0f} %; noise explains {100 * K_RANGE * sigma_delta / c:.1f} %)"
        )
    c_range = float(np.ptp(centre))
    a_spread = _rel_spread(amp)
    p_spread = _rel_spread(period)
    if reasons:  # what else moved with it, for the note
        if c_range > tolerances.centre_fraction * x_m and c_range > K_RANGE * sigma_peak:
            reasons.append(f"the centre of the swing moved by {100 * c_range / x_m:.0f} % of the amplitude")
        if a_spread > tolerances.amplitude_rel and a_spread * x_m > K_RANGE * sigma_peak:
            reasons.append(f"the amplitude varied by {100 * a_spread:.0f} %")
        if p_spread > tolerances.period_rel and p_spread * t_mean > K_RANGE * sigma_period:
            reasons.append(f"the period varied by {100 * p_spread:.0f} %")
    return DriftVerdict(
        state=DriftState.DRIFTING if reasons else DriftState.STATIONARY,
        cycles=n, relay_amplitude=c, delta_range=d_range, delta_trend=d_trend, delta_noise=sigma_delta,
        centre_range=c_range, centre_noise=sigma_peak, amplitude_spread=a_spread, period_spread=p_spread,
        span_s=float(times[-1] - times[0] + 0.5 * (period[0] + period[-1])), reasons=tuple(reasons),
    )  # fmt: skip



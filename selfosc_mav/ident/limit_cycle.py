"""Limit-cycle analysis of a recorded relay oscillation (paper sections 2.1 and 2.2, Fig. 2).

From a sampled record of the error the relay saw (e = x_ref − x) and the output it commanded, this finds the
relay switches, the half-periods T_H and T_L, the peaks of each cycle, the amplitude X_m about the
oscillation centre and the frequency ω, all per cycle so that the result carries its own scatter.

Times are vehicle times in seconds; irregular sampling is fine. Switch times are the instants the error
crossed the relay threshold (±x_a), interpolated linearly between the two samples around the crossing, so
they do not jitter with the sampling. The samples at which the recorded output actually changed are kept
as well; their mean lag behind the crossings is reported (``switch_lag_s``) as a measure of the decision
delay visible in the record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.cycle_tracker import LimitCycleTracker
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.samples import validated_series
from selfosc_mav.ident.steady import is_steady, relative_spread

# LimitCycleTracker (the live experiment's cheap bookkeeping) and the steady test live in their own modules;
# they are importable from here, where the experiment and the tests have always found them.
__all__ = ["LimitCycle", "LimitCycleTracker", "analyze_limit_cycle", "is_steady", "relative_spread"]

FloatArray = NDArray[np.float64]

#: Half-width of the window (fraction of the half-period) in which a peak is refined by a parabola fit.
PEAK_WINDOW_FRACTION = 0.15


@dataclass(frozen=True)
class LimitCycle:
    """A relay limit cycle measured from a record; means over the cycles used, with their scatter.

    Attributes
    ----------
    amplitude : float
        X_m, half the peak-to-peak error, about the oscillation centre (units of the error).
    amplitude_std : float
        Standard deviation of the per-cycle amplitudes.
    omega_rad_s, omega_std : float
        ω = 2π / mean period [rad/s] and the standard deviation of the per-cycle 2π/T.
    period_s, period_std : float
        Mean period [s] and its per-cycle standard deviation.
    t_high_s, t_low_s : float
        Mean time the relay output spent high (T_H) and low (T_L) per cycle [s] (Fig. 2, eq. 6).
    t_high_std, t_low_std : float
        Their per-cycle standard deviations [s].
    centre : float
        Mean of (peak_high + peak_low)/2: the error about which the oscillation swings.
    cycles_used : int
        Number of full cycles the means are taken over.
    steady : bool
        Whether the last ``min_cycles`` cycles passed :func:`is_steady`.
    periods, amplitudes, t_high, t_low, peaks_high, peaks_low : tuple of float
        Per-cycle values of the cycles used, oldest first. A cycle starts at a switch to high.
    switch_times_s : tuple of float
        All relay switch times found in the record (interpolated threshold crossings) [s].
    switch_signs : tuple of int
        The output state each switch went to (+1 high, −1 low).
    switch_lag_s : float
        Mean lag of the recorded output change behind the interpolated crossing [s].
    """

    amplitude: float
    amplitude_std: float
    omega_rad_s: float
    omega_std: float
    period_s: float
    period_std: float
    t_high_s: float
    t_high_std: float
    t_low_s: float
    t_low_std: float
    centre: float
    cycles_used: int
    steady: bool
    periods: tuple[float, ...]
    amplitudes: tuple[float, ...]
    t_high: tuple[float, ...]
    t_low: tuple[float, ...]
    peaks_high: tuple[float, ...]
    peaks_low: tuple[float, ...]
    switch_times_s: tuple[float, ...]
    switch_signs: tuple[int, ...]
    switch_lag_s: float

    @property
    def omegas(self) -> tuple[float, ...]:
        """Per-cycle frequencies 2π/T_i [rad/s]."""
        return tuple(2.0 * math.pi / p for p in self.periods)


def _std(values: FloatArray) -> float:
    return float(np.std(values, ddof=1)) if values.size > 1 else 0.0


def _refine_extreme(t: FloatArray, e: FloatArray, lo: int, hi: int, sign: int) -> float:
    """Extreme of ``sign·e`` over samples lo..hi−1, refined by a least-squares parabola near the raw extreme.

    The parabola averages measurement noise over the samples within ±PEAK_WINDOW_FRACTION of the phase
    length around the raw extreme; if the fit is not concave towards the extreme, or its vertex lies outside
    that window, the raw extreme is returned.
    """
    seg_t = t[lo:hi]
    seg_e = e[lo:hi]
    m = int(np.argmax(sign * seg_e))
    raw = float(seg_e[m])
    width = PEAK_WINDOW_FRACTION * float(seg_t[-1] - seg_t[0])
    sel = np.abs(seg_t - seg_t[m]) <= width
    if int(np.count_nonzero(sel)) < 5 or width <= 0.0:
        return raw
    tau = seg_t[sel] - seg_t[m]
    c2, c1, c0 = np.polyfit(tau / width, seg_e[sel], 2)
    if sign * c2 >= 0.0:
        return raw
    vertex = -c1 / (2.0 * c2)
    if abs(vertex) > 1.0:
        return raw
    return float(c0 - c1 * c1 / (4.0 * c2))


def _validate_record(
    time_s: ArrayLike, relay_input: ArrayLike, relay_output: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    t, e, u = validated_series(time_s, relay_input=relay_input, relay_output=relay_output)
    if t.size < 3:
        raise IdentificationError(f"record has {t.size} samples; a limit cycle needs many more")
    return t, e, u


def _find_switches(
    t: FloatArray, e: FloatArray, u: FloatArray, settings: RelaySettings
) -> tuple[list[float], list[int], list[float]]:
    """Switch times (interpolated crossings), new signs, and lags of the recorded output change."""
    dev = u - settings.offset
    state = np.where(dev >= 0.5 * settings.amplitude, 1, np.where(dev <= -0.5 * settings.amplitude, -1, 0))
    active = np.flatnonzero(state)
    times: list[float] = []
    signs: list[int] = []
    lags: list[float] = []
    if active.size == 0:
        return times, signs, lags
    x_a = settings.hysteresis
    changes = active[1:][state[active[1:]] != state[active[:-1]]]
    prev = int(active[0])
    for k in changes:
        k = int(k)
        s = int(state[k])
        # First sample since the previous switch at which the error is beyond the new threshold.
        beyond = np.flatnonzero(s * e[prev + 1 : k + 1] > x_a)
        t_cross = float(t[k])
        if beyond.size:
            j = prev + 1 + int(beyond[0])
            e0, e1 = s * e[j - 1], s * e[j]
            t_cross = float(t[j - 1] + (x_a - e0) / (e1 - e0) * (t[j] - t[j - 1])) if e0 <= x_a < e1 else float(t[j])
        times.append(t_cross)
        signs.append(s)
        lags.append(float(t[k]) - t_cross)
        prev = k
    return times, signs, lags


def analyze_limit_cycle(
    time_s: ArrayLike,
    relay_input: ArrayLike,
    relay_output: ArrayLike,
    *,
    settings: RelaySettings,
    discard_cycles: int = 1,
    min_cycles: int = 3,
    steady_tol: float = 0.05,
    max_cycles: int | None = None,
) -> LimitCycle:
    """Measure the relay limit cycle in a sampled record.

    Parameters
    ----------
    time_s : array_like
        Vehicle time of each sample [s], strictly increasing, possibly irregular.
    relay_input : array_like
        Error e = x_ref − x the relay saw at each sample (rad or m).
    relay_output : array_like
        Output the relay commanded at each sample (command units). Samples within C/2 of the offset
        (neutral, e.g. while settling before the experiment) are ignored.
    settings : RelaySettings
        The relay's x_a, C and offset.
    discard_cycles : int
        Leading full cycles dropped as start-up transient.
    min_cycles : int
        Full cycles needed after discarding, and cycles looked at by the steady-state test.
    steady_tol : float
        Relative spread allowed by the steady-state test (:func:`is_steady`).
    max_cycles : int, optional
        Use at most this many of the most recent cycles for the means.

    Returns
    -------
    LimitCycle

    Raises
    ------
    IdentificationError
        If the record is malformed or holds fewer than ``discard_cycles + min_cycles`` full cycles.
    """
    if discard_cycles < 0:
        raise ConfigError(f"discard_cycles must be >= 0, got {discard_cycles!r}")
    if min_cycles < 2:
        raise ConfigError(f"min_cycles must be >= 2, got {min_cycles!r}")
    if max_cycles is not None and max_cycles < min_cycles:
        raise ConfigError(f"max_cycles must be >= min_cycles = {min_cycles}, got {max_cycles!r}")
    t, e, u = _validate_record(time_s, relay_input, relay_output)
    sw_t, sw_s, lags = _find_switches(t, e, u, settings)
    # Sample index ranges of each phase between consecutive switches.
    sw_idx = np.searchsorted(t, np.asarray(sw_t, dtype=float), side="right")

    periods: list[float] = []
    amps: list[float] = []
    highs: list[float] = []
    lows: list[float] = []
    t_hi: list[float] = []
    t_lo: list[float] = []
    for i in range(len(sw_t) - 2):
        if sw_s[i] != 1:
            continue
        a, b, c = int(sw_idx[i]), int(sw_idx[i + 1]), int(sw_idx[i + 2])
        if b - a < 1 or c - b < 1:
            continue
        peak_high = _refine_extreme(t, e, a, b, +1)
        peak_low = _refine_extreme(t, e, b, c, -1)
        periods.append(sw_t[i + 2] - sw_t[i])
        t_hi.append(sw_t[i + 1] - sw_t[i])
        t_lo.append(sw_t[i + 2] - sw_t[i + 1])
        highs.append(peak_high)
        lows.append(peak_low)
        amps.append(0.5 * (peak_high - peak_low))

    needed = discard_cycles + min_cycles
    if len(periods) < needed:
        raise IdentificationError(
            f"too few relay switches: found {len(sw_t)} switches giving {len(periods)} full cycles, need "
            f"{needed} full cycles ({discard_cycles} discarded as transient + {min_cycles} analysed), i.e. at "
            f"least {2 * needed + 1} switches"
        )
    first = discard_cycles
    if max_cycles is not None:
        first = max(first, len(periods) - max_cycles)
    p = np.asarray(periods[first:])
    x = np.asarray(amps[first:])
    th = np.asarray(t_hi[first:])
    tl = np.asarray(t_lo[first:])
    hi = np.asarray(highs[first:])
    lo = np.asarray(lows[first:])
    mean_period = float(np.mean(p))
    return LimitCycle(
        amplitude=float(np.mean(x)),
        amplitude_std=_std(x),
        omega_rad_s=2.0 * math.pi / mean_period,
        omega_std=_std(2.0 * math.pi / p),
        period_s=mean_period,
        period_std=_std(p),
        t_high_s=float(np.mean(th)),
        t_high_std=_std(th),
        t_low_s=float(np.mean(tl)),
        t_low_std=_std(tl),
        centre=float(np.mean(0.5 * (hi + lo))),
        cycles_used=int(p.size),
        steady=is_steady(p, x, min_cycles, steady_tol),
        periods=tuple(float(v) for v in p),
        amplitudes=tuple(float(v) for v in x),
        t_high=tuple(float(v) for v in th),
        t_low=tuple(float(v) for v in tl),
        peaks_high=tuple(float(v) for v in hi),
        peaks_low=tuple(float(v) for v in lo),
        switch_times_s=tuple(sw_t),
        switch_signs=tuple(sw_s),
        switch_lag_s=float(np.mean(lags)) if lags else 0.0,
    )

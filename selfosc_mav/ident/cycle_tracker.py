"""Incremental limit-cycle bookkeeping for a live relay experiment.

It tells the experiment when the oscillation is steady; the numbers identified come from the batch analysis
of the whole record afterwards (:func:`selfosc_mav.ident.limit_cycle.analyze_limit_cycle`).
"""

from __future__ import annotations

import math

from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.drift import CycleSeries, DriftState, DriftVerdict, NoiseLevel, assess_drift, cycle_delta
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.steady import is_steady

__all__ = ["LimitCycleTracker"]


class LimitCycleTracker:
    """Cheap incremental limit-cycle bookkeeping for a live experiment.

    Feed every sample with :meth:`add`; after each switch, :attr:`steady` says whether the last
    ``min_cycles`` cycles pass :func:`is_steady`. Peaks are raw sample extremes (no refinement); use
    :func:`analyze_limit_cycle` on the full record for the final numbers.

    Parameters
    ----------
    settings : RelaySettings
        The relay's x_a, C and offset.
    min_cycles : int
        Cycles looked at by the steady-state test.
    steady_tol : float
        Relative spread allowed.
    discard_cycles : int
        Leading full cycles never counted as steady.
    extend_while_drifting : bool
        Make :attr:`hold_stop` True while the cycle is not stationary (:attr:`drift`), so the experiment
        goes on (up to its time limit) instead of stopping on a steady-looking but drifting cycle.
    drift_window : int
        Most recent analysed cycles the drift test looks at.
    """

    def __init__(
        self, settings: RelaySettings, min_cycles: int = 3, steady_tol: float = 0.05, discard_cycles: int = 1,
        *, extend_while_drifting: bool = False, drift_window: int = 8,
    ) -> None:  # fmt: skip
        if min_cycles < 2:
            raise ConfigError(f"min_cycles must be >= 2, got {min_cycles!r}")
        self.settings = settings
        self.min_cycles = min_cycles
        self.steady_tol = steady_tol
        self.discard_cycles = discard_cycles
        self._state = 0
        self._prev: tuple[float, float] | None = None
        self._cross: float | None = None  # interpolated crossing of the threshold of the next switch
        self._extreme = -math.inf  # running extreme of state·e in the current phase
        self._switch_times: list[float] = []
        self._switch_signs: list[int] = []
        self._phase_extremes: list[float] = []  # signed extreme of each finished phase
        self._periods: list[float] = []
        self._amplitudes: list[float] = []
        # per cycle, for the drift test (ident.drift): half-periods, centre, end time
        self.extend_while_drifting = extend_while_drifting
        self.drift_window = drift_window
        self._t_high: list[float] = []
        self._t_low: list[float] = []
        self._centres: list[float] = []
        self._ends: list[float] = []
        self._drift: DriftVerdict | None = None
        self._ever_drifted = False
        # measurement noise: each sample against the line through its neighbours (ident.drift.measurement_noise,
        # as running sums: mean square instead of the median, cheap at every sample)
        self._before: tuple[float, float] | None = None
        self._noise_sq = 0.0
        self._noise_n = 0
        self._t_first: float | None = None
        self._last_t = 0.0
        self._samples = 0

    @property
    def switch_count(self) -> int:
        """Relay switches seen so far."""
        return len(self._switch_times)

    @property
    def cycles(self) -> int:
        """Full cycles (high phase followed by low phase) completed so far."""
        return len(self._periods)

    @property
    def periods(self) -> tuple[float, ...]:
        """Per-cycle periods [s] so far."""
        return tuple(self._periods)

    @property
    def amplitudes(self) -> tuple[float, ...]:
        """Per-cycle amplitudes (raw peaks) so far."""
        return tuple(self._amplitudes)

    @property
    def steady(self) -> bool:
        """Whether the last ``min_cycles`` cycles (after the discarded ones) are steady."""
        if len(self._periods) < self.discard_cycles + self.min_cycles:
            return False
        return is_steady(self._periods, self._amplitudes, self.min_cycles, self.steady_tol)

    @property
    def noise(self) -> NoiseLevel:
        """Measurement noise σ of the error and mean sample interval seen so far (for the drift test)."""
        std = math.sqrt(self._noise_sq / self._noise_n) if self._noise_n else 0.0
        span = self._last_t - self._t_first if self._t_first is not None else 0.0
        return NoiseLevel(std, span / (self._samples - 1) if self._samples > 1 else 0.0)

    def series(self) -> CycleSeries:
        """Per-cycle δ (eq. 6), centre, amplitude and period of the cycles after the discarded ones."""
        k = self.discard_cycles
        return CycleSeries(
            times_s=tuple(end - 0.5 * p for end, p in zip(self._ends[k:], self._periods[k:], strict=True)),
            delta=tuple(
                cycle_delta(self.settings, h, lo) for h, lo in zip(self._t_high[k:], self._t_low[k:], strict=True)
            ),
            centre=tuple(self._centres[k:]), amplitude=tuple(self._amplitudes[k:]), period_s=tuple(self._periods[k:]),
        )  # fmt: skip

    @property
    def drift(self) -> DriftVerdict | None:
        """The drift test over the last ``drift_window`` analysed cycles, as of the last closed cycle."""
        return self._drift

    @property
    def ever_drifted(self) -> bool:
        """Whether the drift test found the cycle not stationary at any closed cycle so far."""
        return self._ever_drifted

    @property
    def hold_stop(self) -> bool:
        """True while the experiment should go on because the cycle drifts (``extend_while_drifting``)."""
        return self.extend_while_drifting and self._drift is not None and self._drift.state == DriftState.DRIFTING

    def drift_note(self, what: str = "the limit cycle") -> str | None:
        """The warning for the record when the cycle was still drifting at the last closed cycle (else None)."""
        return self._drift.note(what) if self._drift is not None else None

    def add(self, t: float, e: float, u: float) -> bool:
        """Add one sample (time [s], error, relay output); returns True if the relay switched at it."""
        self._watch_noise(t, e)
        dev = u - self.settings.offset
        half = 0.5 * self.settings.amplitude
        state = 1 if dev >= half else (-1 if dev <= -half else 0)
        switched = False
        x_a = self.settings.hysteresis
        if self._state != 0 and self._cross is None and self._prev is not None:
            s_next = -self._state
            e0 = s_next * self._prev[1]
            e1 = s_next * e
            if e1 > x_a:
                if e0 <= x_a < e1:
                    self._cross = self._prev[0] + (x_a - e0) / (e1 - e0) * (t - self._prev[0])
                else:
                    self._cross = t
        if state != 0 and self._state != 0 and state != self._state:
            self._on_switch(self._cross if self._cross is not None else t, state)
            switched = True
        if state != 0:
            if state != self._state:
                self._extreme = -math.inf
            self._state = state
            self._extreme = max(self._extreme, state * e)
        self._prev = (t, e)
        return switched

    def _on_switch(self, t_sw: float, new_sign: int) -> None:
        if self._switch_times:
            self._phase_extremes.append(-new_sign * self._extreme)
        self._switch_times.append(t_sw)
        self._switch_signs.append(new_sign)
        self._cross = None
        n = len(self._switch_times)
        # A cycle closes at a switch to high that follows a full high phase and a full low phase.
        if new_sign == 1 and n >= 3 and self._switch_signs[-3] == 1 and len(self._phase_extremes) >= 2:
            peak_high = self._phase_extremes[-2]
            peak_low = self._phase_extremes[-1]
            self._periods.append(self._switch_times[-1] - self._switch_times[-3])
            self._amplitudes.append(0.5 * (peak_high - peak_low))
            self._t_high.append(self._switch_times[-2] - self._switch_times[-3])
            self._t_low.append(self._switch_times[-1] - self._switch_times[-2])
            self._centres.append(0.5 * (peak_high + peak_low))
            self._ends.append(self._switch_times[-1])
            self._drift = assess_drift(self.series(), self.settings, self.noise, window=self.drift_window)
            self._ever_drifted = self._ever_drifted or self._drift.state == DriftState.DRIFTING

    def _watch_noise(self, t: float, e: float) -> None:
        """Running mean square of e_k against the line through e_{k−1}, e_{k+1} (white-noise variance σ²)."""
        if self._t_first is None:
            self._t_first = t
        self._last_t = t
        self._samples += 1
        if self._before is not None and self._prev is not None:
            (t0, e0), (t1, e1) = self._before, self._prev
            if t1 > t0 and t > t1:
                w0 = (t - t1) / (t - t0)
                w2 = (t1 - t0) / (t - t0)
                r = e1 - (w0 * e0 + w2 * e)
                self._noise_sq += r * r / (1.0 + w0 * w0 + w2 * w2)
                self._noise_n += 1
        self._before = self._prev

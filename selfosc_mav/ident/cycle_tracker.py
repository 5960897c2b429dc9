"""Incremental limit-cycle bookkeeping for a live relay experiment.

It tells the experiment when the oscillation is steady; the numbers identified come from the batch analysis
of the whole record afterwards (:func:`selfosc_mav.ident.limit_cycle.analyze_limit_cycle`).
"""

from __future__ import annotations

import math

from selfosc_mav.errors import ConfigError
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
    """

    def __init__(
        self, settings: RelaySettings, min_cycles: int = 3, steady_tol: float = 0.05, discard_cycles: int = 1
    ) -> None:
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

    def add(self, t: float, e: float, u: float) -> bool:
        """Add one sample (time [s], error, relay output); returns True if the relay switched at it."""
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

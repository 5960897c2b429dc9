"""A recorded relay experiment as the output-error refinement reads it (:mod:`selfosc_mav.ident.refine`).

:class:`RecordSegment` is what a caller gives (vehicle times, measured position, command sent); the fit
works on its :class:`PreparedSegment`: the fitted samples, the command changes (the relay switches, where the
zero-order-held input has its breakpoints), start values of the initial state and, when the refinement models
a slowly varying bias (:mod:`selfosc_mav.ident.bias`), the knots of that bias (:class:`BiasKnots`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfosc_mav.errors import IdentificationError
from selfosc_mav.ident.samples import validated_series

__all__ = ["BiasKnots", "PreparedSegment", "RecordSegment", "oscillation_period", "prepare_segment"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RecordSegment:
    """One recorded relay experiment prepared for the fit.

    Parameters
    ----------
    time_s : array_like
        Vehicle time of each sample [s], strictly increasing (irregular is fine).
    position : array_like
        Measured x at each sample (e.g. −error = value − setpoint, so heading wrap-around is gone).
    command : array_like
        Command sent at each sample, acting from that sample until the next one (zero-order hold).
    fit_start : int
        Index of the first sample fitted; earlier samples only supply the input history (the command
        in effect before a delayed switch).
    """

    time_s: ArrayLike
    position: ArrayLike
    command: ArrayLike
    fit_start: int = 0


#: Samples per knot interval of the table a bias function interpolates linearly (the cubic between them).
BIAS_TABLE_STEPS = 16


def _cubic_bspline(s: FloatArray) -> FloatArray:
    """The cardinal cubic B-spline on [−2, 2] (unit knot spacing)."""
    a = np.abs(s)
    return np.where(a < 1.0, (4.0 - 6.0 * a**2 + 3.0 * a**3) / 6.0, np.where(a < 2.0, (2.0 - a) ** 3 / 6.0, 0.0))


@dataclass(frozen=True)
class BiasKnots:
    """A slowly varying bias: δ(t) = δ₀ + Σ_{j=1..K+2} c_j·(B_j(t) − w_j) on [t₀, t₁].

    B_j are the uniform cubic B-splines on K equal intervals of [t₀, t₁] (K + 3 of them sum to 1, so the
    first is left out: δ₀ carries the constant), w_j their means over [t₀, t₁], so δ₀ stays the mean bias
    over the record (the δ of eq. 6 and of a constant-bias fit). ``start`` holds start values of c_j.
    """

    t0: float
    t1: float
    intervals: int
    start: tuple[float, ...] = ()

    @property
    def count(self) -> int:
        """The number of free coefficients, K + 2."""
        return self.intervals + 2

    def _raw(self, t: FloatArray) -> FloatArray:
        u = (np.asarray(t, dtype=float) - self.t0) / ((self.t1 - self.t0) / self.intervals)
        return _cubic_bspline(u[:, None] - (np.arange(1, self.count + 1)[None, :] - 1.0))

    @cached_property
    def _table(self) -> tuple[FloatArray, FloatArray]:
        grid = np.linspace(self.t0, self.t1, BIAS_TABLE_STEPS * self.intervals + 1)
        raw = self._raw(grid)
        weights = np.asarray(np.trapezoid(raw, grid, axis=0), dtype=float) / (self.t1 - self.t0)
        return grid, raw - weights[None, :]

    def basis(self, t: FloatArray) -> FloatArray:
        """B_j(t) − w_j at times t, shape (len(t), K + 2) (t clipped to [t₀, t₁])."""
        grid, table = self._table
        tc = np.clip(np.asarray(t, dtype=float), self.t0, self.t1)
        return np.stack([np.interp(tc, grid, table[:, j]) for j in range(self.count)], axis=1)

    def function(self, coeffs: Sequence[float]) -> Callable[[float], float]:
        """δ(t) − δ₀ for coefficients c_j as a plain-float function of t [s] (the forward model's hot loop):
        a linear interpolation of a table :data:`BIAS_TABLE_STEPS` points per knot interval, constant beyond."""
        table = self._table[1]
        values = [float(v) for v in table @ np.asarray(coeffs, dtype=float)]
        t0, step, last = self.t0, (self.t1 - self.t0) / (len(values) - 1), len(values) - 1

        def offset(time: float) -> float:
            q = (time - t0) / step
            if q <= 0.0:
                return values[0]
            if q >= last:
                return values[last]
            i = int(q)
            return values[i] + (q - i) * (values[i + 1] - values[i])

        return offset


@dataclass(frozen=True)
class PreparedSegment:
    """A checked record: the fitted samples, the command's changes, and start values of the initial state."""

    t: FloatArray  # fitted sample times
    y: FloatArray  # fitted positions
    change_t: FloatArray  # times at which the command changed (before the delay)
    change_u: FloatArray  # command from each change on
    u_before: float  # command in effect before the first change
    x0: float
    v0: float
    bias_knots: BiasKnots | None = None
    """Knots of a slowly varying bias fitted with the plant (None: the constant δ of eqs. 1, 2, 15)."""


def prepare_segment(segment: RecordSegment) -> PreparedSegment:
    """Check ``segment`` and cut it into what the fit reads (IdentificationError naming what is wrong)."""
    t_all, y_all, u_all = validated_series(segment.time_s, position=segment.position, command=segment.command)
    i0 = int(segment.fit_start)
    if not 0 <= i0 < t_all.size:
        raise IdentificationError(f"fit_start {i0} is outside the record of {t_all.size} samples")
    if t_all.size - i0 < 20:
        raise IdentificationError(f"only {t_all.size - i0} samples to fit; the refinement needs at least 20")
    changes = np.flatnonzero(np.diff(u_all) != 0.0) + 1
    t = t_all[i0:]
    y = y_all[i0:]
    # Initial velocity guess: a local line fit over the first few samples.
    n = min(5, t.size)
    v0 = float(np.polyfit(t[:n] - t[0], y[:n], 1)[0]) if n >= 2 else 0.0
    return PreparedSegment(
        t=t, y=y, change_t=t_all[changes], change_u=u_all[changes], u_before=float(u_all[0]),
        x0=float(y[0]), v0=v0,
    )  # fmt: skip


def oscillation_period(prepared: Sequence[PreparedSegment]) -> float:
    """Shortest oscillation period of the records: twice the median interval between command changes."""
    gaps = [float(np.median(np.diff(p.change_t))) for p in prepared if p.change_t.size >= 3]
    return 2.0 * min(gaps) if gaps else float(min(p.t[-1] - p.t[0] for p in prepared))

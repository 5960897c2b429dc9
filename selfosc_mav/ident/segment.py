"""A recorded relay experiment as the output-error refinement reads it (:mod:`selfosc_mav.ident.refine`).

:class:`RecordSegment` is what a caller gives (vehicle times, measured position, command sent); the fit
works on its :class:`PreparedSegment`: the fitted samples, the command changes (the relay switches, where the
zero-order-held input has its breakpoints) and start values of the initial state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfosc_mav.errors import IdentificationError
from selfosc_mav.ident.samples import validated_series

__all__ = ["PreparedSegment", "RecordSegment", "oscillation_period", "prepare_segment"]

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

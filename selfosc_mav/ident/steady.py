"""The steady-state test of a relay limit cycle (paper section 2.2): have peaks and periods stopped moving?"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.errors import ConfigError

__all__ = ["is_steady", "relative_spread"]

FloatArray = NDArray[np.float64]


def relative_spread(values: Sequence[float] | FloatArray) -> float:
    """(max − min) / |mean| of ``values``; ``inf`` for an empty sequence or a zero mean."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return math.inf
    mean = float(np.mean(arr))
    if mean == 0.0:
        return math.inf
    return float((np.max(arr) - np.min(arr)) / abs(mean))


def is_steady(
    periods_s: Sequence[float] | FloatArray,
    amplitudes: Sequence[float] | FloatArray,
    min_cycles: int = 3,
    steady_tol: float = 0.05,
) -> bool:
    """Steady-state test: over the last ``min_cycles`` cycles, peak and period spreads are below the tolerance.

    Parameters
    ----------
    periods_s, amplitudes : sequences of float
        Per-cycle periods (s) and amplitudes (units of the error), oldest first.
    min_cycles : int
        Number of most recent cycles looked at (≥ 2).
    steady_tol : float
        Largest allowed relative spread (max − min)/mean of both amplitudes and periods.

    Returns
    -------
    bool
        False when fewer than ``min_cycles`` cycles are available.
    """
    if min_cycles < 2:
        raise ConfigError(f"min_cycles must be >= 2, got {min_cycles!r}")
    if len(periods_s) < min_cycles or len(amplitudes) < min_cycles:
        return False
    return (
        relative_spread(np.asarray(periods_s, dtype=float)[-min_cycles:]) < steady_tol
        and relative_spread(np.asarray(amplitudes, dtype=float)[-min_cycles:]) < steady_tol
    )

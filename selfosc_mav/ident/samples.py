"""Checks every sampled record in ident/ needs before its numbers mean anything."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfosc_mav.errors import IdentificationError

__all__ = ["validated_series"]

FloatArray = NDArray[np.float64]


def validated_series(time_s: ArrayLike, **series: ArrayLike) -> tuple[FloatArray, ...]:
    """``time_s`` and the named series as float arrays: 1-D of equal length, finite, times strictly increasing.

    Parameters
    ----------
    time_s : array_like
        Vehicle time of each sample [s] (irregular is fine).
    **series : array_like
        The values sampled at those times, by name (the names appear in the error message).

    Returns
    -------
    tuple of ndarray
        The time array, then the series in the order given.

    Raises
    ------
    IdentificationError
        Naming what is wrong: shapes, a NaN or inf, or times that do not increase.
    """
    t = np.asarray(time_s, dtype=float)
    values = [np.asarray(v, dtype=float) for v in series.values()]
    if t.ndim != 1 or any(v.shape != t.shape for v in values):
        names = ["time_s", *series]
        listed = ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]
        shapes = ", ".join(str(a.shape) for a in (t, *values))
        raise IdentificationError(f"{listed} must be 1-D of equal length, got shapes {shapes}")
    if not all(np.all(np.isfinite(a)) for a in (t, *values)):
        raise IdentificationError("record contains non-finite values (NaN or inf)")
    if np.any(np.diff(t) <= 0.0):
        raise IdentificationError("time_s must be strictly increasing (vehicle timestamps)")
    return (t, *values)

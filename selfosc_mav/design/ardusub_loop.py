"""The linear closed loop of an ArduSub cascade around α ẍ + ε ẋ = u, and its predicted step response.

NISE = ∫(y − y_m)² dt / ∫(1 − y_m)² dt over 12/ω0 against the model function G_m — the metric of the
verification step — predicted from the transfer function (poles of the loop plus the cascade's zeros, see
:mod:`selfosc_mav.design.ardusub`).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from selfosc_mav.design.ardusub_gains import Gains, Poly
from selfosc_mav.design.model_function import ModelFunction

__all__ = ["characteristic_polynomial", "closed_loop", "predicted_nise"]


def closed_loop(gains: Gains, alpha: float, damping: float) -> tuple[Poly, Poly]:
    """(numerator, denominator) of target → x around α ẍ + ε ẋ = u, highest power first.

    Denominator s²(α s + ε) + controller(s) (times the prefilter's denominator for yaw).
    """
    ctrl = gains.controller()
    char = np.polyadd([alpha, damping, 0.0, 0.0], ctrl)
    num, pre = gains.prefilter()
    return np.trim_zeros(np.asarray(num, dtype=float), "f"), np.polymul(char, pre)


def characteristic_polynomial(gains: Gains, alpha: float, damping: float) -> Poly:
    """s²(α s + ε) + controller(s): the closed loop's characteristic polynomial (without the prefilter)."""
    return np.asarray(np.polyadd([alpha, damping, 0.0, 0.0], gains.controller()), dtype=np.float64)


@lru_cache(maxsize=32)
def _model_step_cached(mf: ModelFunction, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.linspace(0.0, 12.0 / mf.omega0_rad_s, n)
    return t, np.asarray(mf.step_response(t), dtype=float)


def _model_step(mf: ModelFunction, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t, ym = _model_step_cached(mf, n)
    return t.copy(), ym.copy()


def _step(num: Poly, den: Poly, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit step response of num/den (stable, proper) at t, by modal decomposition (lsim if defective)."""
    a, b, c, d = signal.tf2ss(num, den)
    w, v = np.linalg.eig(a)
    if np.linalg.cond(v) > 1e8 or np.any(np.abs(w) < 1e-12):
        _, y = signal.step(signal.lti(num, den), T=t)
        return np.asarray(y, dtype=float)
    vb = np.linalg.solve(v, b).ravel()
    cv = (c @ v).ravel()
    modes = (np.exp(np.outer(t, w)) - 1.0) / w
    return np.asarray((modes * (cv * vb)).sum(axis=1).real + float(d.ravel()[0]), dtype=float)


def predicted_nise(
    gains: Gains, alpha: float, damping: float, mf: ModelFunction, n: int = 1200
) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """NISE of the linear closed loop's unit step against G_m over 12/ω0; also (t, y, y_m)."""
    t, ym = _model_step(mf, n)
    num, den = closed_loop(gains, alpha, damping)
    if not np.all(np.isfinite(den)) or np.any(np.roots(den).real >= 0.0):
        return math.inf, t, np.full_like(t, np.nan), ym
    y = _step(num, den, t)
    nise = float(np.trapezoid((y - ym) ** 2, t) / np.trapezoid((1.0 - ym) ** 2, t))
    return nise, t, y, ym

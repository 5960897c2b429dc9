"""The nearest in-range ArduSub cascade when no exact one exists (:mod:`selfosc_mav.design.ardusub`).

Least squares on the logarithms of the closed loop's normalized characteristic-polynomial coefficients,
Σ_i (ln(c_i/c0) − ln a_i)², i = 1..3, minimized over the box of documented ranges (bounded L-BFGS-B from
several starts, ArduSub's defaults among them, in coordinates scaled to [0, 1]); ties (a one-parameter family
of minima) are broken by the predicted NISE.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from selfosc_mav.design.ardusub_gains import Gains
from selfosc_mav.design.ardusub_loop import characteristic_polynomial, predicted_nise
from selfosc_mav.design.model_function import ModelFunction

__all__ = ["SearchVar", "nearest_cascade", "poly_error"]


@dataclass(frozen=True)
class SearchVar:
    """One searched gain: its range [lo, hi], searched on a log scale or a linear one."""

    name: str
    lo: float
    hi: float
    log: bool


def _decode(vars_: tuple[SearchVar, ...], z: NDArray[np.float64]) -> list[float]:
    out = []
    for v, zi in zip(vars_, z, strict=True):
        zi = min(max(float(zi), 0.0), 1.0)
        out.append(float(v.lo * (v.hi / v.lo) ** zi if v.log else v.lo + (v.hi - v.lo) * zi))
    return out


def _encode(vars_: tuple[SearchVar, ...], x: list[float]) -> NDArray[np.float64]:
    z = []
    for v, xi in zip(vars_, x, strict=True):
        xi = min(max(xi, v.lo), v.hi)
        z.append(math.log(xi / v.lo) / math.log(v.hi / v.lo) if v.log else (xi - v.lo) / (v.hi - v.lo))
    return np.asarray(z, dtype=float)


def poly_error(gains: Gains, alpha: float, damping: float, mf: ModelFunction) -> float:
    """Σ (ln(c_i/c0) − ln a_i)² of the closed loop (a large penalty for a non-positive coefficient)."""
    c = characteristic_polynomial(gains, alpha, damping)
    c3, c2, c1, c0 = (float(v) for v in c[-4:])
    if min(c3, c2, c1, c0) <= 0.0:
        return 1e6 + sum(max(0.0, -v) for v in (c3, c2, c1, c0))
    return ((math.log(c3 / c0) - math.log(mf.a3)) ** 2 + (math.log(c2 / c0) - math.log(mf.a2)) ** 2
            + (math.log(c1 / c0) - math.log(mf.a1)) ** 2)  # fmt: skip


def nearest_cascade(
    vars_: tuple[SearchVar, ...], start: Sequence[float], gains_of: Callable[[list[float]], Gains], alpha: float,
    damping: float, mf: ModelFunction,
) -> Gains:  # fmt: skip
    """The in-range gains whose loop is nearest the model function's (module docstring).

    Parameters
    ----------
    vars_ : tuple of SearchVar
        The four searched gains and their ranges.
    start : sequence of float
        ArduSub's defaults of those gains: the first start.
    gains_of : callable
        The cascade's gains from values of the searched ones.
    alpha, damping : float
        The linear plant α ẍ + ε ẋ = u.
    mf : ModelFunction
        The target closed loop.
    """

    def build(z: NDArray[np.float64]) -> Gains:
        return gains_of(_decode(vars_, z))

    def cost(z: NDArray[np.float64]) -> float:
        return poly_error(build(z), alpha, damping, mf)

    starts = [_encode(vars_, list(start))] + [np.full(4, f) for f in (0.1, 0.3, 0.5, 0.7, 0.9)]
    starts += [np.array([0.2, 0.8, 0.2, 1.0]), np.array([0.8, 0.2, 0.8, 0.0]), np.array([0.8, 0.8, 0.2, 1.0])]
    results = []
    for z0 in starts:
        res = optimize.minimize(cost, z0, method="L-BFGS-B", bounds=[(0.0, 1.0)] * 4,
                                options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 500})  # fmt: skip
        results.append((float(res.fun), np.clip(res.x, 0.0, 1.0)))
    best = min(r[0] for r in results)
    near = [z for f, z in results if f <= best + 1e-6 * max(1.0, best)]
    ranked = [(predicted_nise(build(z), alpha, damping, mf, n=600)[0], i) for i, z in enumerate(near)]
    return build(near[min(ranked)[1]])

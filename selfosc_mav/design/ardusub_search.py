"""Searches for in-range ArduSub cascades (:mod:`selfosc_mav.design.ardusub`), in coordinates scaled to [0, 1]
(log or linear per gain) over the box of documented ranges.

* :func:`nearest_cascade`, when no exact one exists on the linear plant: least squares on the logarithms of the
  closed loop's normalized characteristic-polynomial coefficients, Σ_i (ln(c_i/c0) − ln a_i)², i = 1..3 (bounded
  L-BFGS-B from several starts, ArduSub's defaults among them); ties (a one-parameter family of minima) are
  broken by the predicted NISE.
* :func:`population_search`, on the identified nonlinear plant: the simulated verification step's NISE
  (:mod:`selfosc_mav.design.ardusub_cascade`) is not smooth in the gains (saturation, dead band, clamp) and each
  evaluation is a 15 s simulation, so it is minimised by a seeded random search that evaluates a whole population
  per simulation: the starts (the polynomial-matching solution, ArduSub's defaults) and a spread over the box,
  then shrinking clouds around the best so far. The same inputs give the same gains.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from selfosc_mav.design.ardusub_gains import Gains
from selfosc_mav.design.ardusub_loop import characteristic_polynomial, predicted_nise
from selfosc_mav.design.model_function import ModelFunction

__all__ = ["SearchVar", "nearest_cascade", "poly_error", "population_search", "population_steps"]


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


#: Population per pass of :func:`population_search` and the cloud's spread (scaled units) around the best; the
#: first pass spreads over the whole box. About 400 gain sets in four simulations.
PASSES: tuple[tuple[int, float], ...] = ((160, 1.0), (96, 0.12), (96, 0.04), (64, 0.012))


def population_search(
    vars_: tuple[SearchVar, ...], starts: Sequence[Sequence[float]], gains_of: Callable[[list[float]], Gains],
    cost: Callable[[list[Gains]], NDArray[np.float64]], *, seed: int = 0,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> tuple[list[Gains], NDArray[np.float64]]:  # fmt: skip
    """Gain sets ranked by ``cost`` (best first) after a seeded population search over the scaled box.

    Parameters
    ----------
    vars_ : tuple of SearchVar
        The searched gains and their ranges.
    starts : sequence of sequences of float
        Gain values to start from (clipped into the box): they are in the first population.
    gains_of : callable
        The cascade's gains from values of the searched ones.
    cost : callable
        The costs of a population of gain sets at once (∞ for a useless one).
    seed : int
        Seed of the random numbers (the result depends on nothing else).
    passes : tuple of (population, spread)
        Each pass's size and the spread of its cloud around the best so far; a spread ≥ 1 means uniform over
        the box plus a 0.1-spread around each start.

    Returns
    -------
    gains, costs
        Every distinct set evaluated in the last pass and the best of earlier passes, best first.
    """
    steps = population_steps(vars_, starts, gains_of, seed=seed, passes=passes)
    try:
        population = next(steps)
        while True:
            population = steps.send(np.asarray(cost(population), dtype=float))
    except StopIteration as done:
        ranked: tuple[list[Gains], NDArray[np.float64]] = done.value
        return ranked


def population_steps(
    vars_: tuple[SearchVar, ...], starts: Sequence[Sequence[float]], gains_of: Callable[[list[float]], Gains], *,
    seed: int = 0, passes: tuple[tuple[int, float], ...] = PASSES,
) -> Generator[list[Gains], NDArray[np.float64], tuple[list[Gains], NDArray[np.float64]]]:  # fmt: skip
    """:func:`population_search` a pass at a time: yields each pass's population, is sent its costs, returns the
    ranked sets. Several searches can so share one simulation per pass
    (:func:`selfosc_mav.design.ardusub_cascade_map.run_steps`)."""
    rng = np.random.default_rng(seed)
    d = len(vars_)
    z_starts = [_encode(vars_, [float(v) for v in s]) for s in starts]
    best_z: list[NDArray[np.float64]] = []
    best_c: list[float] = []
    for size, spread in passes:
        if spread >= 1.0 or not best_z:
            around = [np.clip(z + 0.1 * rng.standard_normal((max(1, size // 8), d)), 0.0, 1.0) for z in z_starts]
            pop = np.vstack([np.asarray(z_starts), *around, rng.random((size, d))])
        else:
            centre = best_z[0]
            axes = np.vstack([centre + spread * np.eye(d), centre - spread * np.eye(d)])
            cloud = centre + spread * rng.standard_normal((size, d))
            pop = np.clip(np.vstack([np.asarray(best_z[:4]), axes, cloud]), 0.0, 1.0)
        gains = [gains_of(_decode(vars_, z)) for z in pop]
        costs = np.asarray((yield gains), dtype=float)
        order = np.argsort(costs, kind="stable")
        best_z = [pop[i] for i in order[:8]]
        best_c = [float(costs[i]) for i in order[:8]]
    ranked = [gains_of(_decode(vars_, z)) for z in best_z]
    return ranked, np.asarray(best_c)

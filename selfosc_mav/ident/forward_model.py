"""The refinement's forward model: the plant driven by the recorded, delayed, zero-order-held command.

The input is piecewise constant with breakpoints only where the recorded command changed (the relay
switches), moved by the transport delay τ. Between breakpoints the state is integrated by
:meth:`PlantModel.trajectory <selfosc_mav.ident.plant.PlantModel.trajectory>` (classic RK4 in fixed steps of
at most ``step_fraction`` of the oscillation period), and the position at the sample times is obtained by
cubic Hermite interpolation of (x, ẋ) at the integration nodes (vectorized), so a fit costs a few hundred
thousand floating-point operations per simulation whatever the sample rate. An optional first-order actuator
lag T_a ḟ = u(t − τ) − f sits between the delayed command and the plant. An optional slowly varying bias
δ(t) = δ₀ + b(t) (:class:`~selfosc_mav.ident.segment.BiasKnots`) is held over chunks of
:data:`BIAS_CHUNK_STEPS` integration steps at its value mid-chunk (midpoint rule: it varies over many periods,
a chunk is a tenth of one).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.ident.plant import PlantModel
from selfosc_mav.ident.segment import PreparedSegment, RecordSegment, oscillation_period, prepare_segment

__all__ = ["hermite", "simulate_nodes", "simulate_response"]

FloatArray = NDArray[np.float64]

#: Integration steps over which a varying bias is held constant (at most a tenth of a period at 1/50 steps).
BIAS_CHUNK_STEPS = 5


def lagged_start(p: PreparedSegment, shifted: FloatArray, k: int, t_start: float, lag: float) -> float:
    """Lag output f at t_start: the lag run exactly over the (delayed) command history, from rest at u_before.

    ``k`` is the number of delayed command changes at or before t_start.
    """
    f = p.u_before
    ends = [*(float(v) for v in shifted[1:k]), t_start]
    for j in range(k):  # change_u[j] acts from shifted[j] to ends[j]
        u_j = float(p.change_u[j])
        f = u_j + (f - u_j) * math.exp(-(ends[j] - float(shifted[j])) / lag)
    return f


def simulate_nodes(
    p: PreparedSegment, alpha: float, k_lin: float, k_quad: float, delta: float, delay: float, x0: float, v0: float,
    h_max: float, lag: float = 0.0, bias: Callable[[float], float] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """Integration nodes (times, x, ẋ) covering p.t[0]..p.t[-1], with nodes at every delayed breakpoint.

    With ``lag`` T_a > 0 the delayed command passes through T_a ḟ = u(t − τ) − f before the plant; between
    breakpoints u is constant, so f is the exact exponential and enters the RK4 stages as a known forcing.
    With ``bias`` b(t) the offset is δ + b(t), held over chunks of :data:`BIAS_CHUNK_STEPS` steps.
    """
    t_start, t_end = float(p.t[0]), float(p.t[-1])
    shifted = p.change_t + delay
    # command in effect at t_start: the last change at or before t_start − delay
    k = int(np.searchsorted(shifted, t_start, side="right"))
    u = p.u_before if k == 0 else float(p.change_u[k - 1])
    inside = np.flatnonzero((shifted > t_start) & (shifted < t_end))
    bounds = [t_start, *shifted[inside].tolist(), t_end]
    forces = [u, *p.change_u[inside].tolist()]
    f = lagged_start(p, shifted, k, t_start, lag) if lag > 0.0 else u
    plant = PlantModel(alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta)
    xs = [x0]
    vs = [v0]
    # each span's first node time a, step h, step count n and end b: the node times are made at the end, below
    starts: list[float] = []
    steps: list[float] = []
    counts: list[int] = []
    ends: list[float] = []
    for j in range(len(forces)):
        a, b = bounds[j], bounds[j + 1]
        span = b - a
        if span <= 0.0:
            continue
        n = max(1, math.ceil(span / h_max))
        h = span / n
        uj = forces[j]
        if bias is None:
            seg_x, seg_v, f = plant.trajectory(xs[-1], vs[-1], uj, span, n, lag_s=lag, lag_output=f)
        else:
            seg_x, seg_v, f = _biased_span(plant, bias, a, h, n, xs[-1], vs[-1], uj, lag, f)
        starts.append(a)
        steps.append(h)
        counts.append(n)
        ends.append(b)
        xs += seg_x
        vs += seg_v
    return _node_times(t_start, starts, steps, counts, ends), np.asarray(xs), np.asarray(vs)


def _node_times(t_start: float, starts: list[float], steps: list[float], counts: list[int],
                ends: list[float]) -> FloatArray:  # fmt: skip
    """t_start, then per span a + i·h for i = 1..n−1 and its end b exactly (no accumulated rounding).

    Elementwise in arrays, the same numbers as ``a + i * h`` in floats (i·h first, then + a: each one rounding),
    at a tenth of the cost of building the list span by span (a record's simulation has hundreds of nodes).
    """
    n = np.asarray(counts, dtype=np.intp)
    last = np.cumsum(n) - 1  # each span's last node: its end
    i = np.arange(1, int(last[-1]) + 2 if n.size else 1, dtype=np.float64) - np.repeat(last - n + 1, n)
    times = np.repeat(np.asarray(starts), n) + i * np.repeat(np.asarray(steps), n)
    times[last] = ends
    return np.concatenate(([t_start], times))


def _biased_span(
    plant: PlantModel, bias: Callable[[float], float], a: float, h: float, n: int, x: float, v: float, u: float,
    lag: float, f: float,
) -> tuple[list[float], list[float], float]:  # fmt: skip
    """n steps of h from time a with the command u held and the offset δ + b(t) held per chunk (same nodes)."""
    xs: list[float] = []
    vs: list[float] = []
    for s0 in range(0, n, BIAS_CHUNK_STEPS):
        m = min(BIAS_CHUNK_STEPS, n - s0)
        chunk = PlantModel(plant.alpha, plant.k_lin, plant.k_quad, plant.delta + bias(a + (s0 + 0.5 * m) * h))
        cx, cv, f = chunk.trajectory(x, v, u, m * h, m, lag_s=lag, lag_output=f)
        xs += cx
        vs += cv
        x, v = cx[-1], cv[-1]
    return xs, vs, f


def hermite(nodes_t: FloatArray, nodes_x: FloatArray, nodes_v: FloatArray, t: FloatArray) -> FloatArray:
    """Cubic Hermite interpolation of x (with ẋ) at times t inside the node range."""
    i = np.clip(np.searchsorted(nodes_t, t, side="right") - 1, 0, nodes_t.size - 2)
    t0 = nodes_t[i]
    h = nodes_t[i + 1] - t0
    s = (t - t0) / h
    if nodes_x.ndim == 2:  # columns of a batch
        s = s[:, None]
        h = h[:, None]
    s2 = s * s
    s3 = s2 * s
    return (
        (2.0 * s3 - 3.0 * s2 + 1.0) * nodes_x[i]
        + (s3 - 2.0 * s2 + s) * h * nodes_v[i]
        + (-2.0 * s3 + 3.0 * s2) * nodes_x[i + 1]
        + (s3 - s2) * h * nodes_v[i + 1]
    )


def simulate_response(
    segment: RecordSegment,
    *,
    alpha: float,
    k_lin: float,
    k_quad: float,
    delta: float,
    delay_s: float,
    x0: float,
    v0: float,
    lag_s: float = 0.0,
    step_fraction: float = 1.0 / 50.0,
) -> FloatArray:
    """Simulated x at the fitted sample times of ``segment`` for given parameters (the fit's forward model).

    Parameters
    ----------
    segment : RecordSegment
        The record (its command drives the model through a zero-order hold, delayed by ``delay_s``).
    alpha, k_lin, k_quad, delta : float
        Model parameters of α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = u(t − τ).
    delay_s : float
        τ [s].
    x0, v0 : float
        State at the first fitted sample.
    lag_s : float
        Actuator lag time constant T_a [s] (≤ 0: none); the lag starts at rest on the command before the record.
    step_fraction : float
        RK4 step bound as a fraction of the oscillation period.
    """
    p = prepare_segment(segment)
    h = max(oscillation_period([p]) * step_fraction, 1e-4)
    nt, nx, nv = simulate_nodes(p, alpha, k_lin, k_quad, delta, delay_s, x0, v0, h, max(lag_s, 0.0))
    return hermite(nt, nx, nv, p.t)

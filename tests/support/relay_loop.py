"""A relay experiment as MAVLink gives it to the companion: sampled, delayed, noisy, the command held.

The relay decides on sampled measurements e = −x_measured and its command (rounded to whole PWM µs, as the
link does) is held until the next sample, acting through an optional first-order thruster lag; between samples
the true plant is integrated in 1 ms steps by the companion's one plant integrator
(:meth:`selfosc_mav.ident.plant.PlantModel.trajectory`), which stands for continuous time here. The
event-located continuous relay of :mod:`tests.support.relay_ode` (solve_ivp) is the independent oracle; this
is the loop the output-error refinement is fitted to.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.ident.plant import PlantModel
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings

FloatArray = NDArray[np.float64]


def sampled_relay_loop(
    alpha: float,
    k_lin: float,
    k_quad: float,
    delta: float,
    relay: RelaySettings,
    *,
    rate_hz: float,
    latency_s: float = 0.0,
    noise: float = 0.0,
    t_end_s: float = 15.0,
    settle_s: float = 0.5,
    seed: int = 0,
    dt_s: float = 1e-3,
    lag_s: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray, int, FloatArray]:
    """Relay on e = −x_measured through a sampled loop; returns t, measured x, command, relay start, true
    state (x, ẋ) at the samples (shape (n, 2)).

    Plant α ẍ + k_lin ẋ + k_quad|ẋ|ẋ + δ = f (eqs. 1, 2, 15; normalized command units). The measurement at a
    sample is the true state ``latency_s`` earlier plus Gaussian noise of std ``noise``; the command decided at
    a sample acts until the next one, through a first-order thruster lag T_a ḟ = u − f of time constant
    ``lag_s`` (exact within each step; 0 = no lag). The relay starts deciding at ``settle_s`` [s].
    """
    plant = PlantModel(alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta)
    rng = np.random.default_rng(seed)
    steps_per_sample = round(1.0 / (rate_hz * dt_s))
    delay_steps = round(latency_s / dt_s)
    history: deque[float] = deque([0.0] * (delay_steps + 1), maxlen=delay_steps + 1)  # x of the last steps
    relay_state = HysteresisRelay(relay)
    x = v = f = u = 0.0
    ts: list[float] = []
    ys: list[float] = []
    us: list[float] = []
    xs: list[tuple[float, float]] = []
    start = -1
    n_steps = round(t_end_s / dt_s)
    for step in range(0, n_steps, steps_per_sample):
        if step > 0:
            t = step * dt_s
            measured = history[0] + noise * float(rng.standard_normal())
            if t >= settle_s:
                if start < 0:
                    start = len(ts)
                u = round(400.0 * relay_state.update(-measured)) / 400.0
            ts.append(t)
            ys.append(measured)
            us.append(u)
            xs.append((x, v))
        steps = min(steps_per_sample, n_steps - step)
        nodes_x, nodes_v, f = plant.trajectory(x, v, u, steps * dt_s, steps, lag_s=lag_s, lag_output=f)
        history.extend(nodes_x)
        x, v = nodes_x[-1], nodes_v[-1]
    return np.array(ts), np.array(ys), np.array(us), start, np.array(xs)

"""Closed-loop simulation of the discrete I-PD controller on a paper plant (RK4 plant, zero-order hold)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.design.controller import IPDController
from tests.support.relay_ode import Plant


def simulate_step(
    plant: Plant, controller: IPDController, step: float, t_end_s: float, dt: float = 1e-3, x0: float = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Step of the target from x0 to x0 + step at t = 0 with the plant at rest; returns t, x, u."""
    n = round(t_end_s / dt)
    x, v = x0, 0.0
    controller.reset(x0, u0=plant.delta)  # at rest the plant needs u = δ; bumpless from there
    ts = np.arange(1, n + 1, dtype=np.float64) * np.float64(dt)
    xs = np.empty(n)
    us = np.empty(n)
    for i in range(n):
        u = controller.update(x, v, x0 + step, dt)

        def f(vv: float, u: float = u) -> float:
            return plant.accel(vv, u)

        k1x, k1v = v, f(v)
        k2x, k2v = v + 0.5 * dt * k1v, f(v + 0.5 * dt * k1v)
        k3x, k3v = v + 0.5 * dt * k2v, f(v + 0.5 * dt * k2v)
        k4x, k4v = v + dt * k3v, f(v + dt * k3v)
        x += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        xs[i] = x
        us[i] = u
    return ts, xs, us

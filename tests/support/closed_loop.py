"""Closed-loop simulation of the discrete I-PD controller on a paper plant (zero-order hold; the plant advanced by
the companion's one integrator, PlantModel.advance, RK4)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.design.controller import IPDController
from selfosc_mav.ident.plant import PlantModel
from tests.support.relay_ode import Plant


def simulate_step(
    plant: Plant, controller: IPDController, step: float, t_end_s: float, dt: float = 1e-3, x0: float = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Step of the target from x0 to x0 + step at t = 0 with the plant at rest; returns t, x, u."""
    n = round(t_end_s / dt)
    model = PlantModel(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta)
    x, v = x0, 0.0
    controller.reset(x0, u0=plant.delta)  # at rest the plant needs u = δ; bumpless from there
    ts = np.arange(1, n + 1, dtype=np.float64) * np.float64(dt)
    xs = np.empty(n)
    us = np.empty(n)
    for i in range(n):
        u = controller.update(x, v, x0 + step, dt)
        x, v = model.advance(x, v, u, dt)
        xs[i] = x
        us[i] = u
    return ts, xs, us

"""Plain ODE relay simulation of the paper's plants (no MAVLink), shared by the paper-reproduction tests.

Plant: α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = τ (the affine model (15) with |ẋ|, plus the bias of section 2.2), with
x_ref = 0 so the relay sees e = −x. Switching is event-located by scipy's solve_ivp (rtol 1e-10), so the
relay acts exactly at the threshold crossing, without sampling or loop delay; the record is then sampled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from selfosc_mav.ident.relay import RelaySettings


@dataclass(frozen=True)
class Plant:
    """α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = τ."""

    alpha: float
    k_lin: float
    k_quad: float
    delta: float = 0.0

    def accel(self, v: float, tau: float) -> float:
        return (tau - self.delta - self.k_lin * v - self.k_quad * abs(v) * v) / self.alpha


def simulate_relay(
    plant: Plant,
    relay: RelaySettings,
    t_end_s: float,
    sample_rate_hz: float = 500.0,
    initial_sign: int = 1,
    x0: float = 0.0,
    v0: float = 0.0,
    jitter: float = 0.0,
    seed: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Relay experiment on ``plant``; returns sample times [s], relay input e = −x and relay output.

    ``jitter`` (fraction of the nominal interval) makes the sampling irregular.
    """
    h = 1.0 / sample_rate_hz
    n = int(t_end_s * sample_rate_hz)
    rng = np.random.default_rng(seed)
    t_samples = (np.arange(1, n + 1) + jitter * rng.uniform(-0.5, 0.5, n)) * h
    xs = np.empty(n)
    us = np.empty(n)
    s = initial_sign
    t0 = 0.0
    y = np.array([x0, v0])
    filled = 0
    while t0 < t_end_s and filled < n:
        # A start outside the band [−x_a, x_a] flips the relay at once, as HysteresisRelay.update would.
        if s > 0 and -y[0] < -relay.hysteresis:
            s = -1
        elif s < 0 and -y[0] > relay.hysteresis:
            s = 1
        tau = relay.offset + s * relay.amplitude
        threshold = relay.hysteresis if s > 0 else -relay.hysteresis  # e = −x leaves the band

        def rhs(_t: float, yy: NDArray[np.float64], tau: float = tau) -> list[float]:
            return [yy[1], plant.accel(yy[1], tau)]

        def event(_t: float, yy: NDArray[np.float64], threshold: float = threshold) -> float:
            return float(yy[0] - threshold)

        event.terminal = True  # type: ignore[attr-defined]
        event.direction = 1.0 if s > 0 else -1.0  # type: ignore[attr-defined]
        sol = solve_ivp(rhs, (t0, t_end_s), y, events=event, rtol=1e-10, atol=1e-12, dense_output=True)
        t1 = float(sol.t[-1])
        stop = int(np.searchsorted(t_samples, t1, side="right"))
        if stop > filled:
            seg = t_samples[filled:stop]
            xs[filled:stop] = sol.sol(seg)[0]
            us[filled:stop] = tau
            filled = stop
        if sol.status == 1:
            t0 = float(sol.t_events[0][0])
            y = np.asarray(sol.y_events[0][0], dtype=float)
            s = -s
        else:
            break
    return t_samples[:filled], -xs[:filled], us[:filled]


def deg(value: float) -> float:
    return math.radians(value)

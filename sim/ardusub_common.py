"""Building blocks of ArduSub's controllers shared by the heading and depth cascades (sim.ardusub_yaw,
sim.ardusub_depth): AC_PID-like PID, the square-root controller, single-pole low-pass factors."""

from __future__ import annotations

import math
from collections.abc import Mapping

DEG = math.pi / 180.0


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot's sqrt_controller (AP_Math/control.cpp): P·error near zero, √(2·a·(|e| − a/(2P²))) beyond
    a/P², never more than |error|/dt."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error) if error else 0.0
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        rate = max(-lim, min(lim, rate))
    return rate


def lp_alpha(cutoff_hz: float, dt: float) -> float:
    """Single-pole low-pass coefficient (1 = no filter)."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


class Pid:
    """AC_PID-like: filtered target/error/derivative, integrator clamped to ±IMAX, frozen when limited."""

    def __init__(self) -> None:
        self.p = self.i = self.d = self.ff = 0.0
        self.imax = 0.0
        self.fltt = self.flte = self.fltd = 0.0
        self.integrator = 0.0
        self._target = 0.0
        self._error = 0.0
        self._deriv = 0.0
        self._reset = True

    def set_gains(
        self, p: float, i: float, d: float, ff: float, imax: float, fltt: float, flte: float, fltd: float
    ) -> None:
        self.p, self.i, self.d, self.ff, self.imax = p, i, d, ff, abs(imax)
        self.fltt, self.flte, self.fltd = fltt, flte, fltd
        self.integrator = max(-self.imax, min(self.imax, self.integrator))

    def reset(self, integrator: float = 0.0) -> None:
        self.integrator = max(-self.imax, min(self.imax, integrator))
        self._reset = True

    def update(self, target: float, measurement: float, dt: float, limit: bool = False) -> float:
        """Output for this step; ``limit`` (the actuator saturated last step) freezes integration outwards."""
        if self._reset:
            self._reset = False
            self._target = target
            self._error = target - measurement
            self._deriv = 0.0
        else:
            self._target += lp_alpha(self.fltt, dt) * (target - self._target)
            error = self._target - measurement
            prev = self._error
            self._error += lp_alpha(self.flte, dt) * (error - self._error)
            if dt > 0.0:
                self._deriv += lp_alpha(self.fltd, dt) * ((self._error - prev) / dt - self._deriv)
        if self.i != 0.0 and dt > 0.0:
            step = self._error * self.i * dt
            if not limit or (self.integrator > 0.0) != (step > 0.0):
                self.integrator = max(-self.imax, min(self.imax, self.integrator + step))
        else:
            self.integrator = max(-self.imax, min(self.imax, self.integrator)) if self.i != 0.0 else 0.0
        return self.p * self._error + self.integrator + self.d * self._deriv + self.ff * self._target


def param(params: Mapping[str, float], name: str, default: float) -> float:
    value = params.get(name, default)
    return float(value) if math.isfinite(value) else default


class LowPass2p:
    """ArduPilot's LowPassFilter2p (Filter/LowPassFilter2p.cpp): second-order Butterworth biquad at
    ``cutoff_hz``, coefficients from the sample rate 1/dt; ``cutoff_hz`` ≤ 0 passes the input through."""

    def __init__(self, cutoff_hz: float) -> None:
        self.cutoff_hz = cutoff_hz
        self._dt = 0.0
        self._b0 = 1.0
        self._b1 = self._b2 = self._a1 = self._a2 = 0.0
        self._d1 = self._d2 = 0.0
        self._primed = False

    def _coefficients(self, dt: float) -> None:
        self._dt = dt
        fr = 1.0 / (dt * self.cutoff_hz)
        ohm = math.tan(math.pi / fr)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self._b0 = ohm * ohm / c
        self._b1 = 2.0 * self._b0
        self._b2 = self._b0
        self._a1 = 2.0 * (ohm * ohm - 1.0) / c
        self._a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c

    def reset(self, value: float) -> None:
        """Steady state at ``value`` (the next outputs equal it while the input does)."""
        gain = self._b0 + self._b1 + self._b2
        self._d1 = self._d2 = value / gain if gain else 0.0
        self._primed = True

    def apply(self, sample: float, dt: float) -> float:
        if self.cutoff_hz <= 0.0 or dt <= 0.0 or 1.0 / dt <= 2.0 * self.cutoff_hz:
            return sample
        if dt != self._dt:
            self._coefficients(dt)
        if not self._primed:
            self.reset(sample)
        d0 = sample - self._d1 * self._a1 - self._d2 * self._a2
        out = d0 * self._b0 + self._d1 * self._b1 + self._d2 * self._b2
        self._d2, self._d1 = self._d1, d0
        return out

"""The companion's one plant integrator: the model of eqs. (1), (2), (15) advanced in time.

    α ẍ + k_lin ẋ + k_quad |ẋ| ẋ + δ = u                                                   (1), (2), (15)

Linear drag is k_quad = 0 (model 1), quadratic drag k_lin = 0 (model 2), both the affine model (15). The
output-error refinement's forward model and the test FakePlant use it; the bundled simulator keeps its own
integrator on purpose (it stands for third-party firmware), and the tests' ``solve_ivp`` reference stays an
independent oracle.

Numerics: classical fourth-order Runge–Kutta on the state (x, ẋ). The force is held over a step (a zero-order
hold: the relay's command, or a thruster's force between command changes); :meth:`PlantModel.trajectory` can
also pass the command through a first-order actuator lag, whose exact exponential enters the RK4 stages, and
returns every step's state (the refinement interpolates between them); both cases run through one loop.

Units: the caller's. With the force in normalized command units, α is command·s²/unit, k_lin command·s/unit,
k_quad command·s²/unit², δ command units; with the force in N (or N·m), the paper's physical units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PlantModel"]


@dataclass(frozen=True, slots=True)
class PlantModel:
    """α ẍ + k_lin ẋ + k_quad |ẋ|ẋ + δ = u   (paper eqs. 1, 2, 15; u in the caller's force units).

    Parameters
    ----------
    alpha : float
        Inertia α (> 0) [force·s²/unit].
    k_lin : float
        Linear drag k_x [force·s/unit].
    k_quad : float
        Quadratic drag k_xx [force·s²/unit²].
    delta : float
        Constant offset δ [force] (buoyancy, thruster asymmetry).
    """

    alpha: float
    k_lin: float
    k_quad: float = 0.0
    delta: float = 0.0

    def acceleration(self, velocity: float, force: float) -> float:
        """ẍ = (u − δ − k_lin ẋ − k_quad |ẋ|ẋ) / α for velocity ẋ and force u."""
        return (force - self.delta - self.k_lin * velocity - self.k_quad * abs(velocity) * velocity) * (
            1.0 / self.alpha
        )

    def advance(self, x: float, v: float, force: float, dt_s: float, substeps: int = 1) -> tuple[float, float]:
        """x, ẋ after dt_s with the force held (classical RK4 per substep).

        Parameters
        ----------
        x, v : float
            Position [unit] and velocity [unit/s] at the start.
        force : float
            Force u held over the whole interval [force].
        dt_s : float
            Interval [s].
        substeps : int
            Number of equal RK4 steps the interval is split into (≥ 1).
        """
        xs, vs, _ = self.trajectory(x, v, force, dt_s, substeps)
        return xs[-1], vs[-1]

    def trajectory(self, x: float, v: float, force: float, dt_s: float, substeps: int, *, lag_s: float = 0.0,
                   lag_output: float = 0.0) -> tuple[list[float], list[float], float]:  # fmt: skip
        """x and ẋ at the end of each of ``substeps`` equal RK4 steps over dt_s, the command ``force`` held.

        With ``lag_s`` T_a > 0 the command reaches the plant through a first-order lag T_a ḟ = u − f that
        starts at ``lag_output``: f(t) = u + (f₀ − u)·e^{−t/T_a}, exact at each stage's time, so the step
        stays fourth order. With T_a = 0 the force is u itself.

        Parameters
        ----------
        x, v : float
            Position [unit] and velocity [unit/s] at the start.
        force : float
            Command u held over the interval [force].
        dt_s : float
            Interval [s].
        substeps : int
            Number of equal RK4 steps (≥ 1), one node each.
        lag_s : float
            Lag time constant T_a [s]; ≤ 0: no lag.
        lag_output : float
            Lag output f₀ at the start [force] (ignored without a lag).

        Returns
        -------
        xs, vs : list of float
            Position and velocity after each step (the last is the state at dt_s).
        lag_output : float
            The force reaching the plant at dt_s (the lag's output; ``force`` without a lag).
        """
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        h = dt_s / substeps
        hh = 0.5 * h
        inv_a = 1.0 / self.alpha
        k_lin, k_quad, delta = self.k_lin, self.k_quad, self.delta
        # r = f − u decays by e_half over half a step; without a lag the force is u throughout
        lagged = lag_s > 0.0
        e_half = math.exp(-hh / lag_s) if lagged else 0.0
        e_full = e_half * e_half
        r = lag_output - force if lagged else 0.0
        g = g_mid = g_end = force - delta
        xs: list[float] = []
        vs: list[float] = []
        # The step is the refinement's inner loop (millions per fit, plain floats): a single-drag plant (models 1
        # and 2, two of the three structures fitted) leaves out the other drag's multiply and subtract, a sixth of
        # the step's arithmetic. Its term is ±0 (x − ±0 is x) or NaN where ẋ is not finite, and there the step
        # below gives NaN as well: the same numbers.
        if k_lin == 0.0:
            for _ in range(substeps):
                if lagged:
                    g = force + r - delta
                    g_mid = force + r * e_half - delta
                    r *= e_full
                    g_end = force + r - delta
                k1 = (g - k_quad * abs(v) * v) * inv_a
                v2 = v + hh * k1
                k2 = (g_mid - k_quad * abs(v2) * v2) * inv_a
                v3 = v + hh * k2
                k3 = (g_mid - k_quad * abs(v3) * v3) * inv_a
                v4 = v + h * k3
                k4 = (g_end - k_quad * abs(v4) * v4) * inv_a
                x += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
                v += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                xs.append(x)
                vs.append(v)
            return xs, vs, force + r
        if k_quad == 0.0:
            for _ in range(substeps):
                if lagged:
                    g = force + r - delta
                    g_mid = force + r * e_half - delta
                    r *= e_full
                    g_end = force + r - delta
                k1 = (g - k_lin * v) * inv_a
                v2 = v + hh * k1
                k2 = (g_mid - k_lin * v2) * inv_a
                v3 = v + hh * k2
                k3 = (g_mid - k_lin * v3) * inv_a
                v4 = v + h * k3
                k4 = (g_end - k_lin * v4) * inv_a
                x += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
                v += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                xs.append(x)
                vs.append(v)
            return xs, vs, force + r
        for _ in range(substeps):
            if lagged:
                g = force + r - delta
                g_mid = force + r * e_half - delta
                r *= e_full
                g_end = force + r - delta
            k1 = (g - k_lin * v - k_quad * abs(v) * v) * inv_a
            v2 = v + hh * k1
            k2 = (g_mid - k_lin * v2 - k_quad * abs(v2) * v2) * inv_a
            v3 = v + hh * k2
            k3 = (g_mid - k_lin * v3 - k_quad * abs(v3) * v3) * inv_a
            v4 = v + h * k3
            k4 = (g_end - k_lin * v4 - k_quad * abs(v4) * v4) * inv_a
            x += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            xs.append(x)
            vs.append(v)
        return xs, vs, force + r

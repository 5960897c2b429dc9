"""The companion's one plant integrator: the model of eqs. (1), (2), (15) advanced in time.

    α ẍ + k_lin ẋ + k_quad |ẋ| ẋ + δ = u                                                   (1), (2), (15)

Linear drag is k_quad = 0 (model 1), quadratic drag k_lin = 0 (model 2), both the affine model (15). The
output-error refinement's forward model and the test FakePlant use it; the bundled simulator keeps its own
integrator on purpose (it stands for third-party firmware), and the tests' ``solve_ivp`` reference stays an
independent oracle.

Numerics: classical fourth-order Runge–Kutta on the state (x, ẋ). The force is held over a step (a zero-order
hold: the relay's command, or a thruster's force between command changes); :meth:`PlantModel.rk4_step` also
takes a force known at the start, middle and end of the step (an actuator lag's exact exponential), so both
cases run through the same arithmetic.

Units: the caller's. With the force in normalized command units, α is command·s²/unit, k_lin command·s/unit,
k_quad command·s²/unit², δ command units; with the force in N (or N·m), the paper's physical units.
"""

from __future__ import annotations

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
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        h = dt_s / substeps
        for _ in range(substeps):
            x, v = self.rk4_step(x, v, force, force, force, h)
        return x, v

    def rk4_step(
        self, x: float, v: float, force_start: float, force_mid: float, force_end: float, h: float
    ) -> tuple[float, float]:
        """One classical RK4 step of length ``h`` [s] with the force known at the step's start, middle and end.

        A held force passes the same value three times; a force that moves within the step (e.g. the
        exponential of a first-order actuator lag) passes its exact values, so the step stays fourth order.
        """
        inv_a = 1.0 / self.alpha
        k_lin, k_quad = self.k_lin, self.k_quad
        g = force_start - self.delta
        g_mid = force_mid - self.delta
        g_end = force_end - self.delta
        hh = 0.5 * h
        k1 = (g - k_lin * v - k_quad * abs(v) * v) * inv_a
        v2 = v + hh * k1
        k2 = (g_mid - k_lin * v2 - k_quad * abs(v2) * v2) * inv_a
        v3 = v + hh * k2
        k3 = (g_mid - k_lin * v3 - k_quad * abs(v3) * v3) * inv_a
        v4 = v + h * k3
        k4 = (g_end - k_lin * v4 - k_quad * abs(v4) * v4) * inv_a
        return (
            x + h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4),
            v + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4),
        )

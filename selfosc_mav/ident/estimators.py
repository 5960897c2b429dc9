"""Parameter estimates from a relay limit cycle: α (eq. 3), k_x (eq. 4), k_xx (eq. 5) and δ (eq. 6).

The describing function is evaluated at the measured amplitude X_m about the oscillation centre and the
measured ω; δ follows from the asymmetry of the high and low half-periods. The estimates are in whatever
units the record is in: with the relay output in normalized command units, α is in command·s²/rad (or /m),
k_x in command·s/rad, k_xx in command·s²/rad², δ in command units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.limit_cycle import LimitCycle
from selfosc_mav.ident.relay import RelaySettings, describing_function

__all__ = ["Estimates", "estimate_parameters", "estimates_from_oscillation"]


@dataclass(frozen=True)
class Estimates:
    """Model parameters identified from one relay experiment.

    Attributes
    ----------
    alpha : float
        Inertia α̃ (eq. 3), command·s² per unit of x.
    k_lin : float
        Linear drag k̃_x (eq. 4) assuming model (1), command·s per unit of x.
    k_quad : float
        Quadratic drag k̃_xx (eq. 5) assuming model (2), command·s² per unit² of x.
    delta : float
        Bias δ̃ (eq. 6) in command units, on the model's left-hand side (α ẍ + … + δ = τ).
    alpha_std, k_lin_std, k_quad_std, delta_std : float
        Standard deviations of the same estimates computed cycle by cycle (0 with one cycle).
    amplitude : float
        X_m used (units of x).
    omega_rad_s : float
        ω used [rad/s].
    hysteresis, relay_amplitude : float
        x_a and C of the experiment.
    delay_s : float
        Loop delay folded into the describing function [s].
    cycles_used : int
        Number of cycles behind the estimates.
    """

    alpha: float
    k_lin: float
    k_quad: float
    delta: float
    alpha_std: float
    k_lin_std: float
    k_quad_std: float
    delta_std: float
    amplitude: float
    omega_rad_s: float
    hysteresis: float
    relay_amplitude: float
    delay_s: float = 0.0
    cycles_used: int = 1

    @property
    def amplitude_ratio(self) -> float:
        """X_m / x_a, the ratio the paper wants close to 1.5 for the identifying experiment (section 4)."""
        return self.amplitude / self.hysteresis


def _point(settings: RelaySettings, amplitude: float, omega: float, delay_s: float) -> tuple[float, float, float]:
    if not math.isfinite(omega) or omega <= 0.0:
        raise IdentificationError(f"oscillation frequency must be > 0 rad/s, got {omega!r}")
    if amplitude <= settings.hysteresis:
        raise IdentificationError(
            f"oscillation amplitude X_m = {amplitude!r} does not exceed the hysteresis x_a = "
            f"{settings.hysteresis!r}: no describing-function estimate"
        )
    n = describing_function(settings, amplitude, delay_s=delay_s, omega_rad_s=omega)
    alpha = n.real / omega**2  # eq. (3)
    k_lin = -n.imag / omega  # eq. (4)
    k_quad = -3.0 * math.pi * n.imag / (8.0 * amplitude * omega**2)  # eq. (5)
    return alpha, k_lin, k_quad


def _delta(settings: RelaySettings, t_high: float, t_low: float) -> float:
    # eq. (6), with the relay offset added back: the relay swings about the offset, not about zero.
    return settings.offset + settings.amplitude * (t_high - t_low) / (t_high + t_low)


def estimates_from_oscillation(
    amplitude: float,
    omega_rad_s: float,
    settings: RelaySettings,
    *,
    t_high_s: float | None = None,
    t_low_s: float | None = None,
    delay_s: float = 0.0,
) -> Estimates:
    """Estimates from a single (X_m, ω) pair, e.g. a value printed in the paper's tables.

    Parameters
    ----------
    amplitude : float
        X_m (units of x).
    omega_rad_s : float
        ω [rad/s].
    settings : RelaySettings
        x_a, C (and offset) of the experiment.
    t_high_s, t_low_s : float, optional
        Half-periods for eq. (6); δ = offset when omitted.
    delay_s : float
        Loop delay [s] folded into the describing function.
    """
    alpha, k_lin, k_quad = _point(settings, amplitude, omega_rad_s, delay_s)
    delta = settings.offset
    if t_high_s is not None and t_low_s is not None:
        delta = _delta(settings, t_high_s, t_low_s)
    return Estimates(
        alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta,
        alpha_std=0.0, k_lin_std=0.0, k_quad_std=0.0, delta_std=0.0,
        amplitude=amplitude, omega_rad_s=omega_rad_s,
        hysteresis=settings.hysteresis, relay_amplitude=settings.amplitude, delay_s=delay_s,
    )  # fmt: skip


def estimate_parameters(cycle: LimitCycle, settings: RelaySettings, delay_s: float = 0.0) -> Estimates:
    """Identify α, k_x, k_xx and δ from a measured limit cycle (eqs. 3–6).

    Parameters
    ----------
    cycle : LimitCycle
        Result of :func:`~selfosc_mav.ident.limit_cycle.analyze_limit_cycle`.
    settings : RelaySettings
        The relay used in the experiment.
    delay_s : float
        Known loop delay τ [s]; the describing function is rotated by e^{−jωτ} (0: the paper's eqs.).

    Returns
    -------
    Estimates
        Point estimates from the mean X_m and ω, with standard deviations from the same formulas applied
        cycle by cycle.

    Raises
    ------
    IdentificationError
        If X_m ≤ x_a or ω ≤ 0.
    """
    if not math.isfinite(delay_s) or delay_s < 0.0:
        raise ConfigError(f"loop delay must be finite and >= 0 s, got {delay_s!r}")
    alpha, k_lin, k_quad = _point(settings, cycle.amplitude, cycle.omega_rad_s, delay_s)
    delta = _delta(settings, cycle.t_high_s, cycle.t_low_s)
    per_cycle = np.array(
        [
            (*_point(settings, x, 2.0 * math.pi / p, delay_s), _delta(settings, th, tl))
            for x, p, th, tl in zip(cycle.amplitudes, cycle.periods, cycle.t_high, cycle.t_low, strict=True)
        ]
    )
    stds = np.std(per_cycle, axis=0, ddof=1) if per_cycle.shape[0] > 1 else np.zeros(4)
    return Estimates(
        alpha=alpha,
        k_lin=k_lin,
        k_quad=k_quad,
        delta=delta,
        alpha_std=float(stds[0]),
        k_lin_std=float(stds[1]),
        k_quad_std=float(stds[2]),
        delta_std=float(stds[3]),
        amplitude=cycle.amplitude,
        omega_rad_s=cycle.omega_rad_s,
        hysteresis=settings.hysteresis,
        relay_amplitude=settings.amplitude,
        delay_s=delay_s,
        cycles_used=cycle.cycles_used,
    )

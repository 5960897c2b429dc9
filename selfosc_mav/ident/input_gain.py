"""Does the thrust per unit of command depend on the command? A test from two relay amplitudes.

The identification works in normalized command units: it finds α/K, k/K and δ/K, where K is the thrusters'
force per unit of command. For a two-level relay signal ±C the thruster map f is seen through its equivalent
gain K(C) = (f(C) − f(−C))/(2C), exact for that signal. A linear map has one K for every C; a T200-like
quadratic map f(u) = g·u|u| has K(C) ∝ C, and a dead band d makes K grow with C too (K ∝ 1 − d/C).

Two experiments at relay amplitudes C₁ ≠ C₂ therefore show it: the inertia α is the vehicle's, so the
identified α/K(C) must scale with K. Written as a power law K(C) ∝ C^(p−1) (thrust ∝ |u|^p),

    p − 1 = ln(α̃₁/α̃₂) / ln(C₂/C₁).

p ≈ 1 is a linear map, p ≈ 2 a quadratic one. Why it matters: a plant identified in command units at the
relay amplitude is right only there; the nonlinear compensation of eq. (12) designed on it over-cancels the
drag at larger commands, where the real gain is larger (a BlueROV2 heave step with quadratic thrusters
overshot a 1 m step to 2.8 m and oscillated: NISE 1700%). The measured p therefore chooses the thruster map
(:mod:`selfosc_mav.ident.map_fit`) through which the plant is expressed in force units
(:mod:`selfosc_mav.ident.force_units`), the same at every command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import BaseModel, ConfigDict, computed_field

__all__ = ["MIN_AMPLITUDE_RATIO", "NONLINEAR_EXPONENT", "InputGain", "input_gain"]

#: Relay amplitudes closer than this ratio cannot separate the map's shape from estimation noise
#: (a 2% α error over a 1.2 ratio is already an exponent error of 0.1).
MIN_AMPLITUDE_RATIO = 1.2

#: |p − 1| above this is called a command-dependent gain. A 25 µs dead band alone (d = 0.0625 of full
#: command) between C = 0.25 and 0.4 gives p − 1 ≈ 0.24 (K ratio (1 − d/C₁)/(1 − d/C₂) = 0.89); a quadratic
#: map gives 1.0.
NONLINEAR_EXPONENT = 0.5


class InputGain(BaseModel):
    """Power-law fit K(C) ∝ C^(p−1) of the command-to-force gain over the experiments' relay amplitudes.

    JSON: the fields and ``command_dependent``.
    """

    model_config = ConfigDict(frozen=True, use_attribute_docstrings=True)

    exponent: float
    """p: thrust ∝ |u|^p between the two relay amplitudes (1: linear map)."""
    amplitudes: tuple[float, float]
    """The two relay amplitudes C compared (normalized command)."""
    alphas: tuple[float, float]
    """The identified α̃ (normalized) at those amplitudes."""
    exponent_std: float | None = None
    """Standard deviation of p from the α̃'s standard deviations (None: not given)."""

    @computed_field  # type: ignore[prop-decorator]
    @property
    def command_dependent(self) -> bool:
        """|p − 1| above :data:`NONLINEAR_EXPONENT`: the gain depends on the command."""
        return abs(self.exponent - 1.0) > NONLINEAR_EXPONENT


def input_gain(amplitudes: Sequence[float], alphas: Sequence[float],
               alpha_stds: Sequence[float] | None = None) -> InputGain | None:
    """Fit the exponent p from the experiments of widest amplitude spread (module docstring).

    Parameters
    ----------
    amplitudes : sequence of float
        Relay amplitude C of each experiment (normalized command, > 0).
    alphas : sequence of float
        The α̃ identified from each experiment, in the same normalized units.
    alpha_stds : sequence of float, optional
        Their standard deviations: σ_p = √((σ₁/α̃₁)² + (σ₂/α̃₂)²) / ln(C₂/C₁) (first order).

    Returns
    -------
    InputGain or None
        None when fewer than two experiments have usable values or their amplitudes differ by less than
        :data:`MIN_AMPLITUDE_RATIO` (experiments that vary the hysteresis only cannot tell).
    """
    if len(amplitudes) != len(alphas):
        raise ValueError(f"{len(amplitudes)} amplitudes but {len(alphas)} alphas")
    stds = list(alpha_stds) if alpha_stds is not None else [math.nan] * len(alphas)
    if len(stds) != len(alphas):
        raise ValueError(f"{len(alphas)} alphas but {len(stds)} standard deviations")
    usable = [
        (float(c), float(a), float(s))
        for c, a, s in zip(amplitudes, alphas, stds, strict=True)
        if c > 0.0 and a > 0.0 and math.isfinite(c) and math.isfinite(a)
    ]
    if len(usable) < 2:
        return None
    low = min(usable, key=lambda e: e[0])
    high = max(usable, key=lambda e: e[0])
    if high[0] / low[0] < MIN_AMPLITUDE_RATIO:
        return None
    spread = math.log(high[0] / low[0])
    exponent = 1.0 + math.log(low[1] / high[1]) / spread
    std = math.hypot(low[2] / low[1], high[2] / high[1]) / spread
    return InputGain(exponent=exponent, amplitudes=(low[0], high[0]), alphas=(low[1], high[1]),
                     exponent_std=std if math.isfinite(std) else None)

"""The thruster map: normalized axis command u ∈ [−1, 1] → normalized force f (fraction of full scale).

    f(u) = 0                                  for |u| ≤ d              (ESC dead band)
    f(u) = sign(u) · r(u) · |u|^p             for |u| > d              (power law past the dead band)
    r(u) = 1 for u > 0, reverse_ratio for u < 0                        (T200s are weaker in reverse)
    T_a ḟ = f(u) − f_actual                                            (spin-up lag, T_a = lag_s)

p = 1, d = 0, r = 1 is the paper's linear actuator (the identification's normalized plant then is the plant
in command units); BlueROV2's T200s and ArduPilot's SITL submarine give p = 2 (thrust ∝ u|u|) past a
±20–25 µs dead band (d ≈ 0.05–0.0625 of the 400 µs half range).

The identified plant α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = f is in these normalized force units when the map is not
linear; with a linear map f = u and nothing changes. Pure: no I/O.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["LINEAR", "ThrusterMap"]

MapSource = Literal["identified", "profile", "assumed_linear"]


class ThrusterMap(BaseModel):
    """Static thruster map u → f with a first-order lag (module docstring).

    JSON: the fields.
    """

    model_config = ConfigDict(frozen=True, use_attribute_docstrings=True, allow_inf_nan=False)

    dead_band: float = Field(0.0, ge=0.0, lt=0.5)
    """d: |u| at or below this gives no force (normalized command; 25 µs of 400 µs = 0.0625)."""
    exponent: float = Field(1.0, gt=0.0, le=4.0)
    """p: force ∝ |u|^p past the dead band (1 linear, 2 quadratic)."""
    reverse_ratio: float = Field(1.0, gt=0.0, le=2.0)
    """r: force in reverse relative to forward at the same |u|."""
    lag_s: float = Field(0.0, ge=0.0)
    """T_a: first-order lag of the force behind the static map [s]."""
    source: MapSource = "assumed_linear"
    """Where the map came from: identified from the experiments, declared in the vehicle profile, or assumed."""

    @property
    def linear(self) -> bool:
        """f = u: no dead band, p = 1, symmetric (a lag alone keeps the static map linear)."""
        return self.dead_band == 0.0 and self.exponent == 1.0 and self.reverse_ratio == 1.0

    def force(self, u: float) -> float:
        """Static force f(u) for a command u (saturated to ±1)."""
        u = min(max(u, -1.0), 1.0)
        if abs(u) <= self.dead_band:
            return 0.0
        f = float(abs(u) ** self.exponent)
        return f if u > 0.0 else -self.reverse_ratio * f

    def command(self, f: float) -> float:
        """The smallest-magnitude command whose static force is ``f`` (the map's inverse; 0 → 0).

        A non-zero force below what the first command past the dead band gives is raised to that command:
        the map cannot deliver it, and the edge of the dead band is the nearest it can.
        """
        if f == 0.0:
            return 0.0
        gain = 1.0 if f > 0.0 else self.reverse_ratio
        u = min(abs(f) / gain, 1.0) ** (1.0 / self.exponent)
        u = max(u, math.nextafter(self.dead_band, 1.0)) if self.dead_band > 0.0 else u
        return math.copysign(min(u, 1.0), f)

    def equivalent_gain(self, amplitude: float) -> float:
        """K(C) = (f(C) − f(−C)) / (2C): the map's gain for a two-level relay signal ±C (exact for it)."""
        if amplitude <= 0.0:
            raise ValueError(f"relay amplitude must be > 0, got {amplitude!r}")
        return (self.force(amplitude) - self.force(-amplitude)) / (2.0 * amplitude)

    def offset(self, amplitude: float) -> float:
        """(f(C) + f(−C)) / 2: the constant force a symmetric relay ±C adds through an asymmetric map."""
        return (self.force(amplitude) + self.force(-amplitude)) / 2.0


#: The paper's actuator: f = u.
LINEAR = ThrusterMap()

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

__all__ = ["LINEAR", "PWM_HALF_RANGE_US", "ThrusterMap"]

#: Half range of the thruster PWM about neutral [µs] (1100–1900 µs): a dead band in µs over this is ``dead_band``.
PWM_HALF_RANGE_US = 400.0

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

    def two_level(self, low: float, high: float) -> tuple[float, float]:
        """(K, m) with f(u) = m + K·u exactly at u ∈ {low, high}: a relay between two levels through the map.

        A fit in command units of a record whose command takes only these two values, α̃ ẍ + k̃ ẋ + … + δ̃ = u,
        is the force-unit plant α = K α̃, k = K k̃, δ = K δ̃ + m (:meth:`to_force_units`). With ``low = −C``,
        ``high = C``: K = :meth:`equivalent_gain`, m = :meth:`offset`.
        """
        if not high > low:
            raise ValueError(f"relay levels must satisfy low < high, got low {low!r}, high {high!r}")
        gain = (self.force(high) - self.force(low)) / (high - low)
        return gain, self.force(high) - gain * high

    def to_force_units(self, alpha: float, k_lin: float, k_quad: float, delta: float, low: float,
                       high: float) -> tuple[float, float, float, float]:
        """α, k_x, k_xx, δ of a command-unit fit of a two-level relay record (levels ``low``, ``high``) in
        this map's force units (:meth:`two_level`)."""
        gain, offset = self.two_level(low, high)
        if not gain > 0.0:
            raise ValueError(f"the map gives no force difference between the relay levels {low:.3g} and "
                             f"{high:.3g} (both inside the dead band {self.dead_band:.3g}?)")
        return gain * alpha, gain * k_lin, gain * k_quad, gain * delta + offset

    @classmethod
    def from_pwm(cls, dead_band_us: float = 0.0, exponent: float = 1.0, reverse_ratio: float = 1.0,
                 lag_s: float = 0.0, source: MapSource = "profile") -> ThrusterMap:
        """A map from a thruster curve as datasheets give it: the dead band in µs about neutral (of
        :data:`PWM_HALF_RANGE_US`)."""
        return cls(dead_band=dead_band_us / PWM_HALF_RANGE_US, exponent=exponent, reverse_ratio=reverse_ratio,
                   lag_s=lag_s, source=source)


#: The paper's actuator: f = u.
LINEAR = ThrusterMap()

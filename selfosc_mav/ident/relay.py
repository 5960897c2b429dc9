"""Relay with hysteresis on the error e = x_ref − x, and its describing function (paper section 2.1).

Sign convention (docs/contracts.md): the relay output switches to ``offset + C`` once the error rises above
``+x_a`` and to ``offset − C`` once it falls below ``−x_a``; in between it holds. A positive command drives
the controlled variable x up, so a positive error (x below the reference) is answered by a positive command.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

from selfosc_mav.errors import ConfigError

__all__ = ["HysteresisRelay", "RelaySettings", "describing_function"]


def _require_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0.0:
        raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class RelaySettings:
    """Settings of a relay with hysteresis.

    Parameters
    ----------
    hysteresis : float
        Half-width x_a of the hysteresis, in the units of the error (rad or m). Must be > 0.
    amplitude : float
        Relay output C, in command units (normalized command, or N / N·m). Must be > 0.
    offset : float
        Constant added to the output (command units), e.g. to cancel a known bias. Default 0.
    """

    hysteresis: float
    amplitude: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        _require_positive("relay hysteresis x_a", self.hysteresis)
        _require_positive("relay amplitude C", self.amplitude)
        if not math.isfinite(self.offset):
            raise ConfigError(f"relay offset must be finite, got {self.offset!r}")


class HysteresisRelay:
    """Stateful relay with hysteresis acting on the error e = x_ref − x.

    Parameters
    ----------
    settings : RelaySettings
        Hysteresis x_a, output C and offset.
    initial_sign : int
        +1 or −1: the output held until the error first leaves the band [−x_a, x_a].
    """

    def __init__(self, settings: RelaySettings, initial_sign: int = +1) -> None:
        if initial_sign not in (-1, 1):
            raise ConfigError(f"relay initial_sign must be +1 or -1, got {initial_sign!r}")
        self.settings = settings
        self._sign = initial_sign

    @property
    def sign(self) -> int:
        """Current output state: +1 (high, offset + C) or −1 (low, offset − C)."""
        return self._sign

    @property
    def output(self) -> float:
        """Current output in command units."""
        return self.settings.offset + self._sign * self.settings.amplitude

    def update(self, error: float) -> float:
        """Feed one error sample e = x_ref − x and return the relay output (command units)."""
        x_a = self.settings.hysteresis
        if self._sign < 0 and error > x_a:
            self._sign = +1
        elif self._sign > 0 and error < -x_a:
            self._sign = -1
        return self.output


def describing_function(
    settings: RelaySettings, amplitude: float, delay_s: float = 0.0, omega_rad_s: float = 0.0
) -> complex:
    """Describing function N = P + jQ of the relay with hysteresis (paper section 2.1).

    P(X) = 4C/(πX)·√(1 − (x_a/X)²),  Q(X) = −4C·x_a/(πX²).

    A pure loop delay τ (sampling, transport) in series with the relay is folded in as N·e^{−jωτ}, so that
    eqs. (3)–(5) applied to the result identify the plant without the delay.

    Parameters
    ----------
    settings : RelaySettings
        Relay hysteresis x_a and output C (the offset plays no part).
    amplitude : float
        Amplitude X of the oscillation at the relay input (units of x_a); must exceed x_a.
    delay_s : float
        Loop delay τ in seconds (≥ 0).
    omega_rad_s : float
        Oscillation frequency ω in rad/s, used only with a delay.

    Returns
    -------
    complex
        P + jQ in command units per unit of x.
    """
    x_a = settings.hysteresis
    c = settings.amplitude
    if not math.isfinite(amplitude) or amplitude <= x_a:
        raise ConfigError(f"oscillation amplitude X = {amplitude!r} must exceed the relay hysteresis x_a = {x_a!r}")
    if not math.isfinite(delay_s) or delay_s < 0.0:
        raise ConfigError(f"loop delay must be finite and >= 0 s, got {delay_s!r}")
    ratio = x_a / amplitude
    p = 4.0 * c / (math.pi * amplitude) * math.sqrt(1.0 - ratio * ratio)
    q = -4.0 * c * x_a / (math.pi * amplitude * amplitude)
    n = complex(p, q)
    if delay_s > 0.0:
        if not math.isfinite(omega_rad_s) or omega_rad_s <= 0.0:
            raise ConfigError(f"a loop delay needs the frequency omega > 0 rad/s, got {omega_rad_s!r}")
        n *= cmath.exp(-1j * omega_rad_s * delay_s)
    return n

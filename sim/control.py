"""Onboard hold controllers. Pluggable: the vehicle asks :data:`AUTOPILOTS` for one by name.

``ipd`` is the native I-PD law of docs/contracts.md (paper Fig. 3, eq. 8 with eqs. 10–14), in normalized
command units:

    u = KI·∫(x_ref − x)dt − KP·(x − x₀) − KD·ẋ + KNL·min(|ẋ|, RLIM)·ẋ + FF,  saturated to ±1,

with conditional-integration anti-windup, x₀ the measurement when the hold engaged (heading unwrapped
continuously from there) and the integrator initialised so u is continuous at engagement (bumpless). Heading
errors are wrapped to (−π, π]. With a thruster map declared (IPD_<AXIS>_TDZ, _TEXP, _TREV) the law's output
is a force v, saturated to [−TREV, 1], and the command is the map's inverse u = map⁻¹(v) (like ArduCopter's
MOT_THST_EXPO); the defaults (0, 1, 1) are the identity. ``ardusub`` is ArduSub's own cascade
(:mod:`sim.ardusub_control`), also used when IPD_ENABLE = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from sim.ardusub_control import ardusub_hold
from sim.physics import wrap_pi


@dataclass(frozen=True)
class ThrustCompensation:
    """The inverse thruster map of IPD_<AXIS>_TDZ/_TEXP/_TREV (docs/contracts.md, "Thruster-map compensation").

    Mirrors the contract's map f(u) = 0 for |u| ≤ d, sign(u)·r(u)·|u|^p past it (r = TREV in reverse): written
    here on its own because the simulator never imports the companion. The defaults are the identity.
    """

    dead_band: float = 0.0
    exponent: float = 1.0
    reverse_ratio: float = 1.0

    @property
    def identity(self) -> bool:
        return self.dead_band == 0.0 and self.exponent == 1.0 and self.reverse_ratio == 1.0

    def force(self, u: float) -> float:
        """The force the map gives for command u (for a bumpless engagement)."""
        if self.identity:
            return u
        u = 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
        if abs(u) <= self.dead_band:
            return 0.0
        f = float(abs(u) ** self.exponent)
        return f if u > 0.0 else -self.reverse_ratio * f

    def command(self, v: float) -> float:
        """The smallest command whose force is v; a force the dead band cannot give gets its edge."""
        if v == 0.0 or self.identity:
            return v
        u = min(abs(v) / (1.0 if v > 0.0 else self.reverse_ratio), 1.0) ** (1.0 / self.exponent)
        if self.dead_band > 0.0:
            u = min(max(u, math.nextafter(self.dead_band, 1.0)), 1.0)
        return math.copysign(u, v)


@dataclass(frozen=True)
class IpdGains:
    """Gains in normalized units per axis unit (rad or m): see docs/contracts.md for units."""

    ki: float
    kp: float
    kd: float
    knl: float
    rlim: float
    ff: float
    thrust: ThrustCompensation = ThrustCompensation()

    @classmethod
    def from_params(cls, params: Mapping[str, float], axis: str) -> IpdGains:
        p = f"IPD_{axis}_"
        thrust = ThrustCompensation(
            params.get(p + "TDZ", 0.0), params.get(p + "TEXP", 1.0), params.get(p + "TREV", 1.0)
        )  # absent (an older table): linear
        return cls(
            params[p + "KI"],
            params[p + "KP"],
            params[p + "KD"],
            params[p + "KNL"],
            params[p + "RLIM"],
            params[p + "FF"],
            thrust,
        )


class AxisHold(Protocol):
    """One hold loop (heading or depth); x is heading [rad] or height = −depth [m]."""

    engaged: bool
    target: float

    def engage(self, x: float, rate: float, u_prev: float) -> None: ...

    def disengage(self) -> None: ...

    def set_target(self, x_ref: float) -> None: ...

    def set_attitude_target(self, x_ref: float) -> None:
        """A heading from SET_ATTITUDE_TARGET (ArduSub's hold lets it lapse 5 s after the last one)."""
        ...

    def update(self, x: float, rate: float, dt_s: float) -> float: ...

    def configure(self, params: Mapping[str, float]) -> None: ...


class IpdHold:
    """The I-PD hold for one axis (``wrap`` True for heading)."""

    def __init__(self, axis: str, wrap: bool, params: Mapping[str, float]) -> None:
        self.axis = axis
        self.wrap = wrap
        self.gains = IpdGains.from_params(params, axis)
        self.engaged = False
        self.target = 0.0
        self.x0 = 0.0
        self.integ = 0.0
        self._x_unwrapped = 0.0
        self._x_last = 0.0

    def configure(self, params: Mapping[str, float]) -> None:
        self.gains = IpdGains.from_params(params, self.axis)

    def _rest(self, rate: float) -> float:
        g = self.gains
        mag = abs(rate)
        if g.rlim > 0.0 and mag > g.rlim:
            mag = g.rlim
        return -g.kd * rate + g.knl * mag * rate + g.ff

    def engage(self, x: float, rate: float, u_prev: float) -> None:
        """Start holding x; target = x, integrator chosen so that u = u_prev now."""
        self.engaged = True
        self.target = x
        self.x0 = x
        self._x_unwrapped = x
        self._x_last = x
        self.integ = self.gains.thrust.force(u_prev) - self._rest(rate)

    def disengage(self) -> None:
        self.engaged = False

    def set_target(self, x_ref: float) -> None:
        self.target = wrap_pi(x_ref) if self.wrap else x_ref

    def set_attitude_target(self, x_ref: float) -> None:
        """Our own I-PD holds a SET_ATTITUDE_TARGET heading until the next one (no timeout)."""
        self.set_target(x_ref)

    def update(self, x: float, rate: float, dt_s: float) -> float:
        g = self.gains
        if self.wrap:
            self._x_unwrapped += wrap_pi(x - self._x_last)
            self._x_last = x
            e = wrap_pi(self.target - x)
            xu = self._x_unwrapped
        else:
            e = self.target - x
            xu = x
        rest = self._rest(rate) - g.kp * (xu - self.x0)
        integ = self.integ + g.ki * e * dt_s
        v = integ + rest
        low = -g.thrust.reverse_ratio  # the force the thrusters have in reverse (−1 without a map)
        # conditional integration: do not wind further into saturation
        if (v > 1.0 and e > 0.0) or (v < low and e < 0.0):
            v = self.integ + rest
        else:
            self.integ = integ
        if v != v:
            return 0.0
        return g.thrust.command(1.0 if v > 1.0 else (low if v < low else v))


HoldFactory = Callable[[str, bool, Mapping[str, float]], AxisHold]

#: Hold controllers by ``--autopilot`` name.
AUTOPILOTS: dict[str, HoldFactory] = {"ipd": IpdHold, "ardusub": ardusub_hold}


def finite(*values: float) -> bool:
    """True if every value is a finite float."""
    return all(math.isfinite(v) for v in values)

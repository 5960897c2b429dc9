"""Discrete-time I-PD controller with the structure of the paper's Fig. 3 (law of eq. 8, docs/contracts.md).

    u = KI·∫(x_ref − x)dt − KP·(x − x₀) − KD·ẋ + KNL·min(|ẋ|, RLIM)·ẋ + FF,

saturated to [u_min, u_max] with conditional-integration anti-windup. x₀ is the measurement when the
controller was engaged (:meth:`IPDController.reset`), so P acts on the measurement only, as an I-PD must,
and a target change never kicks the output; the integrator starts so that the output is continuous at
engagement (bumpless). For headings (``wrap_angle=True``) the error x_ref − x is wrapped to (−π, π] and the
measurement is unwrapped continuously from x₀, so a step from 350° to 10° is a 20° turn to starboard.

With a thruster map (``actuator``) the law's output is a force v, limited to what the map gives at the
command limits, and the command is the map's inverse u = map⁻¹(v), as the simulator's hold does with
IPD_<AXIS>_TDZ/_TEXP/_TREV (docs/contracts.md, "Thruster-map compensation").
"""

from __future__ import annotations

import math

from selfosc_mav.axes import wrap_pi
from selfosc_mav.design.ipd import IPDDesign
from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.actuator import ThrusterMap

__all__ = ["IPDController"]


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class IPDController:
    """I-PD controller of Fig. 3 for one axis.

    Parameters
    ----------
    KI, KP, KD : float
        Integral [cmd/(x·s)], proportional [cmd/x] and constant derivative [cmd·s/x] gains.
    k_nl : float
        Gain of the k̃_xx|ẋ|ẋ channel [cmd·s²/x²] (0 for a linear design).
    rate_limit : float or None
        Upper limit of the limiter on |ẋ| in that channel [x/s]; None or ≤ 0 means no limit.
    feedforward : float
        Bias feed-forward δ̃ [cmd].
    u_min, u_max : float
        Output saturation [cmd]; ±inf for none. Default ±1 (normalized RC command).
    wrap_angle : bool
        True for a heading: wrap errors to (−π, π] and unwrap the measurement.
    actuator : ThrusterMap, optional
        Thruster map to compensate: the gains are in its force units, the output limits become the forces at
        ``u_min``/``u_max`` and :meth:`update` returns the map's inverse of the force (module docstring).
    """

    def __init__(
        self,
        KI: float,
        KP: float,
        KD: float,
        k_nl: float = 0.0,
        rate_limit: float | None = None,
        feedforward: float = 0.0,
        *,
        u_min: float = -1.0,
        u_max: float = 1.0,
        wrap_angle: bool = False,
        actuator: ThrusterMap | None = None,
    ) -> None:
        self.KI = _finite("KI", KI)
        self.KP = _finite("KP", KP)
        self.KD = _finite("KD", KD)
        self.k_nl = _finite("k_nl", k_nl)
        if rate_limit is None or (math.isfinite(rate_limit) and rate_limit <= 0.0) or rate_limit == math.inf:
            self.rate_limit = math.inf
        else:
            self.rate_limit = _finite("rate_limit", rate_limit)
        self.feedforward = _finite("feedforward", feedforward)
        if math.isnan(u_min) or math.isnan(u_max) or not u_min < u_max:
            raise ConfigError(f"output limits must satisfy u_min < u_max, got {u_min!r}, {u_max!r}")
        self.actuator = actuator if actuator is not None and not actuator.linear else None
        if self.actuator is not None:  # saturation in force: what the thrusters give at the command limits
            u_min, u_max = self.actuator.force(u_min), self.actuator.force(u_max)
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.wrap_angle = wrap_angle
        self._engaged = False
        self._x0 = 0.0
        self._x_unwrapped = 0.0
        self._x_last = 0.0
        self._i_term = 0.0
        self.saturated = False
        self.last_output = 0.0

    @classmethod
    def from_design(
        cls,
        design: IPDDesign,
        *,
        u_min: float = -1.0,
        u_max: float = 1.0,
        wrap_angle: bool = False,
        use_feedforward: bool = True,
    ) -> IPDController:
        """Controller with the gains of an :class:`~selfosc_mav.design.ipd.IPDDesign` (and its thruster map)."""
        return cls(
            design.KI,
            design.KP,
            design.KD,
            design.k_nl,
            design.rate_limit,
            design.delta_ff if use_feedforward else 0.0,
            u_min=u_min,
            u_max=u_max,
            wrap_angle=wrap_angle,
            actuator=design.actuator,
        )

    @property
    def engaged(self) -> bool:
        """Whether :meth:`reset` (or a first :meth:`update`) has set the engagement point."""
        return self._engaged

    @property
    def integral_term(self) -> float:
        """Current integrator contribution KI·∫e dt plus its bumpless initial value [cmd]."""
        return self._i_term

    def _rate_terms(self, xdot: float) -> float:
        """−KD·ẋ + KNL·min(|ẋ|, RLIM)·ẋ [cmd]."""
        return -self.KD * xdot + self.k_nl * min(abs(xdot), self.rate_limit) * xdot

    def reset(self, x0: float, u0: float = 0.0, xdot0: float = 0.0) -> None:
        """Engage at measurement ``x0`` so that the output right now is ``u0`` (bumpless start).

        Parameters
        ----------
        x0 : float
            Measurement at engagement (rad or m): the reference point of the P term.
        u0 : float
            Output the vehicle had just before engagement [cmd] (a command also with a thruster map).
        xdot0 : float
            Rate at engagement [x/s].
        """
        u0 = _finite("u0", u0)
        self._engage(_finite("x0", x0), u0 if self.actuator is None else self.actuator.force(u0), xdot0)

    def _engage(self, x0: float, v0: float, xdot0: float) -> None:
        """Engage at ``x0`` with the law's output (a force with a thruster map) ``v0`` right now."""
        self._x0 = x0
        self._x_unwrapped = x0
        self._x_last = x0
        self._i_term = v0 - self.feedforward - self._rate_terms(_finite("xdot0", xdot0))
        self._engaged = True
        self.last_output = min(max(v0, self.u_min), self.u_max)

    def update(self, x: float, xdot: float, x_ref: float, dt: float) -> float:
        """One control step: measurement x, rate ẋ, target x_ref, step dt [s]; returns the command [cmd].

        If the controller was never reset, the first call engages it at x with the integrator at 0. With a
        thruster map, :attr:`last_output` is the force and the command returned is its inverse.
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"dt must be a finite number > 0 s, got {dt!r}")
        if not self._engaged:
            self._engage(_finite("x", x), self.feedforward, 0.0)
        if self.wrap_angle:
            self._x_unwrapped += wrap_pi(x - self._x_last)
            error = wrap_pi(x_ref - x)
        else:
            self._x_unwrapped = x
            error = x_ref - x
        self._x_last = x
        rest = -self.KP * (self._x_unwrapped - self._x0) + self._rate_terms(xdot) + self.feedforward
        i_new = self._i_term + self.KI * error * dt
        u = i_new + rest
        limited = False
        # Anti-windup (conditional integration): integrate up to the limit, never further into saturation.
        if u > self.u_max and error * self.KI > 0.0:
            i_new = max(self._i_term, self.u_max - rest)
            u = i_new + rest
            limited = True
        elif u < self.u_min and error * self.KI < 0.0:
            i_new = min(self._i_term, self.u_min - rest)
            u = i_new + rest
            limited = True
        self._i_term = i_new
        clipped = min(max(u, self.u_min), self.u_max)
        self.saturated = limited or clipped != u
        self.last_output = clipped
        return clipped if self.actuator is None else self.actuator.command(clipped)

"""The two tuned axes and everything that differs between them, in one place.

Everywhere the axis matters (which message measures it, which RC channel drives it, its units, how an
error is formed and wrapped, its sign, the default verification step, the parameter prefix) the code asks
the axis's :class:`AxisSpec` instead of branching on a string. Pure: no I/O.

Sign convention: the measured value of the heave axis is the altitude (``GLOBAL_POSITION_INT.relative_alt``,
up positive) while users speak of depth (down positive), so a depth step of +1 m moves the measured value by
``measured_per_step = -1`` m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

__all__ = ["AXES", "Axis", "AxisSpec", "axis_from_command_name", "spec", "wrap_pi"]


class Axis(StrEnum):
    """A tuned axis. A ``StrEnum``: ``Axis.YAW == "yaw"``, and it serialises as its value."""

    YAW = "yaw"
    HEAVE = "heave"


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (−π, π] [rad]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _identity(value: float) -> float:
    return value


@dataclass(frozen=True)
class AxisSpec:
    """What one axis is, for every layer that needs it.

    Attributes
    ----------
    axis
        The axis.
    cli_name
        How the command line and the user call it (``yaw``, ``depth``).
    command
        The CLI subcommand that tunes it (``tune-yaw``, ``tune-depth``).
    quantity
        The controlled quantity in words (``heading``, ``depth``).
    measurement_message
        The MAVLink message the axis is measured from.
    default_channel
        The RC input channel that drives it in ArduSub's default channel map (4 yaw, 3 throttle/heave).
    si_unit, display_unit, ascii_unit
        Unit inside (``rad``, ``m``), unit shown to people (``°``, ``m``), and in plain ASCII (``deg``, ``m``).
    display_per_si
        Display units per SI unit (180/π for yaw, 1 for heave).
    wrapped
        Whether values wrap around (a heading does; a depth does not).
    measured_per_step
        How the measured value moves for a +1 step as the user gives it (+1 yaw, −1 heave: depth is down).
    default_verify_step_si
        The verification step when the user gives none [rad or m].
    ipd_prefix
        Prefix of the I-PD dialect's parameters for this axis.
    """

    axis: Axis
    cli_name: str
    command: str
    quantity: str
    measurement_message: str
    default_channel: int
    si_unit: str
    display_unit: str
    ascii_unit: str
    display_per_si: float
    wrapped: bool
    measured_per_step: float
    default_verify_step_si: float
    ipd_prefix: str

    @property
    def wrap(self) -> Callable[[float], float]:
        """The function that brings a value of this axis to its canonical range (wrap_pi or identity)."""
        return wrap_pi if self.wrapped else _identity

    def difference(self, a: float, b: float) -> float:
        """``a − b`` in this axis's space (wrapped to (−π, π] for a heading)."""
        return self.wrap(a - b)

    def error(self, target: float, measured: float) -> float:
        """Control error ``target − measured`` (wrapped for a heading)."""
        return self.difference(target, measured)

    def to_display(self, value_si: float) -> float:
        """An SI value [rad or m] in display units [° or m]."""
        return value_si * self.display_per_si

    def from_display(self, value: float) -> float:
        """A value in display units [° or m] in SI [rad or m]."""
        return value / self.display_per_si


AXES: dict[Axis, AxisSpec] = {
    Axis.YAW: AxisSpec(
        axis=Axis.YAW, cli_name="yaw", command="tune-yaw", quantity="heading", measurement_message="ATTITUDE",
        default_channel=4, si_unit="rad", display_unit="°", ascii_unit="deg", display_per_si=180.0 / math.pi,
        wrapped=True, measured_per_step=1.0, default_verify_step_si=math.radians(30.0), ipd_prefix="IPD_YAW_",
    ),
    Axis.HEAVE: AxisSpec(
        axis=Axis.HEAVE, cli_name="depth", command="tune-depth", quantity="depth",
        measurement_message="GLOBAL_POSITION_INT", default_channel=3, si_unit="m", display_unit="m", ascii_unit="m",
        display_per_si=1.0, wrapped=False, measured_per_step=-1.0, default_verify_step_si=1.0, ipd_prefix="IPD_Z_",
    ),
}  # fmt: skip


def spec(axis: Axis | str) -> AxisSpec:
    """The :class:`AxisSpec` of ``axis`` (an :class:`Axis` or its value ``"yaw"``/``"heave"``).

    Raises ValueError naming the value for anything else.
    """
    try:
        return AXES[Axis(axis)]
    except ValueError:
        raise ValueError(f"unknown axis {axis!r}; known: {', '.join(a.value for a in Axis)}") from None


def axis_from_command_name(name: str) -> Axis:
    """The axis a user means by ``name``: its value (``yaw``, ``heave``), CLI name (``depth``) or subcommand."""
    for s in AXES.values():
        if name in (s.axis.value, s.cli_name, s.command):
            return s.axis
    raise ValueError(f"unknown axis {name!r}; use yaw or depth")

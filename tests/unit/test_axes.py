"""AxisSpec: the one place where yaw and heave differ."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.axes import AXES, Axis, axis_from_command_name, spec, wrap_pi


def test_heading_error_wraps_the_short_way() -> None:
    # analytic: from −170° to +170° is −20°, not +340°
    assert spec(Axis.YAW).error(math.radians(170.0), math.radians(-170.0)) == pytest.approx(math.radians(-20.0))


def test_depth_error_does_not_wrap() -> None:
    assert spec("heave").error(10.0, -10.0) == pytest.approx(20.0)


def test_wrap_pi_range_is_half_open() -> None:
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3.0 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(0.5) == pytest.approx(0.5)


def test_depth_is_down_while_the_measurement_is_altitude() -> None:
    assert AXES[Axis.HEAVE].measured_per_step == -1.0
    assert AXES[Axis.YAW].measured_per_step == 1.0


def test_display_units_round_trip() -> None:
    yaw = spec(Axis.YAW)
    assert yaw.to_display(math.pi) == pytest.approx(180.0)
    assert yaw.from_display(30.0) == pytest.approx(yaw.default_verify_step_si)


def test_axis_is_its_string() -> None:
    assert Axis.YAW == "yaw" and f"{Axis.HEAVE}" == "heave"


@pytest.mark.parametrize(("name", "axis"), [("depth", Axis.HEAVE), ("tune-yaw", Axis.YAW), ("heave", Axis.HEAVE)])
def test_user_names(name: str, axis: Axis) -> None:
    assert axis_from_command_name(name) is axis


def test_unknown_axis_is_named() -> None:
    with pytest.raises(ValueError, match="'roll'"):
        spec("roll")
    with pytest.raises(ValueError, match="'pitch'"):
        axis_from_command_name("pitch")

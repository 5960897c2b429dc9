"""ThrusterMap: the static map, its inverse and its relay-equivalent gain (analytic values)."""

from __future__ import annotations

import pytest

from selfosc_mav.ident.actuator import LINEAR, ThrusterMap

# T200-like map as ArduPilot's SITL submarine gives it (traces README): u|u| past a 25 µs dead band
T200 = ThrusterMap(dead_band=25 / 400, exponent=2.0, reverse_ratio=0.8)


def test_linear_map_is_identity() -> None:
    assert LINEAR.linear
    assert LINEAR.force(0.3) == pytest.approx(0.3)
    assert LINEAR.command(-0.4) == pytest.approx(-0.4)
    assert LINEAR.equivalent_gain(0.25) == pytest.approx(1.0)


def test_quadratic_map_values() -> None:
    assert not T200.linear
    assert T200.force(0.05) == 0.0  # inside the dead band
    assert T200.force(0.5) == pytest.approx(0.25)  # 0.5²
    assert T200.force(-0.5) == pytest.approx(-0.2)  # 0.8 · 0.5²
    assert T200.force(2.0) == pytest.approx(1.0)  # saturated command
    # K(C) = (C² + 0.8 C²) / (2C) = 0.9 C: grows with the amplitude (ident/input_gain.py)
    assert T200.equivalent_gain(0.4) == pytest.approx(0.36)
    assert T200.offset(0.4) == pytest.approx(0.5 * (0.16 - 0.128))


@pytest.mark.parametrize("u", [-1.0, -0.6, -0.1, 0.07, 0.3, 0.9])
def test_command_inverts_force_past_the_dead_band(u: float) -> None:
    assert T200.command(T200.force(u)) == pytest.approx(u)


def test_command_of_a_tiny_force_is_the_dead_band_edge() -> None:
    u = T200.command(1e-6)
    assert u > T200.dead_band
    assert u == pytest.approx(T200.dead_band)
    assert T200.command(0.0) == 0.0


def test_bad_values_are_refused() -> None:
    with pytest.raises(ValueError):
        ThrusterMap(exponent=0.0)
    with pytest.raises(ValueError, match="amplitude"):
        T200.equivalent_gain(0.0)

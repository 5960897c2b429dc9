"""Relay with hysteresis and its describing function (paper section 2.1, docs/contracts.md)."""

from __future__ import annotations

import cmath
import math

import pytest

from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings, describing_function


def test_relay_switches_only_outside_the_band() -> None:
    relay = HysteresisRelay(RelaySettings(hysteresis=0.1, amplitude=2.0, offset=0.5), initial_sign=+1)
    # docs/contracts.md: high (offset + C) once e rises above +x_a, low once e falls below −x_a, else hold.
    outputs = [relay.update(e) for e in (0.0, 0.09, -0.09, -0.1, -0.11, -0.05, 0.05, 0.1, 0.1001, 0.0)]
    assert outputs == [2.5, 2.5, 2.5, 2.5, -1.5, -1.5, -1.5, -1.5, 2.5, 2.5]
    assert relay.sign == 1


def test_relay_initial_sign_is_held() -> None:
    relay = HysteresisRelay(RelaySettings(0.1, 1.0), initial_sign=-1)
    assert relay.update(0.05) == -1.0
    assert relay.sign == -1
    with pytest.raises(ConfigError, match="initial_sign"):
        HysteresisRelay(RelaySettings(0.1, 1.0), initial_sign=0)


@pytest.mark.parametrize(("field", "kwargs"), [
    ("hysteresis", {"hysteresis": 0.0, "amplitude": 1.0}),
    ("hysteresis", {"hysteresis": -0.1, "amplitude": 1.0}),
    ("amplitude", {"hysteresis": 0.1, "amplitude": -2.0}),
    ("amplitude", {"hysteresis": 0.1, "amplitude": math.nan}),
    ("offset", {"hysteresis": 0.1, "amplitude": 1.0, "offset": math.inf}),
])
def test_settings_reject_implausible_values(field: str, kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError, match=field):
        RelaySettings(**kwargs)


def test_describing_function_matches_section_2_1() -> None:
    # Section 2.1: P = 4C/(πX)·√(1 − (x_a/X)²), Q = −4C x_a/(πX²). At X = 2 x_a: P = 2C/(π x_a)·√3/2,
    # Q = −C/(π x_a).
    s = RelaySettings(hysteresis=0.2, amplitude=3.0)
    n = describing_function(s, 0.4)
    assert n.real == pytest.approx(4 * 3.0 / (math.pi * 0.4) * math.sqrt(0.75), rel=1e-12)
    assert n.imag == pytest.approx(-3.0 / (math.pi * 0.2), rel=1e-12)
    # Far outside the band the relay tends to the ideal relay 4C/(πX).
    far = describing_function(s, 1e4)
    assert far.real == pytest.approx(4 * 3.0 / (math.pi * 1e4), rel=1e-6)


def test_describing_function_delay_rotates_by_e_minus_j_omega_tau() -> None:
    s = RelaySettings(0.1, 1.0)
    n0 = describing_function(s, 0.15)
    n = describing_function(s, 0.15, delay_s=0.05, omega_rad_s=4.0)
    assert n == pytest.approx(n0 * cmath.exp(-1j * 0.2), rel=1e-12)
    assert abs(n) == pytest.approx(abs(n0), rel=1e-12)


def test_describing_function_rejects_amplitude_inside_band() -> None:
    with pytest.raises(ConfigError, match=r"amplitude X = 0\.05"):
        describing_function(RelaySettings(0.1, 1.0), 0.05)
    with pytest.raises(ConfigError, match="omega"):
        describing_function(RelaySettings(0.1, 1.0), 0.2, delay_s=0.1)

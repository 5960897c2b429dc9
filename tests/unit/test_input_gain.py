"""Command dependence of the thrust gain from two relay amplitudes (selfosc_mav.ident.input_gain).

References are analytic: for the relay's two-level signal ±C a thruster map f has the exact equivalent gain
K(C) = (f(C) − f(−C))/(2C), and the identified α̃ is α/K(C).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from selfosc_mav.ident.input_gain import InputGain, input_gain

ALPHA = 0.2  # BlueROV2 heave, (13.5 + 18.69)/160 in command units (params/sim/bluerov2_heavy.toml)


def _equivalent_gain(f: Callable[[float], float], c: float) -> float:
    return (f(c) - f(-c)) / (2.0 * c)


def _quadratic(u: float) -> float:  # T200-like: u|u|, reverse thrust 0.8 of forward
    return u * abs(u) * (1.0 if u >= 0 else 0.8)


def _dead_band(u: float, d: float = 0.0625) -> float:  # 25 µs of 400 µs full scale
    return math.copysign(max(abs(u) - d, 0.0), u)


def test_linear_map_has_exponent_one() -> None:
    gain = input_gain([0.25, 0.4], [ALPHA, ALPHA])
    assert gain is not None and gain.exponent == pytest.approx(1.0, abs=1e-12)
    assert not gain.command_dependent


def test_quadratic_map_has_exponent_two() -> None:
    # K(C) = 0.9·C for the asymmetric quadratic map: α̃ ∝ 1/C, p = 2 exactly
    amplitudes = [0.4, 0.25]
    alphas = [ALPHA / _equivalent_gain(_quadratic, c) for c in amplitudes]
    gain = input_gain(amplitudes, alphas)
    assert gain is not None and gain.exponent == pytest.approx(2.0, abs=1e-9)
    assert gain.command_dependent
    assert gain.amplitudes == (0.25, 0.4)  # low, high
    assert gain.model_dump(mode="json")["command_dependent"] is True


def test_a_dead_band_alone_is_not_called_command_dependent() -> None:
    # K(C) = 1 − d/C: between 0.25 and 0.4, p − 1 = ln(K(0.4)/K(0.25))/ln(1.6) ≈ 0.24
    amplitudes = [0.25, 0.4]
    alphas = [ALPHA / _equivalent_gain(_dead_band, c) for c in amplitudes]
    gain = input_gain(amplitudes, alphas)
    expected = 1.0 + math.log((1 - 0.0625 / 0.4) / (1 - 0.0625 / 0.25)) / math.log(1.6)
    assert gain is not None and gain.exponent == pytest.approx(expected, rel=1e-9)
    assert 1.2 < gain.exponent < 1.3 and not gain.command_dependent


def test_widest_amplitude_pair_is_used_and_unusable_values_skipped() -> None:
    amplitudes = [0.3, 0.2, 0.5, 0.4]
    alphas = [ALPHA / c for c in amplitudes]
    alphas[3] = math.nan  # a failed experiment
    gain = input_gain(amplitudes, alphas)
    assert isinstance(gain, InputGain) and gain.amplitudes == (0.2, 0.5)
    assert gain.exponent == pytest.approx(2.0, abs=1e-12)


def test_amplitudes_too_close_or_too_few_tell_nothing() -> None:
    assert input_gain([0.3, 0.3], [0.1, 0.2]) is None  # yaw experiments vary the hysteresis only
    assert input_gain([0.3, 0.34], [0.1, 0.2]) is None  # ratio 1.13 < MIN_AMPLITUDE_RATIO
    assert input_gain([0.3], [0.1]) is None
    assert input_gain([0.3, 0.5], [0.1, -1.0]) is None


def test_mismatched_lengths_are_refused() -> None:
    with pytest.raises(ValueError, match="2 amplitudes but 1 alphas"):
        input_gain([0.3, 0.5], [0.1])

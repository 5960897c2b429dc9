"""Which thruster map the plant is expressed through (selfosc_mav.ident.map_fit), and the experiments seen through
it in force units (selfosc_mav.ident.force_units).

References are analytic: a relay ±C through a map f has f = m + K·u exactly at its two levels, with
K = (f(C) − f(−C))/(2C) and m = (f(C) + f(−C))/2, so the command-unit α̃ is α/K(C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from selfosc_mav.enums import DelaySource
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.estimators import Estimates
from selfosc_mav.ident.force_units import ForceUnitRecord, mapped_segment
from selfosc_mav.ident.forward_model import simulate_response
from selfosc_mav.ident.input_gain import input_gain
from selfosc_mav.ident.limit_cycle import LimitCycle
from selfosc_mav.ident.map_fit import EXPONENT_TOLERANCE, choose_map
from selfosc_mav.ident.refine import RecordSegment, RefinedFit

# T200 as Blue Robotics publishes it (params/vehicles/bluerov2_heavy.toml): ±25 µs dead band, u|u|, reverse 0.8
T200 = ThrusterMap.from_pwm(dead_band_us=25.0, exponent=2.0, reverse_ratio=0.8)
ALPHA = (13.5 + 18.69) / 160.0  # BlueROV2 heave in force units (params/sim/bluerov2_heavy.toml)


def _gain(alphas_at: dict[float, float], rel_std: float = 0.01):  # type: ignore[no-untyped-def]
    amplitudes = list(alphas_at)
    alphas = [alphas_at[c] for c in amplitudes]
    return input_gain(amplitudes, alphas, [rel_std * a for a in alphas])


def test_the_profile_curve_is_used_when_the_experiments_agree_with_it() -> None:
    gain = _gain({c: ALPHA / T200.equivalent_gain(c) for c in (0.25, 0.4)})
    assert gain is not None and gain.exponent == pytest.approx(2.0, abs=1e-9)
    chosen, why = choose_map(gain, T200)
    assert chosen == T200 and chosen.source == "profile"
    assert "agree" in why


def test_a_measured_exponent_far_from_the_declared_one_wins_and_is_said() -> None:
    linear = ThrusterMap(dead_band=0.0625, source="profile")  # declares p = 1 ...
    gain = _gain({c: ALPHA / T200.equivalent_gain(c) for c in (0.25, 0.4)})  # ... but the plant shows p = 2
    chosen, why = choose_map(gain, linear)
    assert chosen.source == "identified" and chosen.exponent == pytest.approx(2.0, abs=1e-9)
    assert chosen.dead_band == 0.0625  # the profile's dead band stays (the relay cannot see it)
    assert "not the profile's p 1" in why


@pytest.mark.parametrize(("true_p", "law"),
                         [(1.0, 1.0), (1.9, 2.0), (2.15, 2.0), (1.0 + 0.8 * EXPONENT_TOLERANCE, 1.0)])
def test_without_a_declaration_a_measured_exponent_snaps_to_the_nearest_physical_law(true_p: float,
                                                                                      law: float) -> None:
    # α̃ ∝ C^(1 − p) (ident/input_gain.py): a p near a law is taken as that law, for run-to-run stability
    gain = _gain({c: ALPHA * c ** (1.0 - true_p) for c in (0.25, 0.4)}, rel_std=0.001)
    chosen, _ = choose_map(gain, None)
    assert chosen.exponent == law and chosen.source == "identified"
    assert chosen.linear is (law == 1.0)


def test_an_exponent_between_the_laws_is_used_as_measured() -> None:
    gain = _gain({c: ALPHA * c ** (1.0 - 1.5) for c in (0.25, 0.4)}, rel_std=0.001)
    chosen, why = choose_map(gain, None)
    assert chosen.exponent == pytest.approx(1.5, abs=1e-9) and "neither linear nor u|u|" in why


def test_a_noisy_exponent_widens_the_tolerance() -> None:
    # σ_p = √2 · 0.1 / ln 1.6 ≈ 0.30: p 1.6 is within 3 σ of 2
    gain = _gain({c: ALPHA * c ** (1.0 - 1.6) for c in (0.25, 0.4)}, rel_std=0.1)
    assert gain is not None and gain.exponent_std == pytest.approx(math.sqrt(2) * 0.1 / math.log(1.6))
    chosen, _ = choose_map(gain, None)
    assert chosen.exponent == 2.0


def test_one_amplitude_takes_the_declaration_or_assumes_linear() -> None:
    assert choose_map(None, T200)[0] == T200
    chosen, why = choose_map(None, None)
    assert chosen.linear and chosen.source == "assumed_linear" and "cannot measure" in why


# -- the experiments in force units ---------------------------------------------------------------------------


def _relay_record(c: float, t_end: float = 12.0) -> RecordSegment:
    """A two-level command ±C switching every 1.1 s (an open-loop stand-in for a relay record)."""
    t = np.arange(0.0, t_end, 0.01)
    u = np.where(np.floor(t / 1.1) % 2 == 0, c, -c)
    return RecordSegment(time_s=t, position=np.zeros_like(t), command=u, fit_start=0)


def test_a_command_unit_fit_and_the_force_unit_plant_give_the_same_response() -> None:
    # the force-unit plant α ẍ + k_xx|ẋ|ẋ + δ = f(u) (heave, force units) ...
    alpha, k_quad, delta, c = ALPHA, 190.0 / 160.0, -2.3 / 160.0, 0.25
    segment = _relay_record(c)
    forced = simulate_response(mapped_segment(segment, T200), alpha=alpha, k_lin=0.0, k_quad=k_quad, delta=delta,
                               delay_s=0.0, x0=0.0, v0=0.0)
    # ... is, for the relay's two levels, the command-unit plant α/K, k_xx/K, (δ − m)/K driven by u itself
    gain, offset = T200.two_level(-c, c)
    assert gain == pytest.approx(0.9 * c) and offset == pytest.approx(0.1 * c * c)  # (C² − 0.8 C²)/2
    command = simulate_response(segment, alpha=alpha / gain, k_lin=0.0, k_quad=k_quad / gain,
                                delta=(delta - offset) / gain, delay_s=0.0, x0=0.0, v0=0.0)
    np.testing.assert_allclose(command, forced, rtol=1e-9, atol=1e-12)
    assert T200.to_force_units(alpha / gain, 0.0, k_quad / gain, (delta - offset) / gain, -c, c) == pytest.approx(
        (alpha, 0.0, k_quad, delta))


@dataclass
class _Record:
    """The members ForceUnitRecord reads (selfosc_mav.analysis.AnalyzedExperiment)."""

    relay_amplitude: float
    estimates: Estimates
    refined: dict[str, RefinedFit] = field(default_factory=dict)
    cycle: LimitCycle | None = None
    delay_s: float = 0.0
    delay_sampling_s: float = 0.0
    delay_transport_s: float = 0.0
    delay_source: DelaySource = DelaySource.NONE
    hysteresis: float = 0.1

    @property
    def relay_levels(self) -> tuple[float, float]:
        return -self.relay_amplitude, self.relay_amplitude

    def segment(self) -> RecordSegment:
        return _relay_record(self.relay_amplitude)


def test_experiments_at_two_amplitudes_describe_one_plant_in_force_units() -> None:
    views = []
    for c in (0.25, 0.4):
        gain, offset = T200.two_level(-c, c)
        est = Estimates(alpha=ALPHA / gain, k_lin=0.0, k_quad=1.2 / gain, delta=(-0.0144 - offset) / gain,
                        alpha_std=0.01 * ALPHA / gain, k_lin_std=0.0, k_quad_std=0.0, delta_std=0.0, amplitude=0.3,
                        omega_rad_s=2.0, hysteresis=0.1, relay_amplitude=c)
        views.append(ForceUnitRecord(_Record(c, est), T200))  # type: ignore[arg-type]
    for view in views:
        assert view.estimates.alpha == pytest.approx(ALPHA)
        assert view.estimates.k_quad == pytest.approx(1.2)
        assert view.estimates.delta == pytest.approx(-0.0144)
        assert view.estimates.alpha_std == pytest.approx(0.01 * ALPHA)
        assert list(np.asarray(view.segment().command)[:2]) == [T200.force(view.relay_amplitude)] * 2


def test_a_relay_inside_the_dead_band_is_refused_by_value() -> None:
    est = Estimates(alpha=1.0, k_lin=1.0, k_quad=0.0, delta=0.0, alpha_std=0.0, k_lin_std=0.0, k_quad_std=0.0,
                    delta_std=0.0, amplitude=0.3, omega_rad_s=2.0, hysteresis=0.1, relay_amplitude=0.05)
    with pytest.raises(ValueError, match="no force difference"):
        ForceUnitRecord(_Record(0.05, est), T200)  # type: ignore[arg-type]


# -- the reverse ratio from the biases ------------------------------------------------------------------------


def _biases(true: ThrusterMap, delta: float, amplitudes: tuple[float, ...] = (0.25, 0.4)):  # type: ignore[no-untyped-def]
    """Command-unit biases δ̃ = (δ − m)/K a relay ±C sees through ``true`` (ForceUnitRecord, inverted)."""
    deltas = []
    for c in amplitudes:
        gain, offset = true.two_level(-c, c)
        deltas.append((delta - offset) / gain)
    return list(amplitudes), deltas, [1e-5] * len(amplitudes)


@pytest.mark.parametrize("r", [0.6, 0.8, 1.0, 1.2])
def test_two_amplitudes_and_one_bias_give_the_reverse_ratio(r: float) -> None:
    from selfosc_mav.ident.map_fit import measure_reverse_ratio

    true = ThrusterMap(exponent=2.0, reverse_ratio=r)
    measured = measure_reverse_ratio(*_biases(true, delta=-0.0061), exponent=2.0)  # SITL heave buoyancy (README)
    assert measured is not None and measured.value == pytest.approx(r, rel=1e-9)
    assert 0.0 < measured.std < 0.01


def test_a_symmetric_vehicle_overrules_a_declared_reverse_ratio_and_a_matching_one_keeps_it() -> None:
    gain = _gain({c: ALPHA / c for c in (0.25, 0.4)})  # u|u|, symmetric: K(C) = C
    symmetric = _biases(ThrusterMap(exponent=2.0), delta=-0.0061)
    chosen, why = choose_map(gain, T200, symmetric)  # ArduSub SITL with the T200 profile (traces companion/)
    assert chosen.reverse_ratio == 1.0 and chosen.source == "identified" and "symmetric" in why
    assert chosen.exponent == 2.0 and chosen.dead_band == T200.dead_band
    matching = _biases(T200, delta=-0.0144)  # the bundled simulator's BlueROV2 (reverse 0.8)
    gain08 = _gain({c: ALPHA / T200.equivalent_gain(c) for c in (0.25, 0.4)})
    assert choose_map(gain08, T200, matching)[0] == T200


def test_an_uncertain_reverse_ratio_leaves_the_declared_one() -> None:
    amplitudes, deltas, _ = _biases(ThrusterMap(exponent=2.0), delta=-0.0061)
    gain = _gain({c: ALPHA / c for c in (0.25, 0.4)})
    chosen, why = choose_map(gain, T200, (amplitudes, deltas, [0.05, 0.05]))
    assert chosen == T200 and "too uncertain" in why


def test_a_reverse_ratio_no_thruster_has_is_a_changed_bias_and_leaves_the_default() -> None:
    # a bias that changed between the experiments (a drifting current) reads as r far from any thruster's
    amplitudes, deltas, stds = _biases(ThrusterMap(exponent=2.0), delta=-0.0061)
    deltas[1] += 0.08  # r 1.98 (ident/map_fit.py measure_reverse_ratio)
    gain = _gain({c: ALPHA / c for c in (0.25, 0.4)})
    chosen, why = choose_map(gain, None, (amplitudes, deltas, stds))
    assert chosen.reverse_ratio == 1.0 and "not a thruster's" in why


def test_under_a_current_the_declared_curve_stands_and_no_reverse_ratio_is_measured() -> None:
    # issue 13, BlueROV2 heave under a 45 s current (benchmarks/drift.py, seed 1): the experiments' α̃ gave
    # p 2.51 ± 0.05 and their biases r 1.34 for the T200's 2 and 0.8, α +32 %; with δ(t) fitted they are not used
    gain = _gain({0.25: 0.9028, 0.4: 0.4443})
    assert gain is not None and gain.exponent == pytest.approx(2.51, abs=0.01)
    symmetric = _biases(ThrusterMap(exponent=2.0), delta=-0.0061)
    still = choose_map(gain, T200, symmetric)[0]  # still water: the biases measure r (a symmetric vehicle's 1)
    assert still.exponent == 2.0 and still.reverse_ratio == 1.0
    chosen, why = choose_map(gain, T200, symmetric, bias_varied=True)
    assert chosen == T200 and "current" in why and "reverse ratio is not measured" in why


@pytest.mark.parametrize(("measured_p", "law"), [(1.56, 2.0), (1.3, 1.0), (2.6, 2.0)])
def test_under_a_current_without_a_declaration_the_nearest_law_is_used(measured_p: float, law: float) -> None:
    gain = _gain({c: ALPHA * c ** (1.0 - measured_p) for c in (0.3, 0.45)})
    assert gain is not None and gain.exponent == pytest.approx(measured_p, abs=1e-9)
    chosen, why = choose_map(gain, None, bias_varied=True)
    assert chosen.exponent == law and chosen.reverse_ratio == 1.0 and chosen.dead_band == 0.0
    assert chosen.linear == (law == 1.0) and "nearest" in why


@pytest.mark.parametrize("measured_p", [1.46, 1.63, 2.96])
def test_a_measured_exponent_between_the_laws_does_not_overrule_the_declared_curve(measured_p: float) -> None:
    # benchmarks/accuracy.py --preset full, BlueROV2 yaw (T200s, noise 0.2-0.5° or 150 ms): these p were measured
    gain = _gain({c: ALPHA * c ** (1.0 - measured_p) for c in (0.3, 0.45)}, rel_std=0.005)
    assert gain is not None and gain.exponent == pytest.approx(measured_p, abs=1e-9)
    chosen, why = choose_map(gain, T200)
    assert chosen == T200 and "does not overrule" in why
    # without a declaration the measurement is all there is
    assert choose_map(gain, None)[0].exponent == pytest.approx(measured_p, abs=1e-9)

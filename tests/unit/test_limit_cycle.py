"""Limit-cycle analysis on synthetic records with known answers (noise, irregular sampling, transient).

The synthetic error is e(t) = c + X(t)·sin(ωt) with X(t) → X; the relay output is produced by
HysteresisRelay running on the sampled (noisy) error, exactly as a live experiment records it. Known answers
(analytic): amplitude X, centre c, frequency ω, and the half-periods from the threshold crossings,
T_H = (π + asin((x_a + c)/X) − asin((x_a − c)/X))/ω, T_L = 2π/ω − T_H.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.limit_cycle import LimitCycleTracker, analyze_limit_cycle, is_steady, relative_spread
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings

X, OMEGA, XA, C = 0.3, 2.0, 0.1, 1.0
SETTINGS = RelaySettings(hysteresis=XA, amplitude=C)

Arr = NDArray[np.float64]


def _record(
    duration_s: float = 40.0,
    rate_hz: float = 50.0,
    centre: float = 0.0,
    noise: float = 0.0,
    irregular: bool = False,
    envelope: Callable[[Arr], Arr] | None = None,
    settings: RelaySettings = SETTINGS,
    seed: int = 1,
) -> tuple[Arr, Arr, Arr]:
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    dt = np.full(n, 1.0 / rate_hz)
    if irregular:
        dt *= rng.uniform(0.4, 1.6, n)  # jittery telemetry: intervals from 0.4 to 1.6 of nominal
    t = np.cumsum(dt)
    amp = envelope(t) if envelope is not None else np.full(n, X)
    e = centre + amp * np.sin(OMEGA * t) + noise * rng.standard_normal(n)
    relay = HysteresisRelay(settings, initial_sign=+1)
    u = np.array([relay.update(float(v)) for v in e])
    return t, e, u


def _t_high(centre: float) -> float:
    return (math.pi + math.asin((XA + centre) / X) - math.asin((XA - centre) / X)) / OMEGA


def test_clean_record_gives_exact_answers() -> None:
    t, e, u = _record()
    c = analyze_limit_cycle(t, e, u, settings=SETTINGS)
    assert c.omega_rad_s == pytest.approx(OMEGA, rel=1e-5)  # interpolated crossings: no sampling jitter
    assert c.omega_std < 1e-4
    # Parabola over ±15 % of the half-period of a sine: model bias −1.6e-4 (analytic LSQ of cos on ±0.47 rad).
    assert c.amplitude == pytest.approx(X, rel=5e-4)
    assert c.centre == pytest.approx(0.0, abs=1e-4)
    assert c.t_high_s == pytest.approx(_t_high(0.0), rel=1e-4)
    assert c.t_low_s == pytest.approx(2 * math.pi / OMEGA - _t_high(0.0), rel=1e-4)
    assert c.steady
    assert c.cycles_used == len(c.periods) == len(c.amplitudes) == len(c.t_high) == len(c.t_low)
    assert c.omegas[0] == pytest.approx(OMEGA, rel=1e-5)
    # The relay decides on the sample after the crossing: the output change lags by 0..1 sample, Δt/2 on average.
    assert 0.0 < c.switch_lag_s < 1.0 / 50.0


def test_interpolated_switch_times_are_exact_for_a_linear_ramp() -> None:
    # A triangle wave through the thresholds at known instants: linear interpolation is exact on each ramp.
    t = np.arange(0.0, 40.0, 0.0173)
    period = 4.0
    phase = (t % period) / period
    e = np.where(phase < 0.5, -0.2 + 1.6 * phase, 1.4 - 1.6 * phase)  # −0.2..0.6..−0.2, slope ±0.4/s
    relay = HysteresisRelay(RelaySettings(0.1, 1.0), initial_sign=-1)
    u = np.array([relay.update(float(v)) for v in e])
    c = analyze_limit_cycle(t, e, u, settings=RelaySettings(0.1, 1.0))
    # Up-crossing of +0.1 at phase 0.1875, down-crossing of −0.1 at phase 0.9375 (analytic).
    ups = np.array(c.switch_times_s)[np.array(c.switch_signs) == 1]
    np.testing.assert_allclose(ups % period, 0.1875 * period, atol=1e-9)
    assert c.t_high_s == pytest.approx(0.75 * period, abs=1e-9)
    assert 0.36 < c.amplitude <= 0.4  # the true peak 0.4 is a kink, which a parabola rounds down


def test_noisy_irregular_record_with_offset_and_transient() -> None:
    # Start-up transient: amplitude 1.6 X decaying to X with time constant 3 s (≈ 1 period); 3 % noise.
    centre = 0.04

    def envelope(t: Arr) -> Arr:
        return X * (1.0 + 0.6 * np.exp(-t / 3.0))

    t, e, u = _record(duration_s=60.0, centre=centre, noise=0.01, irregular=True, envelope=envelope)
    c = analyze_limit_cycle(t, e, u, settings=SETTINGS, discard_cycles=5, min_cycles=4)
    # Tolerance: noise σ = 0.01 = 3 % of X. Over 40 seeds of this record the mean amplitude came out
    # +0.18 % ± 0.21 % (the vertex of a least-squares parabola is biased up by var(slope)/(4·curvature)),
    # at most 0.7 % off; 1 % is the bound.
    assert c.amplitude == pytest.approx(X, rel=0.01)
    assert c.centre == pytest.approx(centre, abs=0.005)
    assert c.omega_rad_s == pytest.approx(OMEGA, rel=0.005)
    # The threshold crossings jitter with σ/slope ≈ 0.01/(0.3·2·0.94) ≈ 0.018 s; per cycle T_H averages two.
    assert c.t_high_s == pytest.approx(_t_high(centre), abs=0.02)
    assert c.t_low_s == pytest.approx(2 * math.pi / OMEGA - _t_high(centre), abs=0.02)
    assert c.t_high_s > c.t_low_s  # centre > 0: e spends longer above the band
    assert c.amplitude_std > 0.0 and c.omega_std > 0.0
    assert c.steady
    # Without discarding, the transient shows in the scatter and fails a tight steady test.
    c_all = analyze_limit_cycle(t, e, u, settings=SETTINGS, discard_cycles=0, min_cycles=4)
    assert c_all.amplitudes[0] > 1.1 * X
    assert c_all.amplitude_std > 2 * c.amplitude_std
    assert not analyze_limit_cycle(t[t < 16.0], e[t < 16.0], u[t < 16.0], settings=SETTINGS,
                                   discard_cycles=0, min_cycles=4).steady


def test_growing_oscillation_is_not_steady() -> None:
    # Amplitude growing 2 %/s: over 3 cycles of π s the spread is ≈ 12 % > 5 %.
    t, e, u = _record(envelope=lambda t: X * (1.0 + 0.02 * t))
    c = analyze_limit_cycle(t, e, u, settings=SETTINGS)
    assert not c.steady
    assert relative_spread(c.amplitudes[-3:]) > 0.05


def test_max_cycles_uses_the_most_recent() -> None:
    t, e, u = _record(envelope=lambda t: X * (1.0 + 0.02 * t))
    c = analyze_limit_cycle(t, e, u, settings=SETTINGS, max_cycles=3)
    assert c.cycles_used == 3
    assert c.amplitudes[-1] == pytest.approx(X * (1.0 + 0.02 * 38.5), rel=0.05)


def test_neutral_start_and_relay_offset() -> None:
    # Samples within C/2 of the offset (neutral command while settling) are ignored; the relay swings about
    # the offset 0.3.
    settings = RelaySettings(XA, C, offset=0.3)
    t, e, u = _record(settings=settings)
    u[t < 3.0] = 0.3
    c = analyze_limit_cycle(t, e, u, settings=settings)
    assert c.omega_rad_s == pytest.approx(OMEGA, rel=1e-5)
    assert c.amplitude == pytest.approx(X, rel=5e-4)
    assert min(c.switch_times_s) > 3.0


def test_too_few_switches_names_what_is_missing() -> None:
    t, e, u = _record(duration_s=8.0)  # ≈ 2.5 cycles
    with pytest.raises(IdentificationError, match=r"too few relay switches: found \d+ switches"):
        analyze_limit_cycle(t, e, u, settings=SETTINGS)
    with pytest.raises(IdentificationError, match="found 0 switches"):
        analyze_limit_cycle(t, e, np.ones_like(t), settings=SETTINGS)


@pytest.mark.parametrize(("mutate", "match"), [
    (lambda t, e, u: (t[::-1], e, u), "strictly increasing"),
    (lambda t, e, u: (t, e[:-1], u), "equal length"),
    (lambda t, e, u: (t, np.where(t > 5, np.nan, e), u), "non-finite"),
])
def test_malformed_records_are_rejected(
    mutate: Callable[[Arr, Arr, Arr], tuple[Arr, Arr, Arr]], match: str
) -> None:
    t, e, u = mutate(*_record(duration_s=10.0))
    with pytest.raises(IdentificationError, match=match):
        analyze_limit_cycle(t, e, u, settings=SETTINGS)


def test_bad_options_are_config_errors() -> None:
    t, e, u = _record(duration_s=10.0)
    with pytest.raises(ConfigError, match="min_cycles"):
        analyze_limit_cycle(t, e, u, settings=SETTINGS, min_cycles=1)
    with pytest.raises(ConfigError, match="discard_cycles"):
        analyze_limit_cycle(t, e, u, settings=SETTINGS, discard_cycles=-1)


def test_tracker_follows_the_record_incrementally() -> None:
    t, e, u = _record(duration_s=60.0, noise=0.005, irregular=True, seed=3)
    tracker = LimitCycleTracker(SETTINGS, min_cycles=3, steady_tol=0.05, discard_cycles=1)
    steady_at = None
    switches = 0
    for ti, ei, ui in zip(t, e, u, strict=True):
        if tracker.add(float(ti), float(ei), float(ui)):
            switches += 1
            if steady_at is None and tracker.steady:
                steady_at = ti
    c = analyze_limit_cycle(t, e, u, settings=SETTINGS, discard_cycles=0)
    assert switches == tracker.switch_count == len(c.switch_times_s)
    # Same interpolated crossings as the batch analysis.
    np.testing.assert_allclose(tracker.periods, c.periods, rtol=1e-9)
    # Raw peaks: noise biases them upward by up to ~2σ = 0.01.
    np.testing.assert_allclose(tracker.amplitudes, c.amplitudes, atol=0.015)
    # Steady once 1 discarded + 3 steady cycles are complete: 4 periods of π s plus the first half cycle.
    assert steady_at is not None and 4 * math.pi <= steady_at < 6 * math.pi
    assert tracker.cycles == len(c.periods)


def test_is_steady_thresholds() -> None:
    assert is_steady([1.0, 1.01, 0.99], [2.0, 2.0, 2.02], min_cycles=3, steady_tol=0.05)
    assert not is_steady([1.0, 1.1, 0.99], [2.0, 2.0, 2.0], min_cycles=3, steady_tol=0.05)
    assert not is_steady([1.0, 1.0], [2.0, 2.0], min_cycles=3)  # not enough cycles yet
    assert relative_spread([]) == math.inf

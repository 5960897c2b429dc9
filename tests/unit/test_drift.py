"""The drift detector (ident/drift.py) on synthetic cycles, and the live tracker's use of it (cycle_tracker.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from selfosc_mav.ident.cycle_tracker import LimitCycleTracker
from selfosc_mav.ident.drift import (
    K_RANGE,
    CycleSeries,
    DriftState,
    NoiseLevel,
    assess_drift,
    cycle_delta,
    measurement_noise,
)
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings

RELAY = RelaySettings(hysteresis=0.1, amplitude=0.5)
PERIOD = 4.0


def _series(delta: list[float], centre: list[float] | None = None) -> CycleSeries:
    n = len(delta)
    return CycleSeries(
        times_s=tuple(PERIOD * (i + 0.5) for i in range(n)),
        delta=tuple(delta),
        centre=tuple(centre or [0.0] * n),
        amplitude=(0.3,) * n,
        period_s=(PERIOD,) * n,
    )


def test_cycle_delta_is_eq_6() -> None:
    # eq. (6): δ = offset + C (T_H − T_L)/(T_H + T_L); 2.2 s high, 1.8 s low, C = 0.5, offset 0.05 → 0.1
    assert_allclose(cycle_delta(RelaySettings(0.1, 0.5, offset=0.05), 2.2, 1.8), 0.05 + 0.5 * 0.4 / 4.0)


def test_stationary_series() -> None:
    verdict = assess_drift(_series([0.1] * 8), RELAY, NoiseLevel(0.002, 0.01))
    assert verdict.state == DriftState.STATIONARY and verdict.stationary
    assert verdict.delta_range == 0.0 and verdict.delta_trend == 0.0 and verdict.reasons == ()
    assert verdict.note() is None


def test_drifting_series_a_45_s_current() -> None:
    # δ_i = 0.1 + 0.3·C·sin(2π t_i / 45 s) at t_i = 2, 6, …, 30 s: range and least-squares trend are analytic.
    times = np.array([PERIOD * (i + 0.5) for i in range(8)])
    delta = 0.1 + 0.3 * RELAY.amplitude * np.sin(2 * math.pi * times / 45.0)
    verdict = assess_drift(_series(list(delta)), RELAY, NoiseLevel(0.002, 0.01))
    assert verdict.state == DriftState.DRIFTING and not verdict.stationary
    assert_allclose(verdict.delta_range, np.ptp(delta))
    slope = np.polyfit(times, delta, 1)[0]
    assert_allclose(verdict.delta_trend, slope * (times[-1] - times[0]))
    assert verdict.cycles == 8 and "bias δ" in verdict.reasons[0]
    note = verdict.note("the yaw limit cycle")
    assert note is not None and note.startswith("the yaw limit cycle was not stationary over 8 cycles")


def test_a_drift_the_noise_explains_is_not_a_drift() -> None:
    # A smooth ramp of δ over 8 % of C (beyond the 5 % tolerance) with measurement noise large enough that
    # switch-time jitter explains it: σ_t = σ_e/(ω √(X² − x_a²)) with σ_e = 0.02, ω = 2π/4, X = 0.3,
    # x_a = 0.1 → σ_t ≈ 45 ms, σ_δ = C √6 σ_t / T ≈ 0.0139; 6 σ_δ ≈ 0.083 > 0.04.
    ramp = [0.1 + 0.04 * i / 7 for i in range(8)]
    verdict = assess_drift(_series(ramp), RELAY, NoiseLevel(0.02, 0.01))
    sigma_t = math.sqrt((0.02 / (2 * math.pi / PERIOD * math.sqrt(0.3**2 - 0.1**2))) ** 2 + 0.01**2 / 12)
    assert_allclose(verdict.delta_noise, RELAY.amplitude * math.sqrt(6) * sigma_t / PERIOD)
    assert verdict.delta_range > 0.05 * RELAY.amplitude and verdict.delta_range < K_RANGE * verdict.delta_noise
    assert verdict.state == DriftState.STATIONARY
    # the same ramp without noise is beyond what noise explains
    assert assess_drift(_series(ramp), RELAY, NoiseLevel(0.0, 0.01)).state == DriftState.DRIFTING


def test_an_irregular_cycle_is_not_a_drift() -> None:
    # δ alternating ± 0.04 (16 % of C), noise-free: large, but no line or parabola explains it (R² = 0 by
    # a line fits alternating values badly): scatter, not a slow disturbance (the firmware records' case, R2_MIN)
    wobble = [0.1 + (0.04 if i % 2 else -0.04) for i in range(8)]
    verdict = assess_drift(_series(wobble), RELAY, NoiseLevel(0.0, 0.01))
    assert verdict.delta_range == pytest.approx(0.08)
    assert verdict.state == DriftState.STATIONARY


def test_small_changes_are_below_the_tolerance_whatever_the_noise() -> None:
    # a 2 % of C trend, noise-free: significant statistically, but below the 5 % that matters
    verdict = assess_drift(_series([0.1 + 0.0015 * i for i in range(8)]), RELAY, NoiseLevel(0.0, 0.0))
    assert verdict.state == DriftState.STATIONARY


def test_what_moved_with_the_bias_is_named() -> None:
    # a moving centre alone is no verdict (δ carries it); with δ drifting, the note names the centre too
    centre = [0.01 * i for i in range(6)]
    assert assess_drift(_series([0.1] * 6, centre=centre), RELAY, NoiseLevel(0.001, 0.01)).stationary
    verdict = assess_drift(_series([0.1 + 0.02 * i for i in range(6)], centre=centre), RELAY, NoiseLevel(0.001, 0.01))
    assert verdict.state == DriftState.DRIFTING
    assert "bias δ" in verdict.reasons[0] and "centre" in verdict.reasons[1]


def test_too_few_cycles_and_window() -> None:
    assert assess_drift(_series([0.1, 0.2]), RELAY).state == DriftState.TOO_FEW_CYCLES
    # three cycles: monotonic and beyond twice the tolerance (10 % of C) drift; not monotonic do not
    assert assess_drift(_series([0.1, 0.14, 0.18]), RELAY).state == DriftState.DRIFTING
    assert assess_drift(_series([0.1, 0.18, 0.14]), RELAY).state == DriftState.STATIONARY
    assert assess_drift(_series([0.1, 0.11, 0.12]), RELAY).state == DriftState.STATIONARY
    # an early drift outside the window is not looked at
    series = _series([0.0, 0.1, 0.2, 0.3] + [0.3] * 5)
    assert assess_drift(series, RELAY).state == DriftState.DRIFTING
    assert assess_drift(series, RELAY, window=5).state == DriftState.STATIONARY


def test_measurement_noise_of_a_smooth_signal() -> None:
    # sine + white noise σ = 0.01 at irregular 50 Hz sampling: the estimate is σ within 10 %
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.015, 0.025, 3000))
    e = 0.3 * np.sin(1.5 * t) + rng.normal(0.0, 0.01, t.size)
    noise = measurement_noise(t, e)
    assert noise.std == pytest.approx(0.01, rel=0.1)
    assert noise.sample_interval_s == pytest.approx(0.02, rel=0.02)


def _relay_run(bias: object, seconds: float, noise: float = 0.0, extend: bool = True) -> LimitCycleTracker:
    """A relay on α ẍ + k ẋ + δ(t) = u at 50 Hz (Euler substeps), fed to the tracker as the experiment does."""
    alpha, k = 0.5, 0.5  # a period of 2.9 s
    relay = HysteresisRelay(RELAY)
    tracker = LimitCycleTracker(RELAY, 3, 0.05, 1, extend_while_drifting=extend)
    rng = np.random.default_rng(1)
    x = v = 0.0
    u = 0.0
    dt, sub = 0.02, 20
    for i in range(int(seconds / dt)):
        t = i * dt
        e = -x + (rng.normal(0.0, noise) if noise else 0.0)
        u = relay.update(e)
        tracker.add(t, e, u)
        for j in range(sub):
            d = bias(t + j * dt / sub) if callable(bias) else float(bias)  # type: ignore[arg-type]
            a = (u - d - k * v) / alpha
            v += a * dt / sub
            x += v * dt / sub
    return tracker


def test_tracker_on_a_stationary_relay() -> None:
    tracker = _relay_run(0.05, 60.0, noise=0.002)
    assert tracker.cycles >= 8
    assert tracker.drift is not None and tracker.drift.state == DriftState.STATIONARY
    assert not tracker.hold_stop and not tracker.ever_drifted and tracker.drift_note() is None
    # per-cycle δ (eq. 6) is the constant bias to the describing function's accuracy
    assert_allclose(tracker.series().delta, 0.05, atol=0.02)
    assert tracker.noise.std == pytest.approx(0.002, rel=0.2)
    assert tracker.noise.sample_interval_s == pytest.approx(0.02, rel=1e-6)


def test_tracker_on_a_drifting_relay_holds_the_stop() -> None:
    current = 0.3 * RELAY.amplitude

    def bias(t: float) -> float:
        return 0.05 + current * math.sin(2 * math.pi * t / 45.0)

    tracker = _relay_run(bias, 60.0, noise=0.002)
    assert tracker.drift is not None and tracker.drift.state == DriftState.DRIFTING
    assert tracker.hold_stop and tracker.ever_drifted
    note = tracker.drift_note()
    assert note is not None and "not stationary" in note
    # per-cycle δ follows the current: over the 8 cycles (23 s, half the current's period) it spans more than
    # the current's amplitude
    assert tracker.drift.delta_range > current
    assert not _relay_run(bias, 60.0, extend=False).hold_stop  # extension off: never holds

"""Actuator-lag refinement (selfosc_mav.ident.refine, ``lag=``) on sampled relay loops with a known thruster lag.

Reference plants are those of test_refine.py in normalized command units: FALCON yaw (paper Table 1, full
scale 600 N·m) and FALCON heave (Table 3, full scale 400 N). The loop here adds a first-order thruster lag
T_a ḟ = u − f between the held relay command u and the plant (as sim/physics.py's thruster does), and the
measurement is the true state at the sample (no latency), so the true transport delay is 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.limit_cycle import analyze_limit_cycle
from selfosc_mav.ident.refine import RecordSegment, RefinedFit, refine, refine_structures, simulate_response
from selfosc_mav.ident.relay import RelaySettings
from tests.support.relay_loop import sampled_relay_loop
from tests.unit.test_refine import FALCON_RELAY, FALCON_YAW

FloatArray = NDArray[np.float64]

FALCON_HEAVE = (130.0 / 400.0, 200.0 / 400.0, 20.0 / 400.0, 10.0 / 400.0)
HEAVE_RELAY = RelaySettings(hysteresis=0.05, amplitude=0.25, offset=10.0 / 400.0)


def lagged_relay_loop(
    alpha: float, k_lin: float, k_quad: float, delta: float, relay: RelaySettings, *, lag_s: float,
    rate_hz: float = 50.0, t_end_s: float = 15.0, settle_s: float = 0.5, noise: float = 0.0, seed: int = 0,
) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """Sampled relay on e = −x through a first-order lag of time constant ``lag_s``, no latency."""
    t, y, u, start, _ = sampled_relay_loop(alpha, k_lin, k_quad, delta, relay, rate_hz=rate_hz, t_end_s=t_end_s,
                                           settle_s=settle_s, noise=noise, seed=seed, lag_s=lag_s)
    return t, y, u, start


def _fit(plant: tuple[float, float, float, float], relay: RelaySettings, structure: str, lag_s: float,
         **kwargs: object) -> tuple[RefinedFit, RecordSegment]:
    t, y, u, i0 = lagged_relay_loop(*plant, relay, lag_s=lag_s, **kwargs)  # type: ignore[arg-type]
    cycle = analyze_limit_cycle(t[i0:], -y[i0:], u[i0:], settings=relay, min_cycles=3)
    est = estimate_parameters(cycle, relay, delay_s=0.01)
    seg = RecordSegment(t, y, u, i0)
    fit = refine(seg, structure=structure, alpha=est.alpha, k_lin=est.k_lin,  # type: ignore[arg-type]
                 k_quad=est.k_quad, delta=est.delta)
    return fit, seg


def test_forward_model_with_lag_matches_the_lagged_loop() -> None:
    # Reference: the 1 ms RK4 of lagged_relay_loop, noise-free, T_a = 80 ms (the lag starts at rest at 0).
    t, y, u, _i0 = lagged_relay_loop(*FALCON_YAW, FALCON_RELAY, lag_s=0.08, t_end_s=8.0)
    full = simulate_response(RecordSegment(t, y, u, 0), alpha=FALCON_YAW[0], k_lin=FALCON_YAW[1],
                             k_quad=FALCON_YAW[2], delta=0.0, delay_s=0.0, x0=0.0, v0=0.0, lag_s=0.08)
    # lagged_relay_loop's first sample is at 20 ms from rest, x there is ~0: compare from that state
    np.testing.assert_allclose(full, y, atol=1e-5)


def test_affine_yaw_with_80ms_lag_recovers_alpha_drag_and_lag() -> None:
    # Truth: Table 1 and T_a = 0.08 s, τ = 0. A pure-delay fit absorbs the lag (as in the benchmark's
    # thrusters-on runs); the lag fit must recover α and k_r within 1 %, k_rr within 5 %, T_a within 3 ms.
    fit, _ = _fit(FALCON_YAW, FALCON_RELAY, "affine", 0.08)
    assert fit.lag_choice == "auto: lag" and fit.fitted_lag
    np.testing.assert_allclose(fit.alpha, FALCON_YAW[0], rtol=1e-2)
    np.testing.assert_allclose(fit.k_lin, FALCON_YAW[1], rtol=1e-2)
    np.testing.assert_allclose(fit.k_quad, FALCON_YAW[2], rtol=5e-2)
    assert abs(fit.lag_s - 0.08) < 3e-3
    assert abs(fit.delay_s) < 3e-3
    assert fit.relative_residual < 1e-3


def test_pure_delay_fit_is_biased_by_the_lag_the_lag_fit_is_not() -> None:
    t, y, u, i0 = lagged_relay_loop(*FALCON_YAW, FALCON_RELAY, lag_s=0.08)
    cycle = analyze_limit_cycle(t[i0:], -y[i0:], u[i0:], settings=FALCON_RELAY, min_cycles=3)
    est = estimate_parameters(cycle, FALCON_RELAY, delay_s=0.01)
    seg = RecordSegment(t, y, u, i0)
    common = dict(structure="linear", alpha=est.alpha, k_lin=est.k_lin, k_quad=est.k_quad, delta=est.delta)
    plain = refine(seg, lag="off", **common)  # type: ignore[arg-type]
    lagged = refine(seg, lag="on", **common)  # type: ignore[arg-type]
    assert plain.lag_s == 0.0 and plain.lag_choice == "off" and plain.delay_s > 0.03
    assert lagged.rms_residual < 0.5 * plain.rms_residual
    assert abs(lagged.alpha / FALCON_YAW[0] - 1.0) < abs(plain.alpha / FALCON_YAW[0] - 1.0)


def test_heave_with_bias_and_lag_recovers_parameters() -> None:
    # Truth: Table 3 (m 130, k_w 200, k_ww 20, δ 10 over full scale 400 N) with T_a = 0.1 s.
    fit, _ = _fit(FALCON_HEAVE, HEAVE_RELAY, "affine", 0.1, t_end_s=30.0)
    assert fit.lag_choice == "auto: lag"
    np.testing.assert_allclose(fit.alpha, FALCON_HEAVE[0], rtol=1e-2)
    np.testing.assert_allclose(fit.k_lin, FALCON_HEAVE[1], rtol=2e-2)
    np.testing.assert_allclose(fit.k_quad, FALCON_HEAVE[2], rtol=5e-2)
    np.testing.assert_allclose(fit.delta, FALCON_HEAVE[3], rtol=2e-2)
    assert abs(fit.lag_s - 0.1) < 5e-3


def test_lag_free_record_gives_no_lag_and_the_old_accuracy() -> None:
    # No lag: "auto" keeps the pure-delay model (or a negligible T_a) and α, k_r stay within 0.1 % as before.
    fit, _ = _fit(FALCON_YAW, FALCON_RELAY, "affine", 0.0)
    assert fit.lag_s < 2e-3
    np.testing.assert_allclose(fit.alpha, FALCON_YAW[0], rtol=1e-3)
    np.testing.assert_allclose(fit.k_lin, FALCON_YAW[1], rtol=1e-3)
    np.testing.assert_allclose(fit.k_quad, FALCON_YAW[2], rtol=2e-2)
    assert abs(fit.delay_s) < 1e-3


def test_noisy_lag_free_record_rejects_the_lag() -> None:
    # 0.2° noise, no lag: the lag does not pass the F / 3 σ rule (seeded), so T_a is reported as 0.
    fit, _ = _fit(FALCON_YAW, FALCON_RELAY, "linear", 0.0, noise=math.radians(0.2), seed=3)
    assert fit.lag_choice == "auto: delay" and fit.lag_s == 0.0 and not fit.fitted_lag
    assert fit.std.lag_s == 0.0


def test_lag_in_json_and_structures() -> None:
    t, y, u, i0 = lagged_relay_loop(*FALCON_YAW, FALCON_RELAY, lag_s=0.08, t_end_s=10.0)
    fits = refine_structures(RecordSegment(t, y, u, i0), alpha=0.15, k_lin=0.5, k_quad=0.02, delta=0.0)
    assert set(fits) == {"linear", "nonlinear", "affine"}
    d = fits["affine"].model_dump(mode="json")
    assert d["lag_choice"] == "auto: lag" and abs(d["lag_s"] - 0.08) < 5e-3 and "lag_s" in d["ci95"]


def test_bad_lag_arguments() -> None:
    t, y, u, i0 = lagged_relay_loop(*FALCON_YAW, FALCON_RELAY, lag_s=0.0, t_end_s=5.0)
    seg = RecordSegment(t, y, u, i0)
    with pytest.raises(ConfigError):
        refine(seg, structure="linear", alpha=0.1, k_lin=0.5, k_quad=0.0, lag="maybe")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        refine(seg, structure="linear", alpha=0.1, k_lin=0.5, k_quad=0.0, lag_s=-0.1)


def test_lag_fit_escapes_the_local_minimum_along_the_alpha_lag_ridge(monkeypatch: pytest.MonkeyPatch) -> None:
    """FALCON yaw at 10 Hz with 150 ms measurement latency and a 0.1 s lag (the accuracy benchmark's worst
    thrusters-on yaw case). Started with the whole excess delay as lag, the fit ends at T_a ≈ 0.25 s and
    α −59%; the starts that give the lag a share of it find T_a = 0.1 s with a lower residual."""
    import selfosc_mav.ident.refine as refine_module

    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, FALCON_RELAY, rate_hz=10.0, latency_s=0.15, lag_s=0.1,
                                        t_end_s=20.0)
    cycle = analyze_limit_cycle(t[i0:], -y[i0:], u[i0:], settings=FALCON_RELAY, min_cycles=3)
    est = estimate_parameters(cycle, FALCON_RELAY, delay_s=0.05)
    seg = RecordSegment(t, y, u, i0)

    def fit() -> RefinedFit:
        return refine(seg, structure="linear", alpha=est.alpha, k_lin=est.k_lin, k_quad=0.0, delta=est.delta)

    best = fit()
    assert best.lag_choice == "auto: lag"
    assert best.lag_s == pytest.approx(0.1, abs=0.015)  # the loop's thruster lag
    assert best.delay_s == pytest.approx(0.15, abs=0.01)  # the loop's latency
    # FALCON_YAW α (Table 1); the linear structure of the affine plant and 10 Hz sampling leave a few %
    assert best.alpha == pytest.approx(FALCON_YAW[0], rel=0.05)
    monkeypatch.setattr(refine_module, "LAG_START_SHARES", (1.0,))
    single = fit()
    assert single.alpha < 0.5 * FALCON_YAW[0] and single.rms_residual > 1.2 * best.rms_residual

"""Output-error refinement (selfosc_mav.ident.refine) on synthetic sampled relay loops with known answers.

The reference values are the true plant parameters fed to the simulation below, in normalized command units
(true value / full scale): FALCON yaw, paper Table 1 (I_r 80, k_r 300, k_rr 10; full scale 600 N·m as in
params/vehicles/falcon.toml); FALCON heave, Table 3 (m 130, k_w 200, k_ww 20, δ 10; full scale 400 N);
VideoRay yaw, Table 5 (I_r 1.018, k_rr 1.257; full scale 2 N·m). The loop is what MAVLink gives the
companion: the relay decides on sampled, delayed, noisy measurements and its command is held until the
next sample (a 1 ms RK4 integration of the true plant stands for continuous time).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.limit_cycle import analyze_limit_cycle
from selfosc_mav.ident.refine import RecordSegment, RefinedFit, refine, refine_structures, simulate_response
from selfosc_mav.ident.relay import RelaySettings
from tests.support.relay_loop import sampled_relay_loop

FloatArray = NDArray[np.float64]


# FALCON yaw (Table 1) in normalized units, full scale 600 N·m; relay x_a = 10°, C = 300 N·m = 0.5.
FS_YAW = 600.0
FALCON_YAW = (80.0 / FS_YAW, 300.0 / FS_YAW, 10.0 / FS_YAW, 0.0)
FALCON_RELAY = RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5)


def _df_start(t: FloatArray, y: FloatArray, u: FloatArray, i0: int, relay: RelaySettings,
              delay_s: float) -> tuple[float, float, float, float]:
    cycle = analyze_limit_cycle(t[i0:], -y[i0:], u[i0:], settings=relay, min_cycles=3)
    est = estimate_parameters(cycle, relay, delay_s=delay_s)
    return est.alpha, est.k_lin, est.k_quad, est.delta


def _fit(structure: str, t: FloatArray, y: FloatArray, u: FloatArray, i0: int, relay: RelaySettings,
         rate_hz: float, **kwargs: object) -> RefinedFit:
    a, kl, kq, d = _df_start(t, y, u, i0, relay, 0.5 / rate_hz)
    return refine(RecordSegment(t, y, u, i0), structure=structure, alpha=a, k_lin=kl, k_quad=kq,  # type: ignore[arg-type]
                  delta=d, delay_s=0.01, **kwargs)  # type: ignore[arg-type]


def test_forward_model_matches_the_loop_it_stands_for() -> None:
    # The fit's forward model driven by the recorded commands must reproduce the true (noise-free) state
    # at the samples: same plant, zero-order hold, no delay. Reference: the 1 ms RK4 of sampled_relay_loop.
    t, y, u, i0, x_true = sampled_relay_loop(*FALCON_YAW, FALCON_RELAY, rate_hz=50.0, t_end_s=8.0)
    sim = simulate_response(RecordSegment(t, y, u, i0), alpha=FALCON_YAW[0], k_lin=FALCON_YAW[1],
                            k_quad=FALCON_YAW[2], delta=0.0, delay_s=0.0, x0=float(x_true[i0, 0]),
                            v0=float(x_true[i0, 1]))
    # RK4 at 1/50 of the period vs 1 ms RK4: agreement to 1e-6 rad on a ±0.24 rad oscillation
    np.testing.assert_allclose(sim, x_true[i0:, 0], atol=1e-6)


def test_noise_free_affine_fit_recovers_falcon_yaw_exactly() -> None:
    # Truth: Table 1. The describing function at 50 Hz is off by several % (issue 4's figures); the
    # time-domain fit of the true structure (15) is exact up to integration error.
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, FALCON_RELAY, rate_hz=50.0)
    fit = _fit("affine", t, y, u, i0, FALCON_RELAY, 50.0)
    np.testing.assert_allclose(fit.alpha, FALCON_YAW[0], rtol=1e-3)
    np.testing.assert_allclose(fit.k_lin, FALCON_YAW[1], rtol=1e-3)
    np.testing.assert_allclose(fit.k_quad, FALCON_YAW[2], rtol=2e-2)
    assert abs(fit.delta) < 1e-4
    assert abs(fit.delay_s) < 1e-3
    assert fit.success
    assert fit.relative_residual < 1e-4


def test_delay_and_noise_linear_plant_with_confidence_intervals() -> None:
    # Linear plant (model 1, FALCON α and k_r of Table 1), 20 Hz, 50 ms latency, 0.2° noise: the DF
    # estimates are biased by tens of % (issue 4: 102 / 211 at 20 Hz + 50 ms); the fit recovers α and k_x
    # within 2 %, τ within 5 ms, and its 95 % intervals cover the truth.
    alpha, k_lin = FALCON_YAW[0], FALCON_YAW[1]
    t, y, u, i0, _ = sampled_relay_loop(alpha, k_lin, 0.0, 0.0, FALCON_RELAY, rate_hz=20.0, latency_s=0.05,
                                        noise=math.radians(0.2), seed=3)
    a_df, _, _, _ = _df_start(t, y, u, i0, FALCON_RELAY, 0.5 / 20.0)
    assert abs(a_df / alpha - 1.0) > 0.05  # the describing function alone is worse than 5 %
    fit = _fit("linear", t, y, u, i0, FALCON_RELAY, 20.0)
    np.testing.assert_allclose(fit.alpha, alpha, rtol=0.02)
    np.testing.assert_allclose(fit.k_lin, k_lin, rtol=0.02)
    assert abs(fit.delay_s - 0.05) < 0.005
    assert fit.k_quad == 0.0 and fit.std.k_quad == 0.0
    for name, truth in (("alpha", alpha), ("k_lin", k_lin), ("delay_s", 0.05)):
        lo, hi = fit.ci95(name)
        assert lo <= truth <= hi, (name, lo, truth, hi)
        assert 0.0 < fit.relative_std(name) < 0.05


@pytest.mark.slow
def test_confidence_intervals_cover_the_truth_over_seeds() -> None:
    # Frequentist check of the Jacobian covariance: over 12 noise seeds the 95 % interval of α must cover
    # the truth at least 9 times (P(X ≤ 8) < 2 % for X ~ Binomial(12, 0.95)).
    alpha, k_lin = FALCON_YAW[0], FALCON_YAW[1]
    covered = 0
    for seed in range(12):
        t, y, u, i0, _ = sampled_relay_loop(alpha, k_lin, 0.0, 0.0, FALCON_RELAY, rate_hz=50.0,
                                            noise=math.radians(0.5), seed=seed, t_end_s=10.0)
        fit = _fit("linear", t, y, u, i0, FALCON_RELAY, 50.0)
        lo, hi = fit.ci95("alpha")
        covered += lo <= alpha <= hi
    assert covered >= 9


def test_quadratic_plant_videoray_and_structure_evidence() -> None:
    # VideoRay yaw, Table 5 (model 2), full scale 2 N·m, relay x_a 20°, C = 1 N·m = 0.5 (Table 6, row 1).
    fs = 2.0
    plant = (1.018 / fs, 0.0, 1.257 / fs, 0.0)
    relay = RelaySettings(hysteresis=math.radians(20.0), amplitude=0.5)
    t, y, u, i0, _ = sampled_relay_loop(*plant, relay, rate_hz=50.0, t_end_s=30.0, latency_s=0.02,
                                        noise=math.radians(0.1), seed=1)
    a, kl, kq, d = _df_start(t, y, u, i0, relay, 0.01)
    fits = refine_structures(RecordSegment(t, y, u, i0), alpha=a, k_lin=kl, k_quad=kq, delta=d, delay_s=0.01)
    assert set(fits) == {"linear", "nonlinear", "affine"}
    nl = fits["nonlinear"]
    np.testing.assert_allclose(nl.alpha, plant[0], rtol=0.01)
    np.testing.assert_allclose(nl.k_quad, plant[2], rtol=0.01)
    assert abs(nl.delay_s - 0.02) < 0.005
    # the right structure explains the data; the wrong one leaves a residual several times larger
    assert fits["linear"].rms_residual > 3.0 * nl.rms_residual
    assert fits["affine"].rms_residual <= nl.rms_residual * 1.001
    assert fits["affine"].k_lin < 0.05 * kl  # the affine fit puts (almost) nothing on the linear term


def test_bias_and_joint_fit_of_two_experiments_falcon_heave() -> None:
    # FALCON heave, Table 3 (model 15 with δ = 10 N), full scale 400 N; the paper's two experiments
    # (x_a 0.5 m; C = 200 N and 100 N, Table 4). A joint affine fit shares α, k_w, k_ww, δ, τ.
    fs = 400.0
    plant = (130.0 / fs, 200.0 / fs, 20.0 / fs, 10.0 / fs)
    segments = []
    starts = []
    for c, seed in ((0.5, 1), (0.25, 2)):
        relay = RelaySettings(hysteresis=0.5, amplitude=c)
        t, y, u, i0, _ = sampled_relay_loop(*plant, relay, rate_hz=20.0, latency_s=0.05, noise=0.01,
                                            t_end_s=40.0, seed=seed)
        segments.append(RecordSegment(t, y, u, i0))
        starts.append(_df_start(t, y, u, i0, relay, 0.025))
    a, kl, kq, d = starts[0]
    joint = refine(segments, structure="affine", alpha=a, k_lin=kl, k_quad=kq, delta=d, delay_s=0.02)
    np.testing.assert_allclose(joint.alpha, plant[0], rtol=0.02)
    np.testing.assert_allclose(joint.k_lin, plant[1], rtol=0.05)
    np.testing.assert_allclose(joint.k_quad, plant[2], rtol=0.5)  # a small term: weakly determined
    np.testing.assert_allclose(joint.delta, plant[3], atol=0.002)  # 0.8 N
    assert len(joint.initial_states) == 2
    lo, hi = joint.ci95("delta")
    assert lo <= plant[3] <= hi


def test_fixed_delay_is_kept() -> None:
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, FALCON_RELAY, rate_hz=50.0, latency_s=0.04)
    fit = _fit("linear", t, y, u, i0, FALCON_RELAY, 50.0, fit_delay=False)
    assert fit.delay_s == 0.01 and not fit.fitted_delay and fit.std.delay_s == 0.0
    assert fit.model_dump(mode="json")["ci95"]["alpha"][0] < fit.alpha


def test_bad_inputs_are_errors() -> None:
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, FALCON_RELAY, rate_hz=50.0, t_end_s=4.0)
    seg = RecordSegment(t, y, u, i0)
    with pytest.raises(IdentificationError, match="alpha"):
        refine(seg, structure="linear", alpha=-1.0, k_lin=1.0, k_quad=1.0)
    with pytest.raises(IdentificationError, match="k_quad"):
        refine(seg, structure="nonlinear", alpha=0.1, k_lin=1.0, k_quad=0.0)
    with pytest.raises(IdentificationError, match="at least 20"):
        refine(RecordSegment(t[:10], y[:10], u[:10]), structure="linear", alpha=0.1, k_lin=1.0, k_quad=0.0)
    with pytest.raises(IdentificationError, match="increasing"):
        refine(RecordSegment(t[::-1], y, u), structure="linear", alpha=0.1, k_lin=1.0, k_quad=0.0)
    with pytest.raises(ConfigError, match="structure"):
        refine(seg, structure="cubic", alpha=0.1, k_lin=1.0, k_quad=0.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        refine([], structure="linear", alpha=0.1, k_lin=1.0, k_quad=0.0)

"""The varying bias of the output-error refinement (ident/bias.py, segment.BiasKnots, forward_model)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.bias import command_cycles, command_drift, fit_with_varying_bias, knots_for, slow_share
from selfosc_mav.ident.drift import DriftState
from selfosc_mav.ident.forward_model import simulate_nodes
from selfosc_mav.ident.refine import RecordSegment
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.segment import BiasKnots, prepare_segment
from tests.support.relay_loop import sampled_relay_loop

# FALCON yaw (paper Table 1) normalized by its 600 N·m full scale; relay x_a = 10°, C = 0.5 (Table 2).
FALCON_YAW = (80.0 / 600.0, 300.0 / 600.0, 10.0 / 600.0, 0.02)
RELAY = RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5)


def test_bias_knots_keep_the_mean_and_interpolate_the_basis() -> None:
    knots = BiasKnots(0.0, 30.0, 4)
    assert knots.count == 6
    t = np.linspace(0.0, 30.0, 3001)
    basis = knots.basis(t)
    # B_j − w_j has zero mean over [t0, t1]: δ0 stays the mean bias (trapezoid rule on a fine grid)
    assert_allclose(np.trapezoid(basis, t, axis=0) / 30.0, 0.0, atol=1e-4)
    coeffs = [0.1, -0.2, 0.05, 0.3, -0.1, 0.2]
    f = knots.function(coeffs)
    # the hot-loop function is the basis combination (table of 16 points per interval, linear between)
    assert_allclose([f(v) for v in t], basis @ coeffs, atol=2e-3)
    assert f(-5.0) == f(0.0) and f(40.0) == f(30.0)  # constant beyond the ends


def test_a_zero_bias_function_changes_nothing() -> None:
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=10.0)
    p = prepare_segment(RecordSegment(t, y, u, i0))
    args = (p, *FALCON_YAW, 0.0, p.x0, p.v0, 0.03)
    plain = simulate_nodes(*args)
    zero = simulate_nodes(*args, 0.0, lambda _t: 0.0)
    for a, b in zip(plain, zero, strict=True):
        assert_allclose(a, b, rtol=0, atol=1e-12)


def test_a_stationary_record_keeps_the_constant_fit_untouched() -> None:
    # per-cycle δ (eq. 6) from the command's switches: the constant 0.02 within the sampling's resolution
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=20.0, noise=0.001)
    p = prepare_segment(RecordSegment(t, y, u, i0))
    series, settings = command_cycles(p)
    assert settings.amplitude == pytest.approx(0.5, abs=0.003) and len(series.delta) >= 6
    assert_allclose(series.delta, 0.02, atol=0.02)
    assert command_drift(p).state == DriftState.STATIONARY
    sentinel = object()

    def never(*_args: object) -> object:
        raise AssertionError("a stationary record must not be refitted")

    assert fit_with_varying_bias([p], sentinel, never) is sentinel  # type: ignore[arg-type]
    assert fit_with_varying_bias([p], sentinel, never, "off") is sentinel  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="bias mode"):
        fit_with_varying_bias([p], sentinel, never, "sometimes")  # type: ignore[arg-type]


def test_knots_start_from_the_per_cycle_bias() -> None:
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=20.0)
    p = prepare_segment(RecordSegment(t, y, u, i0))
    series, _ = command_cycles(p)
    knots = knots_for(p, 8.0, series)
    assert knots.intervals == round((p.t[-1] - p.t[0]) / 8.0) and len(knots.start) == knots.count
    # a constant per-cycle δ (scattered by the 50 Hz sampling) starts a bias curve near zero
    f = knots.function(knots.start)
    assert max(abs(f(v)) for v in np.linspace(p.t[0], p.t[-1], 200)) < 0.02
    assert knots_for(p, None).intervals == 1


def _drifting_loop(seconds: float, phase: float = 1.0) -> RecordSegment:
    """FALCON yaw under a current of 30 % of C, period 45 s: a 50 Hz sampled relay, 1 ms Euler-free RK4 substeps."""
    from selfosc_mav.ident.plant import PlantModel
    from selfosc_mav.ident.relay import HysteresisRelay

    relay = HysteresisRelay(RELAY)
    x = v = u = 0.0
    ts, ys, us = [], [], []
    for k in range(1, round(seconds * 50.0)):
        t = k / 50.0
        u = round(400 * relay.update(-x)) / 400 if t >= 0.5 else 0.0
        ts.append(t)
        ys.append(x)
        us.append(u)
        for j in range(20):
            d = 0.15 * math.sin(2 * math.pi * (t + (j + 0.5) / 1000.0) / 45.0 + phase)
            xs, vs, _ = PlantModel(*FALCON_YAW[:3], d).trajectory(x, v, u, 1e-3, 1)
            x, v = xs[-1], vs[-1]
    return RecordSegment(ts, ys, us, next(i for i, t in enumerate(ts) if t >= 0.5))


def test_output_error_on_equal_terms_under_a_drift() -> None:
    from selfosc_mav.ident.bias import drifting_output_error

    segment = _drifting_loop(25.0)
    a, kl, kq, _ = FALCON_YAW
    true = drifting_output_error(segment, a, kl, kq, 0.0, 0.0)
    wrong = drifting_output_error(segment, 0.7 * a, kl, kq, 0.0, 0.0)
    assert true is not None and wrong is not None
    assert true < 0.2 * wrong  # the truth reproduces the drifting record once the bias is fitted too
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=20.0)
    assert drifting_output_error(RecordSegment(t, y, u, i0), a, kl, kq, 0.02, 0.0) is None  # stationary


def _fit(rms: float, n_params: int, samples: int = 1000, message: str = "lm") -> object:
    from selfosc_mav.ident.refined_fit import FitStd, RefinedFit

    zero = FitStd(alpha=0.0, k_lin=0.0, k_quad=0.0, delta=0.0, delay_s=0.0, lag_s=0.0)
    return RefinedFit(structure="linear", alpha=0.13, k_lin=0.5, k_quad=0.0, delta=0.0, delay_s=0.0, std=zero,
                      rms_residual=rms, relative_residual=rms, samples=samples, initial_states=((0.0, 0.0),),
                      success=True, message=message, evaluations=10,
                      covariance=tuple((0.0,) * n_params for _ in range(n_params)))  # fmt: skip


def test_a_drifting_record_runs_the_full_constant_search_only_when_the_evidence_rejects_the_varying_bias() -> None:
    from selfosc_mav.ident.bias import bias_evidence, fit_drifting

    p = prepare_segment(_drifting_loop(25.0))
    full = _fit(0.02, 5, message="full constant search")

    def never() -> object:
        raise AssertionError("the full constant-δ search must not run when δ(t) is kept")

    # δ(t) with 8 more parameters halves the RMS residual: F ≫ 25 and SSR −75 % (rule 2): kept, full search skipped
    varying = _fit(0.01, 13)
    kept = fit_drifting([p], lambda records: varying, lambda: _fit(0.02, 5), never)  # type: ignore[arg-type,return-value]
    assert "varying bias: knots every 4 periods" in kept.message and kept.evaluations == 20
    assert bias_evidence(_fit(0.02, 5), varying) == pytest.approx((4.0 - 1.0) / 8 / (1.0 / (1000 - 13)), rel=1e-9)  # type: ignore[arg-type]
    # a δ(t) that lowers the SSR by only 10 % is no evidence (BIAS_MIN_GAIN 20 %): the full constant search decides
    weak = _fit(0.02 * math.sqrt(0.9), 13)
    assert fit_drifting([p], lambda records: weak, lambda: _fit(0.02, 5), lambda: full) is full  # type: ignore[arg-type,return-value]

    # a failed δ(t) fit is no evidence either
    def fails(records: object) -> object:
        from selfosc_mav.errors import IdentificationError

        raise IdentificationError("diverged")

    assert fit_drifting([p], fails, never, lambda: full) is full  # type: ignore[arg-type,return-value]


def test_the_offline_gate_warns_of_a_drift_the_record_does_not_carry() -> None:
    from selfosc_mav.ident.bias import record_drift_note

    drifting = _drifting_loop(25.0)
    note = record_drift_note(drifting, "the yaw limit cycle", ["a note about something else"])
    assert note is not None and note.startswith("the yaw limit cycle was not stationary")
    assert record_drift_note(drifting, "the yaw limit cycle", [note]) is None  # the record's own warning stands
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=20.0, noise=0.001)
    assert record_drift_note(RecordSegment(t, y, u, i0), "the yaw limit cycle", []) is None  # stationary


def test_a_record_too_short_for_the_drift_test_gets_the_varying_bias_when_the_constant_fit_is_poor() -> None:
    from selfosc_mav.ident.refine import refine

    a, kl, _, _ = FALCON_YAW
    # three cycles (a 2-cycle stop of issue 13's time target): the per-cycle test cannot judge
    drifting = _drifting_loop(6.0)
    assert command_drift(prepare_segment(drifting)).state == DriftState.TOO_FEW_CYCLES
    auto = refine(drifting, structure="linear", alpha=1.1 * a, k_lin=0.9 * kl, k_quad=0.0)
    constant = refine(drifting, structure="linear", alpha=1.1 * a, k_lin=0.9 * kl, k_quad=0.0, bias="off")
    assert auto.varying_bias and not constant.varying_bias
    assert auto.alpha == pytest.approx(a, rel=0.01)  # +0.1 % measured
    assert abs(constant.alpha / a - 1.0) > 0.03  # −5.7 % measured: what a constant δ makes of the current
    assert auto.rms_residual < 0.1 * constant.rms_residual
    # a stationary record of the same length: its fit leaves only the noise, the constant fit stands
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, RELAY, rate_hz=50.0, t_end_s=6.0, noise=0.001)
    still = RecordSegment(t, y, u, i0)
    fit = refine(still, structure="linear", alpha=1.1 * a, k_lin=0.9 * kl, k_quad=0.0)
    assert not fit.varying_bias
    assert fit == refine(still, structure="linear", alpha=1.1 * a, k_lin=0.9 * kl, k_quad=0.0, bias="off")
    # a drag law the record does not follow (quadratic only, for FALCON's mostly linear drag) leaves 2 % of the
    # signal, but a residual that repeats every period, not a current's slow one: no δ(t) is tried
    misfit = refine(still, structure="nonlinear", alpha=a, k_lin=0.0, k_quad=0.6)
    assert misfit.relative_residual > 0.01 and slow_share(prepare_segment(still), misfit) < 0.2  # 0.14 measured
    assert not misfit.varying_bias
    assert slow_share(prepare_segment(drifting), constant) > 0.5  # 0.73 measured


def test_a_joint_fit_under_a_current_gives_each_record_its_own_mean_bias() -> None:
    from selfosc_mav.ident.refine import refine

    a, kl, kq, _ = FALCON_YAW
    # two records half a current period apart: mean biases of about +0.13 and −0.13 (the current's ±0.15)
    records = [_drifting_loop(8.0, phase=1.5), _drifting_loop(8.0, phase=1.5 + math.pi)]
    fit = refine(records, structure="affine", alpha=1.1 * a, k_lin=0.9 * kl, k_quad=kq, bias="on")
    assert fit.varying_bias
    # measured: α, k_x within 0.03 %, k_xx +1.2 %; with one mean bias for both, α −40 % and k_x +281 %
    assert fit.alpha == pytest.approx(a, rel=0.005) and fit.k_lin == pytest.approx(kl, rel=0.005)
    assert fit.k_quad == pytest.approx(kq, rel=0.05)


def test_a_chained_record_reads_its_own_relay_levels() -> None:
    # RelayExperiment.run_chain: the record opens with the experiment before's level (C 0.5) for a sample; the
    # per-cycle δ is read of this one's C 0.25 (the extremes gave C 0.5 and no cycle at all)
    relay = RelaySettings(hysteresis=math.radians(10.0), amplitude=0.25)
    t, y, u, i0, _ = sampled_relay_loop(*FALCON_YAW, relay, rate_hz=50.0, t_end_s=25.0)
    u = u.copy()
    u[:i0] = -0.5
    u[i0] = 0.5
    series, settings = command_cycles(prepare_segment(RecordSegment(t, y, u, max(i0 - 10, 0))))
    assert settings.amplitude == pytest.approx(0.25, abs=1e-9) and settings.offset == pytest.approx(0.0, abs=1e-9)
    assert len(series.delta) >= 4
    assert_allclose(series.delta, 0.02, atol=0.02)  # the plant's δ (FALCON_YAW), as on an unchained record

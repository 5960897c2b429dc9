"""Estimators of eqs. (3)–(6) and the model choice of section 4, on cases with analytic answers."""

from __future__ import annotations

import cmath
import math

import pytest
from scipy.optimize import fsolve

from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.estimators import Estimates, estimates_from_oscillation
from selfosc_mav.ident.model_select import QUAD_DF_FACTOR, choose_model, choose_primary, solve_affine
from selfosc_mav.ident.relay import RelaySettings, describing_function


def _harmonic_balance(alpha: float, k: float, s: RelaySettings, delay: float) -> tuple[float, float]:
    """(X, ω) with N(X)·e^{−jωτ} = −G(jω)⁻¹ = αω² − jkω for G = 1/(αs² + ks): the describing-function cycle."""

    def residual(v: list[float]) -> list[float]:
        x, w = v
        r = describing_function(s, x, delay_s=delay, omega_rad_s=w) - complex(alpha * w * w, -k * w)
        return [r.real, r.imag]

    x, w = fsolve(residual, [2 * s.hysteresis, 2.0], xtol=1e-14)
    return float(x), float(w)


def test_eqs_3_and_4_invert_the_harmonic_balance() -> None:
    # Analytic: on the describing-function cycle of α ẍ + k ẋ = τ, eqs. (3) and (4) return α and k exactly.
    s = RelaySettings(0.1, 2.0)
    x, w = _harmonic_balance(3.0, 5.0, s, 0.0)
    est = estimates_from_oscillation(x, w, s)
    assert est.alpha == pytest.approx(3.0, rel=1e-9)
    assert est.k_lin == pytest.approx(5.0, rel=1e-9)
    # Eq. (5) vs (4): k_xx = (3π/8)·k_x/(X ω), the same equivalent damping read as quadratic drag.
    assert est.k_quad == pytest.approx(5.0 / (QUAD_DF_FACTOR * x * w), rel=1e-9)


def test_loop_delay_is_compensated() -> None:
    # With a loop delay τ the cycle moves; ignoring τ biases α and k, folding it in (e^{−jωτ}) removes the bias.
    s = RelaySettings(0.1, 2.0)
    x, w = _harmonic_balance(3.0, 5.0, s, 0.05)
    naive = estimates_from_oscillation(x, w, s)
    fixed = estimates_from_oscillation(x, w, s, delay_s=0.05)
    assert fixed.alpha == pytest.approx(3.0, rel=1e-9)
    assert fixed.k_lin == pytest.approx(5.0, rel=1e-9)
    assert abs(naive.alpha / 3.0 - 1) > 0.05  # the bias is real, so the test above is not vacuous
    assert describing_function(s, x, 0.05, w) == pytest.approx(describing_function(s, x) * cmath.exp(-0.05j * w))


def test_delta_from_half_periods_eq_6() -> None:
    # Eq. (6): δ = C (T_H − T_L)/(T_H + T_L); T_H = 3, T_L = 1, C = 2 -> δ = 1; the relay offset adds to it.
    est = estimates_from_oscillation(0.3, 1.0, RelaySettings(0.1, 2.0), t_high_s=3.0, t_low_s=1.0)
    assert est.delta == pytest.approx(1.0, rel=1e-12)
    est = estimates_from_oscillation(0.3, 1.0, RelaySettings(0.1, 2.0, offset=0.5), t_high_s=3.0, t_low_s=1.0)
    assert est.delta == pytest.approx(1.5, rel=1e-12)


def test_estimates_reject_cycles_inside_the_band() -> None:
    with pytest.raises(IdentificationError, match="x_a"):
        estimates_from_oscillation(0.05, 1.0, RelaySettings(0.1, 1.0))
    with pytest.raises(IdentificationError, match="frequency"):
        estimates_from_oscillation(0.2, 0.0, RelaySettings(0.1, 1.0))


def _est(x: float, w: float, k_eq: float, alpha: float = 1.0, x_a: float = 0.1) -> Estimates:
    return Estimates(alpha=alpha, k_lin=k_eq, k_quad=k_eq / (QUAD_DF_FACTOR * x * w), delta=0.0,
                     alpha_std=0.0, k_lin_std=0.0, k_quad_std=0.0, delta_std=0.0,
                     amplitude=x, omega_rad_s=w, hysteresis=x_a, relay_amplitude=1.0)  # fmt: skip


def test_affine_solve_recovers_both_drags() -> None:
    # Equivalent damping k_eq,i = k_x + (8/3π) k_xx X_i ω_i of a known affine plant (k_x 2, k_xx 3).
    p = _est(0.2, 3.0, 2.0 + QUAD_DF_FACTOR * 3.0 * 0.6)
    s = _est(0.4, 2.0, 2.0 + QUAD_DF_FACTOR * 3.0 * 0.8)
    aff = solve_affine(p, s)
    assert aff is not None
    assert (aff.k_lin, aff.k_quad) == pytest.approx((2.0, 3.0), rel=1e-12)
    assert aff.plausible
    assert solve_affine(p, _est(0.3, 2.0, 4.0)) is None  # same X·ω = 0.6: no information


def test_model_rule_of_section_4() -> None:
    # Pure linear drag: k_eq the same in both experiments -> Δk_x = 0, Δk_xx ≠ 0 -> linear.
    lin = choose_model(_est(0.2, 3.0, 2.0), _est(0.4, 2.0, 2.0))
    assert lin.structure == "linear"
    assert lin.k_lin_change == 0.0
    assert lin.k_quad_change == pytest.approx(0.6 / 0.8 - 1.0)
    # Pure quadratic drag: k_eq ∝ X ω -> k_xx unchanged -> nonlinear.
    quad = choose_model(_est(0.2, 3.0, 0.6), _est(0.4, 2.0, 0.8))
    assert quad.structure == "nonlinear"
    assert quad.k_quad_change == pytest.approx(0.0, abs=1e-12)
    assert quad.k_lin_change == pytest.approx(0.8 / 0.6 - 1.0)
    assert quad.model_dump(mode="json")["structure"] == "nonlinear"
    # α disagreeing by more than 10 % is flagged.
    assert not choose_model(_est(0.2, 3.0, 2.0), _est(0.4, 2.0, 2.0, alpha=1.2)).alpha_consistent


def test_choose_primary_picks_ratio_closest_to_1_5() -> None:
    # Section 4: Table 2 ratios 1.4 and 1.22 -> the first; a 1.6 beats 1.3.
    assert choose_primary([_est(0.14, 1.0, 1.0), _est(0.122, 1.0, 1.0)]) == 0
    assert choose_primary([(0.13, 0.1), (0.16, 0.1)]) == 1
    with pytest.raises(ConfigError, match="at least one"):
        choose_primary([])
    assert math.isclose(_est(0.15, 1.0, 1.0).amplitude_ratio, 1.5)

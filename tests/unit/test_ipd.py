"""I-PD design (eqs. 10–14) and the stability analysis of section 3.3, against the paper's printed numbers."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.design.ipd import ErrorBounds, design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.errors import ConfigError, DesignError, UnstableDesignError

BESSEL_15 = model_function("bessel", 1.5)
BESSEL_08 = model_function("bessel", 0.8)


def test_falcon_yaw_condition_23() -> None:
    # Section 4.1: Table 2 row 1 (Ĩ_r 78.97, k̃_r 298.48), Bessel ω0 = 1.5, linear: "3.78 < 17.84".
    d = design_ipd(78.97, 298.48, None, None, "linear", BESSEL_15)
    assert d.stability.condition == "23"
    assert d.stability.lhs is not None
    assert round(d.stability.lhs, 2) == 3.78
    assert round(d.stability.rhs, 2) == 17.84
    assert d.stable
    assert d.rate_limit is None and d.k_nl == 0.0


def test_falcon_heave_condition_23() -> None:
    # Section 4.1: Table 4 row 1 (m̃ 127.79, k̃_w 205.75), Bessel ω0 = 0.8, linear: "1.61 < 9.5153".
    d = design_ipd(127.79, 205.75, None, 9.73, "linear", BESSEL_08)
    assert d.stability.lhs is not None
    assert round(d.stability.lhs, 2) == 1.61
    assert round(d.stability.rhs, 4) == 9.5153
    assert d.stable
    assert d.delta_ff == 9.73  # §3.2: the estimated bias is fed forward


def test_videoray_condition_27() -> None:
    # Section 4.2: Table 6 row 1 (Ĩ_r 0.98, k̃_rr 1.305), Bessel ω0 = 1.5, nonlinear: "|ψ̇| < 13.4".
    d = design_ipd(0.98, None, 1.305, None, "nonlinear", BESSEL_15)
    assert d.stability.condition == "27"
    assert d.stability.lhs is None
    assert d.rate_limit is not None and round(d.rate_limit, 1) == 13.4
    assert d.rate_limit == d.stability.rhs
    assert d.stable
    assert d.KD_star == d.KD and d.k_nl == 1.305  # Fig. 3: K_D* constant, k̃_rr|ψ̇| in its own channel


def test_gains_are_eq_10() -> None:
    # Eq. (10): K_I = α/a3, K_P = a1 α/a3, K_D = a2 α/a3 − ε.
    mf = BESSEL_15
    d = design_ipd(2.0, 0.5, None, None, "linear", mf)
    assert pytest.approx(2.0 / mf.a3, rel=1e-12) == d.KI
    assert pytest.approx(mf.a1 * 2.0 / mf.a3, rel=1e-12) == d.KP
    assert d.KD_star == pytest.approx(mf.a2 * 2.0 / mf.a3, rel=1e-12)
    assert pytest.approx(d.KD_star - 0.5, rel=1e-12) == d.KD
    # Closed loop (9) with these gains and the exact plant is the model function, coefficient by coefficient.
    assert pytest.approx((mf.a3, mf.a2, mf.a1), rel=1e-12) == (2.0 / d.KI, (0.5 + d.KD) / d.KI, d.KP / d.KI)


@pytest.mark.parametrize("mf", [model_function("bessel", 0.7), model_function("butterworth", 2.5)])
def test_general_bound_equals_papers_closed_form_for_default_bounds(mf: object) -> None:
    # (22) with p_k = 0.2, p_α = −0.1 is (23): (2/3)(9 a1 a2 − 10 a3)/(a1 a3); (26) likewise gives (27).
    from selfosc_mav.design.model_function import ModelFunction

    assert isinstance(mf, ModelFunction)
    closed = 2 / 3 * (9 * mf.a1 * mf.a2 - 10 * mf.a3) / (mf.a1 * mf.a3)
    assert design_ipd(1.0, 0.1, None, None, "linear", mf).stability.rhs == pytest.approx(closed, rel=1e-12)
    nl = design_ipd(2.0, None, 4.0, None, "nonlinear", mf)
    assert nl.rate_limit == pytest.approx(2.0 / 4.0 * closed, rel=1e-12)


def test_wider_error_bounds_shrink_the_stable_region() -> None:
    # (22): the bound (1+p)/p·(a2/a3 − 1/(a1(1−p_α))) falls as p_k and p_α grow.
    base = design_ipd(1.0, 1.0, None, None, "linear", BESSEL_15).stability.rhs
    wide = design_ipd(1.0, 1.0, None, None, "linear", BESSEL_15, ErrorBounds(p_k=0.5, p_alpha=0.3)).stability.rhs
    assert wide < base
    with pytest.raises(ConfigError, match="p_k"):
        ErrorBounds(p_k=0.0)
    with pytest.raises(ConfigError, match="p_alpha"):
        ErrorBounds(p_alpha=1.0)


def test_design_the_conditions_reject_is_reported_with_numbers() -> None:
    # k̃/α̃ = 20 > 17.84 (Bessel ω0 1.5): condition (23) fails.
    d = design_ipd(1.0, 20.0, None, None, "linear", BESSEL_15)
    assert not d.stable
    assert "20.0000 >= 17.8411" in d.stability.statement
    with pytest.raises(UnstableDesignError, match=r"condition \(23\)"):
        d.raise_if_unstable()
    design_ipd(1.0, 17.0, None, None, "linear", BESSEL_15).raise_if_unstable()  # just inside: no error
    # Condition (20) fails when the α error bound reaches a3/(a1 a2) = 1/6: 1 − p_α = 0.1 < 1/6.
    d20 = design_ipd(1.0, 0.1, None, None, "linear", BESSEL_15, ErrorBounds(p_alpha=0.9))
    assert not d20.stability.condition20_ok and not d20.stable


def test_negative_kd_policies() -> None:
    # FALCON yaw (Table 2 row 1): K_D* = a2 Ĩ_r/a3 = 288.19 < k̃_r = 298.48, so K_D = −10.29.
    kept = design_ipd(78.97, 298.48, None, None, "linear", BESSEL_15)
    assert kept.kd_negative and not kept.kd_clamped
    assert pytest.approx(288.1869 - 298.48, abs=1e-3) == kept.KD
    assert any("K_D" in n for n in kept.notes)
    clamped = design_ipd(78.97, 298.48, None, None, "linear", BESSEL_15, negative_kd="clamp")
    assert clamped.KD == 0.0 and clamped.kd_clamped
    with pytest.raises(DesignError, match=r"K_D = .* < 0"):
        design_ipd(78.97, 298.48, None, None, "linear", BESSEL_15, negative_kd="error")
    heave = design_ipd(127.79, 205.75, None, None, "linear", BESSEL_08, negative_kd="error")
    assert heave.KD > 0 and not heave.kd_negative


def test_affine_structure_conditions_24_28_19() -> None:
    mf = BESSEL_15
    m = 2 / 3 * (9 * mf.a1 * mf.a2 - 10 * mf.a3) / (mf.a1 * mf.a3)  # (23)/(27) factor
    # (24): linear controller on the affine model; its worst case (|ẋ| = 0) is (23).
    lin = design_ipd(1.0, 2.0, 0.5, None, "affine", mf, controller="linear")
    assert lin.stability.condition == "24" and lin.stability.rhs == pytest.approx(m)
    assert pytest.approx(lin.KD_star - 2.0) == lin.KD and lin.k_nl == 0.0
    # (28): nonlinear controller on the affine model: limit of (26) plus k̃_x/(p_k k̃_xx).
    nl = design_ipd(1.0, 2.0, 0.5, None, "affine", mf, controller="nonlinear")
    assert nl.stability.condition == "28"
    assert nl.rate_limit == pytest.approx(m / 0.5 + 2.0 / (0.2 * 0.5))
    assert nl.KD_star == nl.KD and nl.k_nl == 0.5
    # Both drags compensated (default on the affine model): (19) with both errors at +p_k.
    both = design_ipd(1.0, 2.0, 0.5, None, "affine", mf)
    assert both.controller == "affine" and both.stability.condition == "19"
    assert both.rate_limit == pytest.approx((m - 2.0) / 0.5)
    assert pytest.approx(both.KD_star - 2.0) == both.KD and both.k_nl == 0.5
    # k̃_x/α̃ beyond the (23) bound leaves no positive limit: unstable.
    assert not design_ipd(1.0, 18.0, 0.5, None, "affine", mf).stable


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"alpha": 0.0}, "alpha"),
    ({"alpha": -80.0}, r"alpha .* got -80"),
    ({"k_lin": -1.0}, r"k_lin .* got -1"),
    ({"k_lin": None}, "k_lin .*required"),
    ({"structure": "quadratic"}, "'quadratic'"),
    ({"alpha": math.nan}, "alpha"),
    ({"negative_kd": "ignore"}, "'ignore'"),
])
def test_implausible_inputs_name_the_value(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"alpha": 80.0, "k_lin": 300.0, "k_quad": None, "delta": None, "structure": "linear",
                               "model_fn": BESSEL_15}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        design_ipd(**args)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="k_quad"):
        design_ipd(1.0, None, 0.0, None, "nonlinear", BESSEL_15)  # a nonlinear design needs k̃_xx > 0
    with pytest.raises(ConfigError, match="Proposition 3"):
        design_ipd(1.0, 1.0, 1.0, None, "linear", BESSEL_15, controller="nonlinear")


def test_json_dict_has_the_agreed_keys() -> None:
    d = design_ipd(0.98, None, 1.305, None, "nonlinear", BESSEL_15).model_dump(mode="json")
    assert {"KI", "KP", "KD", "KD_star", "k_nl", "rate_limit", "a1", "a2", "a3", "stability"} <= d.keys()
    assert {"condition", "lhs", "rhs", "stable"} <= d["stability"].keys()
    assert d["stability"]["condition"] == "27"

"""I-PD ↔ ArduSub cascade mapping (selfosc_mav.design.ardusub) against the reference's numbers.

Reference values: shared/reference/ardusub-mavlink.md §7.1 (yaw: ATC_ANG_YAW_P 6, ATC_RAT_YAW_P/I 0.18/0.018 ↔
K_I/G 0.108, K_P/G 1.098, K_D/G 0.18) and §7.2 (depth defaults ↔ K_I/G 0.48, K_P/G 2.56, K_D/G 0.82 per metre,
acceleration feedback 0.1; PSC_D_ACC_* = PSC_ACCZ_* × 0.1 on master).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from selfosc_mav.design.ardusub import map_design
from selfosc_mav.design.ardusub_gains import (
    DEPTH_RANGES_46,
    DEPTH_RANGES_47,
    YAW_RANGES,
    DepthGains,
    YawGains,
    depth_from_ipd,
    depth_param_names,
    yaw_from_ipd,
)
from selfosc_mav.design.ardusub_loop import closed_loop, predicted_nise
from selfosc_mav.design.dialects import ARDUSUB_ALIASES, dialect_parameters
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import model_function


def test_yaw_defaults_to_ipd_equivalent() -> None:
    eq = YawGains.from_params({}).equivalent()
    assert_allclose([eq.KI, eq.KP, eq.KD, eq.KA], [0.108, 1.098, 0.18, 0.0], rtol=1e-12)  # ref §7.1
    assert_allclose(YawGains.from_params({}).equivalent(gain=28.0).KI, 0.108 * 28.0)


def test_yaw_ipd_to_defaults() -> None:
    sols = yaw_from_ipd(0.108, 1.098, 0.18)
    # ref §7.1: K_a = (K_P + sqrt(K_P^2 - 4 K_D K_I)) / (2 K_D) = 6, Ki_r = K_I/K_a = 0.018
    assert_allclose([sols[0].ang_p, sols[0].rat_p, sols[0].rat_i], [6.0, 0.18, 0.018], rtol=1e-12)
    # the other root of K_D K_a² − K_P K_a + K_I = 0 (product of roots K_I/K_D = 0.6) gives the same I-PD
    assert_allclose(sols[1].ang_p, 0.6 / 6.0, rtol=1e-12)
    eq = sols[1].equivalent()
    assert_allclose([eq.KI, eq.KP, eq.KD], [0.108, 1.098, 0.18], rtol=1e-12)


def test_yaw_no_real_solution() -> None:
    assert yaw_from_ipd(0.1, 0.2, 0.25) == []  # K_P² = 0.04 < 4 K_D K_I = 0.1
    assert yaw_from_ipd(0.1, 0.2, -0.1) == []  # K_D < 0 (the paper's FALCON yaw design has one)


def test_yaw_with_rate_d_roundtrip() -> None:
    for g in yaw_from_ipd(0.5, 2.0, 0.6, rat_d=0.02):
        eq = g.equivalent()
        assert_allclose([eq.KI, eq.KP, eq.KD, eq.KA], [0.5, 2.0, 0.6, 0.02], rtol=1e-9)


@pytest.mark.parametrize("era", ["4.6", "4.7"])
def test_depth_defaults_to_ipd_equivalent(era: str) -> None:
    params = ({"PSC_POSZ_P": 3.0, "PSC_VELZ_P": 8.0, "PSC_ACCZ_P": 0.5, "PSC_ACCZ_I": 0.1, "PSC_ACCZ_D": 0.0}
              if era == "4.6" else
              {"PSC_D_POS_P": 3.0, "PSC_D_VEL_P": 8.0, "PSC_D_ACC_P": 0.05, "PSC_D_ACC_I": 0.01, "PSC_D_ACC_D": 0.0})
    g = DepthGains.from_params(params, era)  # type: ignore[arg-type]
    eq = g.equivalent()
    assert_allclose([eq.KI, eq.KP, eq.KD, eq.KA], [0.48, 2.56, 0.82, 0.1], rtol=1e-12)  # ref §7.2, per metre
    # both eras are the same physics: the values convert into each other
    assert g.to_params("4.6") == pytest.approx(
        {"PSC_POSZ_P": 3.0, "PSC_VELZ_P": 8.0, "PSC_ACCZ_P": 0.5, "PSC_ACCZ_I": 0.1, "PSC_ACCZ_D": 0.0})
    assert g.to_params("4.7") == pytest.approx(
        {"PSC_D_POS_P": 3.0, "PSC_D_VEL_P": 8.0, "PSC_D_ACC_P": 0.05, "PSC_D_ACC_I": 0.01, "PSC_D_ACC_D": 0.0})


def test_depth_ipd_to_defaults() -> None:
    # the free choice is the acceleration P (K_A); with the default 0.05 (4.7 units) the defaults are a root
    sols = depth_from_ipd(0.48, 2.56, 0.82, acc_p=0.05)
    match = [s for s in sols if abs(s.acc_i - 0.01) < 1e-9]
    assert len(match) == 1
    assert_allclose([match[0].pos_p, match[0].vel_p], [3.0, 8.0], rtol=1e-9)
    for s in sols:  # every root is an exact cascade of the same I-PD
        eq = s.equivalent()
        assert_allclose([eq.KI, eq.KP, eq.KD, eq.KA], [0.48, 2.56, 0.82, 0.1], rtol=1e-9)


def test_closed_loop_is_third_order_with_added_inertia() -> None:
    # (α + K_A) s³ + (ε + K_D) s² + K_P s + K_I for the depth defaults on α = 0.2, ε = 0.2
    num, den = closed_loop(DepthGains.from_params({}, "4.6"), 0.2, 0.2)
    assert_allclose(den, [0.3, 1.02, 2.56, 0.48], rtol=1e-12)
    assert_allclose(num, [0.1 * 24.0, 0.02 * 24.0], rtol=1e-12)  # (p_a s + i_a)·P_v·P_z: zero at −i_a/p_a


def _design(structure: str, alpha: float, k_lin: float, k_quad: float, omega0: float,
            delta: float = 0.0) -> IPDDesign:
    return design_ipd(alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta, structure=structure,
                      model_fn=model_function("bessel", omega0))


def _within(params: dict[str, float]) -> None:
    ranges = {**YAW_RANGES, **DEPTH_RANGES_46, **DEPTH_RANGES_47}
    for name, value in params.items():
        lo, hi = ranges[name]
        assert lo - 1e-9 <= value <= hi + 1e-9, (name, value)


def test_exact_yaw_mapping_has_the_model_poles() -> None:
    # BlueROV2-like yaw identified linear (command units): α 0.1034, k_x 0.155; Bessel ω0 = 1
    d = _design("linear", 0.1034, 0.155, 0.0, 1.0)
    m = map_design("yaw", d)
    assert m.exact
    assert_allclose(sorted(m.poles, key=lambda p: (p.real, p.imag)),
                    sorted(m.model_poles, key=lambda p: (p.real, p.imag)), rtol=1e-6)
    _within(m.params)
    assert set(m.params) >= {"ATC_ANG_YAW_P", "ATC_RAT_YAW_P", "ATC_RAT_YAW_I", "ATC_RAT_YAW_D", "ATC_INPUT_TC"}
    # the cascade's zeros cost NISE; still far closer to G_m than ArduSub's defaults on the same plant
    assert 0.0 < m.nise_predicted < m.nise_defaults
    assert m.nise_predicted == pytest.approx(predicted_nise(m.gains, m.alpha, m.damping, d.model)[0])


def test_infeasible_falcon_yaw_picks_nearest_in_range() -> None:
    # Paper FALCON yaw (Table 2 row 1, C = 300 N·m full scale): K_D = K_D* − k_x < 0 → no exact cascade
    d = _design("linear", 78.97 / 300.0, 298.48 / 300.0, 0.0, 1.5)
    assert d.KD < 0.0
    m = map_design("yaw", d)
    assert not m.exact and m.poly_error > 0.0
    _within(m.params)
    assert all(p.real < 0 for p in m.poles)
    assert m.nise_predicted < m.nise_defaults
    assert any("K_D" in n for n in m.notes)


def test_nonlinear_yaw_design_is_linearized_and_in_range() -> None:
    d = _design("nonlinear", 0.1034, 0.155, 0.1317, 1.0, delta=-0.3)
    m = map_design("yaw", d)
    _within(m.params)
    assert any("|x'|x'" in n for n in m.notes)
    # |δ| = 0.3 > ATC_RAT_YAW_IMAX 0.222: the integrator limit is raised so the bias can be held
    assert m.params["ATC_RAT_YAW_IMAX"] == pytest.approx(1.25 * 0.3)


@pytest.mark.parametrize("era", ["4.6", "4.7"])
def test_depth_mapping_both_eras_same_physics(era: str) -> None:
    d = _design("linear", 0.201, 0.206, 0.0, 0.8, delta=-0.014)
    m = map_design("heave", d, era)  # type: ignore[arg-type]
    m46 = map_design("heave", d, "4.6")
    assert m.exact
    assert list(m.params) == depth_param_names(era)  # type: ignore[arg-type]
    _within(m.params)
    assert_allclose(m.nise_predicted, m46.nise_predicted, rtol=1e-12)
    g = DepthGains.from_params(m.params, era)  # type: ignore[arg-type]
    assert_allclose(closed_loop(g, 0.201, 0.206)[1], closed_loop(m46.gains, 0.201, 0.206)[1], rtol=1e-9)
    assert_allclose(sorted(np.real(m.poles)), sorted(np.real(m.model_poles)), rtol=1e-6)
    assert m.nise_predicted < m.nise_defaults


def test_dialect_parameters_and_aliases() -> None:
    d = _design("linear", 0.201, 0.206, 0.0, 0.8)
    p46, m46 = dialect_parameters("heave", "ardusub-4.6", d)
    p47, m47 = dialect_parameters("heave", "ardusub-4.7", d)
    assert m46 is not None and m47 is not None
    assert p47["PSC_D_ACC_P"] == pytest.approx(0.1 * p46["PSC_ACCZ_P"])
    for key, (new, old) in ARDUSUB_ALIASES.items():
        if key.startswith("depth") and not key.endswith("imax"):
            assert p47[new] == pytest.approx(p46[old] * (0.1 if "acc" in key else 1.0))
    p_ipd, none = dialect_parameters("heave", "ipd", d)
    assert none is None and "IPD_Z_KI" in p_ipd

"""Reproduce the paper's identification tables (Tables 1–6) with a plain ODE relay simulation.

Method: the true models of Tables 1, 3 and 5 (the affine plant α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = τ) under a relay
with hysteresis on e = x_ref − x with the x_a and C of Tables 2, 4 and 6, simulated with event-located
switching (tests/support/relay_ode.py), sampled at 500 Hz, analysed by analyze_limit_cycle and estimated by
estimate_parameters (eqs. 3–6).

What we found comparing with the paper (all within the 2 % acceptance band, but systematic):
* Our ω is 0.26–0.8 % above the paper's and our X_m 0.4–1 % below it, in every row. Since α ∝ 1/ω² (eq. 3)
  this shows up as α 0.3–1.7 % below the paper. Both signs are what a small loop delay does (it lowers ω and
  raises X_m); a fixed-step simulation in which the relay acts one step late (2 ms) brings all rows within
  ~1 % (checked while writing these tests, not kept: it is a guess about the paper's simulator). Initial
  conditions and the relay's start sign do not matter (test_initial_conditions_do_not_matter).
* The paper rounds X_m: Table 2 prints 14° but its own k̃_r = 298.48 implies X_m = 14.04° through eq. (4)
  (test_paper_tables_are_consistent_with_eqs_3_to_5).
* VideoRay (Table 5) has k_r = 0, so the plant is pure quadratic drag; scaling time shows that X_m does not
  depend on C and ω ∝ √C. Table 6 prints 35.12° and 35.32° for C = 1 and 0.8: the 0.6 % difference is a
  numerical artefact of the paper's simulation (test_videoray_amplitude_is_independent_of_relay_output).
* The heave table (Table 4) labels X_m in degrees; the values are metres (x_a = 0.5 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from selfosc_mav.ident import (
    Estimates,
    LimitCycle,
    RelaySettings,
    analyze_limit_cycle,
    choose_model,
    choose_primary,
    estimate_parameters,
    estimates_from_oscillation,
)
from tests.support.relay_ode import Plant, deg, simulate_relay

# True models. Table 1 (FALCON yaw): I_r 80, k_r 300, k_rr 10. Table 3 (FALCON heave): m 130, k_w 200,
# k_ww 20, δ 10 (weight − buoyancy, x up-positive: docs/contracts.md). Table 5 (VideoRay yaw): I_r 1.018,
# k_r 0, k_rr 1.257.
FALCON_YAW = Plant(80.0, 300.0, 10.0)
FALCON_HEAVE = Plant(130.0, 200.0, 20.0, 10.0)
VIDEORAY_YAW = Plant(1.018, 0.0, 1.257)


@dataclass(frozen=True)
class PaperRow:
    name: str
    plant: Plant
    relay: RelaySettings
    angular: bool  # X_m printed in degrees
    x_m: float  # as printed
    omega: float
    alpha: float
    k_lin: float
    k_quad: float
    t_end_s: float


ROWS = [
    # Table 2, row 1 (x_a = 10°, C = 300) and row 2 (x_a = 20°, C = 300).
    PaperRow("falcon_yaw_1", FALCON_YAW, RelaySettings(deg(10), 300.0), True, 14.0, 3.722, 78.97, 298.48, 385.66, 30),
    PaperRow("falcon_yaw_2", FALCON_YAW, RelaySettings(deg(20), 300.0), True, 24.4, 2.547, 79.29, 288.3, 312.97, 40),
    # Table 4, row 1 (x_a = 0.5 m, C = 200) and row 2 (x_a = 0.5 m, C = 100); X_m in metres.
    PaperRow("falcon_heave_1", FALCON_HEAVE, RelaySettings(0.5, 200.0), False,
             0.664, 1.405, 127.79, 205.75, 259.94, 60),
    PaperRow("falcon_heave_2", FALCON_HEAVE, RelaySettings(0.5, 100.0), False,
             0.594, 0.935, 132.28, 192.86, 408.81, 80),
    # Table 6, row 1 (x_a = 20°, C = 1) and row 2 (x_a = 20°, C = 0.8).
    PaperRow("videoray_yaw_1", VIDEORAY_YAW, RelaySettings(deg(20), 1.0), True, 35.12, 1.32, 0.98, 0.896, 1.305, 60),
    PaperRow("videoray_yaw_2", VIDEORAY_YAW, RelaySettings(deg(20), 0.8), True, 35.32, 1.18, 0.984, 0.795, 1.292, 60),
]
BY_NAME = {r.name: r for r in ROWS}

#: Acceptance band of issue 2: simulated X_m, ω and estimates within 2 % of the printed values.
PAPER_RTOL = 0.02


@dataclass(frozen=True)
class Run:
    cycle: LimitCycle
    est: Estimates


@pytest.fixture(scope="module")
def runs() -> dict[str, Run]:
    out = {}
    for row in ROWS:
        t, e, u = simulate_relay(row.plant, row.relay, row.t_end_s)
        cycle = analyze_limit_cycle(t, e, u, settings=row.relay, discard_cycles=2, min_cycles=4, steady_tol=1e-3)
        out[row.name] = Run(cycle, estimate_parameters(cycle, row.relay))
    return out


@pytest.mark.parametrize("row", ROWS, ids=lambda r: r.name)
def test_limit_cycle_matches_paper(runs: dict[str, Run], row: PaperRow) -> None:
    run = runs[row.name]
    assert run.cycle.steady
    x_m = math.degrees(run.cycle.amplitude) if row.angular else run.cycle.amplitude
    # X_m as printed is rounded (to 2–4 significant digits); 2 % covers the rounding of every row, including
    # Table 2's "14" (whose k̃_r implies 14.04°).
    assert x_m == pytest.approx(row.x_m, rel=PAPER_RTOL)
    assert run.cycle.omega_rad_s == pytest.approx(row.omega, rel=PAPER_RTOL)


@pytest.mark.parametrize("row", ROWS, ids=lambda r: r.name)
def test_estimates_match_paper(runs: dict[str, Run], row: PaperRow) -> None:
    est = runs[row.name].est
    assert est.alpha == pytest.approx(row.alpha, rel=PAPER_RTOL)  # eq. (3)
    assert est.k_lin == pytest.approx(row.k_lin, rel=PAPER_RTOL)  # eq. (4)
    assert est.k_quad == pytest.approx(row.k_quad, rel=PAPER_RTOL)  # eq. (5)


def test_systematic_offset_is_the_direction_of_a_loop_delay(runs: dict[str, Run]) -> None:
    # Documents the finding of the module docstring: in every row our ω is above the paper's (at most 1 %).
    for row in ROWS:
        ratio = runs[row.name].cycle.omega_rad_s / row.omega
        assert 1.0 < ratio < 1.01, row.name


def test_falcon_yaw_matches_independent_simulation(runs: dict[str, Run]) -> None:
    # design.md: an independent continuous-time simulation of FALCON yaw (x_a 10°, C 300 N·m) gives
    # X_m = 13.9°, ω = 3.75 rad/s, α = 77.7, k_x = 301, to the digits printed there.
    run = runs["falcon_yaw_1"]
    assert round(math.degrees(run.cycle.amplitude), 1) == 13.9
    assert round(run.cycle.omega_rad_s, 2) == 3.75
    assert round(run.est.alpha, 1) == 77.7
    assert round(run.est.k_lin) == 301


@pytest.mark.parametrize("name", ["falcon_heave_1", "falcon_heave_2"])
def test_heave_bias_from_half_periods(runs: dict[str, Run], name: str) -> None:
    # Table 3: δ = 10 (weight − buoyancy); eq. (6) must give it within 0.5 (issue 2). The vehicle sinks,
    # so the up (high) half-period is the longer one.
    cycle = runs[name].cycle
    assert cycle.t_high_s > cycle.t_low_s
    assert abs(runs[name].est.delta - 10.0) < 0.5


def test_symmetric_plants_have_no_bias(runs: dict[str, Run]) -> None:
    # Tables 1 and 5 have no bias: T_H = T_L and δ̃ ≈ 0 (analytic: symmetric oscillation).
    for name in ("falcon_yaw_1", "falcon_yaw_2", "videoray_yaw_1", "videoray_yaw_2"):
        assert abs(runs[name].est.delta) < 1e-3 * BY_NAME[name].relay.amplitude


@pytest.mark.parametrize(
    ("first", "second", "structure"),
    [
        # Section 4.1: Table 2 -> linear yaw model; Table 4 -> linear heave model. Section 4.2: Table 6 -> nonlinear.
        ("falcon_yaw_1", "falcon_yaw_2", "linear"),
        ("falcon_heave_1", "falcon_heave_2", "linear"),
        ("videoray_yaw_1", "videoray_yaw_2", "nonlinear"),
    ],
)
def test_model_choice_matches_paper(runs: dict[str, Run], first: str, second: str, structure: str) -> None:
    experiments = [runs[first].est, runs[second].est]
    primary = choose_primary(experiments)
    # The paper identifies from the first experiment in every case (ratio closest to 1.5: 1.4 vs 1.22,
    # 1.328 vs 1.188; for VideoRay both ratios are equal and the first is kept).
    assert primary == 0
    choice = choose_model(experiments[0], experiments[1])
    assert choice.structure == structure
    assert choice.alpha_consistent


def test_model_choice_changes_match_paper_signs(runs: dict[str, Run]) -> None:
    # Table 2: k̃_r ↓3.4 %, k̃_rr ↓18.9 %; Table 4: k̃_w ↓6.3 %, k̃_ww ↑57.3 %; Table 6: k̃_r ↓11 %, k̃_rr ↓1 %.
    yaw = choose_model(runs["falcon_yaw_1"].est, runs["falcon_yaw_2"].est)
    heave = choose_model(runs["falcon_heave_1"].est, runs["falcon_heave_2"].est)
    vr = choose_model(runs["videoray_yaw_1"].est, runs["videoray_yaw_2"].est)
    assert yaw.k_lin_change == pytest.approx(-0.034, abs=0.01)
    assert yaw.k_quad_change == pytest.approx(-0.189, abs=0.01)
    assert heave.k_lin_change == pytest.approx(-0.063, abs=0.01)
    assert heave.k_quad_change == pytest.approx(0.573, abs=0.02)
    assert vr.k_lin_change == pytest.approx(-0.11, abs=0.01)
    # Exactly 0 for a pure quadratic-drag plant (k̃_rr independent of C, see below); the paper's −1 % is the
    # numerical artefact discussed in the module docstring.
    assert vr.k_quad_change == pytest.approx(0.0, abs=1e-3)


def test_videoray_amplitude_is_independent_of_relay_output(runs: dict[str, Run]) -> None:
    # Analytic: for α ẍ + k|ẋ|ẋ = ±C, t → t/√C leaves the trajectory shape unchanged, so X_m is the same for
    # every C and ω ∝ √C. Table 6 prints 35.12° vs 35.32° and 1.32 vs 1.18 (ratio 0.894 = √0.8 to 0.1 %).
    c1, c2 = runs["videoray_yaw_1"].cycle, runs["videoray_yaw_2"].cycle
    assert c2.amplitude == pytest.approx(c1.amplitude, rel=1e-4)
    assert c2.omega_rad_s / c1.omega_rad_s == pytest.approx(math.sqrt(0.8), rel=1e-4)


def test_affine_model_from_two_experiments(runs: dict[str, Run]) -> None:
    # VideoRay (Table 5: k_r = 0): the equivalent damping k̃_x,i = k_x + (8/3π) k_xx X_i ω_i of both experiments
    # is exactly proportional to X_i ω_i, so the affine solve returns k_x = 0 and the describing-function
    # k̃_xx, which sits 4.6 % above the true 1.257 (neglected harmonics).
    vr = choose_model(runs["videoray_yaw_1"].est, runs["videoray_yaw_2"].est).affine
    assert vr is not None
    assert abs(vr.k_lin) < 1e-3
    assert vr.k_quad == pytest.approx(runs["videoray_yaw_1"].est.k_quad, rel=1e-3)
    assert vr.k_quad == pytest.approx(1.257, rel=0.05)
    assert vr.plausible
    # FALCON yaw (Table 1: k_r 300, k_rr 10): the nonlinear share of the damping (≈ 3 %) is smaller than the
    # describing-function bias between the two amplitudes, so the affine solve is not plausible (k_xx < 0).
    # It is reported, flagged, never silently used.
    yaw = choose_model(runs["falcon_yaw_1"].est, runs["falcon_yaw_2"].est).affine
    assert yaw is not None
    assert not yaw.plausible
    assert yaw.k_quad < 0.0


def test_initial_conditions_do_not_matter() -> None:
    # The limit cycle is an attractor: starting low, or displaced and moving, gives the same oscillation.
    row = BY_NAME["falcon_yaw_1"]
    results = []
    for sign, x0, v0 in [(1, 0.0, 0.0), (-1, 0.0, 0.0), (1, deg(5), -2.0), (1, deg(30), 0.0)]:
        t, e, u = simulate_relay(row.plant, row.relay, 20, initial_sign=sign, x0=x0, v0=v0)
        c = analyze_limit_cycle(t, e, u, settings=row.relay, discard_cycles=3)
        results.append((c.amplitude, c.omega_rad_s))
    np.testing.assert_allclose(results, [results[0]] * len(results), rtol=1e-4)


@pytest.mark.parametrize("row", ROWS, ids=lambda r: r.name)
def test_paper_tables_are_consistent_with_eqs_3_to_5(row: PaperRow) -> None:
    # The printed (X_m, ω) through eqs. (3)–(5) give the printed estimates to within 1 %: the residual is the
    # rounding of X_m (k ∝ X_m⁻², k_xx ∝ X_m⁻³). Largest: Table 2 row 1, where "14°" gives k̃_r = 300.0 and
    # k̃_rr = 388.6 against the printed 298.48 and 385.66.
    x_m = deg(row.x_m) if row.angular else row.x_m
    est = estimates_from_oscillation(x_m, row.omega, row.relay)
    assert est.alpha == pytest.approx(row.alpha, rel=0.01)
    assert est.k_lin == pytest.approx(row.k_lin, rel=0.01)
    assert est.k_quad == pytest.approx(row.k_quad, rel=0.01)

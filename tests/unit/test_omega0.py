"""ω0 chosen for the identified plant (selfosc_mav.design.omega0): saturation, stability margin, delay; the
hysteresis advice."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from selfosc_mav.design.model_function import model_function
from selfosc_mav.design.omega0 import (
    DELAY_PHASE_RAD,
    FORCE_SHARE,
    HYSTERESIS_PER_SIGMA,
    OMEGA0_AUTO_MAX_RAD_S,
    OMEGA0_AUTO_MIN_RAD_S,
    STABILITY_MARGIN,
    Omega0Limit,
    advise_hysteresis,
    choose_omega0,
    loop_delay_s,
    step_forces,
)
from selfosc_mav.design.stability import ErrorBounds, robust_margin
from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.actuator import ThrusterMap

#: params/sim/bluerov2_heavy.toml truth in force units (plant / full scale) and its T200 map.
T200 = ThrusterMap(dead_band=0.0625, exponent=2.0, reverse_ratio=0.8, lag_s=0.1, source="profile")
YAW = (0.5915 / 28.0, 0.0, 1.50 / 28.0, 0.0, Structure.NONLINEAR)
HEAVE = (32.19 / 160.0, 33.0 / 160.0, 190.0 / 160.0, -2.3 / 160.0, Structure.AFFINE)


def test_step_forces_match_the_plant_along_the_model_response() -> None:
    # f = α ẍ_m + k_x ẋ_m + k_xx|ẋ_m|ẋ_m + δ on scipy's step response of G_m, differentiated numerically
    mf = model_function("bessel", 1.3)
    t = np.linspace(0.0, 20.0, 20001)
    x = -1.0 * signal.step(signal.lti([1.0], list(mf.denominator)), T=t)[1]
    v = np.gradient(x, t)
    a = np.gradient(v, t)
    alpha, kx, kxx, delta, _ = HEAVE
    f = alpha * a + kx * v + kxx * np.abs(v) * v + delta
    fwd, rev = step_forces(alpha, kx, kxx, delta, mf, -1.0)
    assert fwd == pytest.approx(max(f.max(), 0.0), abs=1e-4)
    assert rev == pytest.approx(-f.min(), rel=5e-3)


def test_heave_is_limited_by_saturation_at_the_reverse_force() -> None:
    c = choose_omega0(*HEAVE[:4], HEAVE[4], "bessel", -1.0, actuator=T200, loop_delay_s=0.12)
    assert c.limited_by == Omega0Limit.SATURATION and c.feasible
    assert c.available_force == pytest.approx((1.0, 0.8))
    # the step down asks its peak of the reverse thrusters: 80 % of 0.8 at the edge
    assert c.peak_force[1] == pytest.approx(FORCE_SHARE * 0.8, rel=1e-3)
    assert 1.5 < c.omega0_rad_s < 2.2  # 1.91; the lock-step simulator verified it at NISE 0.62 %
    assert "saturation" in c.reason
    slower = choose_omega0(*HEAVE[:4], HEAVE[4], "bessel", -2.0, actuator=T200, loop_delay_s=0.12)
    assert slower.omega0_rad_s < c.omega0_rad_s  # a larger step needs more force: slower


def test_yaw_is_limited_by_the_delay() -> None:
    c = choose_omega0(*YAW[:4], YAW[4], "bessel", math.radians(30.0), actuator=T200, loop_delay_s=0.12)
    assert c.limited_by == Omega0Limit.DELAY
    assert c.omega0_rad_s == pytest.approx(DELAY_PHASE_RAD / 0.12, rel=1e-6)
    assert c.delay_max_rad_s == pytest.approx(2.5)
    none = choose_omega0(*YAW[:4], YAW[4], "bessel", math.radians(30.0), actuator=T200)
    assert none.omega0_rad_s == pytest.approx(OMEGA0_AUTO_MAX_RAD_S) and none.limited_by == Omega0Limit.RANGE


def test_linear_condition_23_sets_a_lower_bound() -> None:
    # condition (23)'s bound grows with ω0: a slow model function fails it. Here the delay allows only ω0 ≤ 1, and
    # k_x/α = 4 needs the bound (∝ ω0) to be ≥ 1.5 · 4 = 6, i.e. ω0 ≥ 6 / margin(ω0 = 1)
    alpha, kx = 0.1, 0.4
    need = STABILITY_MARGIN * kx / alpha / robust_margin(model_function("bessel", 1.0), ErrorBounds())
    c = choose_omega0(alpha, kx, 0.0, 0.0, Structure.LINEAR, "bessel", 0.5, loop_delay_s=DELAY_PHASE_RAD / 1.0)
    assert c.stability_min_rad_s == pytest.approx(need, rel=0.03)
    assert need < 1.0 and c.feasible and c.limited_by == Omega0Limit.DELAY
    slow = choose_omega0(
        alpha, kx, 0.0, 0.0, Structure.LINEAR, "bessel", 0.5, loop_delay_s=DELAY_PHASE_RAD / (0.5 * need)
    )
    assert not slow.feasible and "no omega0 meets the stability condition" in slow.reason
    assert slow.omega0_rad_s == pytest.approx(0.5 * need, rel=1e-6)  # the fastest within force and delay


def test_a_step_the_thrusters_cannot_make_even_slowly() -> None:
    c = choose_omega0(1.0, 1.0, 0.0, 2.0, Structure.LINEAR, "bessel", 1.0)  # bias 2 > full force 1
    assert not c.feasible and c.limited_by == Omega0Limit.SATURATION
    assert c.omega0_rad_s == OMEGA0_AUTO_MIN_RAD_S and "--omega0" in c.reason


def test_bad_inputs_are_named() -> None:
    with pytest.raises(ConfigError, match="alpha"):
        choose_omega0(0.0, 1.0, 0.0, 0.0, Structure.LINEAR, "bessel", 1.0)
    with pytest.raises(ConfigError, match="loop_delay_s"):
        choose_omega0(1.0, 1.0, 0.0, 0.0, Structure.LINEAR, "bessel", 1.0, loop_delay_s=math.nan)


def test_hysteresis_advice() -> None:
    sigma = math.radians(0.1)  # params/sim/bluerov2_heavy.toml heading noise
    a = advise_hysteresis(sigma, used=math.radians(10.0), unit_per_si=180.0 / math.pi, unit=" deg")
    assert a.minimum == pytest.approx(HYSTERESIS_PER_SIGMA * sigma) and a.ok
    assert "0.5 deg" in a.note and "enough" in a.note
    small = advise_hysteresis(0.01, used=0.02)
    assert small.ok is False and "too small" in small.note
    assert advise_hysteresis(0.01).ok is None
    with pytest.raises(ConfigError, match="noise_std"):
        advise_hysteresis(-1.0)


def test_loop_delay_counts_the_lag_once() -> None:
    # a BlueROV2 Heavy yaw experiment (lock-step simulator, 20 ms latency, 0.1 s T200 lag): delay_s 0.125 s already
    # holds the lag's phase; sampling 3.4 ms + transport 17.9 ms + fitted lag 0.101 s = 0.122 s
    assert loop_delay_s(0.1253, 0.0034, 0.0179, 0.1012) == pytest.approx(0.1225)
    assert loop_delay_s(0.02, 0.005, None, 0.1) == pytest.approx(0.12)  # no transport fit: delay_s + lag

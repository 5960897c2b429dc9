"""Discrete I-PD controller (eq. 8, Fig. 3) in closed loop with the paper's plants, and its edge behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selfosc_mav.axes import wrap_pi
from selfosc_mav.design.controller import IPDController
from selfosc_mav.design.ipd import design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.errors import ConfigError
from tests.support.closed_loop import simulate_step
from tests.support.relay_ode import Plant, deg

INF = math.inf

# Plants: Tables 1, 3, 5; linear versions drop the quadratic term. Steps: 90° turns (sections 4.1, 4.2) and a
# 3 m dive (section 4.1), as in Figs. 4, 6, 7.
CASES = {
    "falcon_yaw": (Plant(80, 300, 0), (80.0, 300.0, None, None, "linear"), 1.5, deg(90)),
    "falcon_heave": (Plant(130, 200, 0, 10), (130.0, 200.0, None, 10.0, "linear"), 0.8, 3.0),
    "videoray_yaw": (Plant(1.018, 0, 1.257), (1.018, None, 1.257, None, "nonlinear"), 1.5, deg(90)),
}


def _max_error(plant: Plant, design_args: tuple, omega0: float, step: float, dt: float) -> float:  # type: ignore[type-arg]
    mf = model_function("bessel", omega0)
    ctrl = IPDController.from_design(design_ipd(*design_args, mf), u_min=-INF, u_max=INF)
    t, x, _ = simulate_step(plant, ctrl, step, 20.0 / omega0, dt)
    return float(np.max(np.abs(x - step * mf.step_response(t))) / step)


@pytest.mark.parametrize("name", list(CASES))
def test_exact_parameters_reproduce_the_model_function(name: str) -> None:
    # Eq. (9) with exact parameters is G_m (also for the nonlinear plant, whose k_rr|ψ̇|ψ̇ the k_nl channel
    # cancels). The discrete loop (1 ms zero-order hold) differs from scipy's continuous step response only
    # by its first-order discretization error: < 0.15 % of the step, and halving dt halves it.
    plant, args, w0, step = CASES[name]
    e1 = _max_error(plant, args, w0, step, 1e-3)
    e2 = _max_error(plant, args, w0, step, 2e-3)
    assert e1 < 1.5e-3
    assert e1 == pytest.approx(e2 / 2, rel=0.1)


@pytest.mark.parametrize(("name", "plant", "args", "omega0", "step"), [
    # Table 2 row 1 design on the true Table 1 plant (which also has k_rr = 10).
    ("falcon_yaw", Plant(80, 300, 10), (78.97, 298.48, None, None, "linear"), 1.5, deg(90)),
    # Table 4 row 1 design (δ̃ from eq. 6 on our simulation: 9.73) on the true Table 3 plant.
    ("falcon_heave", Plant(130, 200, 20, 10), (127.79, 205.75, None, 9.73, "linear"), 0.8, 3.0),
    # Table 6 row 1 nonlinear design on the true Table 5 plant.
    ("videoray_yaw", Plant(1.018, 0, 1.257), (0.98, None, 1.305, None, "nonlinear"), 1.5, deg(90)),
])
def test_paper_designs_stay_stable_and_close(
    name: str, plant: Plant, args: tuple, omega0: float, step: float  # type: ignore[type-arg]
) -> None:
    mf = model_function("bessel", omega0)
    design = design_ipd(*args, mf)
    ctrl = IPDController.from_design(design, u_min=-INF, u_max=INF)
    t, x, _ = simulate_step(plant, ctrl, step, 25.0 / omega0, 1e-3)
    # Measured while writing the test: 0.67 % (yaw), 0.86 % (heave), 0.46 % (VideoRay) of the step.
    assert np.max(np.abs(x - step * mf.step_response(t))) < 0.015 * step
    assert abs(x[-1] - step) < 1e-3 * step  # integral action removes the model error and the bias residue
    if design.rate_limit is not None:
        # Section 4.2, Fig. 7: |ψ̇| never reaches the limit of (27) during the 90° turn.
        assert np.max(np.abs(np.diff(x))) / 1e-3 < design.rate_limit


def test_heading_step_across_north_is_a_short_turn() -> None:
    # A heading step from 350° to 10° is a 20° turn to starboard, not 340° to port.
    mf = model_function("bessel", 1.5)
    design = design_ipd(80.0, 300.0, None, None, "linear", mf)
    ctrl = IPDController.from_design(design, u_min=-INF, u_max=INF, wrap_angle=True)
    plant = Plant(80, 300, 0)
    psi, r, dt = deg(350), 0.0, 1e-3
    ctrl.reset(wrap_pi(psi))
    path = []
    for _ in range(15000):
        u = ctrl.update(wrap_pi(psi), r, deg(10), dt)  # the vehicle reports heading in (−π, π]
        r += dt * plant.accel(r, u)
        psi += dt * r
        path.append(psi)
    assert math.degrees(path[-1]) == pytest.approx(370.0, abs=0.05)
    assert math.degrees(max(path)) < 371.0 and math.degrees(min(path)) > 349.9


def test_bumpless_engagement_and_no_kick_on_target_change() -> None:
    ctrl = IPDController(KI=2.0, KP=5.0, KD=1.0, feedforward=0.1)
    ctrl.reset(1.0, u0=0.3)
    assert ctrl.update(1.0, 0.0, 1.0, 0.01) == pytest.approx(0.3, abs=1e-12)  # continuous at engagement
    # I-PD: P and D act on the measurement; a target step only enters through the integrator.
    u = ctrl.update(1.0, 0.0, 1.5, 0.01)
    assert u == pytest.approx(0.3 + 2.0 * 0.5 * 0.01, abs=1e-12)
    # P is relative to the engagement point: moving the measurement by 0.1 costs KP·0.1 = 0.5.
    u2 = ctrl.update(1.1, 0.0, 1.5, 0.01)
    assert u2 == pytest.approx(u + 2.0 * 0.4 * 0.01 - 0.5, abs=1e-12)


def test_first_update_without_reset_engages_there() -> None:
    ctrl = IPDController(KI=1.0, KP=3.0, KD=0.0, feedforward=0.2)
    assert not ctrl.engaged
    assert ctrl.update(4.0, 0.0, 4.0, 0.1) == pytest.approx(0.2)
    assert ctrl.engaged


def test_anti_windup_stops_the_integrator_in_saturation() -> None:
    ctrl = IPDController(KI=10.0, KP=0.0, KD=0.0)
    ctrl.reset(0.0)
    for _ in range(1000):  # vehicle stuck 1 rad short of the target for 10 s
        u = ctrl.update(0.0, 0.0, 1.0, 0.01)
    assert u == pytest.approx(1.0, abs=1e-12) and ctrl.saturated
    assert ctrl.integral_term == pytest.approx(1.0, abs=1e-12)  # integrated up to the limit, not beyond
    # Once the error reverses, the output leaves saturation at once instead of unwinding 100 rad·s of error.
    assert ctrl.update(1.5, 0.0, 1.0, 0.01) < 1.0


def test_nonlinear_channel_and_its_limiter() -> None:
    # Fig. 3: u = … − KD·ẋ + k_nl·min(|ẋ|, RLIM)·ẋ; limiter between 0 and RLIM.
    ctrl = IPDController(KI=0.0, KP=0.0, KD=2.0, k_nl=0.5, rate_limit=3.0, u_min=-INF, u_max=INF)
    ctrl.reset(0.0, 0.0, 0.0)
    assert ctrl.update(0.0, 2.0, 0.0, 0.01) == pytest.approx(-4.0 + 0.5 * 2.0 * 2.0)
    assert ctrl.update(0.0, -5.0, 0.0, 0.01) == pytest.approx(10.0 + 0.5 * 3.0 * -5.0)
    with pytest.raises(ConfigError, match="u_min < u_max"):
        IPDController(1.0, 1.0, 1.0, u_min=1.0, u_max=-1.0)
    with pytest.raises(ConfigError, match="dt"):
        ctrl.update(0.0, 0.0, 0.0, 0.0)


def test_wrap_pi() -> None:
    assert wrap_pi(deg(370)) == pytest.approx(deg(10))
    assert wrap_pi(-math.pi) == math.pi  # (−π, π]
    assert wrap_pi(deg(10) - deg(350)) == pytest.approx(deg(20))

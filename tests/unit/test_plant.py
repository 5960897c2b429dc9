"""The one companion-side plant integrator (ident/plant.py) against analytic solutions of eqs. (1), (2), (15)."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.ident.plant import PlantModel


def test_acceleration_is_the_model_equation() -> None:
    plant = PlantModel(alpha=2.0, k_lin=0.5, k_quad=0.25, delta=0.1)
    for v, u in [(0.0, 1.0), (1.5, -0.3), (-2.0, 0.7)]:
        expected = (u - 0.1 - 0.5 * v - 0.25 * abs(v) * v) / 2.0
        assert plant.acceleration(v, u) == pytest.approx(expected, rel=1e-15, abs=1e-15)


def test_linear_drag_step_response_matches_the_closed_form() -> None:
    # α ẍ + k ẋ = u from rest: x(t) = (u/k)(t − (α/k)(1 − e^{−kt/α})), ẋ(t) = (u/k)(1 − e^{−kt/α})
    alpha, k, u = 1.3, 0.8, 0.4
    plant = PlantModel(alpha=alpha, k_lin=k)
    x, v = 0.0, 0.0
    t = 0.0
    for _ in range(40):
        x, v = plant.advance(x, v, u, 0.1, substeps=10)
        t += 0.1
        x_exact = (u / k) * (t - (alpha / k) * (1.0 - math.exp(-k * t / alpha)))
        v_exact = (u / k) * (1.0 - math.exp(-k * t / alpha))
        assert x == pytest.approx(x_exact, rel=1e-8)
        assert v == pytest.approx(v_exact, rel=1e-8)


def test_quadratic_drag_reaches_the_terminal_speed() -> None:
    # α ẍ + k_xx |ẋ|ẋ = u: ẋ → √(u/k_xx); from rest ẋ(t) = √(u/k_xx)·tanh(t·√(u·k_xx)/α)
    alpha, k_quad, u = 0.9, 2.5, 0.6
    plant = PlantModel(alpha=alpha, k_lin=0.0, k_quad=k_quad)
    x, v = plant.advance(0.0, 0.0, u, 1.0, substeps=100)
    v_inf = math.sqrt(u / k_quad)
    assert v == pytest.approx(v_inf * math.tanh(math.sqrt(u * k_quad) / alpha), rel=1e-9)
    assert x == pytest.approx(alpha / k_quad * math.log(math.cosh(math.sqrt(u * k_quad) / alpha)), rel=1e-9)
    _, v = plant.advance(x, v, u, 30.0, substeps=3000)
    assert v == pytest.approx(v_inf, rel=1e-12)
    _, v = plant.advance(0.0, 0.0, -u, 30.0, substeps=3000)
    assert v == pytest.approx(-v_inf, rel=1e-12)


def test_offset_shifts_the_terminal_speed() -> None:
    # affine model (15): steady state k_x v + k_xx v² + δ = u
    plant = PlantModel(alpha=1.0, k_lin=0.4, k_quad=1.2, delta=0.1)
    u = 0.7
    _, v = plant.advance(0.0, 0.0, u, 40.0, substeps=4000)
    v_ss = (-0.4 + math.sqrt(0.4**2 + 4.0 * 1.2 * (u - 0.1))) / (2.0 * 1.2)
    assert v == pytest.approx(v_ss, rel=1e-12)
    assert plant.acceleration(v, u) == pytest.approx(0.0, abs=1e-12)


def test_rk4_is_fourth_order() -> None:
    # from a positive velocity that stays positive: |ẋ|ẋ is smooth there (its kink at 0 costs an order)
    plant = PlantModel(alpha=1.0, k_lin=0.3, k_quad=0.8, delta=0.05)
    fine = plant.advance(0.2, 0.4, 0.9, 2.0, substeps=2000)
    errors = [abs(plant.advance(0.2, 0.4, 0.9, 2.0, substeps=n)[0] - fine[0]) for n in (10, 20)]
    assert 12.0 < errors[0] / errors[1] < 20.0  # ≈ 2⁴


def test_lagged_force_matches_the_closed_form() -> None:
    # α ẍ = f, T_a ḟ = u − f, from rest with f(0) = 0: f = u(1 − e^{−t/T}),
    # ẋ = (u/α)(t − T(1 − e^{−t/T})), x = (u/α)(t²/2 − T t + T²(1 − e^{−t/T}))
    alpha, u, lag, t = 1.7, 0.9, 0.3, 2.0
    xs, vs, f = PlantModel(alpha=alpha, k_lin=0.0).trajectory(0.0, 0.0, u, t, 400, lag_s=lag, lag_output=0.0)
    decay = math.exp(-t / lag)
    assert f == pytest.approx(u * (1.0 - decay), rel=1e-12)
    assert vs[-1] == pytest.approx(u / alpha * (t - lag * (1.0 - decay)), rel=1e-10)
    assert xs[-1] == pytest.approx(u / alpha * (t**2 / 2.0 - lag * t + lag**2 * (1.0 - decay)), rel=1e-10)


def test_trajectory_gives_every_step_and_ends_where_advance_does() -> None:
    plant = PlantModel(alpha=0.8, k_lin=0.2, k_quad=0.6, delta=-0.03)
    xs, vs, f = plant.trajectory(0.1, 0.3, 0.5, 0.2, 10)
    assert len(xs) == len(vs) == 10
    assert f == 0.5  # no lag: the command is the force
    assert (xs[-1], vs[-1]) == plant.advance(0.1, 0.3, 0.5, 0.2, substeps=10)
    assert (xs[0], vs[0]) == plant.advance(0.1, 0.3, 0.5, 0.02)


def test_advance_rejects_no_substeps() -> None:
    with pytest.raises(ValueError, match="substeps"):
        PlantModel(alpha=1.0, k_lin=1.0).advance(0.0, 0.0, 1.0, 0.1, substeps=0)

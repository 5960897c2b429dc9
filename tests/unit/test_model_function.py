"""Model functions G_m(s) = 1/(a3 s³ + a2 s² + a1 s + 1) (paper section 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from selfosc_mav.design.model_function import model_function
from selfosc_mav.errors import ConfigError


def test_butterworth_coefficients() -> None:
    # Analytic: 3rd-order Butterworth (s/ω0)³ + 2(s/ω0)² + 2(s/ω0) + 1.
    mf = model_function("butterworth", 2.0)
    assert (mf.a1, mf.a2, mf.a3) == pytest.approx((1.0, 0.5, 0.125), rel=1e-12)
    # Its poles are at ω0 on the unit circle: −ω0, ω0·(−1/2 ± j√3/2).
    poles = np.roots(mf.denominator)
    np.testing.assert_allclose(np.abs(poles), 2.0, rtol=1e-10)


def test_bessel_is_scipy_phase_normalized() -> None:
    # scipy.signal.bessel(norm='phase') = MATLAB besself. Phase normalization makes the s³ coefficient of the
    # monic-at-s⁰ denominator exactly 1/ω0³ (analytic: the phase asymptote −3π/2 is met at ω0).
    mf = model_function("bessel", 1.5)
    _, a = signal.bessel(3, 1.5, analog=True, norm="phase")
    a = a / a[-1]
    np.testing.assert_allclose(mf.denominator, a, rtol=1e-12)
    assert mf.a3 == pytest.approx(1.0 / 1.5**3, rel=1e-12)
    # Delay normalization instead: 15/(s³ + 6s² + 15s + 15) (analytic), a1 = 1/ω0.
    d = model_function("bessel", 1.0, bessel_norm="delay")
    assert (d.a1, d.a2, d.a3) == pytest.approx((1.0, 6 / 15, 1 / 15), rel=1e-12)


@pytest.mark.parametrize(("kind", "bound"), [("butterworth", 0.25), ("bessel", 1 / 6)])
@pytest.mark.parametrize("omega0", [0.3, 1.5, 7.0])
def test_condition_20_bound_is_the_papers(kind: str, bound: float, omega0: float) -> None:
    # Section 3.3 after (20): α̃/α > 0.25 for Butterworth and > 0.1667 for Bessel, independent of ω0.
    assert model_function(kind, omega0).condition20_bound == pytest.approx(bound, rel=1e-12)


def test_only_phase_normalization_reproduces_the_papers_numbers() -> None:
    # Section 4: 17.84 (yaw, ω0 1.5) and 9.5153 (heave, ω0 0.8) are (2/3)(9a1a2 − 10a3)/(a1a3), eq. (23).
    def rhs(norm: str, w0: float) -> float:
        m = model_function("bessel", w0, bessel_norm=norm)
        return 2 / 3 * (9 * m.a1 * m.a2 - 10 * m.a3) / (m.a1 * m.a3)

    assert round(rhs("phase", 1.5), 2) == 17.84
    assert round(rhs("phase", 0.8), 4) == 9.5153
    for norm in ("delay", "mag"):
        assert round(rhs(norm, 1.5), 2) != 17.84


def test_step_response_matches_scipy() -> None:
    mf = model_function("bessel", 0.8)
    t = np.linspace(0.0, 20.0, 401)
    _, y = signal.step(([1.0], [mf.a3, mf.a2, mf.a1, 1.0]), T=t)
    np.testing.assert_allclose(mf.step_response(t), y, atol=1e-12)
    assert mf.step_response(t)[-1] == pytest.approx(1.0, abs=1e-3)  # unit DC gain, settled after 16/ω0


@pytest.mark.parametrize(("args", "match"), [
    (("bessel", 0.0), "omega0"),
    (("bessel", -1.5), "omega0"),
    (("butterworth", math.inf), "omega0"),
    (("chebyshev", 1.0), "'chebyshev'"),
])
def test_bad_model_functions_are_rejected(args: tuple[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        model_function(*args)
    with pytest.raises(ConfigError, match="normalization"):
        model_function("bessel", 1.0, bessel_norm="group")


def test_step_response_at_irregular_times() -> None:
    # Telemetry arrives at irregular vehicle times; the response there must equal the exact response
    # (scipy.signal.step on a fine uniform grid, interpolated) to well below the verification's tolerance.
    mf = model_function("bessel", 1.5)
    t = np.sort(np.random.default_rng(7).uniform(0.0, 8.0, 400))
    grid = np.linspace(0.0, 8.0, 8001)
    _, exact = signal.step(signal.lti([1.0], list(mf.denominator)), T=grid)
    np.testing.assert_allclose(mf.step_response(t), np.interp(t, grid, exact), atol=1e-5)

"""Plant models against analytic results and the paper's limit cycles (Tables 2, 4, 6)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from sim.physics import Plant, Thruster, wrap_pi
from sim.profile import ProfileError, ThrusterProfile, VehicleProfile, load_profile


def _profile(**overrides: object) -> VehicleProfile:
    base = load_profile("falcon").model_dump()
    for dotted, value in overrides.items():
        section, key = dotted.split("__")
        base[section][key] = value
    return VehicleProfile.model_validate(base)


def _linear_yaw() -> VehicleProfile:
    return _profile(yaw__model="linear", yaw__k_rr_N_m_s2_per_rad2=0.0)


def test_linear_terminal_rate_and_time_constant() -> None:
    # α ṙ + k r = τ  ->  r(t) = (τ/k)(1 − e^{−t k/α}); FALCON: α 80, k 300, τ = 0.5·600 N·m.
    plant = Plant(_linear_yaw(), 1 / 400)
    tau_s = 80.0 / 300.0
    r_inf = 300.0 / 300.0
    n_tau = round(tau_s / plant.dt_s)
    for _ in range(n_tau):
        plant.step(0.5, 0.0)
    t = n_tau * plant.dt_s
    assert_allclose(plant.r, r_inf * (1 - math.exp(-t / tau_s)), rtol=1e-6)
    for _ in range(4000):
        plant.step(0.5, 0.0)
    assert_allclose(plant.r, r_inf, rtol=1e-6)


def test_quadratic_terminal_rate() -> None:
    # VideoRay (Table 5): k_rr r² = τ  ->  r = sqrt(τ / k_rr), τ = 0.5 · 2 N·m.
    plant = Plant(load_profile("videoray"), 1 / 400)
    for _ in range(40000):
        plant.step(0.5, 0.0)
    assert_allclose(plant.r, math.sqrt(1.0 / 1.257), rtol=1e-6)


def test_affine_terminal_rate() -> None:
    # FALCON yaw (15): 300 r + 10 r² = 300  ->  r = (−300 + sqrt(300² + 4·10·300)) / 20.
    plant = Plant(load_profile("falcon"), 1 / 400)
    for _ in range(8000):
        plant.step(0.5, 0.0)
    assert_allclose(plant.r, (-300 + math.sqrt(300**2 + 4 * 10 * 300)) / 20, rtol=1e-6)


def test_heave_bias_equilibrium_and_sinking() -> None:
    # δ = weight − buoyancy = 10 N: u = δ/full_scale = 10/400 holds depth exactly; u = 0 sinks at
    # 200 w + 20 w² = 10 (terminal speed), downwards.
    hold = Plant(load_profile("falcon"), 1 / 400)
    for _ in range(4000):
        hold.step(0.0, 10.0 / 400.0)
    assert_allclose(hold.depth_m, 5.0, atol=1e-12)
    sink = Plant(load_profile("falcon"), 1 / 400)
    for _ in range(8000):
        sink.step(0.0, 0.0)
    w_inf = (-200 + math.sqrt(200**2 + 4 * 20 * 10)) / 40
    assert_allclose(-sink.w, w_inf, rtol=1e-6)
    assert sink.depth_m > 5.0


def test_surface_and_floor_are_hard_limits() -> None:
    plant = Plant(load_profile("falcon"), 1 / 400)
    for _ in range(20 * 400):
        plant.step(0.0, 1.0)
    assert plant.depth_m == 0.0 and plant.w <= 0.0
    deep = Plant(_profile(heave__initial_depth_m=99.9), 1 / 400)
    for _ in range(20 * 400):
        deep.step(0.0, -1.0)
    assert deep.depth_m == pytest.approx(100.0) and deep.w >= 0.0


def test_thruster_map() -> None:
    t = Thruster(ThrusterProfile(dead_band_us=25.0, curve="quadratic", reverse_ratio=0.8))
    assert t.static(24 / 400) == 0.0
    assert t.static(-25 / 400) == 0.0
    assert t.static(0.5) == pytest.approx(0.25)
    assert t.static(-0.5) == pytest.approx(-0.2)
    assert t.static(3.0) == 1.0
    assert t.static(float("nan")) == 0.0


def test_thruster_lag_time_constant() -> None:
    prof = _profile(yaw__thrusters={"time_constant_s": 0.1})
    plant = Plant(prof, 1 / 400)
    for _ in range(40):  # 0.1 s
        plant.step(1.0, 0.0)
    assert_allclose(plant.f_yaw, 1 - math.exp(-1.0), rtol=1e-6)


def _relay(profile: VehicleProfile, axis: str, x_a: float, c_u: float, dt: float,
           duration_s: float = 40.0) -> tuple[float, float]:
    """Relay with hysteresis on e = x_ref − x (docs/contracts.md); returns (X_m, ω) of the last half."""
    plant = Plant(profile, dt)
    x_ref = plant.psi if axis == "yaw" else plant.z
    out = c_u
    xs: list[float] = []
    n = int(duration_s / dt)
    for _ in range(n):
        x = plant.psi if axis == "yaw" else plant.z
        e = x_ref - x
        if e > x_a:
            out = c_u
        elif e < -x_a:
            out = -c_u
        plant.step(out, 0.0) if axis == "yaw" else plant.step(0.0, out)
        xs.append((plant.psi if axis == "yaw" else plant.z) - x_ref)
    seg = xs[n // 2:]
    hi, lo = max(seg), min(seg)
    mid = 0.5 * (hi + lo)
    crossings = []
    for i in range(1, len(seg)):
        a, b = seg[i - 1] - mid, seg[i] - mid
        if a < 0 <= b:
            crossings.append((i - 1 + (-a) / (b - a)) * dt)
    period = (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    return 0.5 * (hi - lo), 2 * math.pi / period


def test_falcon_yaw_limit_cycle_matches_continuous_time() -> None:
    # Independent continuous-time simulation (design.md): X_m = 13.9°, ω = 3.75 rad/s for x_a = 10°,
    # C = 300 N·m (u = 0.5). Paper Table 2 prints 14°, 3.722.
    x_m, omega = _relay(load_profile("falcon"), "yaw", math.radians(10), 0.5, 1 / 400)
    assert_allclose(math.degrees(x_m), 13.9, rtol=0.01)
    assert_allclose(omega, 3.75, rtol=0.01)


@pytest.mark.parametrize(("c_u", "x_m_ref", "omega_ref"), [(0.5, 0.664, 1.405), (0.25, 0.594, 0.935)])
def test_falcon_heave_limit_cycle_table4(c_u: float, x_m_ref: float, omega_ref: float) -> None:
    # Paper Table 4: x_a = 0.5 m, C = 200 N (u 0.5) and 100 N (u 0.25).
    x_m, omega = _relay(load_profile("falcon"), "heave", 0.5, c_u, 1 / 400)
    assert_allclose(x_m, x_m_ref, rtol=0.01)
    assert_allclose(omega, omega_ref, rtol=0.01)


@pytest.mark.parametrize(("c_u", "x_m_deg", "omega_ref"), [(0.5, 35.12, 1.32), (0.4, 35.32, 1.18)])
def test_videoray_yaw_limit_cycle_table6(c_u: float, x_m_deg: float, omega_ref: float) -> None:
    # Paper Table 6: x_a = 20°, C = 1 N·m (u 0.5) and 0.8 N·m (u 0.4).
    x_m, omega = _relay(load_profile("videoray"), "yaw", math.radians(20), c_u, 1 / 400)
    assert_allclose(math.degrees(x_m), x_m_deg, rtol=0.015)
    assert_allclose(omega, omega_ref, rtol=0.01)


@pytest.mark.parametrize("rate_hz", [200, 400, 1000])
def test_results_do_not_depend_on_step(rate_hz: int) -> None:
    prof = load_profile("falcon")
    ref = _relay(prof, "yaw", math.radians(10), 0.5, 1 / 5000, 20.0)
    got = _relay(prof, "yaw", math.radians(10), 0.5, 1 / rate_hz, 20.0)
    assert_allclose(got, ref, rtol=0.005)
    # Open loop (no sampling of a relay involved): RK4 agrees far tighter.
    a, b = Plant(prof, 1 / rate_hz), Plant(prof, 1 / 5000)
    for _ in range(rate_hz * 2):
        a.step(0.5, -0.3)
    for _ in range(5000 * 2):
        b.step(0.5, -0.3)
    assert_allclose([a.psi, a.r, a.z, a.w], [b.psi, b.r, b.z, b.w], rtol=1e-6)


def test_noise_latency_and_current_are_seeded() -> None:
    prof = VehicleProfile.model_validate({
        **load_profile("falcon").model_dump(),
        "sensors": {"heading_noise_deg": 1.0, "depth_noise_m": 0.01, "latency_s": 0.05},
        "current": {"yaw_amplitude_N_m": 20.0, "period_s": 30.0},
    })
    traces = []
    for _ in range(2):
        p = Plant(prof, 1 / 400, seed=7)
        trace = []
        for _ in range(400):
            p.step(0.2, 0.0)
            m = p.measure()
            trace.append((m.heading_rad, m.depth_m))
        traces.append(trace)
    assert traces[0] == traces[1]
    p = Plant(load_profile("falcon").model_copy(update={"sensors": prof.sensors.model_copy(
        update={"heading_noise_deg": 0.0, "depth_noise_m": 0.0})}), 1 / 400)
    for _ in range(100):
        p.step(0.5, 0.0)
    # 50 ms latency = 20 steps: the reported rate is the true rate 20 steps earlier.
    assert p.measure().yaw_rate_rad_s < p.r


def test_paper_profiles_have_realism_off() -> None:
    for name in ("falcon", "videoray"):
        prof = load_profile(name)
        for axis in (prof.yaw, prof.heave):
            assert axis.thrusters == ThrusterProfile()
        assert prof.sensors.heading_noise_deg == prof.sensors.depth_noise_m == prof.sensors.latency_s == 0.0
        assert prof.current.yaw_amplitude_N_m == 0.0


def test_unknown_key_names_key_and_file(tmp_path: Path) -> None:
    src = (Path(__file__).resolve().parents[2] / "params" / "sim" / "falcon.toml").read_text()
    bad = tmp_path / "typo.toml"
    bad.write_text(src.replace("k_r_N_m_s_per_rad", "k_r_Nms_per_rad"))
    with pytest.raises(ProfileError) as exc:
        load_profile(str(bad))
    assert "typo.toml" in str(exc.value) and "yaw.k_r_Nms_per_rad" in str(exc.value)


def test_model_and_drag_must_agree(tmp_path: Path) -> None:
    src = (Path(__file__).resolve().parents[2] / "params" / "sim" / "falcon.toml").read_text()
    bad = tmp_path / "mismatch.toml"
    bad.write_text(src.replace('model = "affine"                 # eq. (15)', 'model = "linear"'))
    with pytest.raises(ProfileError, match=r"mismatch\.toml"):
        load_profile(str(bad))
    with pytest.raises(ProfileError, match="unknown profile"):
        load_profile("no_such_vehicle")


def test_wrap_pi() -> None:
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)

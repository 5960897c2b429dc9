"""The simulated stock cascade (selfosc_mav.design.ardusub_cascade, _loops, _map) and the simulation-based mapping:
its pieces against the firmware's functions and analytic results, its agreement with the linear closed loop where
the firmware is linear, the verification plan it shares with transaction.py, and map_design's two modes.

The firmware replay (the recorded steps) is tests/unit/test_ardusub_cascade_replay.py.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from selfosc_mav import transaction, verify
from selfosc_mav.design import ardusub_cascade as cascade
from selfosc_mav.design.ardusub import map_design
from selfosc_mav.design.ardusub_cascade import FirmwareSettings, simulate_steps, simulated_nise, verification_plan
from selfosc_mav.design.ardusub_cascade_loops import SqrtController, drift_speed, inv_sqrt_controller
from selfosc_mav.design.ardusub_gains import DepthGains, YawGains, in_range
from selfosc_mav.design.ardusub_loop import closed_loop, predicted_nise
from selfosc_mav.design.ardusub_search import SearchVar, population_search
from selfosc_mav.design.dialects import ardusub_mapping, ardusub_mappings
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel

#: The traces' SITL vehicle in force units (../shared/ardusub-sitl-traces/README "Yaw plant", "Heave plant")
SITL_YAW = PlantModel(alpha=0.268 / 51.48, k_lin=0.0, k_quad=7.08 / 51.48)
SITL_HEAVE = PlantModel(alpha=10.5 / 102.96, k_lin=0.0, k_quad=69.0 / 102.96, delta=-0.63 / 102.96)
SITL_MAP = ThrusterMap(dead_band=25.0 / 400.0, exponent=2.0, source="profile")


def _step_of(num: np.ndarray, den: np.ndarray, t: np.ndarray) -> np.ndarray:
    from scipy import signal

    _, y = signal.step(signal.lti(num, den), T=t)
    return np.asarray(y)


def test_sqrt_controller_is_the_firmwares() -> None:
    # AP_Math sqrt_controller: P·e up to limit/P², then √(2·limit·(|e| − limit/(2P²))), odd, continuous
    sq = SqrtController(np.array([3.0, 3.0, 3.0, 0.0]), 2.0, 1e-3)
    knee = 2.0 / 9.0
    out = sq(np.array([0.1, knee, 1.0, -0.5]))
    assert out[0] == pytest.approx(0.3)
    assert out[1] == pytest.approx(3.0 * knee)
    assert out[2] == pytest.approx(math.sqrt(4.0 * (1.0 - knee / 2.0)))
    assert out[3] == pytest.approx(-math.sqrt(2.0 * 2.0 * 0.5))  # P = 0: the root alone
    assert SqrtController(np.array([3.0]), 2.0, 0.01)(np.array([1e-3]))[0] == pytest.approx(0.003)
    # inv_sqrt_controller is its inverse (AP_Math), both in the linear part and beyond
    errors = np.array([0.05, 0.5, 1.5])
    rates = SqrtController(np.full(3, 3.0), 2.0, 1e-6)(errors)
    assert inv_sqrt_controller(rates, np.full(3, 3.0), 2.0) == pytest.approx(errors)


def test_position_error_clamp() -> None:
    # traces README: 1.0 + 2/(2·P²): 1.11 m at PSC_POSZ_P 3, 1.33 m at 1.74 (PILOT_SPEED_UP/ACCEL_Z 200)
    s = FirmwareSettings()
    assert s.clamp_m(np.array([3.0, 1.73809])) == pytest.approx([1.0 + 1.0 / 9.0, 1.0 + 1.0 / 1.73809**2])
    assert float(s.clamp_m(3.0)) == pytest.approx(transaction.position_error_clamp_m(3.0, 2.0, 2.0))


def test_verification_plan_is_the_transactions() -> None:
    # the window, the clamp share and the settle are transaction.py's / verify.py's (kept apart: design is pure)
    assert cascade.CLAMP_SHARE == transaction.CLAMP_SHARE
    assert cascade.CLAMP_TOLERANCE_M == transaction.CLAMP_TOLERANCE_M
    assert inspect.signature(verify.verify_step_response).parameters["settle_s"].default == cascade.SETTLE_S
    s = FirmwareSettings()
    for omega0 in (0.5, 0.8, 2.0):
        _, window = verification_plan("yaw", model_function("bessel", omega0), [YawGains(6.0, 0.18, 0.018)], s)
        assert window == transaction.verification_window_s(omega0)
    gains = [DepthGains(p, 8.0, 0.05, 0.01) for p in (1.0, 3.0, 5.0)]
    steps, _ = verification_plan("heave", model_function("bessel", 0.8), gains, s)
    # 1 m fits P ≤ 3 (0.9·1.111 = 1.0 within the tolerance); P 5: 0.9·(1 + 1/25) m
    assert steps == pytest.approx([1.0, 1.0, 0.9 * 1.04])
    yaw_steps, _ = verification_plan("yaw", model_function("bessel", 1.0), [YawGains(6.0, 0.18, 0.018)], s)
    assert yaw_steps == pytest.approx([math.radians(30.0)])


def test_settings_from_a_parameter_list() -> None:
    s = FirmwareSettings.from_params({"ATC_ACCEL_Y_MAX": 36000.0, "PILOT_SPEED_UP": 100.0, "PSC_ACCZ_FF": 0.0,
                                      "SURFACE_DEPTH": -10.0, "ATC_RATE_FF_ENAB": 0.0})  # fmt: skip
    assert s.accel_yaw_max == pytest.approx(math.radians(360.0))
    assert s.pilot_speed_up == pytest.approx(1.0) and s.speed_down == pytest.approx(1.0)
    assert s.acc_z_ff == 0.0 and not s.rate_ff_enabled
    assert FirmwareSettings.from_params({"PSC_D_ACC_FF": 0.05}).acc_z_ff == 0.05  # master: metre units


def test_drift_speed_of_the_buoyant_sitl_vehicle() -> None:
    # traces README "Heave plant": at ch3 = 1500 it rises at +0.09–0.10 m/s; √(0.060/6.57) = 0.0956
    assert drift_speed(SITL_HEAVE) == pytest.approx(math.sqrt(0.060 / 6.57), rel=1e-3)
    assert drift_speed(SITL_YAW) == 0.0
    assert drift_speed(PlantModel(1.0, 2.0, 0.0, 0.5)) == pytest.approx(-0.25)  # linear drag: −δ/k_x


def test_small_steps_are_the_linear_closed_loop() -> None:
    """Where the firmware is linear (small errors; without the depth loop's FF and filters) the simulation is the
    linear closed loop of ardusub_loop (transfer function, module docstring of design.ardusub)."""
    t_end = 10.0
    yaw = YawGains(2.0, 0.3, 0.2, 0.0, 0.5, 0.5)
    sim = simulate_steps("yaw", [yaw], PlantModel(0.02, 0.05), None, step=math.radians(2.0), duration_s=t_end,
                         settle_s=0.0)  # fmt: skip
    y = _step_of(*closed_loop(yaw, 0.02, 0.05), sim.t)
    assert np.max(np.abs(sim.y[0] - y)) < 0.04  # the gyro, rate-target and D filters (5–20 Hz) alone differ
    depth = DepthGains(1.5, 2.0, 0.1, 0.05, 0.0, 0.5)
    bare = FirmwareSettings(acc_z_ff=0.0, throttle_cutoff_hz=0.0, vel_z_flte_hz=0.0, acc_z_flte_hz=0.0)
    sim = simulate_steps("heave", [depth], PlantModel(0.3, 0.3), None, step=0.05, duration_s=t_end, settle_s=0.0,
                         settings=bare)  # fmt: skip
    y = _step_of(*closed_loop(depth, 0.3, 0.3), sim.t)
    assert np.max(np.abs(sim.y[0] - y)) < 2e-3
    # with the firmware's FF and filters the step differs: the linear prediction misses them
    sim = simulate_steps("heave", [depth], PlantModel(0.3, 0.3), None, step=0.05, duration_s=t_end, settle_s=0.0)
    assert np.max(np.abs(sim.y[0] - y)) > 0.05


def test_many_sets_at_once_are_each_alone() -> None:
    sets = [YawGains(6.0, 0.18, 0.018), YawGains(1.0, 0.3, 0.1, 0.01, 0.6)]
    both = simulate_steps("yaw", sets, SITL_YAW, SITL_MAP, step=0.5, duration_s=3.0)
    for i, g in enumerate(sets):
        alone = simulate_steps("yaw", [g], SITL_YAW, SITL_MAP, step=0.5, duration_s=3.0)
        assert np.array_equal(alone.y[0], both.y[i])
    with pytest.raises(ValueError, match="one axis"):
        simulate_steps("yaw", [sets[0], DepthGains(3.0, 8.0, 0.05, 0.01)], SITL_YAW, None, step=0.5, duration_s=1.0)
    with pytest.raises(ValueError, match="non-zero"):
        simulate_steps("yaw", sets, SITL_YAW, None, step=0.0, duration_s=1.0)


def test_stock_depth_step_saturates() -> None:
    """Issue 12: the stock depth loop saturates its thrusters in a 1 m step (traces README: servos at 1100/1900
    for ~0.45 s), which no linear prediction shows."""
    mf = model_function("bessel", 0.8)
    stock = DepthGains(3.0, 8.0, 0.2, 0.4, 0.0, 0.1)  # sub.parm / the recorded defaults, metre units
    nise, sim = simulated_nise("heave", [stock], SITL_HEAVE, SITL_MAP, mf)
    assert np.sum(np.abs(sim.u[0]) >= 1.0) * (sim.t[1] - sim.t[0]) == pytest.approx(0.45, abs=0.05)
    assert 0.0 < nise[0] < 1.0


def test_population_search_finds_a_minimum_and_repeats_itself() -> None:
    vars_ = (SearchVar("ang_p", 0.05, 6.0, True), SearchVar("rat_p", 0.1, 2.5, True))

    def cost(gains: list[YawGains]) -> np.ndarray:  # a bowl at (1.0, 0.5) in log coordinates
        return np.array([math.log(g.ang_p) ** 2 + math.log(g.rat_p / 0.5) ** 2 for g in gains])

    def build(x: list[float]) -> YawGains:
        return YawGains(x[0], x[1], 0.02)

    ranked, costs = population_search(vars_, [[6.0, 0.18]], build, cost)  # type: ignore[arg-type]
    assert isinstance(ranked[0], YawGains)
    assert ranked[0].ang_p == pytest.approx(1.0, rel=0.02) and ranked[0].rat_p == pytest.approx(0.5, rel=0.02)
    assert list(costs) == sorted(costs)
    again, _ = population_search(vars_, [[6.0, 0.18]], build, cost)  # type: ignore[arg-type]
    assert again == ranked


def _sitl_design(axis: str) -> IPDDesign:
    plant, omega0 = (SITL_YAW, 1.0) if axis == "yaw" else (SITL_HEAVE, 0.8)
    return design_ipd(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta,
                      structure="nonlinear", model_fn=model_function("bessel", omega0))  # fmt: skip


@pytest.mark.parametrize("axis", ["yaw", "heave"])
def test_map_design_without_map_or_plant_is_the_linear_mapping(axis: str) -> None:
    design = _sitl_design(axis)
    m = map_design(axis, design)
    assert m.nise_predicted == pytest.approx(predicted_nise(m.gains, m.alpha, m.damping, design.model)[0])
    assert "simulated" not in m.criterion


@pytest.mark.parametrize("axis", ["yaw", "heave"])
def test_map_design_on_the_nonlinear_plant_minimises_the_simulated_step(axis: str) -> None:
    design = _sitl_design(axis)
    linear = map_design(axis, design)
    m = ardusub_mapping(axis, "ardusub-4.6", design, actuator=SITL_MAP)
    assert in_range(m.gains) and "simulated verification step" in m.criterion
    plant = SITL_YAW if axis == "yaw" else SITL_HEAVE
    defaults = YawGains.from_params({}) if axis == "yaw" else DepthGains.from_params({}, "4.6")
    start, default = simulated_nise(axis, [linear.gains, defaults], plant, SITL_MAP, design.model)[0]
    nise, _ = simulated_nise(axis, [m.gains], plant, SITL_MAP, design.model)
    assert m.nise_predicted == pytest.approx(float(nise[0]))
    assert m.nise_predicted <= min(start, default)
    assert m.nise_defaults == pytest.approx(default)
    assert m.nise_predicted < 0.10  # issue 13's target on stock ArduSub, on the true plant
    assert any("predicted NISE" in n for n in m.notes)
    # the same inputs give the same gains (a seeded search)
    assert map_design(axis, design, "4.6", plant=plant, actuator=SITL_MAP).params == m.params


def test_designs_mapped_in_lock_step_are_the_ones_mapped_one_by_one() -> None:
    # The ω0 candidates' screening (tune.design_and_plan) runs their cascade searches together, one simulation per
    # pass for all of them (dialects.ardusub_mappings, ardusub_cascade_map.run_steps): each mapping must be the one
    # its own search gives, number for number, with windows of 20 s and 15 s (12/ω0, at least 15 s) in one
    # simulation and depth steps cut per set to its own clamp. Small passes: the sharing, not the search, is tested.
    designs = [design_ipd(alpha=SITL_HEAVE.alpha, k_lin=0.0, k_quad=SITL_HEAVE.k_quad, delta=SITL_HEAVE.delta,
                          structure="nonlinear", model_fn=model_function("bessel", w), actuator=SITL_MAP)
               for w in (0.6, 1.2)]  # fmt: skip
    passes = ((12, 1.0),)
    together = ardusub_mappings("heave", "ardusub-4.6", designs, passes=passes)
    alone = [ardusub_mapping("heave", "ardusub-4.6", d, actuator=SITL_MAP, passes=passes) for d in designs]
    assert [m.model_dump() for m in together] == [m.model_dump() for m in alone]
    assert together[0].nise_predicted != together[1].nise_predicted  # two searches, not one answer twice
    assert all("simulated verification step" in m.criterion for m in together)


def test_an_unstable_set_costs_much_and_quietly() -> None:
    # a negative rate P destabilises the rate loop (the saturated command keeps it finite); no warning, and the
    # other set of the population is unaffected
    sets = [YawGains(6.0, 0.18, 0.018), YawGains(6.0, -2.5, 0.018)]
    mf = model_function("bessel", 1.0)
    nise, _ = simulated_nise("yaw", sets, PlantModel(0.005, 0.0, 0.1), None, mf, duration_s=20.0)
    alone, _ = simulated_nise("yaw", sets[:1], PlantModel(0.005, 0.0, 0.1), None, mf, duration_s=20.0)
    assert nise[0] == pytest.approx(alone[0], rel=1e-12) and nise[1] > 100.0


def test_the_heading_angle_gain_stays_a_hold() -> None:
    # FALCON yaw as the golden ArduSub 4.7 dry run identifies it (tests/unit/golden/yaw-falcon-ardusub47-dry.json,
    # linear drag, linear thrusters): on the step alone the search went to ATC_ANG_YAW_P 0.05, i.e. a heading
    # that a load disturbance pushes away comes back at 0.05 rad/s per rad; the floor keeps it ≥ ω0/2
    falcon = PlantModel(alpha=0.13285, k_lin=0.51325)
    design = design_ipd(alpha=falcon.alpha, k_lin=falcon.k_lin, k_quad=0.0, delta=0.0, structure="linear",
                        model_fn=model_function("bessel", 1.0))  # fmt: skip
    m = ardusub_mapping("yaw", "ardusub-4.7", design, actuator=ThrusterMap())
    assert m.gains.ang_p >= 0.5 * 1.0
    assert m.nise_predicted < 0.10


def test_the_loops_transport_delay_is_simulated() -> None:
    # the gains the search chose at ω0 2.4 on the BlueROV2 plant without a delay (rate P 1.7): 20 ms of sensor
    # latency, as the bundled profile has, turned a predicted 6 % into a measured 45 %; a delay of whole loop periods
    # must cost a high-gain loop and leave the zero-delay prediction as it was
    hot = YawGains(3.87, 1.71, 0.082, 0.0054, 1.0, 0.5)
    mf = model_function("bessel", 2.4)
    base, _ = simulated_nise("yaw", [hot], SITL_YAW, SITL_MAP, mf)
    same, _ = simulated_nise("yaw", [hot], SITL_YAW, SITL_MAP, mf, settings=FirmwareSettings(loop_delay_s=0.0))
    late, _ = simulated_nise("yaw", [hot], SITL_YAW, SITL_MAP, mf, settings=FirmwareSettings(loop_delay_s=0.05))
    assert float(same[0]) == pytest.approx(float(base[0]))
    assert float(late[0]) > float(base[0]) + 0.01

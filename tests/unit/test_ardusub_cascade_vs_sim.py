"""Issue 12: "the tool's own prediction of the cascade's step (the report's dialect_mapping predicted NISE) must match
what the (now faithful) simulator then measures within 5 percentage points" — in-process, without MAVLink.

For each bundled simulator profile and axis, the TRUE plant (the profile in its thrusters' force units) is mapped by
``map_design(..., actuator=, plant=)``; then the bundled simulator's own ArduSub hold (sim.ardusub_control, the one
``selfosc-sim --autopilot ardusub`` runs, on sim.physics with the profile's sensor noise and latency) makes the
verification's step as verify.py does: released at neutral in MANUAL for 3 s, ALT_HOLD engaged on the last command,
2 s of settling, then the target jumps and the response is sampled at 100 Hz over the window. The NISE measured
there must be within 5 points of the prediction, for the chosen gains and for the simulator's stock gains.
benchmarks/cascade.py makes the same comparison over MAVLink.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from selfosc_mav.design.ardusub import map_design
from selfosc_mav.design.ardusub_cascade import FirmwareSettings, simulated_nise, verification_plan
from selfosc_mav.design.ardusub_gains import DepthGains, Gains, YawGains
from selfosc_mav.design.ipd import design_ipd
from selfosc_mav.design.model_function import ModelFunction, model_function
from sim.ardusub_control import ardusub_hold
from sim.params import ParamStore, param_table
from sim.physics import Plant
from sim.profile import load_profile
from tests.support.sim_truth import true_plant

DT = 1.0 / 400.0  # the simulator's default physics rate (--rate-hz 400), the firmware's loop rate
PER_SAMPLE = 4  # 100 Hz telemetry (the bundled profiles' telemetry_rate_hz)
RELEASED_S = 3.0
SETTLE_S = 2.0  # verify.verify_step_response's settle_s
#: the companion profile bluerov2_heavy's model functions (params/vehicles/bluerov2_heavy.toml)
OMEGA0 = {"yaw": 1.0, "heave": 0.8}


def _measured(name: str, axis: str, params: dict[str, float], mf: ModelFunction, step: float, window: float) -> float:
    """The verification's NISE on the bundled simulator's ArduSub hold (module docstring)."""
    plant = Plant(load_profile(name), DT)
    yaw = axis == "yaw"
    hold = ardusub_hold("YAW" if yaw else "Z", yaw, params)

    def x_of() -> float:
        m = plant.measure()
        return m.heading_rad if yaw else -m.depth_m

    for _ in range(round(RELEASED_S / DT)):
        plant.step(0.0, 0.0)
    m = plant.measure()
    hold.engage(m.heading_rad if yaw else -m.depth_m, m.yaw_rate_rad_s if yaw else m.climb_m_s, 0.0)

    def tick() -> None:
        m = plant.measure()
        u = hold.update(m.heading_rad if yaw else -m.depth_m, m.yaw_rate_rad_s if yaw else m.climb_m_s, DT)
        plant.step(u, 0.0) if yaw else plant.step(0.0, u)

    for _ in range(round(SETTLE_S / DT)):
        tick()
    x0 = x_of()
    signed = step if yaw else -step
    hold.set_target(x0 + signed)
    t, y = [0.0], [0.0]
    while t[-1] < window:
        for _ in range(PER_SAMPLE):
            tick()
        t.append(t[-1] + PER_SAMPLE * DT)
        y.append(math.remainder(x_of() - x0, 2 * math.pi) / signed if yaw else (x_of() - x0) / signed)
    ta, ya = np.asarray(t), np.asarray(y)
    ym = np.asarray(mf.step_response(ta))
    return float(np.trapezoid((ya - ym) ** 2, ta) / np.trapezoid((1.0 - ym) ** 2, ta))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ardusub_sitl_vectored", "bluerov2_heavy"])
@pytest.mark.parametrize("axis", ["yaw", "heave"])
def test_predicted_nise_is_what_the_simulator_measures(name: str, axis: str) -> None:
    plant, actuator = true_plant(name, axis)
    mf = model_function("bessel", OMEGA0[axis])
    structure = "affine" if plant.k_lin > 0.0 and plant.k_quad > 0.0 else "nonlinear"
    design = design_ipd(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta,
                        structure=structure, model_fn=mf)  # fmt: skip
    stock_params = dict(ParamStore(table=param_table("ardusub", "4.6")).values)
    settings = FirmwareSettings.from_params(stock_params)
    mapping = map_design(axis, design, "4.6", actuator=actuator, plant=plant, settings=settings)
    stock: Gains = YawGains.from_params(stock_params) if axis == "yaw" else DepthGains.from_params(stock_params, "4.6")
    stock_predicted = float(simulated_nise(axis, [stock], plant, actuator, mf, settings=settings)[0][0])
    for gains, params, predicted in ((mapping.gains, {**stock_params, **mapping.params}, mapping.nise_predicted),
                                     (stock, stock_params, stock_predicted)):  # fmt: skip
        steps, window = verification_plan(axis, mf, [gains], settings)
        measured = _measured(name, axis, params, mf, float(steps[0]), window)
        assert predicted == pytest.approx(measured, abs=0.05), (gains, predicted, measured)

"""ω0 for the stock ArduSub dialects, chosen on the simulated firmware cascade (selfosc_mav.design.omega0
``cascade_candidates`` / ``choose_by_cascade``, tune.design_and_plan), and the vehicle's own firmware settings
(FirmwareSettings.from_params, transaction.read_firmware_settings)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.config import load_profile
from selfosc_mav.design.ardusub_cascade import FirmwareSettings
from selfosc_mav.design.omega0 import (
    CASCADE_BELOW,
    CASCADE_NISE_MARGIN,
    CASCADE_POINTS,
    Omega0Choice,
    cascade_candidates,
    choose_by_cascade,
    choose_omega0,
)
from selfosc_mav.enums import Omega0Limit, Structure
from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.results import Identification, ModelParameters
from selfosc_mav.transaction import read_firmware_settings
from selfosc_mav.tune import TuneOptions, design_and_plan
from tests.support.fake_link import FakeLink
from tests.support.sim_truth import true_plant
from tests.support.traces import TRACES, traces_dir

TRACE_PARAMS = TRACES / "params"


def _ceiling(omega0: float, stability_min: float | None = None) -> Omega0Choice:
    return Omega0Choice(omega0_rad_s=omega0, limited_by=Omega0Limit.DELAY, feasible=True, reason="ceiling reason",
                        saturation_max_rad_s=None, delay_max_rad_s=omega0, stability_min_rad_s=stability_min,
                        stability_max_rad_s=None, peak_force=(0.3, 0.2), available_force=(1.0, 0.8),
                        loop_delay_s=0.12, step=0.5236)  # fmt: skip


def test_candidates_span_the_profile_and_the_ceiling_and_one_below() -> None:
    got = cascade_candidates(_ceiling(2.43), 1.0)
    # CASCADE_POINTS log-spaced from the profile's 1.0 to the ceiling 2.43, and 0.8 of the slower in front
    assert got == pytest.approx([CASCADE_BELOW * 1.0, *np.geomspace(1.0, 2.43, CASCADE_POINTS)])
    # a profile ω0 above the ceiling is still simulated (the user declared it), the ceiling is the slower end
    assert cascade_candidates(_ceiling(0.5), 0.8) == pytest.approx([0.4, *np.geomspace(0.5, 0.8, CASCADE_POINTS)])
    # without a profile ω0 (auto): from ceiling / 2.5 up to the ceiling
    assert cascade_candidates(_ceiling(2.5), None)[1:] == pytest.approx(np.geomspace(1.0, 2.5, CASCADE_POINTS))
    # the point below is dropped where the stability condition's margin does not hold
    assert cascade_candidates(_ceiling(2.43, stability_min=0.9), 1.0)[0] == pytest.approx(1.0)
    # profile == ceiling: one point (and the one below)
    assert cascade_candidates(_ceiling(1.0), 1.0) == pytest.approx([CASCADE_BELOW, 1.0])


def test_choice_takes_the_best_or_the_fastest_within_the_margin() -> None:
    ceiling = _ceiling(2.43)
    # the recorded SITL vehicle's shape (true plant, yaw, 4.6): ω0 1 predicted best, faster ones worse
    sitl = choose_by_cascade(ceiling, [(1.0, 0.0137), (1.5, 0.048), (2.0, 0.0425), (2.43, 0.0276)], 1.0)
    assert sitl.omega0_rad_s == 1.0 and sitl.limited_by is Omega0Limit.CASCADE
    assert sitl.ceiling_rad_s == 2.43 and sitl.ceiling_reason == "ceiling reason"
    assert "the profile's" in sitl.reason and "1 -> 1.4%" in sitl.reason and "ceiling reason" in sitl.reason
    assert sitl.candidates == ((1.0, 0.0137), (1.5, 0.048), (2.0, 0.0425), (2.43, 0.0276))
    # the BlueROV2 sim's shape: the prediction falls towards the ceiling
    br = choose_by_cascade(ceiling, [(2.43, 0.0093), (1.0, 0.27), (2.0, 0.09)], 1.0)
    assert br.omega0_rad_s == 2.43 and "the limits' ceiling" in br.reason and br.feasible
    # within the margin of the best, the faster one is taken and the reason says so
    near = choose_by_cascade(ceiling, [(1.0, 0.010), (2.0, 0.010 + 0.9 * CASCADE_NISE_MARGIN)], 1.0)
    assert near.omega0_rad_s == 2.0 and "within" in near.reason and "a candidate" in near.reason
    # just outside it, the best
    far = choose_by_cascade(ceiling, [(1.0, 0.010), (2.0, 0.010 + 1.1 * CASCADE_NISE_MARGIN)], 1.0)
    assert far.omega0_rad_s == 1.0
    # a profile ω0 above the ceiling may win, but then the limits do not all hold: not "feasible"
    above = choose_by_cascade(_ceiling(0.5), [(0.5, 0.05), (0.8, 0.01)], 0.8)
    assert above.omega0_rad_s == 0.8 and not above.feasible
    # every step diverged: the ceiling, said so
    bad = choose_by_cascade(ceiling, [(1.0, math.inf), (2.43, math.inf)], None)
    assert bad.omega0_rad_s == 2.43 and "diverged" in bad.reason
    with pytest.raises(ConfigError):
        choose_by_cascade(ceiling, [], 1.0)


def test_firmware_settings_from_the_vehicle_in_either_era() -> None:
    assert "PSC_ACCZ_FF" in FirmwareSettings.parameter_names("4.6")
    assert "PSC_D_ACC_FF" in FirmwareSettings.parameter_names("4.7")
    assert not {"PSC_D_ACC_FF", "PSC_D_VEL_FLTE"} & set(FirmwareSettings.parameter_names("4.6"))
    # a vehicle with its own values: 4.7 metre units
    mine = FirmwareSettings.from_params({"PSC_D_ACC_FF": 0.0, "PILOT_ACCEL_Z": 100.0, "ATC_RATE_FF_ENAB": 0.0}, 0.02)
    assert mine.acc_z_ff == 0.0 and mine.pilot_accel_z == 1.0 and not mine.rate_ff_enabled
    assert mine.loop_delay_s == 0.02
    assert set(mine.differing()) == {"acc_z_ff", "pilot_accel_z", "rate_ff_enabled"}



@pytest.mark.skipif(traces_dir() is None, reason=f"recorded firmware traces not found at {TRACES}")
def test_the_recorded_firmware_dump_has_the_default_settings() -> None:
    # the recorded firmware's dump (cm era names): PSC_ACCZ_FF 0.75 is the default 0.075 throttle per m/s²
    dump = dict(line.split()[:2] for line in (TRACE_PARAMS / "ardusub-4.7.0-dev-2598e9d4-vectored-defaults.parm")
                .read_text().splitlines() if line.strip() and not line.startswith("#"))  # fmt: skip
    values = {name: float(dump[name]) for name in FirmwareSettings.parameter_names("4.6") if name in dump}
    assert FirmwareSettings.from_params(values).differing() == {}


def test_read_firmware_settings_reads_the_vehicle_not_the_defaults() -> None:
    link = FakeLink(params={"PSC_D_ACC_FF": 0.0, "PILOT_ACCEL_Z": 150.0, "ATC_ACCEL_Y_MAX": 110000.0})
    settings, note = read_firmware_settings(link, "ardusub-4.7", 0.03)
    assert settings.acc_z_ff == 0.0 and settings.pilot_accel_z == pytest.approx(1.5)
    assert settings.loop_delay_s == 0.03
    assert note is not None and "acc_z_ff 0 (default 0.075)" in note and "not read" in note
    # ipd: nothing to read, the defaults with the delay
    ipd, none = read_firmware_settings(link, "ipd", 0.01)
    assert ipd == FirmwareSettings(loop_delay_s=0.01) and none is None


def _identification(plant_profile: str, axis: str) -> Identification:
    plant, actuator = true_plant(plant_profile, axis)
    structure = Structure.AFFINE if plant.k_lin > 0 and plant.k_quad > 0 else Structure.NONLINEAR
    params = ModelParameters(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta)
    return Identification.model_construct(primary_experiment=0, structure=structure, identified=params,
                                          identified_df=params, actuator=actuator, decisions=[])  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(900)  # six cascade searches (five screens, one full) and one more for the fixed ω0
@pytest.mark.parametrize(("sim_profile", "delay_s", "lo", "hi"), [
    # e2e on the simulator (benchmarks/README.md, cascade.py): the SITL vehicle's yaw verified 1.46 % at the
    # profile's ω0 1 and 5.12 % at the ceiling; the BlueROV2 Heavy's 29 % at ω0 1 and 3.65 % at 2.43
    ("ardusub_sitl_vectored", 0.0, 0.99, 1.01),
    ("bluerov2_heavy", 0.02, 2.0, 2.6),
])  # fmt: skip
def test_design_and_plan_picks_the_omega0_the_cascade_follows(sim_profile: str, delay_s: float, lo: float,
                                                               hi: float) -> None:  # fmt: skip
    profile = load_profile("bluerov2_heavy")
    ident = _identification(sim_profile, "yaw")
    actuator = ident.actuator
    assert isinstance(actuator, ThrusterMap)
    options = TuneOptions(axis="yaw", out_dir=Path("."), extra_delay_s=delay_s)
    design, planned, mapping = design_and_plan("yaw", ident, profile.for_axis("yaw"), options, (), "ardusub-4.6",
                                               FirmwareSettings(loop_delay_s=delay_s))  # fmt: skip
    choice = design.ipd.omega0_choice
    assert choice is not None and choice.limited_by is Omega0Limit.CASCADE
    assert lo <= design.model_function.omega0_rad_s <= hi
    assert mapping is not None and set(planned) == set(mapping.params)
    # the chosen ω0's full search is at least as good as its screening
    screened = dict(choice.candidates)[choice.omega0_rad_s]
    assert mapping.nise_predicted <= screened + 0.005
    # ipd is untouched: the profile's ω0
    ipd, _, none = design_and_plan("yaw", ident, profile.for_axis("yaw"), options, (), "ipd")
    assert ipd.model_function.omega0_rad_s == 1.0 and ipd.ipd.omega0_choice is None and none is None
    # an explicit --omega0 is kept on ArduSub too
    fixed, _, _ = design_and_plan("yaw", ident, profile.for_axis("yaw"),
                                  TuneOptions(axis="yaw", out_dir=Path("."), omega0_rad_s=1.7), (), "ardusub-4.6")
    assert fixed.model_function.omega0_rad_s == 1.7 and fixed.ipd.omega0_choice is None


def test_ceiling_is_the_plain_automatic_choice() -> None:
    # the ceiling handed to choose_by_cascade is choose_omega0's: on the BlueROV2 sim yaw truth with its 0.12 s
    # loop delay (20 ms latency + 0.1 s thruster lag) the delay limit 0.3 / 0.12 = 2.5 rad/s holds it
    plant, actuator = true_plant("bluerov2_heavy", "yaw")
    c = choose_omega0(plant.alpha, plant.k_lin, plant.k_quad, plant.delta, Structure.NONLINEAR, "bessel",
                      math.radians(30.0), actuator=actuator, loop_delay_s=0.12)  # fmt: skip
    assert c.limited_by is Omega0Limit.DELAY and c.omega0_rad_s == pytest.approx(2.5, rel=1e-6)
    assert cascade_candidates(c, 1.0)[-1] == pytest.approx(c.omega0_rad_s)

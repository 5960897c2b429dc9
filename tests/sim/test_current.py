"""The simulator's slowly varying current (sim/profile.py CurrentProfile, sim/physics.py Plant) and its options."""

from __future__ import annotations

import math

from numpy.testing import assert_allclose

from sim.cli import build_parser
from sim.physics import Plant
from sim.profile import VehicleProfile, load_profile


def _with_current(**current: float) -> VehicleProfile:
    return VehicleProfile.model_validate({**load_profile("falcon").model_dump(), "current": current})


def test_heave_current_is_a_sinusoidal_force_on_top_of_the_bias() -> None:
    prof = _with_current(heave_amplitude_N=30.0, period_s=45.0)
    plant = Plant(prof, 1 / 400, seed=3)
    bias = prof.heave.bias_N
    # δ_z(t) = bias + A sin(2πt/T + φ): over a period its mean is the bias and its extremes bias ± A
    values = [plant.heave_bias(45.0 * i / 360) for i in range(360)]
    assert_allclose(sum(values) / len(values), bias, atol=1e-9)
    assert_allclose([max(values), min(values)], [bias + 30.0, bias - 30.0], atol=30.0 * (1 - math.cos(math.pi / 360)))
    assert plant.yaw_bias(12.3) == prof.yaw.bias_N_m  # yaw untouched


def test_no_current_keeps_the_plant_and_its_random_sequence() -> None:
    # Default off: δ is the profile's constant; a yaw-only current keeps its phase when a heave one is added
    # (the heave phase is drawn after it), so existing seeded runs are unchanged.
    plain = Plant(load_profile("falcon"), 1 / 400, seed=5)
    assert plain.heave_bias(7.0) == load_profile("falcon").heave.bias_N
    yaw_only = Plant(_with_current(yaw_amplitude_N_m=20.0, period_s=30.0), 1 / 400, seed=5)
    both = Plant(_with_current(yaw_amplitude_N_m=20.0, heave_amplitude_N=10.0, period_s=30.0), 1 / 400, seed=5)
    assert yaw_only.current_phase == both.current_phase
    assert yaw_only.yaw_bias(4.0) == both.yaw_bias(4.0)


def test_heave_current_moves_the_vehicle() -> None:
    # A constant relay command with and without a heave current: the current's force changes the depth.
    a = Plant(load_profile("falcon"), 1 / 400, seed=1)
    b = Plant(_with_current(heave_amplitude_N=40.0, period_s=20.0), 1 / 400, seed=1)
    for _ in range(4000):
        a.step(0.0, 0.1)
        b.step(0.0, 0.1)
    assert abs(a.depth_m - b.depth_m) > 1e-3


def test_cli_current_options() -> None:
    args = build_parser().parse_args(
        ["--current-amplitude", "90", "--current-heave-amplitude", "60", "--current-period", "45"]
    )
    assert (args.current_amplitude, args.current_heave_amplitude, args.current_period) == (90.0, 60.0, 45.0)
    assert build_parser().parse_args([]).current_heave_amplitude is None

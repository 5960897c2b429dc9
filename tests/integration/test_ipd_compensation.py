"""Issue 13 over real UDP: the I-PD designed from the simulator's true BlueROV2 Heavy plant (T200-like thrusters),
written with its thruster-map compensation (IPD_<AXIS>_TDZ/_TEXP/_TREV) through the gain transaction, follows the
model function on the lock-step verification step (target NISE ≤ 5 %; measured 0.48 % yaw, 0.16 % heave with
benchmarks/ipd_compensation.py, 251 % and 49 % without the compensation)."""

from __future__ import annotations

import pytest

from selfosc_mav.axes import Axis
from sim.pytest_plugin import SimFactory
from tests.support.design_verify import BLUEROV2_HEAVY, write_and_verify


@pytest.mark.parametrize(("axis", "omega0"), [(Axis.YAW, 1.0), (Axis.HEAVE, 0.8)])  # the vehicle profile's ω0
def test_compensated_design_verifies_on_the_t200_vehicle(selfosc_sim: SimFactory, axis: Axis, omega0: float) -> None:
    sim = selfosc_sim("--profile", "bluerov2_heavy", lockstep=True, speedup=20, params_file=True)
    design = BLUEROV2_HEAVY[axis].design(omega0)
    verification, notes = write_and_verify(sim.address, axis, design)
    assert verification.nise <= 0.05, (verification.nise, notes)
    assert not any("not compensated" in n for n in notes)

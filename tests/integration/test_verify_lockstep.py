"""The verification step runs in lock-step with the simulator (issue 13), so its NISE is the same from run to run:
the stepped channel is held at neutral and answered at every sample from before the mode change on (the lock-step
simulator waits for each answer), and each target goes out before the answer of its sample."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.verify import StepGuard, verify_step_response
from sim.pytest_plugin import SimFactory


def _nise(selfosc_sim: SimFactory, axis: Axis) -> float:
    sim = selfosc_sim("--profile", "falcon", "--seed", "3", lockstep=True, speedup=20)
    link = MavlinkLink.connect(f"udpout:{sim.address}", timeout_s=10.0)
    try:
        link.arm()
        link.request_rate("ATTITUDE" if axis == "yaw" else "GLOBAL_POSITION_INT", 200.0)
        step = math.radians(30.0) if axis == "yaw" else 1.0
        guard = StepGuard(channel=4 if axis == "yaw" else 3, telemetry_rate_hz=200.0)
        return verify_step_response(link, axis, model_function("bessel", 1.0), step, 15.0, 1.0, guard=guard).nise
    finally:
        link.close()
        sim.stop()


@pytest.mark.parametrize(("axis", "tolerance"), [
    # heading: the same samples bit for bit (measured spread 1.6e-15 over 3 runs; 0.038 before, at NISE 0.80)
    ("yaw", 1e-6),
    # depth: ALT_HOLD is confirmed by a heartbeat, so its entry may fall a few 5 ms frames apart (lock-step
    # fallbacks while the mode change waits); measured spread 1.9e-3 over 4 runs at NISE 1.16 (0.028 before)
    ("heave", 5e-3),
])
def test_two_runs_on_the_same_seed_give_the_same_nise(selfosc_sim: SimFactory, axis: Axis,
                                                      tolerance: float) -> None:
    first, second = _nise(selfosc_sim, axis), _nise(selfosc_sim, axis)
    assert second == pytest.approx(first, abs=tolerance)

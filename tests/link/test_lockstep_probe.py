"""MavlinkLink.lockstep_simulator against the bundled simulator: AUTOPILOT_VERSION says lock-step only when it is
(docs/contracts.md, "Lock-step"); the verification step holds its neutral override only then (verify.py)."""

from __future__ import annotations

import pytest

from selfosc_mav.link.mavlink import MavlinkLink
from sim.pytest_plugin import SimFactory


@pytest.mark.parametrize("lockstep", [True, False])
def test_the_simulator_says_whether_it_runs_in_lockstep(selfosc_sim: SimFactory, lockstep: bool) -> None:
    sim = selfosc_sim("--profile", "falcon", lockstep=lockstep, speedup=20)
    with MavlinkLink.connect(f"udpout:{sim.address}", timeout_s=10.0) as link:
        assert link.lockstep_simulator() is lockstep
        assert link.lockstep_simulator(timeout_s=0.0) is lockstep  # asked once per link, then remembered

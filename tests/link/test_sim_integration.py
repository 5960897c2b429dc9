"""MavlinkLink against the bundled simulator (sim/) over real loopback UDP. Skipped if the sim is absent."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from selfosc_mav.link.base import MODE_MANUAL, command_to_pwm
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.link.params import PARAM_ALIASES, read_param_any
from sim.pytest_plugin import SimFactory

pytestmark = [
    pytest.mark.timeout(40),
    pytest.mark.skipif(importlib.util.find_spec("sim") is None, reason="bundled simulator not available"),
]

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def sim_address(selfosc_sim: SimFactory) -> str:
    return f"udpout:{selfosc_sim('--profile', 'falcon', lockstep=True).address}"


def test_params_arm_manual_samples_and_override(sim_address: str) -> None:
    with MavlinkLink.connect(sim_address, timeout_s=10.0) as link:
        assert link.identity.mav_type == 12  # MAV_TYPE_SUBMARINE
        params = link.read_all_params(timeout_s=20.0)
        assert params
        name, gcs = read_param_any(link, PARAM_ALIASES["gcs_sysid"])
        assert gcs == link.source_system, name
        link.set_mode(MODE_MANUAL)
        link.arm()
        assert link.status().armed
        link.request_rate("ATTITUDE", 50.0)
        assert link.measure_rate("ATTITUDE", 1.0) == pytest.approx(50.0, rel=0.2)
        link.flush_samples("yaw")
        first = link.next_sample("yaw", timeout_s=5.0)
        with OverrideSession(link, [4]) as session:
            sample = first
            for _ in range(100):  # lock-step: one answer per sample, yaw right at u = 0.3
                session.answer(sample, {4: command_to_pwm(0.3)})
                sample = link.next_sample("yaw", timeout_s=5.0)
        assert sample.time_s > first.time_s
        assert sample.rate > 0.0  # turned right (heading increasing)
        assert link.held_overrides == {}
        link.disarm()

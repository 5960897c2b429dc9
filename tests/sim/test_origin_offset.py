"""``selfosc-sim --autopilot ardusub`` keeps ArduSub's two depth frames apart, and the companion's verification
step converts its depth target into the controller's frame.

Firmware reference (../shared/ardusub-sitl-traces/README.md, "Depth measurements" and "The steady offset is real
in relative_alt but not in the controller"): ALT_HOLD takes SET_POSITION_TARGET_GLOBAL_INT.alt relative to the EKF
origin (ArduSub GCS_Mavlink.cpp: ``pos_control.set_pos_desired_U_cm(packet.alt*100)``), relative_alt is relative
to home, relative_alt + LOCAL_POSITION_NED.z = −0.049 m on that boot, and a relative_alt target settled 0.049 m
deeper. The simulator's ardusub default is 0.05 m (sim.endpoint.options.ORIGIN_OFFSET_M).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.base import MODE_ALT_HOLD, Sample
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.verify import StepGuard, verify_step_response
from sim.pytest_plugin import SimFactory

PROFILE = "bluerov2_heavy"
OFFSET_M = 0.05  # sim.endpoint.options.ORIGIN_OFFSET_M["ardusub"]


def _connect(selfosc_sim: SimFactory, *extra: str) -> MavlinkLink:
    sim = selfosc_sim("--profile", PROFILE, *extra, lockstep=True, speedup=20)
    link = MavlinkLink.connect(f"udpout:{sim.address}", timeout_s=10.0)
    link.write_param("FS_GCS_ENABLE", 0)
    link.request_rate("GLOBAL_POSITION_INT", 50.0)
    return link


def _settled_depth(link: MavlinkLink, hold_s: float = 8.0) -> float:
    """Mean depth [m] over the last second of ``hold_s`` of vehicle time from now."""
    link.flush_samples("heave")  # type: ignore[arg-type]
    first: Sample = link.next_sample("heave", 3.0)  # type: ignore[arg-type]
    tail: list[float] = []
    while True:
        s = link.next_sample("heave", 3.0)  # type: ignore[arg-type]
        if s.time_s - first.time_s >= hold_s - 1.0:
            tail.append(-s.value)
        if s.time_s - first.time_s >= hold_s:
            return float(np.mean(tail))


@pytest.fixture
def ardusub(selfosc_sim: SimFactory) -> Iterator[MavlinkLink]:
    link = _connect(selfosc_sim, "--autopilot", "ardusub")
    try:
        link.arm()
        link.set_mode(MODE_ALT_HOLD)
        yield link
    finally:
        link.close()


def test_a_home_relative_target_settles_off_by_the_origin_offset(ardusub: MavlinkLink) -> None:
    """The companion's old behaviour (relative_alt sent as alt): the vehicle holds it in the origin frame."""
    link = ardusub
    for _ in range(3):
        link.set_depth_target(3.0)
    depth = _settled_depth(link, 30.0)
    # 0.05 m deeper than asked, as the firmware's 1.049 m for a 1 m step (traces README)
    assert depth == pytest.approx(3.0 + OFFSET_M, abs=0.01), depth


def test_the_verification_step_ends_on_its_target_in_relative_alt(ardusub: MavlinkLink) -> None:
    link = ardusub
    for _ in range(3):
        link.set_depth_target(3.0)
    _settled_depth(link, 30.0)
    notes: list[str] = []
    step = 0.5
    result = verify_step_response(link, "heave", model_function("bessel", 1.0), step, 15.0,  # type: ignore[arg-type]
                                  threshold=1.0, guard=StepGuard(channel=3), notes=notes)
    offset = link.commands.depth_offset_m()
    assert offset == pytest.approx(-OFFSET_M, abs=0.002)  # relative_alt + z = −offset, the firmware's sign
    assert any("EKF origin" in n for n in notes), notes
    t, y = np.asarray(result.time_s), np.asarray(result.response)
    final = float(np.mean(y[t >= t[-1] - 1.0])) * step
    assert final == pytest.approx(step, abs=0.01), final  # within 1 cm of the target (was 5 cm off)


def test_without_local_position_ned_the_target_is_sent_as_before(selfosc_sim: SimFactory) -> None:
    """The native I-PD mode sends no LOCAL_POSITION_NED: no offset, the target stays home-relative."""
    link = _connect(selfosc_sim)
    try:
        assert link.commands.request_depth_frame(10.0) is False
        time.sleep(0.5)
        assert link.commands.depth_offset_m() is None
    finally:
        link.close()


def test_origin_offset_option_sets_local_position_ned(selfosc_sim: SimFactory) -> None:
    link = _connect(selfosc_sim, "--autopilot", "ardusub", "--origin-offset-m", "0.12")
    try:
        assert link.commands.request_depth_frame(10.0) is True
        deadline = time.monotonic() + 10.0
        while (offset := link.commands.depth_offset_m()) is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert offset == pytest.approx(-0.12, abs=0.002)
    finally:
        link.close()

"""HEARTBEAT, modes, arming, commands and the GCS failsafe (reference §1, §2) against a running sim."""

from __future__ import annotations

from collections.abc import Callable

from sim.testing import SimProcess
from tests.sim.conftest import Gcs

ARM = 400
DO_SET_MODE = 176


def test_heartbeat_as_ardusub(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    hb = gcs.recv("HEARTBEAT", 3)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (12, 3, 81, 19, 3)
    assert gcs.conn.target_system == 1 or hb.get_srcSystem() == 1


def test_arm_disarm_with_acks(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    assert gcs.command(ARM, 1).result == 0
    hb = gcs.recv("HEARTBEAT", 3, lambda m: m.base_mode & 128)
    assert hb.base_mode == 209 and hb.system_status == 4
    assert gcs.command(ARM, 1).result == 0  # already armed: accepted
    assert gcs.command(ARM, 2).result == 3  # UNSUPPORTED
    assert gcs.command(ARM, 0).result == 0
    assert gcs.recv("HEARTBEAT", 3, lambda m: not m.base_mode & 128).base_mode == 81


def test_modes_with_acks_and_refusals(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    ack = gcs.command(DO_SET_MODE, 1, 2)  # ALT_HOLD
    assert ack.result == 0
    assert gcs.recv("HEARTBEAT", 2, lambda m: m.custom_mode == 2) is not None
    gcs.mav.set_mode_send(1, 1, 0)  # STABILIZE via SET_MODE: ACK's command field is the message id 11
    ack = gcs.recv("COMMAND_ACK", 3, lambda m: m.command == 11)
    assert ack.result == 0
    assert gcs.recv("HEARTBEAT", 2, lambda m: m.custom_mode == 0) is not None
    for guided_like in (3, 4, 7, 16):
        ack = gcs.command(DO_SET_MODE, 1, guided_like)
        assert ack.result == 4, guided_like
    gcs.mav.command_long_send(1, 1, DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    text = gcs.recv("STATUSTEXT", 2, lambda m: "requires position" in m.text)
    assert text is not None and "GUIDED" in text.text
    assert gcs.recv("COMMAND_ACK", 2, lambda m: m.command == DO_SET_MODE).result == 4
    assert gcs.command(DO_SET_MODE, 1, 42).result == 4  # no such mode
    assert gcs.command(DO_SET_MODE, 0, 19).result == 3  # custom-mode flag missing
    gcs.mav.set_mode_send(1, 0, 19)
    assert gcs.recv("COMMAND_ACK", 3, lambda m: m.command == 11).result == 3
    assert gcs.recv("HEARTBEAT", 2).custom_mode == 0  # still STABILIZE
    assert gcs.command(31010).result == 3  # unknown command: UNSUPPORTED


def test_mode_change_sends_extra_heartbeat(start_sim: Callable[..., SimProcess],
                                           gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim()
    gcs = gcs_factory(sim.address)
    gcs.recv("HEARTBEAT", 3)
    gcs.drain()
    gcs.mav.command_long_send(1, 1, DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
    # the extra heartbeat comes with the change, well before the next 1 Hz one could be guaranteed
    hb = gcs.recv("HEARTBEAT", 0.3, lambda m: m.custom_mode == 2)
    assert hb is not None


def test_autopilot_version_and_request_message(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    assert gcs.command(520, 1).result == 0
    av = gcs.recv("AUTOPILOT_VERSION", 2)
    assert av is not None and av.capabilities & 8192 and av.flight_sw_version >> 24 == 4
    assert gcs.command(512, 148).result == 0
    assert gcs.recv("AUTOPILOT_VERSION", 2) is not None
    assert gcs.command(512, 2).result == 0
    assert gcs.recv("SYSTEM_TIME", 2) is not None
    assert gcs.command(512, 9999).result == 4


def test_gcs_failsafe_disarms_and_clears(start_sim: Callable[..., SimProcess],
                                         gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim()
    gcs = gcs_factory(sim.address)
    assert gcs.set_param("FS_GCS_TIMEOUT", 0.5).param_value == 0.5
    assert gcs.command(ARM, 1).result == 0
    # go silent: no heartbeat for > 0.5 s (vehicle and wall time)
    deadline_msgs = []
    import time

    end = time.monotonic() + 4.0
    while time.monotonic() < end:
        m = gcs.conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.1)
        if m is not None:
            deadline_msgs.append(m)
            if m.get_type() == "HEARTBEAT" and m.system_status == 5:
                break
    texts = [m.text for m in deadline_msgs if m.get_type() == "STATUSTEXT"]
    assert any("heartbeat lost" in t for t in texts), texts
    assert any(m.get_type() == "HEARTBEAT" and m.system_status == 5 for m in deadline_msgs)
    assert any(m.get_type() == "HEARTBEAT" and not m.base_mode & 128 for m in deadline_msgs)  # disarmed
    # the GCS is back (recv pumps heartbeats): the failsafe clears
    assert gcs.recv("STATUSTEXT", 3, lambda m: "GCS Failsafe Cleared" in m.text) is not None

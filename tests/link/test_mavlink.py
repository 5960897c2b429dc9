"""MavlinkLink against a scripted vehicle peer over loopback UDP (ports bound at 0, every test bounded)."""

from __future__ import annotations

import itertools
import math
import signal
import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from selfosc_mav.errors import (
    CommandRejectedError,
    LinkError,
    LinkTimeoutError,
    ParameterError,
    ParameterMissingError,
    ParameterTimeoutError,
)
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_GUIDED, MODE_MANUAL, VehicleLink
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.override import OverrideSession, Terminated
from selfosc_mav.link.params import PARAM_ALIASES, read_param_any
from tests.support.peers import ScriptedVehicle, default_params

pytestmark = pytest.mark.timeout(20)


@pytest.fixture
def peer() -> Iterator[ScriptedVehicle]:
    p = ScriptedVehicle(params=default_params())
    yield p
    p.close()


@pytest.fixture
def link(peer: ScriptedVehicle) -> Iterator[MavlinkLink]:
    lk = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1)
    yield lk
    lk.close()


def overrides_on(peer: ScriptedVehicle, ch: int) -> list[int]:
    """Values the peer received on channel ``ch`` (1-8), skipping "ignore" (65535)."""
    vals = [getattr(m, f"chan{ch}_raw") for m in peer.of_type("RC_CHANNELS_OVERRIDE")]
    return [v for v in vals if v != 65535]


def before_release(vals: list[int]) -> list[int]:
    """``vals`` without its release tail, after checking the tail: neutral at least once, then only 0s
    (the confirmed release re-sends neutral until the RC_CHANNELS echo shows it, then sends 0 three times)."""
    i = len(vals)
    while i > 0 and vals[i - 1] == 0:
        i -= 1
    zeros = len(vals) - i
    j = i
    while j > 0 and vals[j - 1] == 1500:
        j -= 1
    assert zeros == 3 and i - j >= 1, vals
    return vals[:j]


# ---------------------------------------------------------------- connecting
def test_connect_waits_for_heartbeat_and_reports_identity(link: MavlinkLink) -> None:
    assert isinstance(link, VehicleLink)
    ident = link.identity
    assert (ident.system_id, ident.component_id) == (1, 1)
    assert ident.mav_type == mav2.MAV_TYPE_SUBMARINE
    st = link.status()
    assert st.custom_mode == MODE_MANUAL and not st.armed
    assert 0 <= st.heartbeat_age_s < 1.0


def test_connect_timeout_names_connection_and_timeout() -> None:
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    port = silent.getsockname()[1]
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkTimeoutError) as err:
            MavlinkLink.connect(f"udpout:127.0.0.1:{port}", timeout_s=0.5)
        assert time.monotonic() - t0 < 2.0
        assert f"udpout:127.0.0.1:{port}" in str(err.value)
        assert "0.5 s" in str(err.value)
    finally:
        silent.close()


def test_vehicle_selection_with_two_peers() -> None:
    link = MavlinkLink("udpin:127.0.0.1:0")
    addr = link.local_address
    assert addr is not None
    a = ScriptedVehicle(system_id=1, connect_to_port=addr[1], mode=0)
    b = ScriptedVehicle(system_id=2, connect_to_port=addr[1], mode=MODE_ALT_HOLD)
    try:
        with pytest.raises(LinkError) as err:
            link.wait_vehicle(timeout_s=3.0, discovery_s=1.0)
        assert "system 1" in str(err.value) and "system 2" in str(err.value)
        ident = link.wait_vehicle(timeout_s=3.0, system_id=2)
        assert ident.system_id == 2
        assert link.status().custom_mode == MODE_ALT_HOLD
        link.set_mode(MODE_MANUAL, timeout_s=3.0)
        assert b.mode == MODE_MANUAL and a.mode == 0  # only system 2 changed
        assert b.of_type("COMMAND_LONG")
        assert all(m.target_system == 2 for m in a.of_type("COMMAND_LONG") + b.of_type("COMMAND_LONG"))
    finally:
        link.close()
        a.close()
        b.close()


def test_gcs_heartbeat_at_1hz(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    time.sleep(2.6)
    hbs = peer.timed("HEARTBEAT")
    assert all(r.msg.get_srcSystem() == 255 and r.msg.get_srcComponent() == 191 for r in hbs)
    assert all(r.msg.type == mav2.MAV_TYPE_GCS for r in hbs)
    gaps = [b.t - a.t for a, b in itertools.pairwise(hbs)]
    assert len(hbs) >= 3
    assert all(0.8 < g < 1.2 for g in gaps), gaps
    assert hbs[0].msg.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame


def test_status_raises_when_heartbeat_lost(peer: ScriptedVehicle) -> None:
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1, heartbeat_timeout_s=0.5)
    try:
        link.status()
        peer.send_heartbeats = False
        time.sleep(0.8)
        with pytest.raises(LinkTimeoutError, match="HEARTBEAT lost"):
            link.status()
    finally:
        link.close()


# ---------------------------------------------------------------- samples
def test_sample_queue_order_timestamps_and_conversions(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    assert link.flush_samples("yaw") == 0
    assert link.flush_samples("heave") == 0
    for k in range(50):
        peer.attitude(2000 + 20 * k, 3.5 if k == 10 else 0.01 * k, 0.1)
        if k == 20:
            peer.attitude(2000 + 20 * k, 9.9, 9.9)  # duplicate timestamp: skipped
        peer.global_position(2000 + 20 * k, -2500 - k, 30)
    got = [link.next_sample("yaw", timeout_s=2.0) for _ in range(50)]
    assert [s.time_s for s in got] == pytest.approx([2.0 + 0.02 * k for k in range(50)])
    assert got[10].value == pytest.approx(3.5 - 2 * math.pi)
    assert got[21].value == pytest.approx(0.21)
    assert all(s.rate == pytest.approx(0.1) for s in got)
    heave = [link.next_sample("heave", timeout_s=2.0) for _ in range(50)]
    assert heave[0].value == pytest.approx(-2.5) and heave[0].rate == pytest.approx(-0.3)
    assert heave[49].value == pytest.approx(-2.549)
    with pytest.raises(LinkTimeoutError, match="ATTITUDE"):
        link.next_sample("yaw", timeout_s=0.2)


def test_flush_drops_backlog(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    link.flush_samples("yaw")
    for k in range(5):
        peer.attitude(1000 + 10 * k, 0.0, 0.0)
    time.sleep(0.3)
    assert link.flush_samples("yaw") == 5
    peer.attitude(2000, 0.5, 0.0)
    assert link.next_sample("yaw", timeout_s=2.0).time_s == pytest.approx(2.0)


# ---------------------------------------------------------------- modes, arming, rates
def test_set_mode_confirmed_and_refused(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    link.set_mode(MODE_ALT_HOLD, timeout_s=3.0)
    assert link.status().custom_mode == MODE_ALT_HOLD
    peer.refused_modes = {MODE_GUIDED}
    with pytest.raises(CommandRejectedError, match="MAV_RESULT_FAILED"):
        link.set_mode(MODE_GUIDED, timeout_s=3.0)


def test_set_mode_falls_back_to_set_mode_message(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.answer_do_set_mode = False
    link.set_mode(MODE_ALT_HOLD, timeout_s=4.0)
    assert peer.of_type("SET_MODE")
    assert link.status().custom_mode == MODE_ALT_HOLD


def test_set_mode_timeout_when_nothing_answers(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.answer_do_set_mode = False
    peer.answer_set_mode = False
    with pytest.raises(LinkTimeoutError, match="not confirmed"):
        link.set_mode(MODE_ALT_HOLD, timeout_s=1.5)


def test_arm_disarm_confirmed_and_refused(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    link.arm(timeout_s=3.0)
    assert link.status().armed
    link.disarm(timeout_s=3.0)
    assert not link.status().armed
    peer.arm_refusal = "PreArm: test says no"
    with pytest.raises(CommandRejectedError) as err:
        link.arm(timeout_s=3.0)
    assert "MAV_RESULT_FAILED" in str(err.value) and "PreArm: test says no" in str(err.value)


def test_request_rate_accepted(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    link.request_rate("ATTITUDE", 50.0)
    cmd = peer.wait_for("COMMAND_LONG")[-1]
    assert cmd.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmd.param1 == mav2.MAVLINK_MSG_ID_ATTITUDE and cmd.param2 == pytest.approx(20000)
    assert not peer.of_type("REQUEST_DATA_STREAM")


@pytest.mark.parametrize("result", [None, mav2.MAV_RESULT_DENIED])
def test_request_rate_falls_back_to_data_stream(peer: ScriptedVehicle, link: MavlinkLink, result: int | None) -> None:
    peer.interval_result = result
    link.request_rate("GLOBAL_POSITION_INT", 25.0, timeout_s=0.3)
    req = peer.wait_for("REQUEST_DATA_STREAM")[-1]
    assert req.req_stream_id == mav2.MAV_DATA_STREAM_POSITION
    assert req.req_message_rate == 25 and req.start_stop == 1
    peer.interval_result = mav2.MAV_RESULT_DENIED
    with pytest.raises(CommandRejectedError, match="no REQUEST_DATA_STREAM"):
        link.request_rate("NAMED_VALUE_FLOAT", 5.0, timeout_s=0.3)


def _measure_while_streaming(peer: ScriptedVehicle, link: MavlinkLink, every_ms: int, loss: float = 0.0) -> float:
    """``link.measure_rate("ATTITUDE", 1 s)`` while the peer stamps ATTITUDE every ``every_ms`` of vehicle time
    with its clock at 2x wall time, losing a seeded share ``loss`` of them."""
    import random
    import threading

    rng = random.Random(7)
    stop = threading.Event()

    def stream() -> None:
        t_ms = 0
        while not stop.is_set():
            if rng.random() >= loss:
                peer.attitude(t_ms, 0.0, 0.0)
            t_ms += every_ms
            time.sleep(every_ms / 1000.0 / 2.0)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        return link.measure_rate("ATTITUDE", 1.0)
    finally:
        stop.set()
        th.join()


def test_measure_rate_uses_vehicle_time(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    # 100 Hz of wall time, vehicle clock running 2x: 50 Hz of vehicle time
    assert _measure_while_streaming(peer, link, every_ms=20) == pytest.approx(50.0, rel=0.02)
    assert link.measure_rate("VFR_HUD", 0.2, wall_timeout_s=0.3) == 0.0


@pytest.mark.parametrize(("every_ms", "loss", "expected_hz"), [(20, 0.2, 50.0), (40, 0.0, 25.0)],
                         ids=["50Hz-20%-lost", "halved-by-a-router"])
def test_measure_rate_is_the_send_rate_not_the_arrival_rate(peer: ScriptedVehicle, link: MavlinkLink,
                                                              every_ms: int, loss: float, expected_hz: float) -> None:
    # 20 % random loss leaves the median spacing at one send interval (50 Hz still reads 50 Hz, not 40); a stream
    # really slowed to 25 Hz (MAVProxy resetting stream rates, issue 12) reads 25 Hz
    assert _measure_while_streaming(peer, link, every_ms, loss) == pytest.approx(expected_hz, rel=0.02)


# ---------------------------------------------------------------- parameters
def test_read_param_and_missing(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    assert link.read_param("TEST_P05") == pytest.approx(0.5)
    with pytest.raises(ParameterMissingError, match=r"NO_SUCH.*DOES_NOT_EXIST"):
        link.read_param("NO_SUCH", timeout_s=1.0)
    peer.param_error_for_unknown = False  # ArduSub <= 4.6: silence, which proves nothing
    t0 = time.monotonic()
    with pytest.raises(ParameterTimeoutError, match="no answer") as err:
        link.read_param("NO_SUCH", timeout_s=0.5, resend_s=0.2)
    assert "has no parameter" not in str(err.value)
    assert time.monotonic() - t0 < 1.5
    asked = [m for m in peer.of_type("PARAM_REQUEST_READ") if str(m.param_id) == "NO_SUCH"]
    assert len(asked) >= 1 + 3  # the PARAM_ERROR read, then re-sent every 0.2 s within 0.5 s


def test_read_param_any_picks_the_name_that_exists(link: MavlinkLink) -> None:
    assert read_param_any(link, PARAM_ALIASES["gcs_sysid"], timeout_s=1.0) == ("SYSID_MYGCS", 255.0)
    with pytest.raises(ParameterError, match="none of the parameters"):
        read_param_any(link, ("NOPE_A", "NOPE_B"), timeout_s=0.5)


def test_read_all_params_rerequests_dropped_indices(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.drop_list_indices = {3, 17, 31}
    params = link.read_all_params(timeout_s=10.0, idle_s=0.2)
    assert len(params) == len(peer.params)
    assert params["TEST_P03"] == pytest.approx(0.3) and params["TEST_P17"] == pytest.approx(1.7)
    by_index = sorted(m.param_index for m in peer.of_type("PARAM_REQUEST_READ"))
    assert by_index == [3, 17, 31]


def test_read_all_params_bounded_when_an_index_never_comes(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.never_send_indices = {7}
    t0 = time.monotonic()
    with pytest.raises(ParameterTimeoutError, match=r"1 of 33 never arrived \(indices 7\)"):
        link.read_all_params(timeout_s=10.0, idle_s=0.2, attempts_per_index=3)
    assert time.monotonic() - t0 < 3.0
    assert [m.param_index for m in peer.of_type("PARAM_REQUEST_READ")] == [7, 7, 7]


def test_write_param_verified(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    stored = link.write_param("ATC_RAT_YAW_P", 0.123)
    assert stored == pytest.approx(0.123, rel=1e-6)
    assert peer.params["ATC_RAT_YAW_P"].value == stored
    link.read_all_params(timeout_s=10.0, idle_s=0.2)  # learn types
    assert link.write_param("FS_GCS_ENABLE", 0) == 0.0
    with pytest.raises(ParameterError, match="integer parameter"):
        link.write_param("FS_GCS_ENABLE", 1.5)


def test_write_param_mismatch_raises_after_retries(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.echo_override["ATC_RAT_YAW_P"] = 0.5
    with pytest.raises(ParameterError) as err:
        link.write_param("ATC_RAT_YAW_P", 0.9, retries=2, timeout_s=1.0)
    msg = str(err.value)
    assert "ATC_RAT_YAW_P" in msg and "sent 0.9" in msg and "stored 0.5" in msg and "3 attempt" in msg
    assert len(peer.of_type("PARAM_SET")) == 3


def test_write_param_no_echo_raises_after_retries(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    peer.no_echo.add("ATC_RAT_YAW_P")
    t0 = time.monotonic()
    with pytest.raises(ParameterTimeoutError, match=r"no echo.*may or may not have been applied"):
        link.write_param("ATC_RAT_YAW_P", 0.2, retries=2, timeout_s=0.2)
    assert time.monotonic() - t0 < 1.5
    assert len(peer.of_type("PARAM_SET")) == 3


# ---------------------------------------------------------------- RC override
def test_override_keepalive_and_release_on_close(peer: ScriptedVehicle) -> None:
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1)
    link.send_override({4: 1600})
    time.sleep(1.3)
    vals = overrides_on(peer, 4)
    assert vals[:3] == [1600, 1600, 1600], vals  # sent + keep-alives at ~0.5 s and ~1.0 s
    first = peer.of_type("RC_CHANNELS_OVERRIDE")[0]
    assert first.chan3_raw == 65535 and first.chan9_raw == 0  # others ignored
    assert first.target_system == 1
    link.close()
    time.sleep(0.2)
    assert before_release(overrides_on(peer, 4))[-1] == 1600
    assert peer.rc[4] == 1500


def test_override_released_on_exception(peer: ScriptedVehicle, link: MavlinkLink) -> None:
    with pytest.raises(RuntimeError), OverrideSession(link, [4]) as s:
        s.send({4: 1700})
        raise RuntimeError("boom")
    time.sleep(0.2)
    assert before_release(overrides_on(peer, 4)) == [1700]
    assert s.release_confirmed is True
    assert link.held_overrides == {}


def test_override_released_on_keyboard_interrupt_and_sigterm_in_process(
    peer: ScriptedVehicle, link: MavlinkLink
) -> None:
    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), OverrideSession(link, [3]) as s:
        s.send({3: 1300})
        raise KeyboardInterrupt
    with pytest.raises(Terminated), OverrideSession(link, [4]) as s:
        s.send({4: 1800})
        signal.raise_signal(signal.SIGTERM)
        time.sleep(1.0)  # not reached
    assert signal.getsignal(signal.SIGTERM) is previous
    time.sleep(0.2)
    assert before_release(overrides_on(peer, 3)) == [1300]
    assert before_release(overrides_on(peer, 4)) == [1800]


def test_lockstep_every_sample_answered_once() -> None:
    frames = 200
    peer = ScriptedVehicle()
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1)
    try:
        link.flush_samples("yaw")
        t0 = time.monotonic()
        peer.start_lockstep(frames)
        with OverrideSession(link, [4]) as s:
            for k in range(frames):
                sample = link.next_sample("yaw", timeout_s=2.0)
                assert s.answer(sample, {4: 1500 + (k % 2) * 100})
                assert not s.answer(sample, {4: 1900})  # a second answer for the same sample is refused
        assert peer.lockstep_done.wait(3.0)
        elapsed = time.monotonic() - t0
        assert peer.lockstep_fallbacks == 0
        time.sleep(0.1)
        vals = overrides_on(peer, 4)
        assert len(before_release(vals)) == frames
        assert elapsed < 5.0
    finally:
        link.close()
        peer.close()


def test_sigint_during_release_is_deferred_until_the_release_is_done() -> None:
    """Ctrl-C while the release waits for its echo: the release still ends with its 0s, then
    KeyboardInterrupt is raised (the peer sends no RC_CHANNELS, so the wait runs to its 1 s deadline)."""
    import os
    import threading

    peer = ScriptedVehicle(rc_echo=False)
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1, release_timeout_s=1.0)
    try:
        session = OverrideSession(link, [4])
        timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt), session:
            session.send({4: 1700})
            timer.start()
        elapsed = time.monotonic() - t0
        assert 1.0 <= elapsed < 2.5
        assert session.release_confirmed is False
        time.sleep(0.2)
        vals = overrides_on(peer, 4)
        assert vals[0] == 1700 and vals[-3:] == [0, 0, 0] and vals.count(1500) >= 10  # neutral every 50 ms
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        link.close()
        peer.close()

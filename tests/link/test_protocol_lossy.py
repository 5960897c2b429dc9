"""Issue 10 item 4 over real UDP: every protocol step retries within a deadline, and "no answer" is never
"no such parameter". A ScriptedVehicle behind the lossy proxy (20 % loss each way, 150 ± 30 ms, some
duplicates) unless said otherwise; several seeds run at once in threads to keep the test short.
"""

from __future__ import annotations

import importlib.util
import itertools
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from selfosc_mav.errors import LinkError, ParameterError, ParameterMissingError, ParameterTimeoutError
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_MANUAL, MODE_STABILIZE
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.params import param_presence, read_param_any
from sim.pytest_plugin import SimFactory
from tests.support.lossy_proxy import LossyProxy
from tests.support.peers import PeerParam, ScriptedVehicle, default_params

pytestmark = pytest.mark.timeout(90)

LOSSY = {"loss": 0.2, "latency_s": 0.15, "jitter_s": 0.03, "duplicate": 0.05}


@contextmanager
def lossy_vehicle(seed: int, **peer_options: object) -> Iterator[tuple[MavlinkLink, ScriptedVehicle]]:
    peer = ScriptedVehicle(params=default_params(), **peer_options)  # type: ignore[arg-type]
    try:
        with LossyProxy(f"127.0.0.1:{peer.port}", seed=seed, **LOSSY) as proxy:  # type: ignore[arg-type]
            link = MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=15.0, system_id=1)
            try:
                yield link, peer
            finally:
                link.close()
    finally:
        peer.close()


def in_threads(seeds: range, body: Callable[[int], None]) -> None:
    """Run ``body(seed)`` for every seed at once; re-raise the first failure with its seed."""
    errors: dict[int, BaseException] = {}

    def run(seed: int) -> None:
        try:
            body(seed)
        except BaseException as exc:
            errors[seed] = exc

    threads = [threading.Thread(target=run, args=(s,), daemon=True) for s in seeds]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=80)
    assert not [t for t in threads if t.is_alive()], "a seed did not finish"
    if errors:
        seed, exc = sorted(errors.items())[0]
        raise AssertionError(f"seed {seed} of {sorted(errors)} failed: {exc!r}") from exc


def test_param_read_write_under_loss() -> None:
    """12 parameters read right, 3 writes verified and stored, at 20 % loss + 150 ± 30 ms (2 seeds)."""

    def body(seed: int) -> None:
        with lossy_vehicle(seed) as (link, peer):
            for i in range(0, 30, 3):  # reference: default_params() holds TEST_Pii = 0.1·i
                assert link.read_param(f"TEST_P{i:02d}") == pytest.approx(0.1 * i, rel=1e-6)
            assert link.read_param("SYSID_MYGCS") == 255.0 and link.read_param("FS_GCS_ENABLE") == 2.0
            for i, value in enumerate([0.5, -3.0, 1e-3]):
                stored = link.write_param(f"TEST_P{i:02d}", value)
                assert stored == pytest.approx(value, rel=1e-6)
                assert peer.params[f"TEST_P{i:02d}"].value == pytest.approx(value, rel=1e-6)

    in_threads(range(2), body)


def test_silent_name_times_out_and_param_error_name_is_missing_under_loss() -> None:
    def body(seed: int) -> None:
        with lossy_vehicle(seed) as (link, peer):
            with pytest.raises(ParameterMissingError):  # ArduPilot 4.7: PARAM_ERROR DOES_NOT_EXIST
                link.read_param("NOPE_47", timeout_s=5.0)
            peer.param_error_for_unknown = False  # ArduSub <= 4.6: silence
            t0 = time.monotonic()
            with pytest.raises(ParameterTimeoutError) as err:
                link.read_param("NOPE_46", timeout_s=2.0)
            assert time.monotonic() - t0 < 3.0
            assert not isinstance(err.value, ParameterMissingError)
            assert "may still have it" in str(err.value)

    in_threads(range(3), body)


def test_write_without_echo_is_a_timeout_and_a_wrong_echo_an_error() -> None:
    def body(seed: int) -> None:
        with lossy_vehicle(seed, param_error_for_unknown_set=True) as (link, peer):
            peer.no_echo.add("TEST_P01")
            with pytest.raises(ParameterTimeoutError, match="may or may not have been applied"):
                link.write_param("TEST_P01", 0.7, retries=3, timeout_s=0.5)
            peer.echo_override["TEST_P02"] = 0.5  # the vehicle clamps
            with pytest.raises(ParameterError, match=r"stored 0\.5") as err:
                link.write_param("TEST_P02", 0.9, retries=3)
            assert not isinstance(err.value, ParameterTimeoutError)
            with pytest.raises(ParameterMissingError, match="DOES_NOT_EXIST"):
                link.write_param("NOPE_SET", 1.0)

    in_threads(range(2), body)


def test_a_ground_station_read_of_the_same_name_does_not_confuse_write_verification() -> None:
    """Before our PARAM_SET is echoed, a PARAM_VALUE with the old value arrives (another GCS read it): the
    write re-sends and verifies on the real echo instead of reporting "vehicle stored <old value>"."""
    peer = ScriptedVehicle(params=default_params())
    original = peer._handle

    def handle(msg: object) -> None:
        if getattr(msg, "get_type", lambda: "")() == "PARAM_SET" and not handle.done:  # type: ignore[attr-defined]
            handle.done = True  # type: ignore[attr-defined]
            old = peer.params["TEST_P03"]
            peer.send("param_value_send", b"TEST_P03", old.value, old.ptype, len(peer.params), 3)
            return  # and this first PARAM_SET is lost
        original(msg)

    handle.done = False  # type: ignore[attr-defined]
    peer._handle = handle  # type: ignore[method-assign]
    try:
        with MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1) as link:
            assert link.write_param("TEST_P03", 2.5, timeout_s=1.0) == 2.5
            assert len(peer.of_type("PARAM_SET")) == 2
    finally:
        peer.close()


def test_param_presence_right_in_10_seeds() -> None:
    """Present, PARAM_ERROR-missing (4.7) and silent-missing (4.6: only the complete list can tell) names."""

    def body(seed: int) -> None:
        with lossy_vehicle(seed, param_error_for_unknown=seed % 2 == 1) as (link, _):
            got = param_presence(link, ["TEST_P05", "ATC_RAT_YAW_P", "IPD_YAW_KP", "PSC_D_POS_P"], timeout_s=20.0)
            assert got == {"TEST_P05": True, "ATC_RAT_YAW_P": True, "IPD_YAW_KP": False, "PSC_D_POS_P": False}

    in_threads(range(10), body)


def test_param_presence_raises_a_timeout_when_it_cannot_decide() -> None:
    peer = ScriptedVehicle(params=default_params(), param_error_for_unknown=False, never_send_indices={4})
    try:
        with MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1) as link:
            with pytest.raises(ParameterTimeoutError, match="NOPE") as err:
                param_presence(link, ["TEST_P01", "NOPE"], timeout_s=3.0)
            assert "incomplete" in str(err.value)
            # read_param_any: the newer alias is silent, the list incomplete: undecided, not "the older one"
            with pytest.raises(ParameterTimeoutError):
                read_param_any(link, ["NOPE", "SYSID_MYGCS"], timeout_s=3.0)
            peer.never_send_indices = set()
            assert read_param_any(link, ["NOPE", "SYSID_MYGCS"], timeout_s=10.0) == ("SYSID_MYGCS", 255.0)
    finally:
        peer.close()


def test_commands_under_loss_with_duplicates_and_late_acks() -> None:
    """set_mode / arm / disarm / request_rate at 20 % loss + 150 ± 30 ms with 5 % duplicates (4 seeds)."""

    def body(seed: int) -> None:
        with lossy_vehicle(seed) as (link, peer):
            for mode in (MODE_ALT_HOLD, MODE_STABILIZE, MODE_MANUAL):
                link.set_mode(mode)
                assert peer.mode == mode and link.status().custom_mode == mode
            link.arm()
            assert peer.armed and link.status().armed
            link.disarm()
            assert not peer.armed
            link.request_rate("ATTITUDE", 50.0)
            assert any(m.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL for m in peer.of_type("COMMAND_LONG"))

    in_threads(range(4), body)


def test_command_timeout_names_the_command() -> None:
    peer = ScriptedVehicle(answer_do_set_mode=False, answer_set_mode=False)
    try:
        with MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1) as link:
            with pytest.raises(LinkError, match=r"set mode 2 \(ALT_HOLD\).*not confirmed.*within 1\.5 s"):
                link.set_mode(MODE_ALT_HOLD, timeout_s=1.5)
            assert len(peer.of_type("COMMAND_LONG")) + len(peer.of_type("SET_MODE")) >= 3  # re-sent
    finally:
        peer.close()


def test_duplicated_and_reordered_samples_are_delivered_once_in_order() -> None:
    """Half the datagrams duplicated, 50 ± 40 ms jitter on 5 ms spacing (heavy reordering): each vehicle
    time stamp comes out of next_sample at most once, strictly increasing."""
    peer = ScriptedVehicle()
    try:
        with (
            LossyProxy(f"127.0.0.1:{peer.port}", latency_s=0.05, jitter_s=0.04, duplicate=0.5, seed=5) as proxy,
            MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=5.0, system_id=1) as link,
        ):
            link.flush_samples("yaw")
            for k in range(200):
                peer.attitude(5000 + 10 * k, 0.0, 0.0)
                time.sleep(0.005)
            got: list[float] = []
            try:
                while True:
                    got.append(link.next_sample("yaw", timeout_s=0.5).time_s)
            except LinkError:
                pass
            assert proxy.counters.duplicated["down"] > 50
            assert all(b > a for a, b in itertools.pairwise(got))
            assert len(got) == len(set(got)) <= 200
            assert len(got) >= 150  # late (reordered) ones after a newer one was delivered are dropped
            assert link.duplicates_dropped > 50
    finally:
        peer.close()


@pytest.mark.slow  # the same through the whole CLI, 10 seeds: tests/integration/test_faults_verify.py
@pytest.mark.skipif(importlib.util.find_spec("sim") is None, reason="bundled simulator not available")
def test_dialect_probes_against_the_simulator_under_loss(selfosc_sim: SimFactory) -> None:
    """The simulator's stock-ArduSub mode (≤ 4.6: silent on unknown names; sim/README.md: no IPD_* with
    ``--autopilot ardusub``) at 20 % loss + 150 ± 30 ms: the two silent names are decided by the full list."""
    expected = {"IPD_YAW_KP": False, "PSC_D_POS_P": False, "PSC_POSZ_P": True}
    sim = selfosc_sim("--profile", "falcon", "--autopilot", "ardusub")
    with (
        LossyProxy(sim.address, seed=11, **LOSSY) as proxy,
        MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=10.0) as link,
    ):
        t0 = time.monotonic()
        assert param_presence(link, list(expected), timeout_s=30.0) == expected
        assert time.monotonic() - t0 < 30.0


def test_peer_param_type_helper() -> None:
    assert PeerParam(1.0).ptype == mav2.MAV_PARAM_TYPE_REAL32


def test_refusal_of_a_repeat_after_a_lost_ack_is_not_a_rejection() -> None:
    """The first DISARM is applied but its ACK and the extra HEARTBEAT are lost; the repeat is refused
    (ArduSub ≤ 4.x: AP_Arming_Sub::disarm fails when already disarmed). The next 1 Hz HEARTBEAT shows
    the vehicle disarmed: that is a success, not a CommandRejectedError."""
    peer = ScriptedVehicle(heartbeat_period_s=1.0, armed=True)
    original = peer._handle

    def handle(msg: object) -> None:
        if (
            getattr(msg, "get_type", lambda: "")() == "COMMAND_LONG"
            and msg.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM
            and msg.param1 == 0
        ):  # type: ignore[attr-defined]
            if peer.armed:
                peer.armed = False  # applied; ack and heartbeat "lost"
            else:
                peer._ack(mav2.MAV_CMD_COMPONENT_ARM_DISARM, mav2.MAV_RESULT_FAILED)
            return
        original(msg)

    peer._handle = handle  # type: ignore[method-assign]
    try:
        with MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1) as link:
            assert link.status().armed
            link.disarm(timeout_s=5.0)
            assert not link.status().armed
    finally:
        peer.close()


def test_a_reordered_older_heartbeat_does_not_flip_the_mode_back() -> None:
    """ArduSub sends an extra HEARTBEAT right after a mode change; jitter can deliver the regular one sent
    just before it afterwards. Its MAVLink sequence number is behind: it must not undo the mode change."""
    peer = ScriptedVehicle(heartbeat_period_s=5.0)
    try:
        with MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1) as link:
            base = 1 | 16 | 64
            with peer.lock:
                seq = peer.conn.mav.seq
                peer.conn.mav.seq = (seq + 1) % 256  # the newer one (mode change) goes out first ...
                peer.conn.mav.heartbeat_send(mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 2, 4)
                peer.conn.mav.seq = seq  # ... then the older one, overtaken on the way
                peer.conn.mav.heartbeat_send(mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 19, 4)
                peer.conn.mav.seq = (seq + 2) % 256
            time.sleep(0.2)
            assert link.status().custom_mode == MODE_ALT_HOLD
            assert link.duplicates_dropped >= 1
    finally:
        peer.close()

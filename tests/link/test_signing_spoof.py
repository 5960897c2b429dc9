"""Issue 10 item 8, companion side: MAVLink 2 signing, the key's sources, and spoofed HEARTBEATs.

Peers are ScriptedVehicles (raw pymavlink) over loopback UDP; a spoofer is a second raw pymavlink socket.
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from selfosc_mav.errors import ConfigError, LinkError, LinkTimeoutError
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_MANUAL
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.signing import ENV_KEY, ENV_KEY_FILE, load_signing_key
from tests.support.peers import ScriptedVehicle, default_params

pytestmark = pytest.mark.timeout(30)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
ARMED_ALT_HOLD = (1 | 16 | 64 | 128, MODE_ALT_HOLD)  # base_mode with SAFETY_ARMED, custom_mode 2


class Spoofer:
    """A raw pymavlink sender claiming to be vehicle 1/1 (optionally signing with some key)."""

    def __init__(
        self,
        port: int,
        key: bytes | None = None,
        sysid: int = 1,
        compid: int = 1,
        link_id: int = 9,
        timestamp: int | None = None,
    ) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid)
        self.conn.mav = mav2.MAVLink(self.conn, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=link_id, initial_timestamp=timestamp)

    def heartbeats(
        self, n: int = 10, mav_type: int = mav2.MAV_TYPE_SUBMARINE, autopilot: int = mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
    ) -> None:
        base, mode = ARMED_ALT_HOLD
        for _ in range(n):
            self.conn.mav.heartbeat_send(mav_type, autopilot, base, mode, 4)
            time.sleep(0.02)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def signed_pair() -> Iterator[tuple[MavlinkLink, ScriptedVehicle]]:
    peer = ScriptedVehicle(params=default_params(), signing_key=KEY)
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1, signing_key=KEY)
    try:
        yield link, peer
    finally:
        link.close()
        peer.close()


def our_port(link: MavlinkLink) -> int:
    addr = link.local_address
    assert addr is not None
    return addr[1]


def test_signed_link_works_and_signs_everything(signed_pair: tuple[MavlinkLink, ScriptedVehicle]) -> None:
    link, peer = signed_pair
    assert link.read_param("TEST_P05") == pytest.approx(0.5)
    link.set_mode(MODE_ALT_HOLD)
    assert peer.mode == MODE_ALT_HOLD
    assert link.write_param("TEST_P07", 0.25) == 0.25
    # every frame the peer accepted from us was signed (the peer, keyed, drops unsigned ones)
    assert peer.conn.mav.signing.goodsig_count > 0
    assert peer.conn.mav.signing.reject_count == 0
    assert link.signing_rejected == 0


def test_unsigned_and_wrongly_signed_spoofed_heartbeats_are_dropped(
    signed_pair: tuple[MavlinkLink, ScriptedVehicle], caplog: pytest.LogCaptureFixture
) -> None:
    link, _ = signed_pair
    before = link.status()
    assert (before.armed, before.custom_mode) == (False, MODE_MANUAL)
    with caplog.at_level(logging.WARNING, logger="selfosc_mav.link.connection"):
        for key in (None, OTHER_KEY):
            spoofer = Spoofer(our_port(link), key=key)
            spoofer.heartbeats(10)
            spoofer.close()
        time.sleep(0.3)
    after = link.status()
    assert (after.armed, after.custom_mode) == (False, MODE_MANUAL)  # the tune would have gone on
    assert link.signing_rejected >= 15  # 20 sent on loopback; allow a few for scheduling
    assert caplog.text.count("dropped an unsigned or badly signed message") == 1  # logged once, then counted
    assert KEY.hex() not in caplog.text and OTHER_KEY.hex() not in caplog.text


def test_forged_future_timestamp_does_not_lock_out_the_vehicle(
    signed_pair: tuple[MavlinkLink, ScriptedVehicle],
) -> None:
    """A forger using the vehicle's stream (sysid 1, compid 1, link id 7) with a timestamp far in the future
    and a wrong key: pymavlink alone would record that timestamp before checking the signature, and then
    reject every genuine frame as a replay."""
    link, peer = signed_pair
    forger = Spoofer(our_port(link), key=OTHER_KEY, link_id=7, timestamp=peer.conn.mav.signing.timestamp + 10**12)
    forger.heartbeats(5)
    forger.close()
    time.sleep(0.6)  # the peer sends a heartbeat every 0.2 s
    assert link.status().heartbeat_age_s < 0.5
    link.set_mode(MODE_ALT_HOLD)
    assert link.status().custom_mode == MODE_ALT_HOLD


def test_signed_link_refuses_an_unsigned_vehicle() -> None:
    peer = ScriptedVehicle()
    try:
        with pytest.raises(LinkTimeoutError, match="no vehicle HEARTBEAT"):
            MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=1.0, signing_key=KEY)
    finally:
        peer.close()


def test_signing_key_must_be_32_bytes_and_is_not_shown() -> None:
    with pytest.raises(ConfigError, match="32 bytes") as err:
        MavlinkLink("udpin:127.0.0.1:0", signing_key=b"short secret")
    assert "short secret" not in str(err.value)


def test_without_signing_a_heartbeat_from_another_address_or_of_another_type_is_ignored(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Same sysid/compid as the vehicle, but (a) sent from another UDP address, (b) from the vehicle's own
    address with another MAV_TYPE/autopilot, (c) another component id: none changes the vehicle state."""
    peer = ScriptedVehicle()
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1)
    try:
        with caplog.at_level(logging.WARNING, logger="selfosc_mav.link.connection"):
            spoofer = Spoofer(our_port(link))
            spoofer.heartbeats(10)  # (a)
            spoofer.close()
            base, mode = ARMED_ALT_HOLD
            for _ in range(5):  # (b): the peer's own socket, but a quadrotor / PX4 heartbeat
                peer.send("heartbeat_send", mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, 4)
                peer.send("heartbeat_send", mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_PX4, base, mode, 4)
            other = Spoofer(our_port(link), compid=2)  # (c)
            other.heartbeats(5)
            other.close()
            time.sleep(0.3)
        st = link.status()
        assert (st.armed, st.custom_mode) == (False, MODE_MANUAL)
        assert link.spoofed_dropped >= 15  # (a) 10 and (b) 10 on loopback; (c) is simply another component
        assert "ignoring messages claiming vehicle 1/1 from 127.0.0.1" in caplog.text
        link.set_mode(MODE_ALT_HOLD)  # the real vehicle still commands the state
        assert link.status().custom_mode == MODE_ALT_HOLD
    finally:
        link.close()
        peer.close()


def test_udpin_vehicle_address_is_pinned_at_discovery() -> None:
    link = MavlinkLink("udpin:127.0.0.1:0")
    port = our_port(link)
    peer = ScriptedVehicle(connect_to_port=port)
    try:
        link.wait_vehicle(timeout_s=5.0, system_id=1)
        spoofer = Spoofer(port)
        spoofer.heartbeats(10)
        spoofer.close()
        time.sleep(0.2)
        assert link.status().custom_mode == MODE_MANUAL and not link.status().armed
        assert link.spoofed_dropped >= 8
    finally:
        link.close()
        peer.close()


# ---------------------------------------------------------------- the key's sources
def test_load_signing_key_from_hex_file_passphrase_file_and_environment(tmp_path: Path) -> None:
    hex_file = tmp_path / "key.hex"
    hex_file.write_text(KEY.hex() + "\n")
    hex_file.chmod(0o600)
    assert load_signing_key(hex_file, {}) == KEY
    phrase_file = tmp_path / "phrase.txt"
    phrase_file.write_text("correct horse battery staple\n")
    phrase_file.chmod(0o600)
    # reference: MAVProxy `signing setup <passphrase>` uses SHA-256 of the passphrase (mavproxy_signing.py)
    expected = hashlib.sha256(b"correct horse battery staple").digest()
    assert load_signing_key(phrase_file, {}) == expected
    assert load_signing_key(None, {ENV_KEY_FILE: str(phrase_file)}) == expected
    assert load_signing_key(None, {ENV_KEY: KEY.hex()}) == KEY
    assert load_signing_key(None, {ENV_KEY: "correct horse battery staple"}) == expected
    assert load_signing_key(None, {}) is None
    assert load_signing_key(None, dict(os.environ) | {ENV_KEY: KEY.hex()}) == KEY


def test_load_signing_key_errors_name_the_source_never_the_key(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with pytest.raises(ConfigError, match=r"cannot read MAVLink signing key file .*nope"):
        load_signing_key(tmp_path / "nope", {})
    with pytest.raises(ConfigError, match=f"both {ENV_KEY_FILE} and {ENV_KEY}") as err:
        load_signing_key(None, {ENV_KEY: KEY.hex(), ENV_KEY_FILE: "/x"})
    assert KEY.hex() not in str(err.value)
    empty = tmp_path / "empty"
    empty.write_text("\n")
    with pytest.raises(ConfigError, match="empty"):
        load_signing_key(empty, {})
    with pytest.raises(ConfigError, match=ENV_KEY):
        load_signing_key(None, {ENV_KEY: "   "})
    loose = tmp_path / "loose"
    loose.write_text(KEY.hex())
    loose.chmod(0o644)
    with caplog.at_level(logging.WARNING):
        assert load_signing_key(loose, {}) == KEY
    assert "can be read by other users" in caplog.text and KEY.hex() not in caplog.text


# ---------------------------------------------------------------- serial (issue 10 item 9b)
def test_serial_device_that_does_not_exist_is_a_link_error_naming_it() -> None:
    import serial  # pyserial is a dependency: a serial connection string must not fail on an import

    assert serial.__version__
    with pytest.raises(LinkError, match="/dev/ttyNONEXISTENT") as err:
        MavlinkLink("/dev/ttyNONEXISTENT")
    assert "No module named" not in str(err.value)

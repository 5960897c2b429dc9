"""Issue 10 item 8, simulator side: MAVLink 2 signing as ArduPilot once a key is set, the PARAM_SET sysid policy
(firmware: any sysid; MAV_OPTIONS bit 0: only the GCS), and a peer flood that must not cost the GCS its service.
All over real UDP on loopback, bounded in time."""

from __future__ import annotations

import hashlib
import itertools
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.signing import key_from_text, load_signing_key
from sim.testing import SimProcess
from tests.sim.conftest import Gcs

ATTITUDE, RC_CHANNELS, SYS_STATUS = 30, 65, 1
PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy `signing setup <passphrase>`: sha256 of it


def _signed(gcs: Gcs, key: bytes = KEY, link_id: int = 0) -> Gcs:
    gcs.conn.setup_signing(key, sign_outgoing=True, link_id=link_id)
    gcs.heartbeat()
    return gcs


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_text(PASSPHRASE + "\n")
    return path


def test_key_sources_and_formats(tmp_path: Path) -> None:
    hexkey = "00112233445566778899aabbccddeeff" * 2
    assert key_from_text(hexkey + "\n", "x") == bytes.fromhex(hexkey)
    assert key_from_text(PASSPHRASE, "x") == KEY
    f = tmp_path / "k"
    f.write_text(hexkey)
    assert load_signing_key(f, {}) == (bytes.fromhex(hexkey), str(f))
    assert load_signing_key(None, {"SELFOSC_SIGNING_KEY_FILE": str(f)})[0] == bytes.fromhex(hexkey)  # type: ignore[index]
    assert load_signing_key(None, {"SELFOSC_SIGNING_KEY": PASSPHRASE}) == (KEY, "$SELFOSC_SIGNING_KEY")
    assert load_signing_key(None, {}) is None
    f.write_text("  \n")
    with pytest.raises(ValueError, match="empty") as err:
        load_signing_key(f, {})
    assert PASSPHRASE not in str(err.value)


def test_key_never_on_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    from sim.cli import main

    assert main(["--signing-key", PASSPHRASE]) == 2
    err = capsys.readouterr().err
    assert "never taken on the command line" in err and PASSPHRASE not in err


def test_signed_peer_is_served_unsigned_peer_is_ignored(key_file: Path, start_sim: Callable[..., SimProcess],
                                                        gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--signing-key-file", str(key_file), "--log-level", "DEBUG")
    good = _signed(gcs_factory(sim.address))
    plain = gcs_factory(sim.address)  # the same sysid 255, but it does not sign
    hb = good.recv("HEARTBEAT", 3)
    assert hb is not None and hb._signed  # the vehicle signs its output (verified with the key)
    assert plain.recv("HEARTBEAT", 3) is not None  # an unsigned GCS still sees the (signed) vehicle, as with AP
    assert good.set_param("IPD_YAW_KP", 0.9).param_value == pytest.approx(0.9)
    plain.drain(0.2)  # the echo of good's PARAM_SET reaches plain a moment after good (the sim sends in turn)
    plain.mav.param_set_send(1, 1, b"IPD_YAW_KP", 0.1, 9)  # unsigned: dropped, no echo
    plain.mav.param_request_read_send(1, 1, b"IPD_Z_KI", -1)
    assert plain.recv("PARAM_VALUE", 1.0) is None
    assert good.read_param("IPD_YAW_KP").param_value == pytest.approx(0.9)
    assert good.set_rate(RC_CHANNELS, 20).result == 0
    plain.override(ch4=1800)  # unsigned RC override from the GCS sysid: ignored
    assert good.recv("RC_CHANNELS", 1.0, lambda m: m.chan4_raw == 1800) is None
    good.override(ch4=1700)
    assert good.recv("RC_CHANNELS", 2.0, lambda m: m.chan4_raw == 1700) is not None
    assert good.set_rate(SYS_STATUS, 10).result == 0
    status = good.recv("SYS_STATUS", 2.0)
    assert status.errors_comm >= 5  # every rejected packet counted as a bad packet
    sim.stop()
    assert PASSPHRASE not in sim.stderr_text() and KEY.hex() not in sim.stderr_text()


def test_replay_wrong_key_and_radio_status(key_file: Path, start_sim: Callable[..., SimProcess],
                                           gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--signing-key-file", str(key_file))
    gcs = _signed(gcs_factory(sim.address))
    assert gcs.set_rate(SYS_STATUS, 20).result == 0
    # a captured signed PARAM_SET, sent again later from another port: a replay (same stream, old timestamp)
    packer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packer.signing.secret_key, packer.signing.sign_outgoing, packer.signing.link_id = KEY, True, 3
    packer.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    captured = mavlink.MAVLink_param_set_message(1, 1, b"IPD_Z_KI", 0.11, 9).pack(packer)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.sendto(captured, (sim.host, sim.port))
        assert gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "IPD_Z_KI").param_value == pytest.approx(0.11)
        assert gcs.set_param("IPD_Z_KI", 0.07).param_value == pytest.approx(0.07)
        raw.sendto(captured, (sim.host, sim.port))
        forger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        forger.signing.secret_key, forger.signing.sign_outgoing = b"\x01" * 32, True  # wrong key
        forger.signing.timestamp = packer.signing.timestamp + 10**9  # and a timestamp far ahead
        raw.sendto(mavlink.MAVLink_param_set_message(1, 1, b"IPD_Z_KI", 0.5, 9).pack(forger), (sim.host, sim.port))
        time.sleep(0.3)
        assert gcs.read_param("IPD_Z_KI").param_value == pytest.approx(0.07)
        # the forged timestamp did not move the stream on: the real GCS keeps working
        assert gcs.set_param("IPD_Z_KI", 0.08).param_value == pytest.approx(0.08)
        gcs.drain()
        before = gcs.recv("SYS_STATUS", 2.0).errors_comm
        unsigned = mavlink.MAVLink(None, srcSystem=51, srcComponent=68)
        for _ in range(10):  # RADIO_STATUS is on ArduPilot's accept list: not counted as rejected
            raw.sendto(mavlink.MAVLink_radio_status_message(200, 190, 90, 20, 10, 0, 0).pack(unsigned),
                       (sim.host, sim.port))
        time.sleep(0.3)
        gcs.drain()
        mid = gcs.recv("SYS_STATUS", 2.0).errors_comm
        for _ in range(10):
            raw.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(unsigned), (sim.host, sim.port))
        time.sleep(0.3)
        gcs.drain()
        after = gcs.recv("SYS_STATUS", 2.0).errors_comm
    finally:
        raw.close()
    assert mid == before and after == mid + 10


def test_param_set_from_any_sysid_unless_mav_options(start_sim: Callable[..., SimProcess],
                                                     gcs_factory: Callable[..., Gcs]) -> None:
    """GCS_Param.cpp handle_param_set does not look at the sender: any sysid may write (firmware behaviour).
    MAV_OPTIONS bit 0 (GCS_SYSID_ENFORCE, GCS_MAVLINK::accept_packet) drops everything but the GCS."""
    sim = start_sim()
    gcs = gcs_factory(sim.address)
    other = gcs_factory(sim.address, sysid=42)
    assert other.set_param("IPD_YAW_KI", 0.2).param_value == pytest.approx(0.2)
    assert gcs.set_param("MAV_OPTIONS", 1).param_value == 1
    other.drain(0.2)  # the echo of the MAV_OPTIONS PARAM_SET may reach other after gcs
    other.mav.param_set_send(1, 1, b"IPD_YAW_KI", 0.3, 9)
    assert other.recv("PARAM_VALUE", 1.0) is None
    other.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # nor may it arm
    assert other.recv("COMMAND_ACK", 1.0) is None
    assert other.recv("HEARTBEAT", 2.0, lambda m: m.base_mode & 128) is None
    assert gcs.read_param("IPD_YAW_KI").param_value == pytest.approx(0.2)
    assert gcs.set_param("IPD_YAW_KI", 0.25).param_value == pytest.approx(0.25)


class Flood:
    """Valid HEARTBEAT + PARAM_REQUEST_READ from ``ports`` source ports, spoofing the GCS sysid 255."""

    def __init__(self, address: tuple[str, int], ports: int, rate_hz: float) -> None:
        self.address, self.rate_hz = address, rate_hz
        self.socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(ports)]
        packer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.data = (mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(packer)
                     + mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1).pack(packer))
        self.sent = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            sock = self.socks[self.sent % len(self.socks)]
            sock.sendto(self.data, self.address)
            self.sent += 1
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def __enter__(self) -> Flood:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(2.0)
        for s in self.socks:
            s.close()


@pytest.fixture
def flood_sim(start_sim: Callable[..., SimProcess]) -> Iterator[SimProcess]:
    yield start_sim("--profile", "falcon", "--log-level", "INFO")


def test_gcs_keeps_its_service_under_a_peer_flood(flood_sim: SimProcess, gcs_factory: Callable[..., Gcs]) -> None:
    sim = flood_sim
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(ATTITUDE, 20).result == 0
    with Flood((sim.host, sim.port), ports=80, rate_hz=1500) as flood:
        time.sleep(0.5)  # 80 ports have all tried to become peers by now
        gcs.drain()
        t0 = time.monotonic()
        stamps = []
        while time.monotonic() - t0 < 2.5:
            m = gcs.recv("ATTITUDE", 1.0)
            assert m is not None, "the GCS lost its telemetry to the flood"
            stamps.append(m.time_boot_ms)
        value = gcs.read_param("IPD_YAW_KP", timeout=2.0)
        sent = flood.sent
    assert sent > 2000
    # 20 Hz asked (50 in 2.5 s); a loaded 2-core machine may delay a few, it must not lose the stream. Before,
    # the 80 ports evicted the GCS from the 16 peers within a second and its ATTITUDE stopped.
    assert len(stamps) >= 0.6 * 20 * 2.5
    assert max(b - a for a, b in itertools.pairwise(stamps)) <= 500
    assert value is not None and math.isclose(value.param_value, 0.3, rel_tol=1e-6)
    sim.stop()
    log = sim.stderr_text()
    assert "peers_refused" in log  # the flood was turned away, not the GCS


def test_unknown_message_id_from_a_stranger(start_sim: Callable[..., SimProcess],
                                            gcs_factory: Callable[..., Gcs]) -> None:
    """A MAVLink 2 frame with an id outside the dialect (no CRC check possible) is counted, makes no peer and
    gets nothing back."""
    sim = start_sim()
    gcs = gcs_factory(sim.address)
    assert gcs.recv("HEARTBEAT", 3) is not None
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.settimeout(0.5)
    try:
        raw.sendto(bytes([0xFD, 1, 0, 0, 0, 255, 190, 0xFF, 0xFF, 0x7F, 0x00, 0x12, 0x34]), (sim.host, sim.port))
        with pytest.raises(TimeoutError):
            raw.recvfrom(1024)
    finally:
        raw.close()
    assert gcs.read_param("SYSID_THISMAV") is not None
    sim.stop()
    assert "'unknown_messages': 1" in sim.stderr_text()

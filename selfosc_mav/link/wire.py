"""pymavlink plumbing under :class:`~selfosc_mav.link.connection.MavlinkConnection`: opening a connection as
MAVLink 2 with its own encoder/parser, the stricter signature check, the socket wrapper that says where each
datagram came from, and waiting on a subscription queue.

MAVLink 2 signing (``signing_key``): outgoing messages are signed; unsigned or badly signed messages are dropped
(the connection counts them, logged once). A stream's replay timestamp moves only on a valid signature (pymavlink
moves it before checking, which would let a forger lock the vehicle's stream out).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import queue
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.errors import ConfigError, LinkError

log = logging.getLogger(__name__)

#: Signing: a new stream may start at most this far behind our timestamp [10 µs units] (60 s, MAVLink spec).
_SIGNING_NEW_STREAM_WINDOW = 6_000_000


class _SigningMAVLink(mavlink2.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink 2 encoder/parser with a stricter signature check (MAVLink spec, "Message signing").

    pymavlink records a stream's timestamp *before* it checks the signature, so one forged frame with a
    far-future timestamp would make every genuine frame of that stream look replayed. Here the timestamp of a
    stream moves only when the signature is valid; the comparison is constant-time.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None:
            return False
        link_id = msgbuf[-13]
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        stamp = int(tlow) + (int(thigh) << 32)
        stream = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and stamp <= last:
            return False  # replayed or reordered frame
        if last is None and stamp + _SIGNING_NEW_STREAM_WINDOW < self.signing.timestamp:
            return False  # a "new" stream far in the past: a replay of an old session
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        self.signing.stream_timestamps[stream] = stamp
        self.signing.timestamp = max(self.signing.timestamp, stamp)
        return True


class AddressRecordingSocket:
    """Wraps a UDP socket so the link knows which address each datagram came from (pymavlink does not say)."""

    def __init__(self, sock: Any) -> None:
        self._sock = sock
        self.last_from: tuple[str, int] | None = None

    def recvfrom(self, n: int, *args: Any) -> tuple[bytes, Any]:
        data, addr = self._sock.recvfrom(n, *args)
        self.last_from = (str(addr[0]), int(addr[1]))
        return data, addr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sock, name)


def open_mavlink(
    connection: str,
    *,
    baud: int,
    source_system: int,
    source_component: int,
    signing_key: bytes | None,
    signing_link_id: int,
    unsigned_callback: Callable[[Any, int], bool],
) -> tuple[Any, AddressRecordingSocket | None]:
    """Open ``connection`` (a pymavlink connection string) as MAVLink 2, signing with ``signing_key`` if given.

    Returns the pymavlink connection and, for UDP, the wrapper of its socket that records each datagram's
    source address. ``unsigned_callback(mav, msg_id)`` is asked about every unsigned or badly signed frame once
    a key is set (False: drop it).

    Raises
    ------
    ConfigError
        A key that is not 32 bytes (the message never shows the key), or a link id outside 0..255.
    LinkError
        pymavlink could not open the connection.
    """
    if signing_key is not None and (not isinstance(signing_key, bytes | bytearray) or len(signing_key) != 32):
        # the message never shows the key, only what is wrong with it
        got = f"{len(signing_key)} bytes" if isinstance(signing_key, bytes | bytearray) else "not bytes"
        raise ConfigError(f"MAVLink signing key must be 32 bytes (got {got})")
    if not 0 <= int(signing_link_id) <= 255:
        raise ConfigError(f"signing_link_id must be 0..255, got {signing_link_id!r}")
    try:
        conn = mavutil.mavlink_connection(
            connection, baud=baud, source_system=source_system, source_component=source_component
        )
    except Exception as exc:
        raise LinkError(f"cannot open MAVLink connection {connection!r}: {exc}") from exc
    # MAVLink 2 on our side without touching pymavlink's process-wide dialect/env state: give the
    # connection its own v2.0 encoder/parser (which also parses v1 frames) and stop auto-switching.
    conn.mav = _SigningMAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    rx_sock: AddressRecordingSocket | None = None
    if isinstance(conn, mavutil.mavudp):
        rx_sock = AddressRecordingSocket(conn.port)
        conn.port = rx_sock
    if signing_key is not None:
        conn.setup_signing(
            bytes(signing_key),
            sign_outgoing=True,
            allow_unsigned_callback=unsigned_callback,
            initial_timestamp=None,  # pymavlink: 10 µs units since 2015-01-01 from the wall clock
            link_id=int(signing_link_id),
        )
    return conn, rx_sock


def recv_datagram(conn: Any, rx_sock: AddressRecordingSocket | None) -> list[tuple[Any, tuple[str, int] | None]]:
    """Every message of the next datagram (or chunk) on ``conn``, each with the address it came from (UDP;
    call under the connection's I/O lock)."""
    msg = conn.recv_msg()
    if msg is None:
        return []
    addr = rx_sock.last_from if rx_sock is not None else None
    out = [(msg, addr)]
    # drain what else that datagram held before reading the next one, so each message is attributed to
    # the datagram (and address) it came in
    while (more := conn.mav.parse_char(b"")) is not None:
        try:
            conn.post_message(more)
        except Exception:  # bookkeeping of pymavlink only
            log.debug("post_message failed", exc_info=True)
        out.append((more, addr))
    return out


def message_id(message: str) -> int:
    """MAVLink message name → id (ConfigError if unknown)."""
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{message.upper()}", None)
    if mid is None:
        raise ConfigError(f"unknown MAVLink message {message!r}")
    return int(mid)


def get_before(q: queue.Queue[Any], deadline: float) -> Any | None:
    """The next message in ``q``, or None once host-monotonic ``deadline`` has passed without one."""
    remaining = deadline - time.monotonic()
    if remaining <= 0:
        return None
    try:
        return q.get(timeout=remaining)
    except queue.Empty:
        return None

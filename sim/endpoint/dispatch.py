"""Input: datagrams from the socket, parsed per peer, filtered (signing, MAV_OPTIONS), ranking their sender,
and handed by message type to the roles' ``on_<MESSAGE_TYPE>(msg, src)`` methods."""

from __future__ import annotations

import logging
import select
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.peers import PeerTable, new_parser
from sim.endpoint.state import VehicleState

log = logging.getLogger("sim.endpoint")

#: Message types that make a peer one that "talks to the vehicle" (rank 2).
TALKING = frozenset({"RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "PARAM_SET", "PARAM_REQUEST_READ",
                     "PARAM_REQUEST_LIST", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_ATTITUDE_TARGET",
                     "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL"})  # fmt: skip
#: Always accepted, even with MAV_OPTIONS bit 0 or signing (GCS_MAVLINK::accept_packet, GCS_Signing.cpp).
RADIO_MSGS = frozenset({"RADIO_STATUS", "RADIO"})


def message_handlers(*roles: object) -> dict[str, Callable[[Any, int], None]]:
    """Message type → handler: every ``on_<MESSAGE_TYPE>(msg, src)`` method of the roles (one role per type)."""
    handlers: dict[str, Callable[[Any, int], None]] = {}
    for role in roles:
        for name in dir(role):
            if name.startswith("on_"):
                mtype = name.removeprefix("on_")
                if mtype in handlers:
                    raise ValueError(f"two roles handle {mtype}")
                handlers[mtype] = getattr(role, name)
    return handlers


class Dispatcher:
    """Reads the socket and calls the handler of each accepted message.

    Parameters
    ----------
    state : VehicleState
    peers : PeerTable
    handlers : dict
        Message type → handler (see :func:`message_handlers`).
    greeting : callable
        The HEARTBEAT a new peer gets at once.
    """

    def __init__(
        self,
        state: VehicleState,
        peers: PeerTable,
        handlers: dict[str, Callable[[Any, int], None]],
        greeting: Callable[[], Any],
    ) -> None:
        self.state = state
        self.peers = peers
        self._handlers = handlers
        self._greeting = greeting
        self._scratch = new_parser()  # parses datagrams of addresses that are not peers (yet)

    def poll(self, timeout: float) -> None:
        """Handle what arrived; wait up to ``timeout`` wall seconds for the first datagram if none is there."""
        if timeout > 0:
            try:
                ready, _, _ = select.select([self.peers.sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if not ready:
                return
        for _ in range(256):
            try:
                data, addr = self.peers.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.state.stats.add("recv_errors")
                break
            self.datagram(data, addr)

    def datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram from ``addr``: parse it with that peer's parser, filter, admit a well-formed newcomer
        (greeted with a HEARTBEAT), raise the sender's rank, and handle each accepted message."""
        now = time.monotonic()
        peer = self.peers.get(addr)
        parser = peer.parser if peer is not None else self._scratch
        reset = False
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises MAVError and others on malformed input
            self.state.stats.add("parse_errors")
            msgs, reset = [], True
        else:
            if parser.buf_len() > 0:  # a datagram ended inside a packet: drop the rest, start clean
                self.state.stats.add("truncated")
                reset = True
        if reset:
            if peer is not None:
                peer.parser = new_parser()
            else:
                self._scratch = new_parser()
        accepted: list[Any] = []
        well_formed = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.state.stats.add("bad_data")
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):  # an id outside the dialect: no CRC check was possible
                self.state.stats.add("unknown_messages")
                continue
            well_formed = True
            if self._accept(msg):
                accepted.append(msg)
        if peer is None:
            if not well_formed:
                return  # garbage from a stranger: no peer, nothing sent back
            peer = self.peers.admit(addr, self._rank(accepted), now)
            if peer is not None:
                self.peers.greet(addr, self._greeting().pack(self.state.mav))  # at once instead of up to 1 s later
        if peer is not None:
            peer.last_seen = now
            peer.rank = max(peer.rank, self._rank(accepted))
        self.state.sender = addr
        for msg in accepted:
            try:
                self._handle(msg)
            except Exception:
                self.state.stats.add("handler_errors")
                log.exception("error handling %s", msg.get_type())
        self.state.sender = None
        self.peers.forget_silent(now)

    def _accept(self, msg: Any) -> bool:
        """Signing (when a key is set) and MAV_OPTIONS bit 0 (only GCS system ids), as ArduPilot filters."""
        if self.state.verifier is not None:
            ok, reason, stamp = self.state.verifier.check(msg, self.state.mav.signing.timestamp)
            if not ok:
                self.state.stats.add("signing_rejected")
                self.state.stats.add(f"signing_{reason}")
                return False
            if stamp > self.state.mav.signing.timestamp:  # "our next timestamp must be at least this timestamp"
                self.state.mav.signing.timestamp = stamp
        if self.state.gcs_only:
            src = msg.get_srcSystem()
            if src not in (self.state.gcs_sysid, self.state.mav.srcSystem) and msg.get_type() not in RADIO_MSGS:
                self.state.stats.add("wrong_sysid")
                return False
        return True

    def _rank(self, msgs: list[Any]) -> int:
        """Rank a datagram's accepted messages earn its sender (see :class:`sim.endpoint.options.Peer`)."""
        rank = 0
        for msg in msgs:
            mtype = msg.get_type()
            src = msg.get_srcSystem()
            if mtype in TALKING:
                target = getattr(msg, "target_system", getattr(msg, "target", 0))
                gcs_only = mtype in ("RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL")
                if target in (0, self.state.mav.srcSystem) and (src == self.state.gcs_sysid or not gcs_only):
                    return 2
            elif mtype == "HEARTBEAT" and src == self.state.gcs_sysid:
                rank = 1
        return rank

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.state.stats.add("bad_data")
            return
        src = msg.get_srcSystem()
        handler = self._handlers.get(mtype)
        if handler is None:
            self.state.stats.add("unhandled")
            return
        handler(msg, src)

"""The chosen vehicle's latest HEARTBEAT: its status (armed, mode, age) for every role that needs it.

Vehicle state is taken only from HEARTBEATs the connection lets through (the chosen vehicle's ids, type and
autopilot, from its address; see :mod:`selfosc_mav.link.connection`). A HEARTBEAT overtaken on the way by a
newer one is dropped, so a reordered datagram cannot flip the state back.
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.errors import LinkTimeoutError
from selfosc_mav.link.base import VehicleStatus
from selfosc_mav.link.connection import MavlinkConnection

MAV_MODE_FLAG_SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
#: HEARTBEATs carry no time stamp: one that arrives within this many host seconds of the last one taken and
#: whose MAVLink sequence number is 1.._HB_SEQ_BEHIND_MAX behind it was sent before it (overtaken on the way).
#: Both bounds are small so that a fast stream (many messages between heartbeats, the 8-bit sequence
#: wrapping) is almost never mistaken for it, and if it is, the next heartbeat is taken.
_HB_REORDER_WINDOW_S = 0.3
_HB_SEQ_BEHIND_MAX = 8


class VehicleHeartbeat:
    """The latest HEARTBEAT of the vehicle ``transport`` talks to, and what it says.

    ``transport.heartbeat_timeout_s`` [s] is how old it may be before :meth:`status` counts the link as lost.
    """

    def __init__(self, transport: MavlinkConnection) -> None:
        self._transport = transport
        self._last_hb: Any = None
        self._last_hb_s = 0.0
        self._last_hb_seq: int | None = None
        transport.on_message("HEARTBEAT", self._on_heartbeat)

    def take_discovered(self, hb: Any, received_s: float) -> None:
        """Start from the HEARTBEAT discovery chose the vehicle by (call with ``transport.cond`` held)."""
        self._last_hb = hb
        self._last_hb_s = received_s

    def _on_heartbeat(self, msg: Any, now: float) -> bool:
        seq = int(msg.get_seq())
        if self._last_hb_seq is not None and now - self._last_hb_s < _HB_REORDER_WINDOW_S:
            behind = (self._last_hb_seq - seq) % 256
            if 1 <= behind <= _HB_SEQ_BEHIND_MAX:
                # an older heartbeat overtaken by a newer one (e.g. by ArduSub's extra heartbeat after a
                # mode change): it would flip the state back (a duplicate, behind 0, changes nothing)
                self._transport.duplicates_dropped += 1
                return False
        self._last_hb_seq = seq
        self._last_hb = msg
        self._last_hb_s = now
        return True

    def status(self) -> VehicleStatus:
        """Latest heartbeat state (LinkTimeoutError if none, or older than ``heartbeat_timeout_s``)."""
        transport = self._transport
        with transport.cond:
            hb = self._last_hb
            age = time.monotonic() - self._last_hb_s
        if hb is None:
            raise LinkTimeoutError(f"no vehicle HEARTBEAT seen yet on {transport.connection}")
        if age > transport.heartbeat_timeout_s:
            raise LinkTimeoutError(
                f"vehicle HEARTBEAT lost on {transport.connection}: last one {age:.1f} s ago "
                f"(> {transport.heartbeat_timeout_s:g} s)"
            )
        return VehicleStatus(
            armed=bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(hb.custom_mode),
            system_status=int(hb.system_status),
            heartbeat_age_s=age,
        )

    def state(self) -> tuple[bool, int] | None:
        """(armed, custom mode) of the latest vehicle HEARTBEAT, however old (None: none yet)."""
        with self._transport.cond:
            hb = self._last_hb
        if hb is None:
            return None
        return bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), int(hb.custom_mode)

    def fresh(self) -> bool:
        """Whether a vehicle HEARTBEAT arrived within ``heartbeat_timeout_s``."""
        with self._transport.cond:
            return self._last_hb_s > 0 and time.monotonic() - self._last_hb_s <= self._transport.heartbeat_timeout_s

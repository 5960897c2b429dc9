"""A pilot who acts at a point of vehicle time, for :class:`tests.support.lossy_proxy.LossyProxy` (a drop filter).

Against the lock-step simulator a pilot acting on the wall clock lands anywhere in the companion's step (its 10
s of vehicle time may pass in half a wall second, or in ten under load). This filter sits on the companion's
link and reads what passes: it notes the vehicle time (ATTITUDE.time_boot_ms) at which the companion asked for
a mode (DO_SET_MODE or SET_MODE going up), and when a frame stamped ``after_s`` of vehicle time later comes down
it calls ``act()`` (the pilot, on its own connection to the vehicle) *before* it lets that frame go on. The
lock-step vehicle does not advance past the frame until the companion answers it, and the companion has not
seen it yet: the pilot's message reaches the vehicle first, at that very frame, however fast the host runs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

#: MAV_CMD_DO_SET_MODE.
CMD_DO_SET_MODE = 176


#: Message ids read here: ATTITUDE (down), SET_MODE and COMMAND_LONG (up).
MSG_ATTITUDE, MSG_SET_MODE, MSG_COMMAND_LONG = 30, 11, 76
#: MAVLink 2 frame: start 0xFD, payload length, flags, seq, sysid, compid, msgid (3 bytes), payload.
MAVLINK2_START, HEADER_LEN = 0xFD, 10


def _frame(data: bytes) -> tuple[int, int, bytes] | None:
    """(msgid, sysid, payload) of a datagram holding one MAVLink 2 frame (the simulator and pymavlink send one
    message per datagram), else None. Read from the header alone: the lock-step vehicle waits on this thread,
    and a full parse of every frame made the proxy the loop's bottleneck under load."""
    if len(data) < HEADER_LEN or data[0] != MAVLINK2_START:
        return None
    n = data[1]
    return data[7] | data[8] << 8 | data[9] << 16, data[5], data[HEADER_LEN:HEADER_LEN + n]


class PilotAtVehicleTime:
    """``drop_filter(datagram, direction)`` that never drops; runs ``act()`` once, ``after_s`` [s of vehicle
    time] after the companion's first request for ``mode`` (a custom mode number)."""

    def __init__(self, mode: int, after_s: float, act: Callable[[], None]) -> None:
        self.mode, self.after_s, self.act = mode, after_s, act
        self.requested_ms: int | None = None
        """Vehicle time of the last frame before the companion's first request for ``mode``."""
        self.acted_ms: int | None = None
        """Vehicle time of the frame the pilot acted at (None: not yet)."""
        self._now_ms: int | None = None
        self._lock = threading.Lock()
        self._decoder: Any = mavutil.mavlink.MAVLink(None)

    def _asks_mode(self, data: bytes) -> bool:
        try:
            msg = self._decoder.decode(bytearray(data))
        except Exception:  # not a frame we can read: not a mode request
            return False
        if msg.get_type() == "COMMAND_LONG":
            return int(msg.command) == CMD_DO_SET_MODE and int(msg.param2) == self.mode
        return msg.get_type() == "SET_MODE" and int(msg.custom_mode) == self.mode

    def __call__(self, data: bytes, direction: str) -> bool:
        frame = _frame(data)
        if frame is None or self.acted_ms is not None:
            return False
        msgid, sysid, payload = frame
        with self._lock:
            if direction == "up":
                if msgid in (MSG_SET_MODE, MSG_COMMAND_LONG) and self.requested_ms is None \
                        and self._now_ms is not None and self._asks_mode(data):
                    self.requested_ms = self._now_ms
                return False
            if msgid != MSG_ATTITUDE or sysid != 1:
                return False
            self._now_ms = int.from_bytes(payload[:4].ljust(4, b"\0"), "little")  # time_boot_ms, the first field
            if self.requested_ms is not None and self._now_ms - self.requested_ms >= 1000.0 * self.after_s:
                self.acted_ms = self._now_ms
                self.act()  # before this frame reaches the companion (module docstring)
            return False

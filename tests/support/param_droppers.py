"""Drop filters for :class:`tests.support.lossy_proxy.LossyProxy` that lose chosen parameter answers.

``ParamValueDropper("IPD_YAW_KD", drops=8)`` loses the first 8 PARAM_VALUEs of IPD_YAW_KD that come back after
the companion's first PARAM_SET of it (so the backup's read before it still gets through); ``which="read"``
loses only answers to PARAM_REQUEST_READ (ArduPilot echoes a PARAM_SET with ``param_index`` 65535, a read by
name with the parameter's index), ``which="echo"`` only the echoes; ``drops=None`` loses every one.
"""

from __future__ import annotations

import threading
from typing import Any, Literal

from pymavlink import mavutil

#: ``param_index`` of the PARAM_VALUE that echoes a PARAM_SET (ArduPilot GCS_Param.cpp).
ECHO_INDEX = 65535


class ParamValueDropper:
    """A ``drop_filter(datagram, direction)`` that loses PARAM_VALUEs of one parameter once it was written."""

    def __init__(self, name: str, drops: int | None,
                 which: Literal["any", "read", "echo"] = "any") -> None:
        self.name, self.drops, self.which = name, drops, which
        self.dropped = 0
        self.written = False
        self._lock = threading.Lock()
        self._parsers: dict[str, Any] = {}
        for direction in ("up", "down"):
            parser = mavutil.mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._parsers[direction] = parser

    def _matches(self, msg: Any) -> bool:
        if msg.get_type() != "PARAM_VALUE" or msg.param_id != self.name:
            return False
        echo = int(msg.param_index) == ECHO_INDEX
        return self.which == "any" or (self.which == "echo") == echo

    def __call__(self, data: bytes, direction: str) -> bool:
        with self._lock:
            msgs = self._parsers[direction].parse_buffer(data) or []
            if direction == "up":
                if any(m.get_type() == "PARAM_SET" and m.param_id == self.name for m in msgs):
                    self.written = True
                return False
            if not self.written or (self.drops is not None and self.dropped >= self.drops):
                return False
            if any(self._matches(m) for m in msgs):
                self.dropped += 1
                return True
            return False

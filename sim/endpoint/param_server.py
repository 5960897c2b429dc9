"""The parameter protocol (§6.1 of the reference): PARAM_REQUEST_LIST / _READ, PARAM_SET, and no MAVLink FTP.

A stored PARAM_SET is answered with a PARAM_VALUE (index 65535); the endpoint then re-reads its configuration
from the table.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from sim.endpoint.state import SEV_WARNING, VehicleState
from sim.endpoint.telemetry import Telemetry

log = logging.getLogger("sim.endpoint")


class ParamServer:
    """Serves :class:`sim.params.ParamStore` over MAVLink.

    Parameters
    ----------
    state : VehicleState
    telemetry : Telemetry
        Its schedule follows SR0_* changes.
    configure : callable
        Called after every stored PARAM_SET (the roles re-read what they take from the table).
    """

    def __init__(self, state: VehicleState, telemetry: Telemetry, configure: Callable[[], None]) -> None:
        self.state = state
        self.telemetry = telemetry
        self._configure = configure
        self.param_queue: list[int] = []

    def on_PARAM_REQUEST_LIST(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        self.param_queue = list(range(len(self.state.params)))

    def send_queued(self) -> None:
        """Up to 40 PARAM_VALUEs of a PARAM_REQUEST_LIST per call (once per loop), so the list does not burst."""
        if not self.param_queue:
            return
        batch, self.param_queue = self.param_queue[:40], self.param_queue[40:]
        for i in batch:
            self._send_param(i, i)

    def _send_param(self, index: int, wire_index: int) -> None:
        p = self.state.params.defs[index]
        params = self.state.params
        self.state.mav.param_value_send(p.name.encode("ascii"), params[p.name], p.ptype, len(params), wire_index)

    def on_PARAM_REQUEST_READ(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self.state.params):
                self._send_param(msg.param_index, msg.param_index)
            else:
                self.state.stats.add("unknown_params")
            return
        name = _param_name(msg.param_id)
        if name in self.state.params.index:
            idx = self.state.params.index[name]
            self._send_param(idx, idx)
        else:
            self.state.stats.add("unknown_params")
            log.info("PARAM_REQUEST_READ for unknown %r ignored", name)

    def on_PARAM_SET(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        name = _param_name(msg.param_id)
        value = float(msg.param_value)
        if name not in self.state.params.index:
            self.state.stats.add("unknown_params")
            log.info("PARAM_SET for unknown %r ignored", name)
            return
        if not math.isfinite(value):
            self.state.stats.add("bad_values")
            log.warning("PARAM_SET %s to non-finite %r ignored", name, value)
            return
        try:
            stored = self.state.params.set(name, value)
        except OSError as exc:
            self.state.stats.add("save_errors")
            self.state.statustext(SEV_WARNING, f"param save failed: {exc.strerror}")
            stored = self.state.params[name]
        if stored is None:
            return
        idx = self.state.params.index[name]
        self._send_param(idx, 65535)
        self._configure()
        if self.state.params.canonical(name).startswith("SR0_"):
            self.telemetry.recompute_intervals()

    def on_FILE_TRANSFER_PROTOCOL(self, msg: Any, src: int) -> None:
        """No MAVLink FTP here: NAK every request at once, so a GCS falls back to the parameter protocol."""
        if not self.state.for_us(msg):
            return
        req = bytes(msg.payload)
        if len(req) < 12:
            self.state.stats.add("bad_values")
            return
        seq = (req[0] | req[1] << 8) + 1
        opcode = req[3]
        error = 10 if opcode in (3, 4, 5, 6, 13) else 7  # FileNotFound for list/open/create, else UnknownCommand
        reply = bytearray(251)
        reply[0], reply[1], reply[2] = seq & 0xFF, (seq >> 8) & 0xFF, req[2]
        reply[3], reply[4], reply[5] = 129, 1, opcode  # NAK, size 1, req_opcode
        reply[12] = error
        self.state.mav.file_transfer_protocol_send(0, src, msg.get_srcComponent(), list(reply))


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()

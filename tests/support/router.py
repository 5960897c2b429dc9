"""A MAVLink router on loopback that, like MAVProxy with its default ``--streamrate 4``, resets the stream rates.

Put it between the companion (and any other ground station) and the simulator::

    with StreamRateRouter(sim.address, period_s=2.0) as router:
        run_cli("--connect", f"udpout:{router.address}", ...)

Every datagram from a client goes up to the vehicle through one upstream socket (the vehicle sees one link, as
behind MAVProxy or BlueOS's mavlink-router); every datagram from the vehicle goes down to every client that
has sent something. The router is a ground station of its own (system ``sysid`` 255, component 230, as
MAVProxy): it sends a HEARTBEAT every second and REQUEST_DATA_STREAM(MAV_DATA_STREAM_ALL, ``rate_hz``, start)
to the vehicle at start and every ``period_s`` of wall time (MAVProxy: at connect and every 15 s;
/work/shared/ardusub-sitl-traces README "Companion through MAVProxy as a router").

The firmware applies REQUEST_DATA_STREAM to every message of each group, over any SET_MESSAGE_INTERVAL
(GCS_Common.cpp handle_request_data_stream → initialise_message_intervals_for_stream → set_ap_message_interval),
so ATTITUDE, GLOBAL_POSITION_INT and RC_CHANNELS fall to 4 Hz; the bundled simulator does the same
(sim/endpoint/telemetry.py on_REQUEST_DATA_STREAM). Loopback only; stopped by :meth:`close`.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from types import TracebackType

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

LOOPBACK = "127.0.0.1"


class _Sink:
    """A file-like target for pymavlink's encoder: the bytes go to the vehicle through the upstream socket."""

    def __init__(self, sock: socket.socket, upstream: tuple[str, int]) -> None:
        self._sock, self._upstream = sock, upstream

    def write(self, data: bytes) -> int:
        try:
            return self._sock.sendto(data, self._upstream)
        except OSError:
            return 0


class StreamRateRouter:
    """UDP MAVLink router that resets the vehicle's stream rates now and then (module docstring).

    Parameters
    ----------
    upstream : str
        ``HOST:PORT`` of the vehicle (simulator); loopback only.
    period_s : float
        Wall seconds between two REQUEST_DATA_STREAMs (MAVProxy: 15).
    rate_hz : int
        The rate it asks for (MAVProxy's ``--streamrate``, default 4).
    first_s : float
        Wall seconds after start of the first reset (0: at once, as MAVProxy at connect).
    fight : bool
        After the first reset, reset again right after forwarding a client's MAV_CMD_SET_MESSAGE_INTERVAL (a
        ground station that wins: the companion cannot hold its rate).
    start_on : str, optional
        No reset until a client sends a message of this type (e.g. ``"SET_ATTITUDE_TARGET"``: the verification
        step has begun); the first reset follows it at once, then every ``period_s``. ``first_s`` is ignored.
    """

    def __init__(self, upstream: str, period_s: float = 2.0, rate_hz: int = 4, *, first_s: float = 0.0,
                 fight: bool = False, start_on: str | None = None, sysid: int = 255, compid: int = 230) -> None:
        host, port = upstream.rsplit(":", 1)
        if host not in (LOOPBACK, "localhost"):
            raise ValueError(f"StreamRateRouter is for loopback only, got upstream {upstream!r}")
        self._upstream = (LOOPBACK, int(port))
        self.period_s = period_s
        self.rate_hz = rate_hz
        self.fight = fight
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._down.bind((LOOPBACK, 0))
        self._up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._up.bind((LOOPBACK, 0))
        self._mav = mavlink2.MAVLink(_Sink(self._up, self._upstream), srcSystem=sysid, srcComponent=compid)
        self._clients: list[tuple[str, int]] = []
        self._target = (1, 1)
        self.start_on = start_on
        self._next_reset = time.monotonic() + first_s if start_on is None else float("inf")
        self._next_heartbeat = time.monotonic()
        self.resets = 0
        self.forwarded = {"up": 0, "down": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stream-rate-router", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        """``HOST:PORT`` the clients connect to (``udpout:`` on the companion's side)."""
        host, port = self._down.getsockname()
        return f"{host}:{port}"

    def reset_now(self) -> None:
        """What MAVProxy does at connect and every 15 s: every stream group to ``rate_hz``."""
        sysid, compid = self._target
        for _ in range(2):  # no answer exists: twice, as a GCS does, so one lost datagram does not matter
            self._mav.request_data_stream_send(sysid, compid, mavlink2.MAV_DATA_STREAM_ALL, self.rate_hz, 1)
        self.resets += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= self._next_heartbeat:
                self._mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self._next_heartbeat = now + 1.0
            if now >= self._next_reset:
                self.reset_now()
                self._next_reset = now + self.period_s
            wait = max(0.0, min(self._next_heartbeat, self._next_reset) - time.monotonic())
            try:
                readable, _, _ = select.select([self._down, self._up], [], [], min(wait, 0.05))
            except (OSError, ValueError):
                return
            for sock in readable:
                try:
                    data, source = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._down:
                    if source not in self._clients:
                        self._clients.append(source)
                    self._send(self._up, data, self._upstream, "up")
                    if self.start_on is not None and self._holds(data, self.start_on):
                        self.start_on = None
                        self._next_reset = time.monotonic()
                    elif self.fight and self.resets and self._asks_interval(data):
                        self.reset_now()
                else:
                    for client in self._clients:
                        self._send(self._down, data, client, "down")

    def _messages(self, data: bytes) -> list[object]:
        try:
            return list(self._parser.parse_buffer(data) or [])
        except Exception:  # a datagram we cannot parse is forwarded, not judged
            return []

    def _holds(self, data: bytes, msg_type: str) -> bool:
        """Whether a client's datagram holds a message of ``msg_type``."""
        return any(m.get_type() == msg_type for m in self._messages(data))  # type: ignore[attr-defined]

    def _asks_interval(self, data: bytes) -> bool:
        """Whether a client's datagram holds a MAV_CMD_SET_MESSAGE_INTERVAL."""
        return any(m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL  # type: ignore[attr-defined]
                   for m in self._messages(data))

    def _send(self, sock: socket.socket, data: bytes, to: tuple[str, int], direction: str) -> None:
        try:
            sock.sendto(data, to)
            self.forwarded[direction] += 1
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._down.close()
        self._up.close()

    def __enter__(self) -> StreamRateRouter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

"""The one MAVLink connection every role of :class:`~selfosc_mav.link.mavlink.MavlinkLink` shares.

:class:`MavlinkConnection` owns the socket, signing, the two threads, the chosen vehicle, its STATUSTEXT log
and the subscriptions; the roles (heartbeat, commands, telemetry, RC override, parameters) register a handler
for the messages they keep state of, and send through it.

Threads and locks
-----------------
* ``_io_lock`` serialises every use of the pymavlink connection object (pymavlink is not thread safe):
  each send, and each non-blocking ``recv_msg`` of the receive thread. Waiting for data (``select``) happens
  outside the lock, so sends are never held up by an idle link.
* The **receive thread** parses messages and dispatches them, under ``cond`` (one Condition guarding all
  received state): vehicle candidates, latest heartbeat, per-axis sample queues, STATUSTEXT log, parameter
  cache, and subscriptions (each a ``queue.Queue`` that command/parameter waiters read). The roles keep their
  part of that state in the handlers they register (:meth:`MavlinkConnection.on_message`), run under ``cond``.
* The **timer thread** sends the GCS HEARTBEAT at 1 Hz for the whole life of the link (from :meth:`start`,
  so a ``udpout:`` vehicle learns our address) and runs the tick hooks, e.g. the RC override keep-alive
  (:class:`~selfosc_mav.link.override_keeper.OverrideKeeper`, 0.5 s).
* Lock order: OverrideKeeper lock → ``_io_lock``. ``cond`` is never held while sending.

Hostile input
-------------
Vehicle state (armed, mode) is taken only from HEARTBEATs of the chosen vehicle's (sysid, compid) with the
MAV_TYPE and autopilot discovery saw, and — on UDP — only from the address the vehicle was discovered at; any
message claiming the vehicle's ids from another address is dropped (counted, logged once). Without signing, a
spoofer that copies all of that (including the source address) can still inject state; the experiment then
aborts, which is the safe direction. With signing (:mod:`selfosc_mav.link.wire`), unsigned or badly signed
messages are dropped and counted in :attr:`MavlinkConnection.signing_rejected`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.errors import LinkError
from selfosc_mav.link.base import VehicleIdentity
from selfosc_mav.link.wire import open_mavlink, recv_datagram

log = logging.getLogger(__name__)
vehicle_log = logging.getLogger("selfosc_mav.link.vehicle")

_STATUSTEXT_LEVEL = {
    0: logging.CRITICAL,
    1: logging.CRITICAL,
    2: logging.CRITICAL,
    3: logging.ERROR,
    4: logging.WARNING,
    5: logging.INFO,
    6: logging.INFO,
    7: logging.DEBUG,
}

TICK_S = 0.05
_GCS_HEARTBEAT_PERIOD_S = 1.0
#: A vehicle timestamp this far behind the last one returned is taken as a vehicle reboot, not a duplicate.
REBOOT_BACKSTEP_S = 5.0

#: A role's handler of one message type: ``handler(msg, host_now_s)``, called under ``cond``; returns False to
#: drop the message (a duplicate: no subscriber sees it).
MessageHandler = Callable[[Any, float], bool]


@dataclass
class _Subscription:
    types: frozenset[str]
    predicate: Callable[[Any], bool] | None
    queue: queue.Queue[Any]


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT from the vehicle, stamped with host monotonic time."""

    received_s: float
    severity: int
    text: str


class MavlinkConnection:
    """Socket, signing, receive and timer threads, vehicle state and subscriptions of one link.

    The parameters are :class:`~selfosc_mav.link.mavlink.MavlinkLink`'s (it documents them). The constructor
    opens the connection; :meth:`start` starts the threads once the roles registered their handlers.
    """

    def __init__(
        self,
        connection: str,
        *,
        source_system: int,
        source_component: int,
        baud: int,
        heartbeat_timeout_s: float,
        signing_key: bytes | None,
        signing_link_id: int,
    ) -> None:
        self.connection = connection
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.signing = signing_key is not None
        self.signing_rejected = 0
        self._conn, self._rx_sock = open_mavlink(
            connection,
            baud=baud,
            source_system=source_system,
            source_component=source_component,
            signing_key=signing_key,
            signing_link_id=signing_link_id,
            unsigned_callback=self._unsigned_callback,
        )
        self._io_lock = threading.RLock()
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self.closed = False

        self.candidates: dict[tuple[int, int], tuple[VehicleIdentity, float, Any, tuple[str, int] | None]] = {}
        """Vehicle heartbeat sources heard before one was chosen: ids → (identity, host time, HEARTBEAT, address)."""
        self.vehicle: VehicleIdentity | None = None
        self._vehicle_addr: tuple[str, int] | None = None
        self.spoofed_dropped = 0
        """Messages claiming the vehicle's ids that were dropped (other address, or a HEARTBEAT whose
        MAV_TYPE/autopilot differ from discovery's)."""
        self._spoof_logged = False
        self.latest_vehicle_time_s: float | None = None
        self.duplicates_dropped = 0
        self._subs: list[_Subscription] = []
        self._statustext: deque[StatusText] = deque(maxlen=200)
        self._handlers: dict[str, MessageHandler] = {"STATUSTEXT": self._on_text}
        self._tick_hooks: list[Callable[[], object]] = []
        self.gcs_heartbeats_sent = 0
        self._rx_thread = threading.Thread(target=self._rx_loop, name=f"mavlink-rx {connection}", daemon=True)
        self._tick_thread = threading.Thread(target=self._tick_loop, name=f"mavlink-timer {connection}", daemon=True)

    def on_message(self, mtype: str, handler: MessageHandler) -> None:
        """Have ``handler`` keep the state of the chosen vehicle's ``mtype`` messages (one handler a type)."""
        if mtype in self._handlers:
            raise LinkError(f"a handler of {mtype} is already registered on {self.connection}")
        self._handlers[mtype] = handler

    def on_tick(self, hook: Callable[[], object]) -> None:
        """Run ``hook()`` on the timer thread every tick (0.05 s) once a vehicle is chosen."""
        self._tick_hooks.append(hook)

    def start(self) -> None:
        """Start the receive and timer threads."""
        self._rx_thread.start()
        self._tick_thread.start()
        log.info("MAVLink connection %s open as %d/%d", self.connection, self.source_system, self.source_component)

    # ---------------------------------------------------------------- the vehicle
    def choose_vehicle(self, chosen: VehicleIdentity) -> tuple[Any, float]:
        """Talk to ``chosen`` (one of the :attr:`candidates`) from now on; call with ``cond`` held. Returns the
        HEARTBEAT it was heard by and its host-monotonic arrival time [s]."""
        self.vehicle = chosen
        _, seen, hb, addr = next(v for v in self.candidates.values() if v[0] == chosen)
        self._vehicle_addr = addr
        return hb, seen

    @property
    def identity(self) -> VehicleIdentity:
        """The chosen vehicle (LinkError before one was chosen)."""
        if self.vehicle is None:
            raise LinkError(f"no vehicle chosen yet on {self.connection}")
        return self.vehicle

    def target(self) -> tuple[int, int]:
        """(system id, component id) of the chosen vehicle."""
        v = self.identity
        return v.system_id, v.component_id

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of our socket for UDP/TCP connections (e.g. after binding ``udpin:127.0.0.1:0``)."""
        port = getattr(self._conn, "port", None)
        getsockname = getattr(port, "getsockname", None)
        if getsockname is None:
            return None
        host, p = getsockname()[:2]
        return str(host), int(p)

    def statustexts(self) -> list[StatusText]:
        """The last (up to 200) STATUSTEXT messages from the vehicle, oldest first."""
        with self.cond:
            return list(self._statustext)

    def statustexts_since(self, since_s: float) -> list[str]:
        """Texts of the STATUSTEXTs received since host-monotonic ``since_s``."""
        with self.cond:
            return [s.text for s in self._statustext if s.received_s >= since_s]

    # ---------------------------------------------------------------- receiving
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                with self._io_lock:
                    batch = recv_datagram(self._conn, self._rx_sock)
            except Exception as exc:
                if self._stop.is_set():
                    break
                log.warning("receive error on %s: %s", self.connection, exc)
                time.sleep(0.05)
                continue
            if not batch:
                try:
                    self._conn.select(TICK_S)
                except Exception:
                    time.sleep(TICK_S)
                continue
            for msg, addr in batch:
                try:
                    self._dispatch(msg, addr)
                except Exception:
                    log.exception("error dispatching %s", msg.get_type())

    def _unsigned_callback(self, mav: Any, msg_id: int) -> bool:
        """pymavlink asks this for every unsigned or badly signed frame once a key is set: drop and count."""
        self.signing_rejected += 1
        if self.signing_rejected == 1:
            log.warning(
                "MAVLink signing is on: dropped an unsigned or badly signed message (id %d) on %s; further "
                "drops are only counted",
                int(msg_id),
                self.connection,
            )
        return False

    def _note_spoof(self, what: str) -> None:
        self.spoofed_dropped += 1
        if not self._spoof_logged:
            self._spoof_logged = True
            log.warning("ignoring %s on %s (further ones are only counted)", what, self.connection)

    def _dispatch(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        with self.cond:
            if (
                mtype == "HEARTBEAT"
                and msg.type != mavlink2.MAV_TYPE_GCS
                and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
                and src != (self.source_system, self.source_component)
                and self.vehicle is None
            ):
                ident = VehicleIdentity(src[0], src[1], int(msg.type), int(msg.autopilot))
                self.candidates[src] = (ident, now, msg, addr)
            vehicle = self.vehicle
            if vehicle is None or src != (vehicle.system_id, vehicle.component_id):
                if mtype == "HEARTBEAT":
                    self.cond.notify_all()
                return
            if self._vehicle_addr is not None and addr is not None and addr != self._vehicle_addr:
                self._note_spoof(
                    f"messages claiming vehicle {src[0]}/{src[1]} from {addr[0]}:{addr[1]} (the vehicle is at "
                    f"{self._vehicle_addr[0]}:{self._vehicle_addr[1]})"
                )
                return
            t_boot_ms = getattr(msg, "time_boot_ms", None)
            if t_boot_ms is not None:
                # time_boot_ms only: some time_usec fields are UNIX time (GPS_RAW_INT) or wrap (SERVO_OUTPUT_RAW)
                self.latest_vehicle_time_s = float(t_boot_ms) / 1000.0
            if mtype == "HEARTBEAT" and (int(msg.type) != vehicle.mav_type or int(msg.autopilot) != vehicle.autopilot):
                self._note_spoof(
                    f"a HEARTBEAT of {src[0]}/{src[1]} with type {int(msg.type)}/autopilot "
                    f"{int(msg.autopilot)} (discovery saw {vehicle.mav_type}/{vehicle.autopilot})"
                )
                return
            handler = self._handlers.get(mtype)
            if handler is not None and not handler(msg, now):
                return
            for sub in self._subs:
                if mtype in sub.types and (sub.predicate is None or sub.predicate(msg)):
                    sub.queue.put(msg)
            self.cond.notify_all()

    def _on_text(self, msg: Any, now: float) -> bool:
        text = str(msg.text)
        self._statustext.append(StatusText(now, int(msg.severity), text))
        vehicle_log.log(_STATUSTEXT_LEVEL.get(int(msg.severity), logging.INFO), "vehicle: %s", text)
        return True

    @contextmanager
    def subscribe(
        self, types: Iterable[str], predicate: Callable[[Any], bool] | None = None
    ) -> Iterator[queue.Queue[Any]]:
        """A queue of the chosen vehicle's messages of ``types`` (those ``predicate`` accepts) while open."""
        sub = _Subscription(frozenset(types), predicate, queue.Queue())
        with self.cond:
            self._subs.append(sub)
        try:
            yield sub.queue
        finally:
            with self.cond:
                self._subs.remove(sub)

    # ---------------------------------------------------------------- sending
    def _tick_loop(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                try:
                    self._send_gcs_heartbeat()
                except Exception as exc:
                    log.warning("GCS heartbeat send failed on %s: %s", self.connection, exc)
                next_hb += _GCS_HEARTBEAT_PERIOD_S
                if next_hb < now:
                    next_hb = now + _GCS_HEARTBEAT_PERIOD_S
            if self.vehicle is not None:
                for hook in self._tick_hooks:
                    hook()
            self._stop.wait(min(TICK_S, max(0.0, next_hb - time.monotonic())))

    def send(self, build: Callable[[Any], None]) -> None:
        """Run ``build(mav)`` (a ``*_send`` call) under the I/O lock."""
        if self.closed:
            raise LinkError(f"link {self.connection} is closed")
        try:
            with self._io_lock:
                build(self._conn.mav)
        except LinkError:
            raise
        except Exception as exc:
            raise LinkError(f"send failed on {self.connection}: {exc}") from exc

    def _send_gcs_heartbeat(self) -> None:
        self.send(
            lambda mav: mav.heartbeat_send(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
            )
        )
        self.gcs_heartbeats_sent += 1

    def command_long(self, command: int, params: Iterable[float], confirmation: int = 0) -> None:
        """One COMMAND_LONG to the chosen vehicle (parameters padded with 0 to seven)."""
        sysid, compid = self.target()
        p = [float(x) for x in params] + [0.0] * 7
        self.send(lambda mav: mav.command_long_send(sysid, compid, command, confirmation, *p[:7]))

    def close(self) -> None:
        """Stop the threads and close the connection (the caller released the overrides first). Idempotent."""
        if self.closed:
            return
        self.closed = True
        self._stop.set()
        for t in (self._tick_thread, self._rx_thread):
            if t is not threading.current_thread() and t.is_alive():
                t.join(timeout=2.0)
        with self._io_lock:
            try:
                self._conn.close()
            except Exception as exc:
                log.debug("closing %s: %s", self.connection, exc)
        if self.signing_rejected or self.spoofed_dropped or self.duplicates_dropped:
            log.info(
                "%s: dropped %d unsigned/badly signed, %d spoofed, %d duplicate or reordered messages",
                self.connection,
                self.signing_rejected,
                self.spoofed_dropped,
                self.duplicates_dropped,
            )
        log.info("MAVLink connection %s closed", self.connection)

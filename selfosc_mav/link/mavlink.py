"""VehicleLink over pymavlink: UDP, TCP or serial, MAVLink 2.

Public API: :meth:`MavlinkLink.connect` (open + wait for a vehicle), or the constructor followed by
:meth:`MavlinkLink.wait_vehicle`, then the :class:`~selfosc_mav.link.base.VehicleLink` methods.

:class:`MavlinkLink` is a façade over one role object per job, all sharing one
:class:`~selfosc_mav.link.connection.MavlinkConnection` (``link.transport``: socket, signing, receive and timer
threads, dispatch, sending, spoof filtering; its module docstring gives the threads and locks):

* ``link.heartbeat`` — :class:`~selfosc_mav.link.heartbeat.VehicleHeartbeat`, the vehicle's status;
  discovery (:func:`~selfosc_mav.link.discovery.wait_vehicle`) chooses the vehicle;
* ``link.commands`` — :class:`~selfosc_mav.link.commands.VehicleCommander`: mode, arming, hold targets;
* ``link.telemetry`` — :class:`~selfosc_mav.link.telemetry.TelemetryStreams`: rates and per-axis samples;
* ``link.rc`` — :class:`~selfosc_mav.link.rc.RcOverrideChannel`: override, echoes, confirmed release;
* ``link.parameters`` — :class:`~selfosc_mav.link.param_protocol.ParameterProtocol`: the parameter protocol.

Faults and hostile input
------------------------
* Every protocol step retries within a deadline: commands are re-sent until the HEARTBEAT confirms them
  (:mod:`~selfosc_mav.link.commands`); parameter reads and writes are re-sent until answered, and "no answer"
  is never reported as "no such parameter" (:mod:`~selfosc_mav.link.param_protocol`).
* Duplicated or reordered telemetry is delivered once, in vehicle-time order; RC_CHANNELS reports that are
  not newer than the last one are not recorded twice (:mod:`~selfosc_mav.link.telemetry`,
  :mod:`~selfosc_mav.link.rc`).
* Vehicle state comes only from the chosen vehicle, from the address it was discovered at
  (:mod:`~selfosc_mav.link.connection`); with MAVLink 2 signing, unsigned or badly signed messages are dropped
  (:mod:`~selfosc_mav.link.wire`).
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Iterable, Mapping
from types import TracebackType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.axes import Axis
from selfosc_mav.errors import ConfigError, ParameterError, ParameterMissingError, ParameterTimeoutError
from selfosc_mav.link.base import ChannelEcho, Sample, VehicleIdentity, VehicleStatus
from selfosc_mav.link.commands import VehicleCommander
from selfosc_mav.link.connection import MavlinkConnection, StatusText
from selfosc_mav.link.discovery import wait_vehicle
from selfosc_mav.link.heartbeat import VehicleHeartbeat
from selfosc_mav.link.override_keeper import DEFAULT_KEEPALIVE_S, DEFAULT_RELEASE_TIMEOUT_S
from selfosc_mav.link.params import (
    PARAM_ERROR_DOES_NOT_EXIST,
    PARAM_TYPE_REAL32,
    ParameterListIncompleteError,
    ParamReads,
    float32,
    is_integer_type,
    values_match,
)
from selfosc_mav.link.rc import RcOverrideChannel
from selfosc_mav.link.telemetry import TelemetryStreams
from selfosc_mav.link.wire import get_before

log = logging.getLogger(__name__)


def _param_error_name(code: int) -> str:
    entry = mavlink2.enums.get("MAV_PARAM_ERROR", {}).get(int(code))
    return str(entry.name) if entry is not None else f"MAV_PARAM_ERROR({code})"


#: Our default identity: ArduSub's GCS system id, onboard-computer component.
DEFAULT_SOURCE_SYSTEM = 255
DEFAULT_SOURCE_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


class MavlinkLink:
    """:class:`~selfosc_mav.link.base.VehicleLink` over a pymavlink connection string.

    Parameters
    ----------
    connection : str
        pymavlink connection string: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT`` (send to a
        listening vehicle), ``tcp:HOST:PORT``, or a serial device ``/dev/ttyACM0`` (with ``baud``).
    source_system, source_component : int
        Our MAVLink ids (default 255 = ArduSub's GCS id, 191 = onboard computer). RC overrides are only
        accepted from the vehicle's GCS id (``MAV_GCS_SYSID`` / ``SYSID_MYGCS``).
    baud : int
        Serial baud rate.
    heartbeat_timeout_s : float
        :meth:`status` raises LinkTimeoutError when the last vehicle heartbeat is older than this [s]; 6 s =
        ``heartbeat_loss_s`` of the default 3 s link timeout (six 1 Hz heartbeats lost in a row, not three:
        a link losing 20 % of its datagrams loses three in a row about once a minute).
    keepalive_s : float
        RC override keep-alive period [s of wall time].
    sample_queue_max : int
        Bound of each axis' sample queue (oldest dropped, with a warning, beyond it; 100 000 ≈ 17 min at
        100 Hz).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing secret (see :func:`selfosc_mav.link.signing.load_signing_key`). With a key,
        everything we send is signed and unsigned or badly signed messages are dropped. Never logged.
    signing_link_id : int
        MAVLink 2 signing link id of our stream (0..255).
    release_timeout_s : float
        Bound of a confirmed override release [s] (see :mod:`selfosc_mav.link.override_keeper`).

    The constructor opens the connection and starts the receive and timer threads but does not wait for a
    vehicle: use :meth:`connect`, or call :meth:`wait_vehicle` next.
    """

    def __init__(
        self,
        connection: str,
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        baud: int = 115200,
        heartbeat_timeout_s: float = 6.0,
        keepalive_s: float = DEFAULT_KEEPALIVE_S,
        sample_queue_max: int = 100_000,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        release_timeout_s: float = DEFAULT_RELEASE_TIMEOUT_S,
    ) -> None:
        self.transport = MavlinkConnection(
            connection,
            source_system=source_system,
            source_component=source_component,
            baud=baud,
            heartbeat_timeout_s=heartbeat_timeout_s,
            signing_key=signing_key,
            signing_link_id=signing_link_id,
        )
        try:
            self.heartbeat = VehicleHeartbeat(self.transport)
            self.commands = VehicleCommander(self.transport, self.heartbeat)
            self.telemetry = TelemetryStreams(self.transport, self.commands, sample_queue_max)
            self.rc = RcOverrideChannel(
                self.transport,
                keepalive_s=keepalive_s,
                release_timeout_s=release_timeout_s,
                echo_queue_max=sample_queue_max,
            )
            self.parameters = self
            transport, heartbeat = self.transport, self.heartbeat
            self._transport = transport
            self._heartbeat = heartbeat
            self._param_cache: dict[str, tuple[float, int]] = {}
            transport.on_message("PARAM_VALUE", self._on_param_value)
        except BaseException:
            self.transport.close()
            raise
        self.transport.start()

    # ---------------------------------------------------------------- construction / vehicle choice
    @classmethod
    def connect(
        cls,
        connection: str,
        *,
        timeout_s: float = 10.0,
        system_id: int | None = None,
        component_id: int | None = None,
        discovery_s: float = 1.2,
        **options: Any,
    ) -> MavlinkLink:
        """Open ``connection`` and wait for a vehicle HEARTBEAT (see :meth:`wait_vehicle`).

        ``options`` go to the constructor (``source_system``, ``source_component``, ``baud`` ...).
        The connection is closed again if no vehicle is chosen.
        """
        link = cls(connection, **options)
        try:
            link.wait_vehicle(
                timeout_s=timeout_s, system_id=system_id, component_id=component_id, discovery_s=discovery_s
            )
        except BaseException:
            link.close()
            raise
        return link

    def wait_vehicle(
        self,
        timeout_s: float = 10.0,
        system_id: int | None = None,
        component_id: int | None = None,
        discovery_s: float = 1.2,
    ) -> VehicleIdentity:
        """Wait for a vehicle HEARTBEAT and choose the vehicle this link talks to (LinkTimeoutError if none
        answers within ``timeout_s``, LinkError if several do and none is chosen; see
        :func:`selfosc_mav.link.discovery.wait_vehicle`)."""
        return wait_vehicle(
            self.transport,
            self.heartbeat,
            timeout_s=timeout_s,
            system_id=system_id,
            component_id=component_id,
            discovery_s=discovery_s,
        )

    @property
    def identity(self) -> VehicleIdentity:
        """The chosen vehicle (LinkError before :meth:`wait_vehicle` succeeded)."""
        return self.transport.identity

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of our socket for UDP/TCP connections (e.g. after binding ``udpin:127.0.0.1:0``)."""
        return self.transport.local_address

    # ---------------------------------------------------------------- the shared connection's state
    @property
    def connection(self) -> str:
        """The pymavlink connection string."""
        return self.transport.connection

    @property
    def source_system(self) -> int:
        """Our MAVLink system id."""
        return self.transport.source_system

    @property
    def source_component(self) -> int:
        """Our MAVLink component id."""
        return self.transport.source_component

    @property
    def heartbeat_timeout_s(self) -> float:
        """How old the vehicle HEARTBEAT may be before :meth:`status` raises [s]."""
        return self.transport.heartbeat_timeout_s

    @property
    def signing(self) -> bool:
        """Whether MAVLink 2 signing is on."""
        return self.transport.signing

    @property
    def signing_rejected(self) -> int:
        """Unsigned or badly signed messages dropped."""
        return self.transport.signing_rejected

    @property
    def spoofed_dropped(self) -> int:
        """Messages claiming the vehicle's ids that were dropped (other address, or a HEARTBEAT whose
        MAV_TYPE/autopilot differ from discovery's)."""
        return self.transport.spoofed_dropped

    @property
    def duplicates_dropped(self) -> int:
        """Duplicated or reordered messages dropped (heartbeats, samples, RC_CHANNELS reports)."""
        return self.transport.duplicates_dropped

    @property
    def gcs_heartbeats_sent(self) -> int:
        """GCS HEARTBEATs sent so far (1 Hz from construction)."""
        return self.transport.gcs_heartbeats_sent

    def statustexts(self) -> list[StatusText]:
        """The last (up to 200) STATUSTEXT messages from the vehicle, oldest first."""
        return self.transport.statustexts()

    # ---------------------------------------------------------------- VehicleStatusSource
    def status(self) -> VehicleStatus:
        """Latest heartbeat state (see :meth:`VehicleHeartbeat.status`)."""
        return self.heartbeat.status()

    # ---------------------------------------------------------------- VehicleCommands
    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        """See :meth:`VehicleCommander.set_mode`."""
        self.commands.set_mode(custom_mode, timeout_s)

    def arm(self, timeout_s: float = 5.0) -> None:
        """See :meth:`VehicleCommander.arm`."""
        self.commands.arm(timeout_s)

    def disarm(self, timeout_s: float = 5.0) -> None:
        """See :meth:`VehicleCommander.disarm`."""
        self.commands.disarm(timeout_s)

    def set_heading_target(self, heading_rad: float) -> None:
        """See :meth:`VehicleCommander.set_heading_target`."""
        self.commands.set_heading_target(heading_rad)

    def set_depth_target(self, depth_m: float) -> None:
        """See :meth:`VehicleCommander.set_depth_target`."""
        self.commands.set_depth_target(depth_m)

    # ---------------------------------------------------------------- TelemetrySource
    def request_rate(self, message: str, rate_hz: float, timeout_s: float = 3.0) -> None:
        """See :meth:`TelemetryStreams.request_rate`."""
        self.telemetry.request_rate(message, rate_hz, timeout_s)

    def measure_rate(self, message: str, duration_s: float, wall_timeout_s: float | None = None) -> float:
        """See :meth:`TelemetryStreams.measure_rate`."""
        return self.telemetry.measure_rate(message, duration_s, wall_timeout_s)

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        """See :meth:`TelemetryStreams.next_sample`."""
        return self.telemetry.next_sample(axis, timeout_s)

    def flush_samples(self, axis: Axis) -> int:
        """See :meth:`TelemetryStreams.flush_samples`."""
        return self.telemetry.flush_samples(axis)

    # ---------------------------------------------------------------- OverrideChannel
    def send_override(self, channels: Mapping[int, int]) -> None:
        """See :meth:`RcOverrideChannel.send_override`."""
        self.rc.send_override(channels)

    def release_override(self, channels: Iterable[int]) -> bool:
        """See :meth:`RcOverrideChannel.release_override`."""
        return self.rc.release_override(channels)

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        """See :meth:`RcOverrideChannel.channel_echoes`."""
        return self.rc.channel_echoes(channel)

    @property
    def held_overrides(self) -> dict[int, int]:
        """Channels this link currently overrides, with the last PWM [µs]."""
        return self.rc.held_overrides

    # ---------------------------------------------------------------- roles not moved out yet
    def _on_param_value(self, msg: Any, now: float) -> bool:
        self._param_cache[str(msg.param_id)] = (float(msg.param_value), int(msg.param_type))
        return True

    def cached_params(self) -> dict[str, float]:
        """Every parameter value seen in any PARAM_VALUE so far."""
        with self._transport.cond:
            return {k: v for k, (v, _) in self._param_cache.items()}

    def _param_error_for_us(self, m: Any) -> bool:
        target = int(getattr(m, "target_system", 0))
        comp = int(getattr(m, "target_component", 0))
        return target in (0, self._transport.source_system) and comp in (0, self._transport.source_component)

    def read_param(self, name: str, timeout_s: float = 5.0, resend_s: float = 0.4) -> float:
        """PARAM_REQUEST_READ by name, re-sent every ``resend_s``, until its PARAM_VALUE arrives.

        Raises
        ------
        ParameterMissingError
            The vehicle answered PARAM_ERROR DOES_NOT_EXIST (ArduPilot 4.7; GCS_Param.cpp param_io_timer).
        ParameterError
            Another PARAM_ERROR.
        ParameterTimeoutError
            No answer within ``timeout_s``. ArduSub ≤ 4.6 ignores unknown names, so this is never proof that
            the parameter is missing (:func:`selfosc_mav.link.params.param_presence` decides that).
        """
        reads = self.read_params([name], timeout_s=timeout_s, resend_s=resend_s)
        if name in reads.values:
            return reads.values[name]
        if name in reads.errors:
            code = reads.errors[name]
            if code == PARAM_ERROR_DOES_NOT_EXIST:
                raise ParameterMissingError(
                    f"vehicle has no parameter {name} (it answered PARAM_ERROR {_param_error_name(code)})"
                )
            raise ParameterError(f"reading {name}: vehicle answered PARAM_ERROR {_param_error_name(code)}")
        hb = "" if self._heartbeat.fresh() else "; no HEARTBEAT either: the link may be lost"
        raise ParameterTimeoutError(
            f"reading {name}: no answer to {reads.requests} PARAM_REQUEST_READ within {timeout_s:g} s on "
            f"{self._transport.connection} (the vehicle may still have it: ArduSub <= 4.6 does not answer unknown "
            f"names){hb}"
        )

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0, resend_s: float = 0.4) -> ParamReads:
        """Read several parameters by name at once: every unanswered name re-requested every ``resend_s``
        until answered (PARAM_VALUE or PARAM_ERROR) or ``timeout_s``. Never raises for one name; see
        :class:`~selfosc_mav.link.params.ParamReads`."""
        wanted = list(dict.fromkeys(names))
        for n in wanted:
            if not n or len(n) > 16:
                raise ConfigError(f"parameter name {n!r} is not 1..16 characters")
        sysid, compid = self._transport.target()
        out = ParamReads()
        deadline = time.monotonic() + timeout_s
        pending = set(wanted)

        def match(m: Any) -> bool:
            if str(m.param_id) not in pending:
                return False
            return m.get_type() == "PARAM_VALUE" or self._param_error_for_us(m)

        with self._transport.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, match) as q:
            next_send = time.monotonic()
            while pending:
                now = time.monotonic()
                if now >= deadline:
                    break
                if now >= next_send:
                    # ArduPilot queues 20 requests: a batch of at most 10 per round leaves room for others
                    for n in [x for x in wanted if x in pending][:10]:
                        self._request_param_name(sysid, compid, n)
                        out.requests += 1
                    next_send = now + resend_s
                msg = get_before(q, min(deadline, next_send))
                if msg is None:
                    continue
                n = str(msg.param_id)
                if n not in pending:
                    continue  # a duplicate of an answer already taken
                pending.discard(n)
                if msg.get_type() == "PARAM_ERROR":
                    out.errors[n] = int(msg.error)
                else:
                    out.values[n] = float(msg.param_value)
        out.unanswered = [n for n in wanted if n in pending]
        return out

    def read_all_params(
        self, timeout_s: float = 60.0, idle_s: float = 0.5, batch: int = 20, attempts_per_index: int = 20
    ) -> dict[str, float]:
        """PARAM_REQUEST_LIST, collected by index; missing indices re-requested by index until the deadline.

        When nothing arrived for ``idle_s``, up to ``batch`` missing indices are requested again with
        PARAM_REQUEST_READ(index); each index at most ``attempts_per_index`` times (so a vehicle that never
        sends one index ends the read early instead of at the deadline).

        Raises
        ------
        ParameterTimeoutError
            Not a single PARAM_VALUE arrived.
        ParameterListIncompleteError
            Some indices never arrived (a ParameterTimeoutError; the message says which, ``.received`` holds
            what did arrive).
        """
        sysid, compid = self._transport.target()
        deadline = time.monotonic() + timeout_s
        by_index: dict[int, tuple[str, float]] = {}
        tries: dict[int, int] = {}
        count: int | None = None
        with self._transport.subscribe({"PARAM_VALUE"}) as q:
            self._transport.send(lambda mav: mav.param_request_list_send(sysid, compid))
            list_requests = 1
            last_rx = time.monotonic()
            while True:
                if count is not None and len(by_index) >= count:
                    break
                now = time.monotonic()
                if now >= deadline:
                    break
                try:
                    msg = q.get(timeout=max(0.005, min(0.1, deadline - now)))
                except queue.Empty:
                    if time.monotonic() - last_rx < idle_s:
                        continue
                    if count is None:
                        if list_requests < 10:
                            self._transport.send(lambda mav: mav.param_request_list_send(sysid, compid))
                            list_requests += 1
                        last_rx = time.monotonic()
                        continue
                    missing = [i for i in range(count) if i not in by_index and tries.get(i, 0) < attempts_per_index]
                    if not missing:
                        break
                    for i in missing[:batch]:
                        tries[i] = tries.get(i, 0) + 1
                        self._request_param_index(sysid, compid, i)
                    log.info("parameter list: re-requesting %d missing indices", min(batch, len(missing)))
                    last_rx = time.monotonic()
                    continue
                last_rx = time.monotonic()
                idx, n = int(msg.param_index), int(msg.param_count)
                if 0 <= idx < n:
                    if count is not None and n != count:
                        log.warning("parameter count changed from %d to %d during the list", count, n)
                    count = n
                    by_index[idx] = (str(msg.param_id), float(msg.param_value))
        if count is None:
            raise ParameterTimeoutError(
                f"no PARAM_VALUE within {timeout_s:g} s on {self._transport.connection} "
                f"({list_requests} PARAM_REQUEST_LIST)"
            )
        received = {name: value for name, value in by_index.values()}
        lost = sorted(set(range(count)) - set(by_index))
        if lost:
            shown = ", ".join(str(i) for i in lost[:20]) + (" ..." if len(lost) > 20 else "")
            raise ParameterListIncompleteError(
                f"parameter list incomplete: {len(lost)} of {count} never arrived (indices {shown})",
                received=received,
                count=count,
            )
        log.info("read %d parameters", count)
        return received

    def _request_param_name(self, sysid: int, compid: int, name: str) -> None:
        pid = name.encode("ascii")
        self._transport.send(lambda mav: mav.param_request_read_send(sysid, compid, pid, -1))

    def _request_param_index(self, sysid: int, compid: int, index: int) -> None:
        self._transport.send(lambda mav: mav.param_request_read_send(sysid, compid, b"", index))

    def write_param(self, name: str, value: float, retries: int = 7, timeout_s: float = 1.0) -> float:
        """PARAM_SET as float32, verified by a PARAM_VALUE echo of ``name``; up to ``retries`` more attempts.

        Each attempt waits ``timeout_s`` for an echo. An echo with the value sent ends it (success; also a
        late echo of an earlier attempt). An echo with another value may be the answer to someone else's
        request (a ground station reading the same name): the PARAM_SET is re-sent at once, and only when
        the attempts are used up with a differing value as the last answer is it a wrong value. Float
        parameters compare as float32 (2 ulp); integer parameters (type from the echo or the cache) by value.
        Returns the stored value.

        Raises
        ------
        ParameterTimeoutError
            No echo at all: the write may or may not have been applied.
        ParameterMissingError
            PARAM_ERROR DOES_NOT_EXIST (ArduPilot 4.7).
        ParameterError
            The vehicle stored another value, or answered another PARAM_ERROR (e.g. permission denied).
        """
        if not math.isfinite(value):
            raise ParameterError(f"refusing to write {name} = {value!r} (not finite)")
        sysid, compid = self._transport.target()
        pid = name.encode("ascii")
        with self._transport.cond:
            cached = self._param_cache.get(name)
        ptype = cached[1] if cached is not None else PARAM_TYPE_REAL32
        if is_integer_type(ptype) and float(value) != round(value):
            raise ParameterError(f"{name} is an integer parameter; cannot store {value!r}")
        sent = float32(value)
        last_other: float | None = None

        def match(m: Any) -> bool:
            if str(m.param_id) != name:
                return False
            return m.get_type() == "PARAM_VALUE" or self._param_error_for_us(m)

        attempts = 1 + max(0, retries)
        with self._transport.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, match) as q:
            for attempt in range(1, attempts + 1):
                self._transport.send(lambda mav: mav.param_set_send(sysid, compid, pid, sent, ptype))
                msg = get_before(q, time.monotonic() + timeout_s)
                if msg is None:
                    log.warning("write %s = %r: no echo (attempt %d/%d)", name, sent, attempt, attempts)
                    continue
                if msg.get_type() == "PARAM_ERROR":
                    code = int(msg.error)
                    err = ParameterMissingError if code == PARAM_ERROR_DOES_NOT_EXIST else ParameterError
                    raise err(
                        f"write of parameter {name} = {value!r} refused: vehicle answered PARAM_ERROR "
                        f"{_param_error_name(code)} (attempt {attempt}/{attempts})"
                    )
                got, gtype = float(msg.param_value), int(msg.param_type)
                if values_match(sent, got, gtype):
                    log.info("wrote %s = %r (verified, attempt %d)", name, got, attempt)
                    return got
                last_other = got
                log.warning("write %s = %r: echo shows %r (attempt %d/%d)", name, sent, got, attempt, attempts)
        if last_other is None:
            raise ParameterTimeoutError(
                f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), got no echo after "
                f"{attempts} attempt(s) of {timeout_s:g} s on {self._transport.connection}; the write may or may not "
                "have been applied"
            )
        raise ParameterError(
            f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), "
            f"got vehicle stored {last_other!r} after {attempts} attempt(s)"
        )

    # ---------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Release held overrides, stop the threads, close the connection. Idempotent."""
        if self.transport.closed:
            return
        try:
            self.rc.close()  # a signal deferred during the release is re-raised here, after it
        finally:
            self.transport.close()

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

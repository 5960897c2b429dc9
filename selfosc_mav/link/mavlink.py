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

from collections.abc import Iterable, Mapping
from types import TracebackType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.axes import Axis
from selfosc_mav.link.base import ChannelEcho, Sample, VehicleIdentity, VehicleStatus
from selfosc_mav.link.commands import VehicleCommander
from selfosc_mav.link.connection import MavlinkConnection, StatusText
from selfosc_mav.link.discovery import wait_vehicle
from selfosc_mav.link.heartbeat import VehicleHeartbeat
from selfosc_mav.link.override_keeper import DEFAULT_KEEPALIVE_S, DEFAULT_RELEASE_TIMEOUT_S
from selfosc_mav.link.param_protocol import ParameterProtocol
from selfosc_mav.link.params import ParamReads
from selfosc_mav.link.rc import RcOverrideChannel
from selfosc_mav.link.telemetry import TelemetryStreams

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
            self.parameters = ParameterProtocol(self.transport, self.heartbeat)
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

    def request_depth_frame(self, rate_hz: float = 10.0, timeout_s: float = 2.0) -> bool:
        """See :meth:`VehicleCommander.request_depth_frame`."""
        return self.commands.request_depth_frame(rate_hz, timeout_s)

    def depth_offset_m(self) -> float | None:
        """See :meth:`VehicleCommander.depth_offset_m`."""
        return self.commands.depth_offset_m()

    def lockstep_simulator(self, timeout_s: float = 1.5) -> bool:
        """See :meth:`VehicleCommander.lockstep_simulator`."""
        return self.commands.lockstep_simulator(timeout_s)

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

    # ---------------------------------------------------------------- ParameterAccess
    def read_param(self, name: str, timeout_s: float = 5.0, resend_s: float = 0.4) -> float:
        """See :meth:`ParameterProtocol.read_param`."""
        return self.parameters.read_param(name, timeout_s, resend_s)

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0, resend_s: float = 0.4) -> ParamReads:
        """See :meth:`ParameterProtocol.read_params`."""
        return self.parameters.read_params(names, timeout_s, resend_s)

    def read_all_params(
        self, timeout_s: float = 60.0, idle_s: float = 0.5, batch: int = 20, attempts_per_index: int = 20
    ) -> dict[str, float]:
        """See :meth:`ParameterProtocol.read_all_params`."""
        return self.parameters.read_all_params(timeout_s, idle_s, batch, attempts_per_index)

    def write_param(self, name: str, value: float, retries: int = 7, timeout_s: float = 1.0) -> float:
        """See :meth:`ParameterProtocol.write_param`."""
        return self.parameters.write_param(name, value, retries, timeout_s)

    def cached_params(self) -> dict[str, float]:
        """Every parameter value seen in any PARAM_VALUE so far."""
        return self.parameters.cached_params()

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

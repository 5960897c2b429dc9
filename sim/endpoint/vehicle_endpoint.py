"""The MAVLink vehicle: an ArduSub-style endpoint around :class:`sim.physics.Plant`.

Everything a ground station sees is emulated from ``shared/reference/ardusub-mavlink.md`` (section numbers
below refer to it) with the wire rules of ``docs/contracts.md``. One UDP socket; the vehicle answers every
peer that sent to it (plus an ``--out`` address). All timestamps are vehicle time; vehicle time runs paced
by the wall clock × ``speedup``, or in lock-step with the GCS's RC overrides (contracts.md, "Lock-step").

Deliberate, documented deviations (sim/README.md): by default an expired or released RC override reads neutral
1500 µs (ArduSub latches the last value when no RC receiver was ever seen, on expiry and on a release with 0
alike — ``--override-expiry latch`` selects that); one UDP port serves several ranked peers (see
:meth:`sim.endpoint.peers.PeerTable.admit`); override expiry and the GCS failsafe fire only when *both* vehicle
time and wall time since the last input exceed the timeout, so ``--speedup`` does not make a live GCS look lost;
override PWM outside 800..2200 µs is rejected (counted) instead of being clamped to full stick.

The endpoint is composed of one object per role, each holding the shared :class:`sim.endpoint.state.VehicleState`
and the few other roles it calls: :mod:`~sim.endpoint.peers` and :mod:`~sim.endpoint.dispatch` (socket, peers,
input, handler by message name), :mod:`~sim.endpoint.clock` (pacing, lock-step), :mod:`~sim.endpoint.telemetry`,
:mod:`~sim.endpoint.rc_channels` and :mod:`~sim.endpoint.rc_input` (pilot input), :mod:`~sim.endpoint.failsafe`,
:mod:`~sim.endpoint.flight_control` (holds), :mod:`~sim.endpoint.commands` and :mod:`~sim.endpoint.param_server`.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

from sim.endpoint.clock import Clock, LockstepReplies
from sim.endpoint.commands import Commands
from sim.endpoint.dispatch import Dispatcher, message_handlers
from sim.endpoint.failsafe import GcsFailsafe
from sim.endpoint.flight_control import FlightControl
from sim.endpoint.options import SimOptions, Stats
from sim.endpoint.param_server import ParamServer
from sim.endpoint.peers import PeerTable
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.rc_input import RcInput
from sim.endpoint.state import VehicleState
from sim.endpoint.telemetry import Telemetry
from sim.params import ParamStore
from sim.profile import VehicleProfile


class VehicleEndpoint:
    """An ArduSub-style vehicle on one UDP socket.

    Parameters
    ----------
    profile : VehicleProfile
        Plant truth.
    params : ParamStore
        The parameter table (already loaded from the params file, if any).
    options : SimOptions
    sock : socket.socket
        Bound UDP socket (non-blocking is set here).
    out_addr : (host, port) or None
        A GCS address to send to from the start (``--out``).
    """

    def __init__(
        self,
        profile: VehicleProfile,
        params: ParamStore,
        options: SimOptions,
        sock: socket.socket,
        out_addr: tuple[str, int] | None = None,
    ) -> None:
        stats = Stats()
        peers = PeerTable(sock, out_addr, options, stats)
        self.state = VehicleState(profile, params, options, peers, stats)
        self.rc = RcChannels(self.state)
        self.telemetry = Telemetry(self.state, self.rc)
        self.flight = FlightControl(self.state, self.rc)
        self.commands = Commands(self.state, self.telemetry, self.flight)
        self.failsafe = GcsFailsafe(self.state, self.commands)
        self.lockstep = LockstepReplies(self.state, self.rc)
        self.rc_input = RcInput(self.state, self.rc, self.lockstep, self.failsafe)
        self.param_server = ParamServer(self.state, self.telemetry, self._refresh_config)
        self._rc_div = max(1, round(options.rate_hz / 50.0))
        self._fs_div = max(1, round(options.rate_hz * 0.3))
        self._refresh_config()
        handlers = message_handlers(self.telemetry, self.commands, self.failsafe, self.rc_input, self.param_server)
        self.dispatch = Dispatcher(self.state, peers, handlers, self.telemetry.heartbeat_msg)
        self.clock = Clock(
            self.state,
            self.telemetry,
            self.rc,
            self.rc_input,
            self.lockstep,
            self.dispatch,
            self.param_server,
            self.step,
        )

    def run(self, stop: Callable[[], bool] | None = None) -> None:
        """Serve until :meth:`stop` (signal handler) or until ``stop()`` returns True."""
        self.clock.run(stop)

    def stop(self) -> None:
        """End :meth:`run` at its next turn (safe from a signal handler)."""
        self.state.running = False

    def _refresh_config(self) -> None:
        """Every role re-reads what it takes from the parameter table (at start and after each PARAM_SET)."""
        self.state.refresh_config()
        self.rc.configure()
        self.flight.configure()

    def step(self) -> bool:
        """One physics step (and the ticks due); returns True if a telemetry frame was emitted."""
        self.state.step_count += 1
        self.rc_input.apply_deferred()
        self.rc_input.apply_due_overrides()
        if self.state.step_count % self._rc_div == 0:
            self.rc.expire()
        if self.state.step_count % self._fs_div == 0:
            self.failsafe.tick()
        dt_s = self.state.dt_us / 1e6
        self.flight.update(dt_s)
        self.state.plant.step(self.state.u_yaw, self.state.u_heave)
        self.state.t_us += self.state.dt_us
        return self.telemetry.emit_due()

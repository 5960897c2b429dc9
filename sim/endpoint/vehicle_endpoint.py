"""The MAVLink vehicle: an ArduSub-style endpoint around :class:`sim.physics.Plant`.

Everything a ground station sees is emulated from ``shared/reference/ardusub-mavlink.md`` (section numbers
below refer to it) with the wire rules of ``docs/contracts.md``. One UDP socket; the vehicle answers every
peer that sent to it (plus an ``--out`` address). All timestamps are vehicle time; vehicle time runs paced
by the wall clock × ``speedup``, or in lock-step with the GCS's RC overrides (contracts.md, "Lock-step").

Deliberate, documented deviations (sim/README.md): by default an expired or released RC override reads neutral
1500 µs (ArduSub latches the last value when no RC receiver was ever seen, on expiry and on a release with 0
alike — ``--override-expiry latch`` selects that); one UDP port serves several ranked peers (see
:meth:`VehicleEndpoint._admit`); override expiry and the GCS failsafe fire only when *both* vehicle time and wall
time since the last input exceed the timeout, so ``--speedup`` does not make a live GCS look lost; override PWM outside
800..2200 µs is rejected (counted) instead of being clamped to full stick.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable

from sim.endpoint.clock import LockstepReplies
from sim.endpoint.commands import Commands
from sim.endpoint.dispatch import Dispatcher, message_handlers
from sim.endpoint.failsafe import GcsFailsafe
from sim.endpoint.flight_control import FlightControl
from sim.endpoint.options import SimOptions, Stats
from sim.endpoint.param_server import ParamServer
from sim.endpoint.peers import PeerTable
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.rc_input import RcInput
from sim.endpoint.state import (
    SEV_INFO,
    SEV_WARNING,
    VehicleState,
)
from sim.endpoint.telemetry import Telemetry
from sim.params import ParamStore
from sim.profile import VehicleProfile
from sim.signing import now_timestamp

log = logging.getLogger("sim.endpoint")  # one logger name for the whole endpoint, as before the split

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

    def __init__(self, profile: VehicleProfile, params: ParamStore, options: SimOptions,
                 sock: socket.socket, out_addr: tuple[str, int] | None = None) -> None:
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
        # lock-step state
        self.awaiting_reply = False
        self.frame_wall = 0.0
        self.fallback_reported = False
        self.paused = options.start_paused
        self._lockstep_active = False
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = 0
        self._rc_div = max(1, round(options.rate_hz / 50.0))
        self._fs_div = max(1, round(options.rate_hz * 0.3))
        self._refresh_config()
        handlers = message_handlers(self.telemetry, self.commands, self.failsafe, self.rc_input, self.param_server)
        self.dispatch = Dispatcher(self.state, peers, handlers, self.telemetry.heartbeat_msg)

    # ------------------------------------------------------------------ configuration
    def _refresh_config(self) -> None:
        self.state.refresh_config()
        self.rc.configure()
        self.flight.configure()

    # ------------------------------------------------------------------ time stepping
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

    def reanchor(self) -> None:
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = self.state.t_us

    def run(self, stop: Callable[[], bool] | None = None) -> None:
        """Serve until :attr:`running` is cleared (signal handler) or ``stop()`` returns True."""
        self.state.statustext(SEV_INFO, "ArduSub V4.5.7 (selfosc-sim)")
        self.state.statustext(SEV_INFO, f"Frame: VECTORED, profile {self.state.profile.name}")
        self.telemetry.send_heartbeat()
        self.telemetry.next_heartbeat_us = 1_000_000
        self.reanchor()
        speed = self.state.opt.speedup * 1e6  # vehicle µs per wall second
        while self.state.running and not (stop is not None and stop()):
            self.dispatch.poll(0.0)
            if self.state.verifier is not None:  # our signing timestamp follows the clock (ArduPilot: GPS time)
                self.state.mav.signing.timestamp = max(self.state.mav.signing.timestamp, now_timestamp())
            self.param_server.send_queued()
            now = time.monotonic()
            if now - self.telemetry.last_heartbeat_wall > 1.0:
                self.telemetry.send_heartbeat()  # keep links alive while vehicle time waits
            if self.awaiting_reply:
                if self.lockstep.reply_received or self.rc_input.release_pending:
                    self.awaiting_reply = False
                elif now - self.frame_wall >= self.state.opt.lockstep_fallback_s:
                    self.awaiting_reply = False
                    self._fallback()
                else:
                    self.dispatch.poll(min(0.05, self.state.opt.lockstep_fallback_s - (now - self.frame_wall)))
                    continue
                self._advance_lockstep()
                continue
            if self.paused:
                if not self.rc.override_active() and not self.rc_input.has_pending():
                    self.dispatch.poll(0.05)
                    continue
                self.paused = False
                self.reanchor()
            if self.state.opt.lockstep and self.rc.override_active():
                self._lockstep_active = True
                if self.state.opt.lockstep_window > 1 and self.telemetry.frame_interval_us > 0:
                    self._windowed_lockstep(now, speed)
                else:
                    self._advance_lockstep()
                continue
            if self._lockstep_active:
                self._lockstep_active = False
                self.lockstep.outstanding.clear()
                self.lockstep.clock_peer = None
                self.reanchor()
            target_us = self.veh_anchor_us + (now - self.wall_anchor) * speed
            if target_us - self.state.t_us > 0.25 * speed:
                log.info("pacing fell %.3f s (wall) behind at t=%.3f s; re-anchored",
                         (target_us - self.state.t_us) / speed, self.state.t_us / 1e6)
                self.state.stats.add("overruns")
                self.reanchor()
                target_us = self.state.t_us + self.state.dt_us
            n = 0
            while self.state.t_us + self.state.dt_us <= target_us and n < 64:
                self.step()
                n += 1
                if self.state.opt.lockstep and self.rc.override_active():
                    break
            if n == 64 or (self.state.opt.lockstep and self.rc.override_active()):
                continue
            # sleep until the next step is due (or a packet arrives)
            wait = ((self.state.t_us + self.state.dt_us - self.veh_anchor_us) / speed
                    - (time.monotonic() - self.wall_anchor))
            if wait > 0:
                self.dispatch.poll(min(wait, 0.05))

    def _step_to_frame(self) -> None:
        """Physics steps up to and including the next frame (or one step if nothing is streamed)."""
        for _ in range(100000):
            if self.step():
                break
            if self.telemetry.frame_interval_us == 0:
                break

    def _advance_lockstep(self) -> None:
        """Strict lock-step: step to the next frame, emit it, then wait for the GCS's reply (if an override is
        active)."""
        self._step_to_frame()
        if self.rc.override_active():
            self.awaiting_reply = True
            self.lockstep.reply_received = False
            self.frame_wall = time.monotonic()

    def _windowed_lockstep(self, now: float, speed: float) -> None:
        """Lock-step with a window of N unanswered frames, paced by ``speedup`` (sim/README.md, "Lock-step").

        A frame is emitted when it is due by the wall clock × speedup and fewer than N frames are unanswered;
        each override from the lock-step GCS answers the oldest unanswered frame, and a frame unanswered for
        ``lockstep_fallback_s`` wall seconds counts as lost (a fallback). So a lost override or telemetry frame
        costs nothing until N are missing at once, and the loop delay is the link's round trip.
        """
        fallback = self.state.opt.lockstep_fallback_s
        while self.lockstep.outstanding and now - self.lockstep.outstanding[0] >= fallback:
            self.lockstep.outstanding.popleft()
            self._fallback()
        if self.rc_input.release_pending:
            self.lockstep.outstanding.clear()
        target_us = self.veh_anchor_us + (now - self.wall_anchor) * speed
        if target_us - self.state.t_us > 0.25 * speed:  # held back by a full window (or load): no catch-up burst
            self.reanchor()
            target_us = float(self.state.t_us)
        window_open = len(self.lockstep.outstanding) < self.state.opt.lockstep_window
        if window_open and self.telemetry.next_frame_us <= target_us + self.state.dt_us // 2:
            self._step_to_frame()
            if self.rc.override_active():
                self.lockstep.outstanding.append(time.monotonic())
            return
        waits = [0.05]
        if window_open:
            waits.append((self.telemetry.next_frame_us - target_us) / speed)
        if self.lockstep.outstanding:
            waits.append(fallback - (now - self.lockstep.outstanding[0]))
        self.dispatch.poll(max(0.0, min(waits)))

    def _fallback(self) -> None:
        """A lock-step frame went unanswered for the fallback time: count it, say so once."""
        self.state.stats.add("lockstep_fallbacks")
        if not self.fallback_reported:
            self.fallback_reported = True
            self.state.statustext(SEV_WARNING, "Lockstep: no override reply, wall-clock fallback")

